"""The import rule: common/ imports nothing of the target or the host, and the host imports the
target only where it runs target code in its own process (an explicit allow-list, with reasons).

A host that only talks to a target over Zenoh (``hbox record``, ``scope``, ``plot``, the scene)
takes the wire schema from :mod:`hapticbox.common.telemetry` and needs none of the target's code.

What counts as an import, found with :mod:`ast` in every module, at any depth (module level,
inside functions, under ``if TYPE_CHECKING:``): ``import M``, ``from M import N`` (absolute or
relative; ``N`` counts too, as it may be a submodule: ``from hapticbox import target``) and
``importlib.import_module("M")`` / ``__import__("M")`` with a literal name. What does not:
strings that name a module for *another* process (``[sys.executable, "-m",
"hapticbox.target.daemon"]``, as :mod:`hapticbox.host.launch` starts ``hbox-target``) and
docstrings: they load no target code into the host.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "hapticbox"
TARGET = "hapticbox.target"
HOST = "hapticbox.host"

#: host modules that may import hapticbox.target, each with why (paths relative to the repo)
HOST_MAY_IMPORT_TARGET: Mapping[str, str] = {
    "host/cli/trace.py": "`hbox trace` runs the simulator (target.device.simtrace) in-process",
    "host/cli/estimate.py": "`hbox estimate` replays a trace through the target's estimators",
    "host/cli/estimators.py": "`hbox estimators` lists the target's estimator registry",
    "host/cli/zwidth.py": "`hbox zwidth` offers the batch estimators of the in-process sweep",
    "host/cli/emulate.py": "`hbox emulate` runs the firmware emulator (target.device.emulator)",
    "host/cli/devices.py": "`hbox devices` lists the device backends installed with the target",
    "host/cli/bench.py": "`hbox bench` checks --device against the installed backends before a run",
    "host/cli/view.py": "`hbox view --local` runs the real-time loop on SimDevice in-process",
    "host/bench/estimators.py": "the estimator bench simulates traces and runs the estimators in-process",
    "host/bench/loop.py": "the loop bench runs the loop process alone (no daemon) as its baseline",
    "host/zwidth/sweep.py": "Z-width sweeps run the batch loop and the real-time loop in-process",
    "host/zwidth/cases.py": "the sweep's operator scripts are the batch loop's PiecewiseScript",
    "host/zwidth/torque_step.py": "the torque-step check runs the batch loop in-process",
    "host/zwidth/energy_bound.py": "the passivity energy bound runs the batch loop in-process",
    "host/rig.py": "the rig is a target and a host in one process (TargetDaemon, TargetNode)",
    "host/demo.py": "`hbox demo` applies --device to its set and reads the operator's script",
    "host/identify/driver.py": "identification on the simulator steps the plant (target.device.plant)",
    "host/identify/session.py": "`hbox identify --sim` reports the simulator's own figures (PlantModel)",
    "host/zwidth/theory.py": "the linear model identifies the batch loop's own estimator and plant",
}


def module_name(path: Path, root: Path = REPO) -> str:
    """``host/cli/record.py`` → ``hapticbox.host.cli.record`` (a package's ``__init__`` → the package)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([PACKAGE, *parts])


def imported(source: str, module: str, is_package: bool = False) -> Iterator[tuple[int, str]]:
    """``(line, absolute module name)`` of every import in ``source`` (see the module docstring)."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                stem = ".".join([*base, *([node.module] if node.module else [])])
            else:
                stem = node.module or ""
            yield node.lineno, stem
            for alias in node.names:
                if alias.name != "*":
                    yield node.lineno, f"{stem}.{alias.name}"
        elif (
            isinstance(node, ast.Call)
            and (
                (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                or (isinstance(node.func, ast.Name) and node.func.id in ("import_module", "__import__"))
            )
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.lineno, node.args[0].value


def is_under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def violations(
    sources: Mapping[str, str], forbidden: tuple[str, ...], allowed: Mapping[str, str] | None = None
) -> list[str]:
    """``"path:line imports NAME"`` for each import of a ``forbidden`` package by a module of
    ``sources`` (repo path → text) that is not ``allowed``."""
    out = []
    for path, source in sorted(sources.items()):
        if allowed is not None and path in allowed:
            continue
        p = Path(path)
        lines = set()
        for line, name in imported(source, module_name(REPO / p), p.name == "__init__.py"):
            if line not in lines and any(is_under(name, f) for f in forbidden):
                lines.add(line)  # once per statement: ``from M import a, b`` is one import of M
                out.append(f"{path}:{line} imports {name}")
    return out


def tree(folder: str) -> dict[str, str]:
    """Repo path → source of every module under ``folder``."""
    return {
        p.relative_to(REPO).as_posix(): p.read_text(encoding="utf-8")
        for p in sorted((REPO / folder).rglob("*.py"))
    }


# --------------------------------------------------------------------------- the tree


def test_common_imports_nothing_of_the_target_or_the_host() -> None:
    assert violations(tree("common"), (TARGET, HOST)) == []


def test_the_host_imports_the_target_only_where_listed() -> None:
    found = violations(tree("host"), (TARGET,), HOST_MAY_IMPORT_TARGET)
    assert found == [], (
        "host modules import hapticbox.target (take the wire schema from hapticbox.common.telemetry, "
        "or add the module to HOST_MAY_IMPORT_TARGET with the reason it runs target code):\n"
        + "\n".join(found)
    )


def test_the_allow_list_is_as_small_as_the_code() -> None:
    sources = tree("host")
    missing = [p for p in HOST_MAY_IMPORT_TARGET if p not in sources]
    assert missing == [], f"allow-listed modules that do not exist: {missing}"
    stale = [p for p in HOST_MAY_IMPORT_TARGET if not violations({p: sources[p]}, (TARGET,))]
    assert stale == [], f"allow-listed modules that no longer import hapticbox.target: {stale}"
    assert all(reason.strip() for reason in HOST_MAY_IMPORT_TARGET.values())


@pytest.mark.parametrize(
    "module",
    [
        "hapticbox.common.telemetry",
        "hapticbox.host.client",
        "hapticbox.host.recording",
        "hapticbox.host.plots",
        "hapticbox.host.launch",
        "hapticbox.host.cli.record",
        "hapticbox.host.cli.scope",
        "hapticbox.host.scene.driver",
    ],
)
def test_a_network_host_module_loads_no_target_code(module: str) -> None:
    """The direct rule, checked where it matters: importing these loads no hapticbox.target module
    (transitively either), in a fresh interpreter."""
    code = (
        f"import sys, {module}\n"
        f"print(','.join(m for m in sorted(sys.modules) if m.split('.')[:2] == {TARGET.split('.')!r}))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert proc.stdout.strip() == "", f"importing {module} loads {proc.stdout.strip()}"


# --------------------------------------------------------------------------- the checker itself


def test_a_listed_module_may_and_an_unlisted_one_may_not() -> None:
    text = "from hapticbox.target.loop.telemetry import INDEX\n"
    sources = {"host/cli/newcommand.py": text, "host/rig.py": text}
    assert violations(sources, (TARGET,), HOST_MAY_IMPORT_TARGET) == [
        "host/cli/newcommand.py:1 imports hapticbox.target.loop.telemetry"
    ]
    assert violations({"common/new.py": text}, (TARGET, HOST)) != []


@pytest.mark.parametrize(
    "source",
    [
        "import hapticbox.target\n",
        "import hapticbox.target.daemon as d\n",
        "from hapticbox import target\n",
        "from hapticbox.target.safety.layer import SafetyState\n",
        "def f():\n    from hapticbox.target.device import registry\n    return registry\n",
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from hapticbox.target.loop import Loop\n",
        "from ...target.loop import telemetry\n",  # from hapticbox.host.cli.x: hapticbox.target.loop
        "from ... import target\n",
        "import importlib\nm = importlib.import_module('hapticbox.target.daemon')\n",
        "from importlib import import_module\nm = import_module('hapticbox.target')\n",
        "m = __import__('hapticbox.target.loop')\n",
        "class C:\n    def m(self):\n        import hapticbox.target.service\n",
    ],
)
def test_every_form_of_import_is_found(source: str) -> None:
    assert violations({"host/cli/x.py": source}, (TARGET,), HOST_MAY_IMPORT_TARGET) != []


@pytest.mark.parametrize(
    "source",
    [
        '"""Docs: :class:`~hapticbox.target.loop.loop.Loop`."""\n',
        "import sys\nargv = [sys.executable, '-m', 'hapticbox.target.daemon']\n",
        "from hapticbox.common.telemetry import INDEX, SafetyState\n",
        "import hapticbox.targeted\n",  # another package whose name starts alike
        "from ..client import HostClient\n",  # hapticbox.host.client
        "from .. import recording\n",
    ],
)
def test_what_loads_no_target_code_is_not_an_import_of_it(source: str) -> None:
    assert violations({"host/cli/x.py": source}, (TARGET,), HOST_MAY_IMPORT_TARGET) == []


def test_relative_imports_resolve_from_the_module_or_the_package() -> None:
    assert [n for _, n in imported("from .x import y\n", "hapticbox.host.cli.record")] == [
        "hapticbox.host.cli.x",
        "hapticbox.host.cli.x.y",
    ]
    assert [n for _, n in imported("from .x import y\n", "hapticbox.host.cli", is_package=True)] == [
        "hapticbox.host.cli.x",
        "hapticbox.host.cli.x.y",
    ]
    assert [n for _, n in imported("from .. import target\n", "hapticbox.host.rig")] == [
        "hapticbox",
        "hapticbox.target",
    ]
