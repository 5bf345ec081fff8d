"""The simulated operator's user script (CSV): read, and refused with the line when it is bad."""

from __future__ import annotations

from pathlib import Path

import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.target.device.operator import OperatorScript


def _script(tmp_path: Path, text: str) -> OperatorScript:
    path = tmp_path / "hand.csv"
    path.write_text(text)
    return OperatorScript("csv", 1.0, str(path))


def test_a_csv_script_is_read_and_interpolated(tmp_path: Path) -> None:
    hand = _script(tmp_path, "t,theta,grasped\n0,0,1\n1,0.5,1\n2,0.5,0\n")
    theta, omega, grasped = hand(0.5)
    assert theta == pytest.approx(0.25)
    assert omega == pytest.approx(0.5)
    assert grasped
    assert not hand(5.0)[2]  # released after the last row


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("t,theta\n0,0\n1\n", "line 3: t and theta must be numbers"),  # a short row
        ("t,theta\n0,0\n1,abc\n", "line 3: t and theta must be numbers"),
        ("time,angle\n0,0\n", "needs columns t and theta"),
        ("t,theta\n0,0\n0,1\n", "t must increase"),
        ("t,theta\n0,0\n1,nan\n", "values finite"),
    ],
)
def test_a_bad_csv_script_is_refused_naming_the_line(tmp_path: Path, text: str, why: str) -> None:
    with pytest.raises(ParameterError, match=rf"sim\.operator\.csv: .*{why}"):
        _script(tmp_path, text)
