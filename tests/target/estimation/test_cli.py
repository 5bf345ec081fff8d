"""``hbox estimate`` and ``hbox estimators``, called through host.cli.main.main."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from estimation_synth import constant_velocity, make_trace
from hapticbox.common import trace as trace_format
from hapticbox.host.cli.estimate import parse_value
from hapticbox.host.cli.main import main


def _write(tmp_path: Path, edges: bool = True, truth: bool = True) -> Path:
    tr = make_trace(constant_velocity(1.0), 0.2, edges=edges)
    if not truth:
        tr.theta_true = tr.omega_true = tr.alpha_true = None
    p = tmp_path / "in.csv"
    trace_format.write(tr, p)
    return p


def _read(p: Path) -> list[dict[str, str]]:
    with open(p, newline="") as f:
        return list(csv.DictReader(f))


def test_estimate_writes_the_four_columns(tmp_path: Path) -> None:
    src = _write(tmp_path, truth=False)
    out = tmp_path / "out.csv"
    assert main(["estimate", str(src), "--estimator", "kf_ca", "--set", "q=50", "-o", str(out)]) == 0
    rows = _read(out)
    assert list(rows[0]) == ["t", "position", "velocity", "acceleration"]
    assert len(rows) == 200
    v = np.array([float(r["velocity"]) for r in rows])
    assert abs(np.mean(v[100:]) - 1.0) < 0.01


def test_estimate_leaves_missing_values_empty(tmp_path: Path) -> None:
    src = _write(tmp_path)
    out = tmp_path / "out.csv"
    assert main(["estimate", str(src), "-e", "lpp", "-o", str(out)]) == 0
    assert all(r["acceleration"] == "" for r in _read(out))


def test_estimate_with_edges_and_typed_settings(tmp_path: Path) -> None:
    src = _write(tmp_path)
    out = tmp_path / "out.csv"
    args = [
        "estimate",
        str(src),
        "-e",
        "kf_edge",
        "--set",
        "model=cv",
        "--set",
        "impl=filterpy",
        "-o",
        str(out),
    ]
    assert main(args) == 0
    rows = _read(out)
    v = np.array([float(r["velocity"]) for r in rows])
    assert abs(v[-1] - 1.0) < 1e-3
    assert all(r["acceleration"] == "" for r in rows)  # model=cv took effect: CV gives no θ̈ (CA gives 0.0)


def test_estimate_refuses_edge_estimator_on_trace_without_edges(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _write(tmp_path, edges=False)
    code = main(["estimate", str(src), "-e", "fixed_position", "-o", str(tmp_path / "o.csv")])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("hbox estimate: error: estimator.name: 'fixed_position' needs edge time stamps")
    assert not (tmp_path / "o.csv").exists()


def test_estimate_unknown_estimator_and_bad_setting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _write(tmp_path)
    assert main(["estimate", str(src), "-e", "magic", "-o", str(tmp_path / "o.csv")]) == 2
    assert "hbox estimate: error: estimator.name: 'magic' is not a known estimator" in capsys.readouterr().err
    assert (
        main(["estimate", str(src), "-e", "lsf", "--set", "window=abc", "-o", str(tmp_path / "o.csv")]) == 2
    )
    assert "estimator.window: 'abc' is not a number" in capsys.readouterr().err
    assert main(["estimate", str(src), "-e", "lsf", "--set", "window", "-o", str(tmp_path / "o.csv")]) == 2
    assert "is not KEY=VALUE" in capsys.readouterr().err


def test_estimate_bad_trace_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["estimate", str(tmp_path / "missing.csv"), "-e", "lpp", "-o", str(tmp_path / "o.csv")]) == 2
    assert "hbox estimate: error:" in capsys.readouterr().err


def test_parse_value() -> None:
    assert parse_value("true") is True
    assert parse_value("False") is False
    assert parse_value("20") == 20
    assert isinstance(parse_value("20"), int)
    assert parse_value("1e-3") == 1e-3
    assert parse_value("best") == "best"


def test_estimators_lists_names_settings_and_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["estimators"]) == 0
    out = capsys.readouterr().out
    for name in ("lpp", "adaptive", "foaw", "kf_ca_thesis", "kf_edge", "cet_variable"):
        assert f"\n{name}: " in "\n" + out
    assert "    r = 0.05  (float; a finite number > 0 and <= 2)" in out
    assert "[needs edge time stamps]" in out
