"""The loop helpers of tests/target/loop, shared with the control tests."""

from __future__ import annotations

from ..loop.conftest import hold_csv, make_loop

__all__ = ["hold_csv", "make_loop"]
