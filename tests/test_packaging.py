"""Packaging: one importable package ``hapticbox``, no top-level ``common``/``target``/``host``.

Builds the wheel and installs the project, both ways, into fresh virtual
environments (runtime dependencies borrowed from this one; the build backend comes from
the package index through pip's build isolation, as for any user).
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(*cmd: str | Path, cwd: Path, env: dict[str, str] | None = None) -> str:
    proc = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, env=env, timeout=300, check=False
    )
    if proc.returncode != 0:
        raise AssertionError(f"{cmd} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc.stdout + proc.stderr


def test_wheel_holds_only_the_hapticbox_package(tmp_path: Path) -> None:
    _run(
        sys.executable,
        "-m",
        "pip",
        "wheel",
        "--no-deps",
        "-q",
        "-w",
        tmp_path,
        REPO,
        cwd=tmp_path,
    )
    (wheel,) = tmp_path.glob("hapticbox-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    dist_info = {t for t in tops if t.endswith(".dist-info")}
    assert len(dist_info) == 1
    assert tops - dist_info == {"hapticbox"}
    for sub in ("common", "target", "host"):
        assert f"hapticbox/{sub}/py.typed" in names
    assert "hapticbox/target/device/plant.py" in names
    for src in ("core/hbfw.c", "core/hal.h", "sil/hal_sil.c", "sil/hbfw_sil.h"):
        assert f"hapticbox/firmware/{src}" in names  # the SIL library is built from these
    ep = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(ep).decode()
    assert "hbox = hapticbox.host.cli.main:main" in text
    assert "hbox-target = hapticbox.target.daemon:main" in text


@pytest.mark.slow
@pytest.mark.parametrize("editable", [False, True], ids=["pip-install", "pip-install-e"])
def test_fresh_venv_install_gives_working_commands(tmp_path: Path, editable: bool) -> None:
    venv = tmp_path / "venv"
    _run(sys.executable, "-m", "venv", venv, cwd=tmp_path)
    bindir = venv / "bin"
    vpy = bindir / "python"
    site = Path(
        _run(vpy, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=tmp_path).strip()
    )
    # borrow this environment's dependencies (and setuptools) without its hapticbox:
    # a path line in a .pth does not process that directory's own .pth files
    (site / "_borrowed_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    args = ["-e", str(REPO)] if editable else [str(REPO)]
    _run(vpy, "-m", "pip", "install", "-q", "--no-deps", *args, cwd=tmp_path)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    assert "hapticbox" in _run(bindir / "hbox", "--version", cwd=tmp_path, env=env)
    assert "hbox-target" in _run(bindir / "hbox-target", "--version", cwd=tmp_path, env=env)
    assert "trace" in _run(bindir / "hbox", "--help", cwd=tmp_path, env=env)
    where = _run(
        vpy,
        "-c",
        "import importlib.util as u, hapticbox.common, hapticbox.target.device.plant;"
        "assert all(u.find_spec(m) is None for m in ('common', 'target', 'host')), 'top-level';"
        "print(hapticbox.common.__file__)",
        cwd=tmp_path,
        env=env,
    ).strip()
    expected = REPO / "common" if editable else site / "hapticbox" / "common"
    assert Path(where).parent == expected
    top = {p.name for p in site.iterdir()}
    assert not top & {"common", "target", "host"}
    out = _run(
        bindir / "hbox",
        "trace",
        "--profile",
        "hold",
        "--seconds",
        "0.05",
        "-o",
        tmp_path / "t.csv",
        cwd=tmp_path,
        env=env,
    )
    assert "50 samples" in out


def test_every_package_folder_is_listed_in_pyproject() -> None:
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        "hapticbox." + ".".join(init.parent.relative_to(REPO).parts)
        for top in ("common", "target", "host", "firmware")
        for init in (REPO / top).rglob("__init__.py")
    }
    assert found == listed
