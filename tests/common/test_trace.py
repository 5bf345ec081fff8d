"""The public trace format: round trip, optional columns, clear errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common import trace as tr
from hapticbox.common.errors import TraceError


def _trace(with_truth: bool = True) -> tr.Trace:
    n = 5
    t = np.arange(1, n + 1) * 1e-3
    return tr.Trace(
        t=t,
        count=np.array([0, 0, 1, 3, 2], dtype=np.int64),
        counts_per_rev=14222.222222222223,
        edge_time=np.array([math.nan, math.nan, 0.0025375, 0.0039999875, 0.0049]),
        edge_count=np.array([0, 0, 1, 3, 2], dtype=np.int64),
        monitor_count=np.array([0, 4, 12, 30, 21], dtype=np.int64),
        theta_true=t * 0.1 if with_truth else None,
        omega_true=t * 0 + 0.1 if with_truth else None,
        alpha_true=t * 0 if with_truth else None,
        meta={"script": "hold"},
    )


def test_round_trip_is_exact(tmp_path: Path) -> None:
    a = _trace()
    tr.write(a, tmp_path / "a.csv")
    b = tr.read(tmp_path / "a.csv")
    for name in tr.COLUMNS:
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(x, y)
    assert b.counts_per_rev == a.counts_per_rev
    assert b.meta["script"] == "hold"
    assert list(b.edge_ticks()) == [-1, -1, 203000, 319999, 392000]


def test_truth_columns_are_optional() -> None:
    b = tr.loads(tr.dumps(_trace(with_truth=False)))
    assert not b.has_truth
    assert b.has_edges


def test_minimal_real_device_trace_reads() -> None:
    b = tr.loads("# counts_per_rev=2000\nt,count\n0.001,1\n0.002,3\n")
    assert not b.has_edges
    assert b.period == pytest.approx(1e-3)
    with pytest.raises(TraceError, match="no edge_time column"):
        b.edge_ticks()


def test_edge_cells_may_both_be_empty_before_the_first_edge() -> None:
    # what a user's own recorder writes: nothing in either edge column until an edge was seen
    text = (
        "# counts_per_rev=2000\n# timebase_hz=1000000\n"
        "t,count,edge_time,edge_count,theta_true\n"
        "0.001,0,,,\n0.002,0,,,\n0.003,1,0.0025,1,0.003\n0.004,2,0.0036,2,0.006\n"
    )
    b = tr.loads(text)
    assert list(b.edge_count) == [0, 0, 1, 2]  # read as the row's count before the first edge
    assert list(b.edge_ticks()) == [-1, -1, 2500, 3600]
    assert b.theta_true is not None
    assert math.isnan(b.theta_true[0])
    assert b.theta_true[2] == pytest.approx(0.003)


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        (
            "# counts_per_rev=4\nt,count,edge_time,edge_count\n0.001,0,0.0005,\n",
            r"row 1, column 'edge_count' is empty although edge_time is not",
        ),
        (
            "# counts_per_rev=4\nt,count,edge_count\n0.001,0,\n",
            r"row 1, column 'edge_count' is empty: .* this trace has no edge_time column",
        ),
        ("# counts_per_rev=4\nt,count,monitor_count\n0.001,0,\n", "'monitor_count' must hold integers"),
        ("t,count\n0.001,1\n", "lacks '# counts_per_rev"),
        ("# counts_per_rev=x\nt,count\n0.001,1\n", "counts_per_rev='x' is not a number"),
        ("# counts_per_rev=-4\nt,count\n0.001,1\n", "counts_per_rev must be a positive"),
        ("# counts_per_rev=4\nt,cnt\n0.001,1\n", "lacks the required column 'count'"),
        ("# counts_per_rev=4\nt,count\n0.001,1.5\n", "'count' must hold integers"),
        ("# counts_per_rev=4\nt,count\n0.001,abc\n", "row 1, column 'count': 'abc' is not a number"),
        ("# counts_per_rev=4\nt,count\n0.002,1\n0.001,1\n", "strictly increasing"),
        ("# counts_per_rev=4\nt,count\n0.001,1,4\n", "row 1 has 3 fields, expected 2"),
        ("# counts_per_rev=4\nt,count\n", "no rows"),
        ("# only a comment\n", "no header row"),
    ],
)
def test_malformed_traces_are_refused_with_the_reason(text: str, reason: str) -> None:
    with pytest.raises(TraceError, match=reason):
        tr.loads(text)


def test_missing_file_is_a_trace_error(tmp_path: Path) -> None:
    with pytest.raises(TraceError, match="cannot read trace"):
        tr.read(tmp_path / "none.csv")


def test_a_binary_file_is_refused_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "bin.csv"
    path.write_bytes(b"# hapticbox trace v1\n" + bytes(range(128, 256)) * 8)
    with pytest.raises(TraceError, match=r"'.*bin\.csv': it is not UTF-8 text"):
        tr.read(path)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_failed_write_names_the_file_and_leaves_nothing(tmp_path: Path) -> None:
    t = tr.loads("# counts_per_rev=100\nt,count\n0.001,0\n0.002,1\n")
    with pytest.raises(TraceError, match="cannot write '/dev/full': No space left on device"):
        tr.write(t, "/dev/full")
    assert Path("/dev/full").is_char_device()  # a device is never removed
    with pytest.raises(TraceError, match="cannot write .*: Is a directory"):
        tr.write(t, tmp_path)
