"""Output paths are checked before the work starts, and ``-o -`` is standard output."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.host.cli import output
from hapticbox.host.cli.main import main


def test_a_file_in_a_missing_folder_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="the folder '.*nope' does not exist"):
        output.check_file(tmp_path / "nope" / "t.csv")


def test_a_folder_is_not_a_file(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="is a folder, not a file"):
        output.check_file(tmp_path)


def test_a_file_under_a_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(ParameterError, match="is not a folder"):
        output.check_file(tmp_path / "f" / "t.csv")


def test_good_paths_pass_and_nothing_is_created(tmp_path: Path) -> None:
    output.check_file(tmp_path / "t.csv")
    output.check_file(output.STDOUT, stdout=True)
    output.check_folder(tmp_path / "a" / "b")  # made later by the command, with parents
    output.check_folder(tmp_path)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ParameterError, match="cannot write to standard output"):
        output.check_file(output.STDOUT)
    (tmp_path / "f").write_text("x")
    with pytest.raises(ParameterError, match="exists and is not a folder"):
        output.check_folder(tmp_path / "f")


def _work_must_not_start(monkeypatch: pytest.MonkeyPatch) -> None:
    from hapticbox.host.cli import trace

    def refuse(*args: object, **kwargs: object) -> None:
        pytest.fail("the work started before the output path was checked")

    monkeypatch.setattr(trace, "simulate", refuse)
    monkeypatch.setattr("hapticbox.common.trace.read", refuse)
    monkeypatch.setattr("hapticbox.host.recording.load", refuse)
    monkeypatch.setattr("hapticbox.host.demo.run_demo", refuse)
    monkeypatch.setattr("hapticbox.host.zwidth.sweep.run", refuse)
    monkeypatch.setattr("hapticbox.host.identify.session.identify_sim", refuse)


@pytest.mark.parametrize(
    "argv",
    [
        ["trace", "-o", "{bad}/t.csv"],
        ["estimate", "{tmp}/t.csv", "-e", "kf_ca_thesis", "-o", "{bad}/e.csv"],
        ["plot", "{tmp}/run.h5", "-o", "{file}/figs"],
        ["demo", "--no-browser", "-o", "{file}/demo"],
        ["bench", "estimators", "-o", "{file}/bench"],
        ["zwidth", "--grid", "k=0:10:2", "-o", "{file}/zw"],
        ["identify", "--sim", "-o", "{bad}/plant.toml"],
        # nothing listens on port 1: a record that got as far as connecting fails otherwise
        ["record", "--connect", "tcp/127.0.0.1:1", "--seconds", "1", "-o", "{bad}/r.h5"],
        ["record", "--connect", "tcp/127.0.0.1:1", "--seconds", "1", "-o", "-"],  # binary
    ],
    ids=lambda a: f"{a[0]} {a[-1].rsplit('/', 1)[-1]}",
)
def test_a_bad_output_is_refused_before_the_work(
    argv: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _work_must_not_start(monkeypatch)
    (tmp_path / "file").write_text("not a folder")
    subs = {"{bad}": str(tmp_path / "missing"), "{tmp}": str(tmp_path), "{file}": str(tmp_path / "file")}
    for k, v in subs.items():
        argv = [a.replace(k, v) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"hbox {argv[0]}: error: -o: " in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_trace_writes_to_stdout_with_a_dash(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["trace", "--seconds", "0.02", "-o", "-"]) == 0
    cap = capsys.readouterr()
    assert cap.out.startswith("# hapticbox trace v1\n")
    rows = [line for line in cap.out.splitlines() if line and not line.startswith("#")]
    assert rows[0].startswith("t,")
    assert len(rows) == 1 + 20  # header + 20 ticks at 1 kHz
    assert "wrote stdout:" in cap.err
    assert not (Path.cwd() / "-").exists()


def test_an_existing_writable_target_passes_whatever_its_folder(tmp_path: Path) -> None:
    output.check_file("/dev/null")  # the folder /dev is not writable for a user; the device is
    f = tmp_path / "ro" / "out.csv"
    f.parent.mkdir()
    f.write_text("old")
    f.parent.chmod(0o500)
    try:
        output.check_file(f)  # written in place: the folder's mode does not matter
    finally:
        f.parent.chmod(0o700)


def test_an_output_that_is_the_input_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hapticbox.host.recording import Recorder, load

    run = tmp_path / "run.h5"
    with Recorder(run, ["x"]) as r:
        r.append(0, {"x": [1.0, 2.0]})
    before = run.read_bytes()
    assert main(["export", str(run), "--csv", "-o", str(run)]) == 2
    assert "is the input" in capsys.readouterr().err
    assert run.read_bytes() == before
    assert load(run).n == 2
    trace = tmp_path / "t.csv"
    assert main(["trace", "--seconds", "0.05", "-o", str(trace)]) == 0
    capsys.readouterr()
    text = trace.read_text()
    assert main(["estimate", str(trace), "-e", "kf_ca", "-o", str(trace)]) == 2
    assert "is the input" in capsys.readouterr().err
    assert trace.read_text() == text


@pytest.mark.parametrize("check", [output.check_file, output.check_folder])
def test_a_folder_where_no_file_can_be_made_is_refused_even_for_root(check: Any) -> None:
    # /proc: access() says "writable" to root, yet nothing can be made there (hbox bench
    # estimators -o /proc/x ran its simulations, hbox demo and zwidth then raised a traceback)
    refused = "the folder '/proc' is not writable|no file can be made in the folder '/proc'"
    with pytest.raises(ParameterError, match=refused):
        check("/proc/hbox-output-check")
