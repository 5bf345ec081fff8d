"""The systemd unit: it parses, has the real-time and stop settings, and its ExecStart is accepted."""

from __future__ import annotations

import configparser
import shlex
from pathlib import Path

import pytest
from hapticbox.target.daemon import build_parser

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "deploy" / "systemd" / "hbox-target.service"


@pytest.fixture(scope="module")
def unit() -> configparser.RawConfigParser:
    cp = configparser.RawConfigParser(strict=True, interpolation=None, comment_prefixes=("#", ";"))
    cp.optionxform = str  # type: ignore[assignment,method-assign]  # systemd keys are case-sensitive
    cp.read_string(UNIT.read_text(encoding="utf-8"), source=str(UNIT))
    return cp


def _bytes(limit: str) -> int:
    """A systemd size (``1G``, ``768M``, bytes), base 1024; ``infinity`` is refused."""
    units = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}
    if limit[-1:] in units:
        return int(limit[:-1]) * units[limit[-1]]
    return int(limit)


def _vmlck_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmLck:"):
            return int(line.split()[1])
    return 0


def test_the_loop_locks_well_under_limit_memlock(
    unit: configparser.RawConfigParser, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The loop process running the default set, realtime (mlockall), in the unit's environment
    (one OpenBLAS thread), stays under half the cap."""
    from hapticbox.common.params import ParameterSet
    from hapticbox.target.loop.process import LoopProcess

    for assignment in shlex.split(unit["Service"]["Environment"]):
        key, _, value = assignment.partition("=")
        monkeypatch.setenv(key, value)  # the spawned loop process inherits it
    limit = _bytes(unit["Service"]["LimitMEMLOCK"])
    lp = LoopProcess(ParameterSet.default(), realtime=True)
    try:
        lp.start()
        if not any(r.startswith("memory: locked") for r in lp.report):
            pytest.skip(f"mlockall not permitted here: {lp.report}")
        pid = lp._proc.pid
        assert pid is not None
        locked = _vmlck_kib(pid) * 1024
    finally:
        lp.close()
    assert 0 < locked < limit / 2, (
        f"VmLck {locked / 2**20:.0f} MiB against LimitMEMLOCK {limit / 2**20:.0f} MiB"
    )


def test_sections_and_keys(unit: configparser.RawConfigParser) -> None:
    assert unit.sections() == ["Unit", "Service", "Install"]
    assert unit["Unit"]["Description"]
    s = unit["Service"]
    assert s["Type"] == "simple"
    assert s["Restart"] == "on-failure"
    assert s["KillSignal"] == "SIGTERM"
    assert s["KillMode"] == "mixed"  # the daemon, not systemd, stops the loop process
    assert int(s["LimitRTPRIO"]) >= 80  # the clock asks for SCHED_FIFO priority 80
    assert _bytes(s["LimitMEMLOCK"]) == 1 << 30  # finite: see the unit's comment for the figure
    assert s["CPUAffinity"]
    assert -20 <= int(s["Nice"]) < 0
    assert "CPUSchedulingPolicy" not in s  # it would make every thread FIFO, Zenoh's too
    assert int(s["TimeoutStopSec"]) > 0
    assert unit["Install"]["WantedBy"] == "multi-user.target"


def test_exec_start_names_options_hbox_target_accepts(unit: configparser.RawConfigParser) -> None:
    argv = shlex.split(unit["Service"]["ExecStart"])
    assert Path(argv[0]).name == "hbox-target"
    assert Path(argv[0]).is_absolute()  # systemd wants an absolute path
    args = build_parser().parse_args(argv[1:])  # argparse exits (SystemExit) on any unknown option
    assert args.id == "box"
    assert args.params == "/etc/hapticbox/params.toml"
    assert args.zenoh == "/etc/hapticbox/zenoh.json5"
    assert args.clock == "realtime"
    assert args.device is None  # the set's [device] table decides (the simulator unless it names one)


def test_the_config_it_names_exists_in_the_repository_as_examples() -> None:
    """The README installs deploy/params/*.toml and deploy/zenoh/*.json5 as the /etc files."""
    readme = (UNIT.parent / "README.md").read_text(encoding="utf-8")
    for example in ("deploy/params/thesis-disk-impedance.toml", "deploy/zenoh/single-machine.json5"):
        assert example in readme
        assert (REPO / example).is_file()
