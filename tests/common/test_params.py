"""Parameter sets: field-level validation, immutability, content hash, TOML round trip."""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import resource
import threading
import time
from pathlib import Path

import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.messages import MAX_MESSAGE_BYTES
from hapticbox.common.params import (
    MAX_FILE_BYTES,
    MAX_OPERATOR_ROWS,
    OperatorRows,
    ParameterSet,
    describe,
    parse_assignments,
    parse_value,
)
from hypothesis import given
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[2]


def test_defaults_are_valid_and_documented() -> None:
    p = ParameterSet.default()
    assert p.loop.rate == 1000.0
    assert p.controller.kp_force == -0.2
    assert p.safety.torque_limit <= 2.74
    rows = describe()
    assert {r[0] for r in rows} >= {
        "environment.inertia",
        "sim.plant.gear_ratio",
        "sim.operator.grasp_stiffness",
        "sim.faults[].kind",
    }
    # every [assumed] figure is a field with a default
    assumed = [r for r in rows if "[assumed]" in r[4]]
    assert len(assumed) >= 15


@pytest.mark.parametrize(
    ("toml", "field", "reason"),
    [
        ("[environment]\nstifness = 1.0", "environment.stifness", "unknown key.*did you mean 'stiffness'"),
        (
            "[environment]\ninertia = -0.001",
            "environment.inertia",
            "-0.001 is negative inertia: must be a finite number >= 0 and <= 1",
        ),
        (
            "[environment]\ndamping = nan",
            "environment.damping",
            "nan is not finite: must be a finite number >= 0 and <= 100",
        ),
        ("[safety]\ntorque_limit = inf", "safety.torque_limit", "inf is not finite"),
        (
            "[safety]\ntorque_limit = 5000.0",
            "safety.torque_limit",
            "5000.0 is out of range: must be a finite number > 0 and <= 1000",
        ),
        ("[device]\nname = 3", "device.name", "3 is not allowed: must be a string"),
        ("[safety]\nwatchdog = 1", "safety.watchdog", "1 is not allowed: must be true or false"),
        (
            "[loop]\noverrun_storm = 2.5",
            "loop.overrun_storm",
            "2.5 is not an integer: must be an integer >= 1 and <= 10000",
        ),
        ("[loop]\nrate = true", "loop.rate", "True is not a number"),
        (
            '[controller]\nmode = "fast"',
            "controller.mode",
            "'fast' is not allowed: must be one of 'impedance', 'impedance-ff', 'admittance'",
        ),
        ("[sim.plant]\nsubsteps = 2", "sim.plant.substeps", "integrates below 10 kHz: must be ≥ 10"),
        ('[sim.operator]\nscript = "csv"', "sim.operator.rows", "needs rows"),
        (
            '[[sim.faults]]\nkind = "meteor"',
            r"sim.faults\[0\].kind",
            "'meteor' is not allowed: must be one of 'encoder-glitch'",
        ),
        ("sim = 3", "sim", "expected a table"),
        ("[estimator.settings]\nq = nan", "estimator.settings.q", "not finite"),
        ("[environment\n", "<toml>", "not valid TOML"),
    ],
)
def test_bad_fields_are_rejected_by_name_value_and_rule(toml: str, field: str, reason: str) -> None:
    with pytest.raises(ParameterError, match=f"{field}: .*{reason}") as info:
        ParameterSet.from_toml(toml)
    assert next(f for f, _ in info.value.errors).replace("\\", "") == field.replace("\\", "")


def test_all_errors_are_reported_at_once() -> None:
    with pytest.raises(ParameterError, match=r"environment\.inertia") as info:
        ParameterSet.from_toml("[environment]\ninertia = -1\nbogus = 2\n[safety]\nvelocity_limit = 0")
    fields = sorted(f for f, _ in info.value.errors)
    assert fields == ["environment.bogus", "environment.inertia", "safety.velocity_limit"]


def test_sets_are_immutable() -> None:
    p = ParameterSet.default()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.environment.stiffness = 3.0  # type: ignore[misc]
    q = ParameterSet.from_toml("[estimator.settings]\nq = 2.0")
    with pytest.raises(TypeError):
        q.estimator.settings["q"] = 3.0  # type: ignore[index]


def test_hash_is_the_content_not_the_spelling() -> None:
    a = ParameterSet.from_toml("[environment]\nstiffness = 2\ndamping = 0.5\n")
    b = ParameterSet.from_toml("# same set\n[environment]\ndamping = 0.5\nstiffness = 2.0\n")
    c = ParameterSet.from_toml("[environment]\nstiffness = 2.5\ndamping = 0.5\n")
    assert a.hash == b.hash
    assert a.hash != c.hash
    assert len(a.hash) == 64


def test_toml_round_trip_keeps_the_hash() -> None:
    p = ParameterSet.from_toml(
        'name = "t"\n[estimator]\nname = "lsf"\n[estimator.settings]\nwindow = 8\n'
        '[sim]\nseed = 4\n[[sim.faults]]\nkind = "estop"\nat = 1.0\n'
        '[[sim.faults]]\nkind = "encoder-glitch"\ncounts = -3\n'
    )
    q = ParameterSet.from_toml(p.to_toml())
    assert q.hash == p.hash
    assert q.sim.faults[1].counts == -3
    assert q.estimator.settings["window"] == 8


@given(
    k=st.floats(0, 10000, allow_nan=False),
    b=st.floats(0, 100, allow_nan=False),
    inertia=st.floats(0, 1, allow_nan=False),
)
def test_any_valid_environment_round_trips(k: float, b: float, inertia: float) -> None:
    p = ParameterSet.from_dict({"environment": {"stiffness": k, "damping": b, "inertia": inertia}})
    q = ParameterSet.from_toml(p.to_toml())
    assert q.environment == p.environment
    assert q.hash == p.hash


def test_with_values_revalidates_and_leaves_the_original_untouched() -> None:
    p = ParameterSet.default()
    q = p.with_values({"environment.stiffness": 3.0, "estimator.settings.window": 5})
    assert q.environment.stiffness == 3.0
    assert q.estimator.settings["window"] == 5
    assert p.environment.stiffness == 0.0
    with pytest.raises(ParameterError, match=r"environment\.stiffness: -1\.0 is out of range"):
        p.with_values({"environment.stiffness": -1.0})
    with pytest.raises(ParameterError, match=r"nosuch\.x: no such section 'nosuch'"):
        p.with_values({"nosuch.x": 1})
    assert p.get("environment.stiffness") == 0.0


def test_cli_values_parse_as_toml_scalars() -> None:
    assert parse_value("2") == 2
    assert parse_value("2.5") == 2.5
    assert parse_value("true") is True
    assert parse_value("fast-sweep") == "fast-sweep"
    assert parse_assignments(["a.b=1", "c = x"]) == {"a.b": 1, "c": "x"}
    with pytest.raises(ParameterError, match="oops: expected KEY=VALUE"):
        parse_assignments(["oops"])


def test_load_names_the_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="<file>: cannot read"):
        ParameterSet.load(tmp_path / "none.toml")


SHIPPED = sorted((REPO / "deploy" / "params").glob("*.toml"))


def test_parameter_sets_ship_with_the_repository() -> None:
    assert len(SHIPPED) >= 3


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_parameter_sets_are_valid(path: Path) -> None:
    p = ParameterSet.load(path)
    assert p.name
    assert math.isfinite(p.safety.torque_limit)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_sets_name_a_registered_estimator(path: Path) -> None:
    from hapticbox.target.estimation import registry

    p = ParameterSet.load(path)
    registry.make(p.estimator.name, settings=p.estimator.settings)


def test_a_parameter_error_crosses_processes_with_its_fields() -> None:
    err = ParameterError([("environment.kind", "'wall' is refused"), ("safety.torque_limit", "must be > 0")])
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is ParameterError
    assert back.errors == err.errors
    assert str(back) == str(err)


def test_a_deeply_nested_toml_is_refused_not_a_traceback() -> None:
    with pytest.raises(ParameterError, match="<toml>: not a parameter set: nested too deeply"):
        ParameterSet.from_toml("name = " + "[" * 2000 + "]" * 2000)


# --------------------------------------------------------------------------- operator files (issue 13)
SECRET = "hunter2-private-line"
CSV_SET = '[sim.operator]\nscript = "csv"\ncsv = {name}\n'


def _csv_set(name: str) -> str:
    return CSV_SET.format(name=f"{name!r}".replace("'", '"'))


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _refused(text: str, data_dir: Path | None, why: str) -> ParameterError:
    """The set is refused on sim.operator.csv for ``why``, and says nothing of any file's content."""
    with pytest.raises(ParameterError) as info:
        ParameterSet.from_toml(text, data_dir=data_dir)
    fields = [f for f, _ in info.value.errors]
    assert fields == ["sim.operator.csv"], info.value.errors
    import re

    assert re.search(why, str(info.value)), str(info.value)
    for leak in (SECRET, "root:", "\x00"):
        assert leak not in str(info.value)
    return info.value


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    d = tmp_path / "data"
    d.mkdir()
    (d / "hand.csv").write_text("t,theta,grasped\n0,0,1\n1,0.5,1\n2,0.5,0\n")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.csv").write_text(f"t,theta\n0,0\n{SECRET},1\n")
    (outside / "valid.csv").write_text("t,theta\n0,0\n1,1\n")
    return d


@pytest.mark.parametrize("name", ["/etc/passwd", "/dev/zero", "hand.csv", "../outside/valid.csv"])
def test_a_set_from_the_network_names_no_file(name: str) -> None:
    """Without a --data-dir the target opens nothing: the set is refused before any path is used."""
    err = _refused(_csv_set(name), None, "--data-dir")
    assert "rows" in str(err)


@pytest.mark.parametrize(
    ("name", "why"),
    [
        ("/etc/passwd", "absolute path"),
        ("/dev/zero", "absolute path"),
        ("../outside/valid.csv", "'\\.\\.' would leave"),
        ("sub/../../outside/valid.csv", "'\\.\\.' would leave"),
        ("..", "'\\.\\.' would leave"),
        ("C:\\Windows\\win.ini", "absolute path"),
        ("nosuch.csv", "no such file"),
        ("", "needs rows"),
    ],
)
def test_a_data_dir_file_is_relative_and_inside(data_dir: Path, name: str, why: str) -> None:
    if not name:  # csv = "" is no file: script csv then needs rows
        with pytest.raises(ParameterError, match=why):
            ParameterSet.from_toml(_csv_set(name), data_dir=data_dir)
        return
    _refused(_csv_set(name), data_dir, why)


def test_a_symlink_out_of_the_data_dir_is_refused_before_it_is_read(data_dir: Path, tmp_path: Path) -> None:
    (data_dir / "link.csv").symlink_to(tmp_path / "outside" / "valid.csv")
    (data_dir / "sub").symlink_to(tmp_path / "outside", target_is_directory=True)
    (data_dir / "zero.csv").symlink_to("/dev/zero")
    (data_dir / "passwd.csv").symlink_to("/etc/passwd")
    (data_dir / "gone.csv").symlink_to(tmp_path / "outside" / "nothing-here.csv")  # no existence oracle
    for name in ("link.csv", "sub/valid.csv", "sub/secret.csv", "zero.csv", "passwd.csv", "gone.csv"):
        _refused(_csv_set(name), data_dir, "leaves the target's data dir")
    # a symlink that stays inside is followed
    (data_dir / "alias.csv").symlink_to("hand.csv")
    assert ParameterSet.from_toml(_csv_set("alias.csv"), data_dir=data_dir).sim.operator.rows.t == (
        0.0,
        1.0,
        2.0,
    )


def test_only_a_regular_file_is_read(data_dir: Path) -> None:
    (data_dir / "dir.csv").mkdir()
    _refused(_csv_set("dir.csv"), data_dir, "not a regular file")
    os.mkfifo(data_dir / "fifo.csv")  # opening a FIFO without a writer would block: it must not
    done: list[ParameterError] = []
    th = threading.Thread(
        target=lambda: done.append(_refused(_csv_set("fifo.csv"), data_dir, "not a regular file")),
        daemon=True,
    )
    th.start()
    th.join(10.0)
    assert done, "a FIFO in the data dir blocked the deploy"


def test_a_huge_csv_is_refused_by_its_size_before_it_is_read(data_dir: Path) -> None:
    big = data_dir / "big.csv"
    with open(big, "wb") as f:  # sparse: 2 GiB on the books, nothing on disk
        f.write(b"t,theta\n")
        f.truncate(2 << 30)
    before, t0 = _peak_rss_mb(), time.perf_counter()
    _refused(_csv_set("big.csv"), data_dir, f"{2 << 30} bytes: larger than the {MAX_FILE_BYTES}-byte limit")
    assert time.perf_counter() - t0 < 1.0
    assert _peak_rss_mb() - before < 20.0  # not read: the peak did not move


def test_a_private_file_in_the_data_dir_is_not_echoed(data_dir: Path) -> None:
    (data_dir / "private.csv").write_text(f"t,theta\n0,0\n1,{SECRET}\n")
    _refused(_csv_set("private.csv"), data_dir, "line 3: t and theta .*must be numbers")
    (data_dir / "header.csv").write_text(f"{SECRET},x\n0,0\n")
    _refused(_csv_set("header.csv"), data_dir, "columns t and theta")
    (data_dir / "binary.csv").write_bytes(b"t,theta\n\xff\xfe" + SECRET.encode())
    _refused(_csv_set("binary.csv"), data_dir, "not UTF-8")
    (data_dir / "nul.csv").write_bytes(b"t,theta\n0,0\x00" + SECRET.encode() + b"\n")
    _refused(_csv_set("nul.csv"), data_dir, "line [0-9]+")


def test_too_many_rows_are_refused_in_a_file_and_inline(data_dir: Path) -> None:
    n = MAX_OPERATOR_ROWS + 1
    (data_dir / "long.csv").write_text("t,theta\n" + "".join(f"{i},0\n" for i in range(n)))
    _refused(_csv_set("long.csv"), data_dir, f"more than {MAX_OPERATOR_ROWS} rows")
    t = ", ".join(str(float(i)) for i in range(n))
    with pytest.raises(
        ParameterError, match=rf"sim\.operator\.rows\.t: {n} items: at most {MAX_OPERATOR_ROWS}"
    ):
        ParameterSet.from_toml(f'[sim.operator]\nscript = "csv"\nrows = {{t = [{t}], theta = [{t}]}}\n')
    # the largest table fits a deploy message, written out
    ok = "t,theta,grasped\n" + "".join(
        f"{i * 1.000000001!r},{-123.45678901234567!r},0\n" for i in range(n - 1)
    )
    (data_dir / "max.csv").write_text(ok)
    p = ParameterSet.from_toml(_csv_set("max.csv"), data_dir=data_dir)
    assert len(p.sim.operator.rows.t) == MAX_OPERATOR_ROWS
    assert len(p.to_toml().encode()) < MAX_MESSAGE_BYTES


def test_a_data_dir_file_becomes_rows_and_the_loop_gets_no_path(data_dir: Path) -> None:
    (data_dir / "sub").mkdir()
    (data_dir / "sub" / "hand.csv").write_text((data_dir / "hand.csv").read_text())
    p = ParameterSet.from_toml(_csv_set("hand.csv"), data_dir=data_dir)
    q = ParameterSet.from_toml(_csv_set("sub/hand.csv"), data_dir=data_dir)
    rows = OperatorRows((0.0, 1.0, 2.0), (0.0, 0.5, 0.5), (True, True, False))
    assert p.sim.operator.rows == q.sim.operator.rows == rows
    assert p.sim.operator.csv == ""
    inline = ParameterSet.from_toml(
        '[sim.operator]\nscript = "csv"\n[sim.operator.rows]\nt = [0, 1, 2]\ntheta = [0, 0.5, 0.5]\n'
        "grasped = [true, true, false]\n"
    )
    assert inline.hash == p.hash  # the hash is the content, not where it came from
    child = ParameterSet.from_toml(p.to_toml())  # what the loop process parses: no data dir needed
    assert child.hash == p.hash
    assert "hand.csv" not in p.to_toml()


def test_a_csv_and_rows_together_are_refused(data_dir: Path) -> None:
    text = _csv_set("hand.csv") + "rows = {t = [0.0], theta = [0.0]}\n"
    _refused(text, data_dir, "not both")


@pytest.mark.parametrize(
    ("rows", "field", "why"),
    [
        ("t = [0, 1]\ntheta = [0]", "sim.operator.rows.theta", "1 values for 2 times"),
        ("t = [0, 1]\ntheta = [0, 1]\ngrasped = [true]", "sim.operator.rows.grasped", "1 values for 2 times"),
        ("t = [0, 1, 1]\ntheta = [0, 1, 2]", "sim.operator.rows.t", "does not increase"),
        ("t = [0, 1]\ntheta = [0, nan]", r"sim.operator.rows.theta\[1\]", "not finite"),
        ('t = [0, "x"]\ntheta = [0, 1]', r"sim.operator.rows.t\[1\]", "not a number"),
        ("t = 3\ntheta = [0]", "sim.operator.rows.t", "expected an array"),
        ("t = [-1]\ntheta = [0]", r"sim.operator.rows.t\[0\]", "out of range"),
        (
            "t = [0]\ntheta = [0]\ngrasped = [1]",
            r"sim.operator.rows.grasped\[0\]",
            "1 is not allowed: must be true or false",
        ),
    ],
)
def test_bad_rows_are_field_errors(rows: str, field: str, why: str) -> None:
    with pytest.raises(ParameterError, match=f"{field}: .*{why}"):
        ParameterSet.from_toml(f'[sim.operator]\nscript = "csv"\n[sim.operator.rows]\n{rows}\n')


def test_load_reads_a_csv_beside_the_set_file(tmp_path: Path) -> None:
    (tmp_path / "sets").mkdir()
    (tmp_path / "sets" / "hand.csv").write_text("t,theta\n0,0\n1,0.5\n")
    (tmp_path / "sets" / "a.toml").write_text(_csv_set("hand.csv"))
    p = ParameterSet.load(tmp_path / "sets" / "a.toml")  # relative to the set's folder, not the cwd
    assert p.sim.operator.rows == OperatorRows((0.0, 1.0), (0.0, 0.5))
    assert p.sim.operator.csv == ""
    (tmp_path / "sets" / "b.toml").write_text(_csv_set("/dev/zero"))
    with pytest.raises(ParameterError, match=r"sim\.operator\.csv: .*not a regular file"):
        ParameterSet.load(tmp_path / "sets" / "b.toml")
    (tmp_path / "sets" / "c.toml").write_text(_csv_set("/etc/passwd"))
    with pytest.raises(ParameterError, match="columns t and theta") as info:
        ParameterSet.load(tmp_path / "sets" / "c.toml")
    assert "root" not in str(info.value)


def test_with_values_reads_a_csv_only_from_a_data_dir(data_dir: Path) -> None:
    p = ParameterSet.default().with_values(
        {"sim.operator.script": "csv", "sim.operator.rows": {"t": [0], "theta": [0]}}
    )
    with pytest.raises(ParameterError, match="--data-dir"):
        p.with_values({"sim.operator.csv": str(data_dir / "hand.csv")})
    q = p.with_values({"sim.operator.csv": "hand.csv"}, data_dir=data_dir)  # replaces the rows
    assert q.sim.operator.rows.t == (0.0, 1.0, 2.0)


def test_load_refuses_a_file_larger_than_a_message_before_reading_it(tmp_path: Path) -> None:
    assert MAX_FILE_BYTES == MAX_MESSAGE_BYTES
    big = tmp_path / "big.toml"
    with open(big, "wb") as f:  # sparse, 100 MB: parsing it took 10 s and 364 MB
        f.write(b'name = "x"\n')
        f.truncate(100 << 20)
    before, t0 = _peak_rss_mb(), time.perf_counter()
    with pytest.raises(ParameterError, match=f"<file>: .*larger than the {MAX_MESSAGE_BYTES}-byte limit"):
        ParameterSet.load(big)
    assert time.perf_counter() - t0 < 1.0
    assert _peak_rss_mb() - before < 20.0
    just = tmp_path / "just.toml"
    just.write_bytes(b"#" * (MAX_MESSAGE_BYTES - 1) + b"\n")
    assert ParameterSet.load(just).hash == ParameterSet.default().hash
    with pytest.raises(ParameterError, match="<file>: .*more than the"):
        ParameterSet.load("/dev/zero")  # no size to check: read up to the cap, then refused


def test_describe_lists_the_rows() -> None:
    rows = {r[0]: r for r in describe()}
    assert rows["sim.operator.rows.t"][1] == "[]"
    assert f"at most {MAX_OPERATOR_ROWS}" in rows["sim.operator.rows.theta"][3]


def test_common_imports_nothing_of_the_target() -> None:
    """common/ is the host's and the wire's: importing it pulls in no hapticbox.target module (the
    mode, script and environment tables are consulted when a set is first validated)."""
    import subprocess
    import sys

    code = (
        "import sys, pkgutil, importlib, hapticbox.common as c\n"
        "for m in pkgutil.iter_modules(c.__path__):\n"
        "    importlib.import_module('hapticbox.common.' + m.name)\n"
        "print(sorted(n for n in sys.modules if n.startswith('hapticbox.target')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_names_come_from_the_one_table_of_each_kind() -> None:
    from hapticbox.common import params
    from hapticbox.target.control import environment, registry
    from hapticbox.target.device import operator

    assert tuple(params.OPERATOR_SCRIPTS) == tuple(operator.SCRIPTS) == operator.script_names()
    assert tuple(params.ENVIRONMENTS) == tuple(environment.KINDS)
    assert tuple(params.CONTROLLER_MODES) == registry.names()
    assert "csv" in params.OPERATOR_SCRIPTS
    assert "wave" not in params.OPERATOR_SCRIPTS
    for name in operator.SCRIPTS:  # every listed script builds (csv from rows) and gives θ_i(0)
        rows = params.OperatorRows(t=(0.0, 1.0), theta=(0.0, 0.5))
        assert len(operator.OperatorScript(name, rows=rows)(0.0)) == 3
    for kind in environment.KINDS:
        env = environment.from_params(
            ParameterSet.default().with_values({"environment.kind": kind}).environment
        )
        assert env.kind == kind
    with pytest.raises(
        ParameterError,
        match=r"sim.operator.script: 'wave' is not allowed: must be one of 'hold', 'slow-sweep', ",
    ):
        ParameterSet.default().with_values({"sim.operator.script": "wave"})
    with pytest.raises(
        ParameterError,
        match=r"environment.kind: 'cube' is not allowed: must be one of 'disk', 'rack', 'wall'",
    ):
        ParameterSet.default().with_values({"environment.kind": "cube"})


def test_the_excitation_table_round_trips_and_is_described() -> None:
    p = ParameterSet.default().with_values(
        {
            "controller.mode": "excitation",
            "controller.excitation.t": [0.0, 0.5, 1.0],
            "controller.excitation.torque": [0.0, -0.25, 0],
            "controller.excitation.velocity_guard": 4,
        }
    )
    assert p.controller.excitation.torque == (0.0, -0.25, 0.0)
    assert p.controller.excitation.velocity_guard == 4.0
    assert ParameterSet.from_toml(p.to_toml()).hash == p.hash
    rows = {r[0]: r for r in describe()}
    assert rows["controller.excitation.t"][2] == "s"
    assert rows["controller.excitation.torque"][2] == "N·m"
    assert "at most 10000" in rows["controller.excitation.torque"][3]
    assert rows["controller.excitation.velocity_guard"][2] == "rad/s"


@pytest.mark.parametrize("name", ["encoder_sign", "amplifier_sign"])
def test_the_plant_signs_are_plus_or_minus_one(name: str) -> None:
    assert getattr(ParameterSet.default().sim.plant, name) == 1
    assert getattr(ParameterSet.default().with_values({f"sim.plant.{name}": -1}).sim.plant, name) == -1
    with pytest.raises(ParameterError, match=rf"sim\.plant\.{name}: 0 is not allowed: must be 1 or -1"):
        ParameterSet.default().with_values({f"sim.plant.{name}": 0})
    with pytest.raises(ParameterError, match=rf"sim\.plant\.{name}: 2 is out of range"):
        ParameterSet.default().with_values({f"sim.plant.{name}": 2})
    with pytest.raises(ParameterError, match=rf"sim\.plant\.{name}: .*must be an integer"):
        ParameterSet.default().with_values({f"sim.plant.{name}": -1.0})


@pytest.mark.parametrize(
    "value", ["1", "true", 'a "quoted" b', "x y", "regions", 1, -3, 2.5, 1e-300, True, False]
)
def test_a_scalar_written_by_toml_scalar_is_read_back_the_same(value: object) -> None:
    """``hbox demo --set`` forwards its values to hbox-target this way: a string that looks
    like a number or a bool stays a string (review: ``"1"`` came back as the integer 1)."""
    from hapticbox.common.params import parse_value, toml_scalar

    back = parse_value(toml_scalar(value))  # type: ignore[arg-type]
    assert back == value
    assert type(back) is type(value)


def test_the_current_lag_lead_is_bounded_for_the_period_and_not_mixed_with_passivity() -> None:
    """controller.lag_compensation: the lead u = (τ − a·m̂)/(1 − a), a = e^(−T/τ_c), has a gain
    of 1/(1 − a) (×(1 + a)/(1 − a) at high frequencies): at most 4 (review finding 1); and the
    passivity observer would count the led torque, so the two are refused together (finding 2)."""
    ok = ParameterSet.default().with_values({"loop.rate": 10000.0, "sim.plant.substeps": 1})
    assert ok.with_values({"controller.lag_compensation": 0.0003}).controller.lag_compensation == 0.0003
    with pytest.raises(
        ParameterError, match=r"controller\.lag_compensation: 0\.003 s at 10000 Hz gives"
    ) as e:
        ok.with_values({"controller.lag_compensation": 0.003})
    assert "must be ≤ 0.000348 s" in str(e.value)
    # at 1 kHz the same 3 ms is within the bound (T/τ_c = 1/3: gain 3.5)
    slow = ParameterSet.default().with_values({"controller.lag_compensation": 0.003})
    assert slow.controller.lag_compensation == 0.003
    with pytest.raises(ParameterError, match=r"controller\.lag_compensation: cannot be used with passivity"):
        ParameterSet.default().with_values({"controller.lag_compensation": 0.0003, "passivity.enabled": True})
    with pytest.raises(ParameterError, match=r"passivity\.energy_bound: .*0\.05"):
        ParameterSet.default().with_values({"passivity.energy_bound": 0.1})
