"""The one entry-point loader (common/plugins.py), on a table of its own, with real distributions
on sys.path: built-ins first, then entry points; the same distribution found twice counts once;
a name taken by a built-in or by another distribution's plug-in, an import error and a refused
object are listed with why and never used; reload finds a distribution installed later."""

from __future__ import annotations

import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest
from hapticbox.common.errors import RegistryError
from hapticbox.common.plugins import HAPTICBOX, Plugins
from hbox_plugins import install

GROUP = "hapticbox.test-plugins"
SOURCE = "WORD = 'from a plug-in'\nNUMBER = 7\n"


@pytest.fixture(autouse=True)
def _forget_the_module() -> Iterator[None]:
    yield
    sys.modules.pop("hbox_words", None)


def _accept(name: str, obj: object, source: str, known: Mapping[str, str]) -> str:
    if not isinstance(obj, str):
        raise RegistryError(f"{obj!r} is not a word")
    return obj


def test_builtins_then_entry_points_and_what_is_broken(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    table = Plugins[str](GROUP, _accept)
    table.add("builtin", "from hapticbox")
    first, twice, second = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d in (first, twice, second):
        d.mkdir()
    eps = {"word": "hbox_words:WORD", "builtin": "hbox_words:WORD", "number": "hbox_words:NUMBER"}
    install(first, "hbox-words", "hbox_words", SOURCE, {GROUP: {**eps, "gone": "hbox_words_nowhere:X"}})
    install(twice, "hbox-words", "hbox_words", SOURCE, {GROUP: eps})  # the same distribution again
    install(second, "hbox-other", "hbox_words", SOURCE, {GROUP: {"word": "hbox_words:WORD"}})
    for d in (second, twice, first):
        monkeypatch.syspath_prepend(str(d))  # first, then twice, then second on sys.path

    assert table.names() == ("builtin", "word")
    assert dict(table) == {"builtin": "from hapticbox", "word": "from a plug-in"}
    assert (table.source("builtin"), table.source("word"), table.source("nothing")) == (
        HAPTICBOX,
        "hbox-words",
        "?",
    )
    assert "number" not in table
    assert table.find("number") is None
    assert table.find(3) is None
    why = {(b.name, b.source): b.error for b in table.broken()}
    assert why == {
        ("builtin", "hbox-words"): "name 'builtin' is taken by hapticbox",
        ("number", "hbox-words"): "7 is not a word",
        ("gone", "hbox-words"): "ModuleNotFoundError: No module named 'hbox_words_nowhere'",
        ("word", "hbox-other"): "name 'word' is taken by hbox-words",
    }
    assert table.unknown_suffix("number") == " (7 is not a word)"
    assert table.unknown_suffix("nothing") == ""

    table.remove("builtin")
    assert table.names() == ("word", "builtin")  # nothing holds the name now: the plug-in has it
    assert table.source("builtin") == "hbox-words"


def test_reload_finds_a_distribution_installed_later(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    table = Plugins[str](GROUP, _accept)
    assert table.names() == ()
    install(tmp_path, "hbox-words", "hbox_words", SOURCE, {GROUP: {"word": "hbox_words:WORD"}})
    monkeypatch.syspath_prepend(str(tmp_path))
    assert table.names() == ()  # loaded once, when first read
    table.reload()
    assert table.names() == ("word",)
