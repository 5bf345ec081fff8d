"""Reading the tables of docs/protocol.md: each follows a ``<!-- table: NAME -->`` line."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "protocol.md"

_ANCHOR = re.compile(r"<!-- table: (.+?) -->")
_CELL_SPLIT = re.compile(r"(?<!\\)\|")
_CODE = re.compile(r"`([^`]*)`")


def _row(line: str) -> list[str]:
    inner = line.strip()
    assert inner.startswith("|"), line
    assert inner.endswith("|"), line
    return [cell.strip().replace("\\|", "|") for cell in _CELL_SPLIT.split(inner[1:-1])]


def tables(text: str | None = None) -> dict[str, list[dict[str, str]]]:
    """Every marked table: its name -> one ``{header: cell}`` per body row."""
    lines = (DOC.read_text(encoding="utf-8") if text is None else text).splitlines()
    out: dict[str, list[dict[str, str]]] = {}
    for i, line in enumerate(lines):
        m = _ANCHOR.fullmatch(line.strip())
        if m is None:
            continue
        name = m.group(1)
        assert name not in out, f"table {name!r} appears twice in {DOC.name}"
        rows: list[list[str]] = []
        for next_line in lines[i + 1 :]:
            if not next_line.startswith("|"):
                break
            rows.append(_row(next_line))
        assert len(rows) >= 2, f"table {name!r}: no table right after its marker"
        header, rule, body = rows[0], rows[1], rows[2:]
        assert all(set(c) <= set("-: ") for c in rule), f"table {name!r}: second line is not a rule"
        for r in body:
            assert len(r) == len(header), f"table {name!r}: row {r} has {len(r)} cells, not {len(header)}"
        out[name] = [dict(zip(header, r, strict=True)) for r in body]
    return out


def code(cell: str) -> str:
    """The first ``code`` span of a cell (the cell itself if it has none)."""
    m = _CODE.search(cell)
    return m.group(1) if m else cell.strip()


def number(text: str) -> int:
    """``0``, ``-1``, ``2097152``, ``2^64-1``, ``-2^63`` as an int."""
    s = text.strip().replace("−", "-")
    m = re.fullmatch(r"(-?)2\^(\d+)(-1)?", s)
    if m is None:
        return int(s)
    v = 2 ** int(m.group(2))
    if m.group(1):
        v = -v
    if m.group(3):
        v -= 1
    return v
