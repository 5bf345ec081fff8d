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


def test_sections_and_keys(unit: configparser.RawConfigParser) -> None:
    assert unit.sections() == ["Unit", "Service", "Install"]
    assert unit["Unit"]["Description"]
    s = unit["Service"]
    assert s["Type"] == "simple"
    assert s["Restart"] == "on-failure"
    assert s["KillSignal"] == "SIGTERM"
    assert s["KillMode"] == "mixed"  # the daemon, not systemd, stops the loop process
    assert int(s["LimitRTPRIO"]) >= 80  # the clock asks for SCHED_FIFO priority 80
    assert s["LimitMEMLOCK"] == "infinity"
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
