"""``hbox bench estimators`` end to end, on short runs."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from hapticbox.common import trace as tr
from hapticbox.host.cli.main import main
from hapticbox.target.device.simtrace import profile_set, simulate

FEW = "lpp,adaptive,kf_cv_thesis,kf_ca_thesis,kf_ca,kf_edge,fixed_position"


def test_short_run_writes_table_csv_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b"
    code = main(
        ["bench", "estimators", "--seconds", "10", "--estimators", FEW, "--repeats", "1", "-o", str(out)]
    )
    assert code == 0
    md = (out / "results.md").read_text()
    assert "| kf_edge | edges |" in md
    assert "## Targets" not in md  # numbers only: benchmarks/estimators/targets.py judges them
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    names = {r["estimator"] for r in rows}
    assert set(FEW.split(",")) <= names
    lpp_low = [
        r for r in rows if r["estimator"] == "lpp" and r["region"] == "low" and r["metric"] == "false_zero"
    ]
    assert float(lpp_low[0]["value"]) > 0.3  # LPP's false zeros at 0.2 rad/s
    # edge estimators have no counts-only numbers, and say why
    edge_counts = [r for r in rows if r["estimator"] == "kf_edge" and r["input"] == "counts"]
    assert edge_counts[0]["status"] == "needs edge time stamps"
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "regions-seed0_lpp_velocity.png" in pngs
    assert "regions-seed0_kf_ca_thesis_acceleration.png" in pngs
    assert any("best-edges" in p for p in pngs)
    assert any("best-counts" in p for p in pngs)
    assert "done" in capsys.readouterr().err  # progress on stderr


def test_trace_without_truth_is_handled(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t = simulate(profile_set("regions", 0), 2.0)
    t.theta_true = t.omega_true = t.alpha_true = None
    path = tmp_path / "rec.csv"
    tr.write(t, path)
    out = tmp_path / "b"
    code = main(
        [
            "bench",
            "estimators",
            "--trace",
            str(path),
            "--estimators",
            "lpp,kf_edge",
            "--repeats",
            "1",
            "--no-plots",
            "-o",
            str(out),
        ]
    )
    assert code == 0
    md = (out / "results.md").read_text()
    assert "No metrics" in md
    assert "no ground truth" in md
    assert "no ground truth" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seconds", "-1"], "out of range"),
        (["--seconds", "x"], "not a number"),
        (["--profile", "nosuch"], "invalid choice"),
        (["--repeats", "0"], "out of range"),
        (["--bogus"], "unrecognized arguments"),
    ],
)
def test_bad_flags_are_refused(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["bench", "estimators", *argv])
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_unknown_estimator_and_missing_file_are_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["bench", "estimators", "--estimators", "lpp,nope", "-o", str(tmp_path)]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["bench", "estimators", "--trace", str(tmp_path / "missing.csv"), "-o", str(tmp_path)]) == 2
    assert "cannot read trace" in capsys.readouterr().err


def test_bench_needs_a_sub_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["bench"])
    assert e.value.code == 2
    assert "BENCH" in capsys.readouterr().err
