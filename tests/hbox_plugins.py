"""Installs a real distribution for the plug-in tests: a module and a ``.dist-info`` directory
with ``METADATA`` and ``entry_points.txt``, in a folder put first on ``sys.path``, where
:func:`importlib.metadata.entry_points` finds it as it finds any installed package (also in a
spawned loop process: multiprocessing's spawn hands the child the parent's ``sys.path``).

Used as a fixture (``plugin``: the folder it is installed in)::

    plugin = fixture("hbox-est-demo", "hbox_est_demo", SOURCE, registry.PLUGINS,
                     {"mine": "hbox_est_demo:Mine"})
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Protocol

import pytest


class Table(Protocol):
    """A registry's :class:`~hapticbox.common.plugins.Plugins`: its group, and reloading."""

    group: str

    def reload(self) -> None: ...


def install(root: Path, dist: str, module: str, source: str, groups: Mapping[str, Mapping[str, str]]) -> None:
    """Write ``module``.py (``source``) and the dist-info of distribution ``dist`` declaring
    ``groups`` (group → entry-point name → ``module:attr``) under ``root``."""
    (root / f"{module}.py").write_text(source)
    info = root / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    text = "".join(
        f"[{group}]\n" + "".join(f"{name} = {target}\n" for name, target in eps.items())
        for group, eps in groups.items()
    )
    (info / "entry_points.txt").write_text(text)


@contextmanager
def installed(
    root: Path,
    monkeypatch: pytest.MonkeyPatch,
    dist: str,
    module: str,
    source: str,
    groups: Mapping[str, Mapping[str, str]],
    tables: Sequence[Table],
) -> Iterator[Path]:
    """The distribution of :func:`install`, on ``sys.path`` for the block; ``tables`` (the
    registries' :class:`~hapticbox.common.plugins.Plugins`) reload their entry points at the
    start and at the end, so nothing of it outlives the block."""
    install(root, dist, module, source, groups)
    monkeypatch.syspath_prepend(str(root))
    for t in tables:
        t.reload()
    try:
        yield root
    finally:
        monkeypatch.undo()
        sys.modules.pop(module, None)
        for t in tables:
            t.reload()


def fixture(
    dist: str, module: str, source: str, table: Table, entry_points: Mapping[str, str]
) -> Callable[..., Iterator[Path]]:
    """A pytest fixture ``plugin``: distribution ``dist`` installed for one test, declaring
    ``entry_points`` (name → ``module:attr``) in ``table``'s group."""

    @pytest.fixture
    def plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
        groups = {table.group: entry_points}
        with installed(tmp_path, monkeypatch, dist, module, source, groups, [table]) as root:
            yield root

    return plugin
