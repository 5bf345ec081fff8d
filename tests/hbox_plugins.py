"""Installs a real distribution for the plug-in tests: a module and a ``.dist-info`` directory
with ``METADATA`` and ``entry_points.txt``, in a folder put first on ``sys.path``, where
:func:`importlib.metadata.entry_points` finds it as it finds any installed package (also in a
spawned loop process: multiprocessing's spawn hands the child the parent's ``sys.path``).

Used as::

    with installed(tmp_path, monkeypatch, "hbox-est-demo", "hbox_est_demo", SOURCE,
                   {"hapticbox.estimators": {"mine": "hbox_est_demo:Mine"}}, registry.PLUGINS):
        ...
"""

from __future__ import annotations

import sys
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Protocol

import pytest


class Reloadable(Protocol):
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
    tables: Sequence[Reloadable],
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
