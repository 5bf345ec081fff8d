"""Fuzzing a real target (issue 14, BENCHMARKS.md "Robustness"): a short, derandomized slice.

The harness is ``benchmarks/fuzz/harness.py``; ``benchmarks/fuzz/run.py --count N`` runs the
full count and writes ``benchmarks/fuzz/results.md``. Here: a few hundred inputs into each
queryable of a real target (its loop in its own process, a real zenoh ``get`` from a second
session on a loopback port), every message decoder and the TOML decoder, with the same
checks: one well-formed reply per request, no traceback, no refused set applied, the loop
ticking, bounded RSS, ``|tau_out|`` within the torque limit in force.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest


def _load_harness() -> ModuleType:
    name = "hbox_fuzz_harness"
    if name in sys.modules:
        return sys.modules[name]
    path = Path(__file__).resolve().parents[3] / "benchmarks" / "fuzz" / "harness.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


H = _load_harness()
#: inputs per entry in CI (the runner's default is 100 000)
COUNT = 300
#: RSS growth over one entry's slice, KiB: generous (hypothesis and zenoh buffers warm up)
RSS_BOUND_HARNESS = 256 * 1024
RSS_BOUND_LOOP = 64 * 1024


@pytest.fixture(scope="module")
def rig() -> Iterator[object]:
    with H.FuzzRig() as r:
        yield r


def _assert_healthy(rig: object, result: object) -> None:
    assert result.violation_count == 0, "\n\n".join(result.violations)  # type: ignore[attr-defined]
    assert rig.tracebacks() == []  # type: ignore[attr-defined]
    assert rig.stalls == []  # type: ignore[attr-defined]
    assert rig.daemon.loop.alive()  # type: ignore[attr-defined]
    assert rig.torque_check() == []  # type: ignore[attr-defined]


@pytest.mark.parametrize("entry", ["params", "deploy", "command"])
def test_a_queryable_survives_fuzzed_requests(rig: object, entry: str) -> None:
    result = H.fuzz_entry(entry, COUNT, rig=rig, derandomize=True)
    assert result.examples >= COUNT // 2
    assert set(result.per_class) >= {"random-bytes", "truncated", "evil-values", "huge-or-nested"}
    _assert_healthy(rig, result)
    assert result.ticks_after > result.ticks_before
    assert result.rss_after[0] - result.rss_before[0] < RSS_BOUND_HARNESS
    assert result.rss_after[1] - result.rss_before[1] < RSS_BOUND_LOOP
    if entry == "deploy":
        assert result.outcomes["refused"] > 0
        assert result.outcomes["bad-request"] > 0


def test_the_loop_ran_with_torque_at_the_limit(rig: object) -> None:
    """The torque check is not vacuous: the loop ran, and |tau_out| reached a limit."""
    assert rig.running_rows > 0  # type: ignore[attr-defined]
    assert rig.max_abs_tau() > 0.0  # type: ignore[attr-defined]


@pytest.mark.parametrize("entry", ["decoders", "toml"])
def test_a_decoder_survives_fuzzed_input(entry: str) -> None:
    result = H.fuzz_entry(entry, COUNT, derandomize=True)
    assert result.examples >= COUNT // 2
    assert result.violation_count == 0, "\n\n".join(result.violations)
    assert result.outcomes["refused"] > 0
    assert result.outcomes["accepted" if entry == "toml" else "decoded"] > 0


def test_a_set_named_with_a_non_bmp_character_round_trips() -> None:
    """Found by the fuzz: to_toml() wrote a character beyond the BMP as a JSON surrogate pair."""
    from hapticbox.common.params import ParameterSet

    pset = ParameterSet.from_toml('name = "knob \U0001f642"\n')
    assert ParameterSet.from_toml(pset.to_toml()).hash == pset.hash


def test_a_refused_long_value_is_a_field_error() -> None:
    """Found by the fuzz: a field error over the 4096-char cap made Reply raise (an internal error)."""
    from hapticbox.common.errors import ParameterError
    from hapticbox.common.messages import Reply
    from hapticbox.common.params import ParameterSet

    with pytest.raises(ParameterError) as info:
        ParameterSet.from_toml('[controller]\nmode = "' + "x" * 5000 + '"\n')
    reply = Reply.from_parameter_error(info.value, revision=1)
    assert reply.errors[0][0] == "controller.mode"
