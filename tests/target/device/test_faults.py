"""Fault injection in the simulator: scheduled in the set, or injected at run time."""

from __future__ import annotations

from hapticbox.target.device.base import Lifecycle

from .conftest import make_device


def _spin(dev, ticks: int) -> None:  # type: ignore[no-untyped-def]
    for _ in range(ticks):
        dev.read()


def test_stuck_encoder_loses_counts_while_the_knob_moves() -> None:
    dev = make_device(
        operator={"script": "fast-sweep"}, faults=[{"kind": "stuck-encoder", "at": 0.2, "duration": 0.1}]
    )
    _spin(dev, 200)
    frozen = dev.read().count
    edge = dev.read().edge_ticks
    _spin(dev, 95)
    r = dev.read()
    assert r.count == frozen
    assert r.edge_ticks == edge
    assert abs(dev.truth().monitor_count / 10 - frozen) > 50  # the monitor saw the motion
    _spin(dev, 20)
    assert dev.read().count != frozen  # counting again, with an offset
    assert dev.truth().offset != 0


def test_encoder_glitch_adds_counts_at_once() -> None:
    dev = make_device(
        operator={"script": "hold"}, faults=[{"kind": "encoder-glitch", "at": 0.0515, "counts": 5}]
    )
    _spin(dev, 50)
    before = dev.read().count
    after = dev.read().count
    assert after - before == 5
    dev.inject("encoder-glitch", counts=-3)
    assert dev.read().count == after - 3


def test_amp_fault_cuts_the_current_and_faults_the_device() -> None:
    dev = make_device(faults=[{"kind": "amp-fault", "at": 0.05}])
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(2.0)
    _spin(dev, 50)
    assert dev.truth().current < -1.0
    r = dev.read()
    assert r.amp_fault
    assert dev.lifecycle is Lifecycle.FAULT
    _spin(dev, 10)
    assert abs(dev.truth().current) < 1e-9


def test_transducer_disconnect_reads_only_noise() -> None:
    dev = make_device(
        {"current_lag": 0.0}, {"script": "hold"}, faults=[{"kind": "transducer-disconnect", "at": 0.5}]
    )
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(-3.0)  # 0.82 N·m held by the hand
    _spin(dev, 499)
    assert abs(dev.read().transducer_v) > 0.6
    _spin(dev, 5)
    vs = [dev.read().transducer_v for _ in range(200)]
    assert max(abs(v) for v in vs) < 0.15  # noise only (0.02 V rms)


def test_estop_line_inhibits_the_amplifier() -> None:
    dev = make_device(faults=[{"kind": "estop", "at": 0.01, "duration": 0.05}])
    dev.activate()
    dev.write_enable(True)
    dev.write_reference(2.0)
    _spin(dev, 10)
    r = dev.read()
    assert r.estop
    assert dev.lifecycle is Lifecycle.FAULT
    _spin(dev, 10)
    assert abs(dev.truth().current) < 1e-9
    _spin(dev, 60)
    assert not dev.read().estop
    dev.clear_fault()
    assert dev.lifecycle is Lifecycle.INACTIVE
