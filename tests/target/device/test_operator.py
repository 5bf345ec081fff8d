"""The simulated operator's user script: a table in the set, read from a CSV only on load.

The script itself opens no file (the loop process builds it): a CSV the user
names is read into ``sim.operator.rows`` by ``ParameterSet.load`` beside the set
file, and refused with the line and the rule, never the line's content.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import MAX_OPERATOR_ROWS, OperatorRows, ParameterSet
from hapticbox.target.device.operator import OperatorScript


def _script(tmp_path: Path, text: str) -> OperatorScript:
    (tmp_path / "hand.csv").write_text(text)
    set_file = tmp_path / "set.toml"
    set_file.write_text('[sim.operator]\nscript = "csv"\ncsv = "hand.csv"\n')
    op = ParameterSet.load(set_file).sim.operator
    assert op.csv == ""  # read into rows: the set names no file any more
    return OperatorScript(op.script, op.scale, op.rows)


def test_a_csv_script_is_read_and_interpolated(tmp_path: Path) -> None:
    hand = _script(tmp_path, "t,theta,grasped\n0,0,1\n1,0.5,1\n2,0.5,0\n")
    theta, omega, grasped = hand(0.5)
    assert theta == pytest.approx(0.25)
    assert omega == pytest.approx(0.5)
    assert grasped
    assert not hand(5.0)[2]  # released after the last row


def test_rows_in_the_set_are_the_same_script(tmp_path: Path) -> None:
    rows = OperatorRows((0.0, 1.0, 2.0), (0.0, 0.5, 0.5), (True, True, False))
    hand = OperatorScript("csv", 1.0, rows)
    ref = _script(tmp_path, "t,theta,grasped\n0,0,1\n1,0.5,1\n2,0.5,0\n")
    for t in (0.0, 0.25, 1.0, 1.5, 2.0, 7.0):
        assert hand(t) == ref(t)
    assert OperatorScript("csv", 1.0, OperatorRows((0.0,), (0.2,)))(3.0) == (0.2, 0.0, True)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("t,theta\n0,0\n1\n", "line 3: t and theta .*must be numbers"),  # a short row
        ("t,theta\n0,0\n1,abc\n", "line 3: t and theta .*must be numbers"),
        ("time,angle\n0,0\n", "columns t and theta"),
        ("t,theta\n0,0\n0,1\n", "line 3: t must increase"),
        ("t,theta\n0,0\n1,nan\n", "line 3: theta must be a finite number"),
        ("t,theta\n", "has no rows"),
    ],
)
def test_a_bad_csv_script_is_refused_naming_the_line(tmp_path: Path, text: str, why: str) -> None:
    with pytest.raises(ParameterError, match=rf"sim\.operator\.csv: .*{why}") as info:
        _script(tmp_path, text)
    assert "abc" not in str(info.value)  # no content echoed
    assert "angle" not in str(info.value)


def test_the_script_opens_no_file_and_needs_rows() -> None:
    with pytest.raises(ParameterError, match=r"sim\.operator\.rows: .*needs rows"):
        OperatorScript("csv", 1.0, None)
    with pytest.raises(ParameterError, match=r"sim\.operator\.rows: .*needs rows"):
        OperatorScript("csv", 1.0, OperatorRows())
    with pytest.raises(ParameterError, match="one value per row"):
        OperatorScript("csv", 1.0, OperatorRows((0.0, 1.0), (0.0,)))
    with pytest.raises(ParameterError, match="increase"):
        OperatorScript("csv", 1.0, OperatorRows((1.0, 0.0), (0.0, 0.0)))
    n = MAX_OPERATOR_ROWS + 1
    with pytest.raises(ParameterError, match=f"{n} rows: at most {MAX_OPERATOR_ROWS}"):
        OperatorScript("csv", 1.0, OperatorRows(tuple(map(float, range(n))), (0.0,) * n))
