"""Criterion, grid spec and the hbox zwidth / stability commands."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.host.cli.main import main
from hapticbox.host.zwidth import grid, sweep


def test_criterion_known_stable_and_unstable_cells() -> None:
    cfg = sweep.Config(mode="impedance", estimator="kf_ca_thesis", case="firm", seconds=1.0)
    cells = {"k": np.array([0.5, 0.0]), "b": np.array([0.0, 6.0]), "I": np.array([0.0, 0.0])}
    res = sweep.run(cfg, cells, workers=1)
    assert bool(res.stable[0])
    assert not bool(res.stable[1])
    assert bool(res.metrics.tripped[1])  # the safety layer's limit-cycle fault caught it
    assert not bool(res.metrics.tripped[0])
    assert res.metrics.excitation_rms[0] > 0.1  # the stable cell was excited
    # without the layer's check the same cell is a sustained limit cycle, not a marginal call
    off = sweep.run(dataclasses.replace(cfg, overrides={"safety.limit_cycle": False}), cells, workers=1)
    assert not bool(off.stable[1])
    assert not bool(off.metrics.tripped[1])
    assert off.metrics.tail_rms[1] > 1.0


def test_grid_parses_and_orders_cells() -> None:
    g = grid.parse("b=0:3:4,I=0:0.01:3,k=2")
    assert g.shape() == (4, 3)
    c = g.cells()
    assert c["b"][:4].tolist() == [0.0, 1.0, 2.0, 3.0]  # x fastest
    assert c["I"][4] == pytest.approx(0.005)
    assert set(c["k"].tolist()) == {2.0}


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("", "empty"),
        ("x=0:1:3", "unknown name"),
        ("b=0:1", "START:STOP:COUNT"),
        ("b=0:1:0", "COUNT 0"),
        ("b=0:1:2.5", "not an integer"),
        ("b=2:1:3", "below START"),
        ("b=-1:1:3", "negative"),
        ("b=0:nan:3", "not finite"),
        ("b=0:1:3,b=0:2:3", "twice"),
        ("b=0:1:3,I=0:1:3,k=0:1:3", "at most two"),
        ("b", "NAME=START:STOP:COUNT"),
    ],
)
def test_grid_errors_name_the_flag(spec: str, words: str) -> None:
    with pytest.raises(ParameterError, match=rf"--grid.*{re.escape(words)}"):
        grid.parse(spec)


def test_cli_writes_csv_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "z"
    code = main(
        ["zwidth", "--mode", "impedance", "--estimator", "kf_ca_thesis", "--operator", "firm",
         "--grid", "b=0:6:3,I=0:0.004:2", "--seconds", "0.8", "--workers", "1", "-o", str(out)]
    )  # fmt: skip
    assert code == 0
    lines = [ln for ln in (out / "zwidth.csv").read_text().splitlines() if not ln.startswith("#")]
    assert lines[0].startswith("k,b,I,stable")
    rows = [ln.split(",") for ln in lines[1:]]
    assert len(rows) == 6
    stable = {(float(r[1]), float(r[2])): r[3] for r in rows}
    assert stable[(0.0, 0.0)] == "1"
    assert stable[(6.0, 0.0)] == "0"
    assert (out / "zwidth.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "cells stable" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--grid", "q=0:1:3"], "--grid"),
        (["--grid", "b=0:1:3", "--operator", "nobody"], "--operator"),
        (["--grid", "b=0:1:3", "--excitation", "deflect"], "--excitation: 'deflect' is not an excitation"),
        (["--grid", "b=0:1:3", "--estimator-setting", "bogus=1"], "bogus"),
        # refused inside the worker processes: the field survives the trip back
        (
            ["--grid", "b=0:1:2", "--workers", "2", "--set", "environment.kind=wall"],
            "environment.kind: 'wall'",
        ),
        (
            ["--grid", "b=0:1:2", "--estimator", "kf_ca", "--estimator-setting", "impl=filterpy"],
            "estimator.settings.impl",
        ),
    ],
)
def test_cli_usage_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], words: str
) -> None:
    assert main(["zwidth", *argv, "-o", str(tmp_path)]) == 2
    assert words in capsys.readouterr().err


def test_cli_rejects_a_too_short_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["zwidth", "--grid", "b=0:1:3", "--seconds", "0.1", "-o", str(tmp_path)])
    assert "--seconds" in capsys.readouterr().err
