"""The serial backend end to end: ``hbox emulate`` (the firmware's C core in software-in-the-loop
on the simulated plant) behind a real pseudo-terminal, a target whose loop process drives it as
``serial:LINK``, and a host over Zenoh. Nothing here is mocked; nothing here is hardware.

Device-side timings are generous (200 ms watchdog, 200 periods of silence before a stall fault)
so that a loaded 2-core machine does not trip them; the watchdog's own test measures its
zeroing time on the device clock against the configured value.
"""

from __future__ import annotations

import itertools
import os
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import DeviceError, ParameterError
from hapticbox.common.messages import CommandKind, Status, TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.host.rig import Rig
from hapticbox.target.device import registry, wire
from hapticbox.target.device.emulator import Emulator
from hapticbox.target.device.serial_device import SerialDevice
from hbox_test_io import EmulateProcess

WATCHDOG_MS = 200.0  # generous: a 2-core machine under load stalls a Python target for tens of ms, and a
# tripped device watchdog would then mask the fault a test waits for


def _serial_set(link: Path, **values: object) -> ParameterSet:
    base = ParameterSet.load(Path(__file__).parents[3] / "deploy/params/thesis-disk-impedance.toml")
    return base.with_values(
        {
            "device.name": "serial",
            "device.arg": str(link),
            "device.settings.watchdog_ms": WATCHDOG_MS,
            "device.settings.stall_periods": 200,
            # these tests are about the serial path: on a loaded machine an overrun storm (a
            # fault latched when the loop falls behind, tested elsewhere) would end them first
            "loop.overrun_storm": 10000,
            **values,
        }
    )


@pytest.fixture
def emulate(tmp_path: Path) -> Iterator[EmulateProcess]:
    emu = EmulateProcess(tmp_path / "link", "--set", "sim.operator.script=regions")
    yield emu
    emu.close()


def _wait(pred: object, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():  # type: ignore[operator]
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout:g} s")
        time.sleep(0.01)


def test_the_loop_runs_over_the_serial_line(emulate: EmulateProcess, tmp_path: Path) -> None:
    """Deploy, start, telemetry without gaps on the device's clock, a moving knob, e-stop."""
    pset = _serial_set(tmp_path / "link")
    with Rig(pset, loop_in_process=False) as rig:
        c, dev = rig.client, rig.device_id
        info = rig.daemon.loop.device_info
        assert info is not None
        assert info.backend == "serial"
        assert info.paced
        assert info.counts_per_rev == pytest.approx(14222.2222)  # what INFO said, not a constant
        assert dict(info.extra)["board"] == "HB-SIL"
        emulate.wait_for(r"streaming: first sample")
        batches: list[TelemetryBatch] = []
        statuses: list[Status] = []
        c.subscribe_telemetry(dev, batches.append)
        c.subscribe_status(dev, statuses.append)
        reply = c.deploy(dev, pset.with_values({"environment.stiffness": 3.0}).to_toml())
        assert reply.revision == 2
        # a set file that names no device deploys to the device the target has
        plain = (Path(__file__).parents[3] / "deploy/params/thesis-disk-impedance.toml").read_text()
        assert "[device]" not in plain
        assert c.deploy(dev, plain).revision == 3
        # (and back to a storm bound a loaded machine does not reach: see _serial_set)
        assert c.deploy(dev, pset.to_toml()).revision == 4
        c.command(dev, CommandKind.START)
        c.start_heartbeat(dev)
        _wait(
            lambda: sum(b.n for b in batches if b.channels["safety_state"][-1] == 1) >= 2000,
            60,
            f"2000 ticks running (last status: {statuses[-1] if statuses else None})",
        )
        c.command(dev, CommandKind.ESTOP)
        _wait(lambda: any(s.state == "estop" for s in statuses), 20, "the e-stop")
        c.stop_heartbeat()
        n_before = sum(b.n for b in batches)
        _wait(lambda: sum(b.n for b in batches) > n_before + 200, 20, "telemetry after the e-stop")

    got = [b for b in batches if b.n]
    assert all(a.seq + a.n == b.seq for a, b in itertools.pairwise(got)), "a telemetry gap"
    col = {k: np.concatenate([b.channels[k] for b in got]) for k in ("t", "safety_state", "tau_out", "count")}
    run = col["safety_state"] == 1
    t = col["t"][run]
    steps = np.round(np.diff(t) / 1e-3)
    # the device's clock: every tick one period later, or a whole number of periods when the
    # target served the newest of several queued samples (counted as lateness, never stretched)
    assert np.all(steps >= 1)
    assert np.allclose(np.diff(t), steps * 1e-3, atol=1e-9)
    assert np.mean(steps == 1) > 0.95
    assert np.ptp(col["count"][run]) > 10  # the operator's script moves the knob (at rest: ≤ 1)
    assert np.max(np.abs(col["tau_out"][run])) > 0.01  # the spring pushes back
    est = col["safety_state"] == 4
    assert est.any()
    assert np.all(col["tau_out"][np.argmax(est) :] == 0.0)


def test_the_device_watchdog_zeroes_the_outputs_when_the_loop_process_is_killed(
    emulate: EmulateProcess, tmp_path: Path
) -> None:
    pset = _serial_set(tmp_path / "link", **{"environment.stiffness": 20.0})
    with Rig(pset, loop_in_process=False) as rig:
        c, dev = rig.client, rig.device_id
        statuses: list[Status] = []
        c.subscribe_status(dev, statuses.append)
        c.command(dev, CommandKind.START)
        c.start_heartbeat(dev)
        emulate.wait_for(r"streaming: first sample")
        _wait(lambda: any(s.state == "running" for s in statuses), 20, "running")  # enable on
        pid = rig.daemon.loop._proc.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        m = emulate.wait_for(r"watchdog tripped: outputs zeroed ([0-9.]+) ms after the last valid command")
        c.stop_heartbeat()
    zeroed_ms = float(m.group(1))
    # on the device clock: between the watchdog and the watchdog + one period (docs §3.4)
    assert WATCHDOG_MS <= zeroed_ms <= WATCHDOG_MS + 1.0 + 1e-6, zeroed_ms


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[Emulator]:
    emu = Emulator(
        ParameterSet.default().with_values({"sim.operator.script": "release"}), link=tmp_path / "link"
    )
    emu.start()
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)  # the device thread shares this process's GIL
    yield emu
    sys.setswitchinterval(old)
    emu.close()


def _device(emu: Emulator, **settings: object) -> SerialDevice:
    pset = ParameterSet.default().with_values(
        {
            "device.name": "serial",
            "device.arg": str(emu.link),
            **{f"device.settings.{k}": v for k, v in settings.items()},
        }
    )
    dev = registry.create(pset)
    assert isinstance(dev, SerialDevice)
    dev.open()
    return dev


def test_a_spoilt_line_is_counted_and_dropped_never_applied(emulator: Emulator) -> None:
    dev = _device(emulator, watchdog_ms=1000.0, stall_periods=1000)
    try:
        dev.activate()
        dev.write_enable(True)
        r = dev.read()
        seqs = []
        for mode in ("flip", "truncate", "garbage", "drop") * 5:
            emulator.corrupt(mode)  # the next frame the device sends is spoilt
            for _ in range(5):
                r = dev.read()
                seqs.append(dev._sample_seq)
                assert abs(r.transducer_v) < 1.0  # no bogus reading got through
                assert abs(r.count) < 1000
                dev.write_reference(0.0)
                dev.commit()
        c = dev._dec.counters
        assert c.dropped() >= 15, c  # each flip, truncation and burst of garbage
        assert c.lost_samples >= 10, c  # the spoilt and dropped samples show as gaps in their seq
        assert seqs == sorted(seqs)
        assert dev.lifecycle.value == "active"  # a noisy line is not a fault by itself
    finally:
        dev.close()


def test_an_unplugged_device_is_a_fault_with_zero_torque(emulator: Emulator) -> None:
    dev = _device(emulator, watchdog_ms=1000.0, stall_periods=20)
    try:
        dev.activate()
        dev.write_enable(True)
        dev.read()
        dev.write_reference(1.0)
        dev.commit()
        emulator.unplug()
        deadline = time.monotonic() + 30
        while dev.lifecycle.value != "fault":
            dev.read()
            if time.monotonic() > deadline:
                pytest.fail("an unplugged device was not seen")
        assert dev.output_reference == 0.0
        assert dev.output_enable is False
        assert dev.link_down
        with pytest.raises(DeviceError, match="cannot clear fault"):
            dev.clear_fault()
    finally:
        dev.close()


def test_a_port_with_nothing_behind_it_is_a_clear_error(tmp_path: Path) -> None:
    master, slave = os.openpty()  # a real tty on which nobody answers
    try:
        dev = SerialDevice(os.ttyname(slave), 1e-3, {"timeout": 0.2})
        with pytest.raises(DeviceError, match="no answer to STOP within 0.2 s"):
            dev.open()
        with pytest.raises(ParameterError, match="device.arg: cannot open serial port"):
            SerialDevice(str(tmp_path / "nothing"), 1e-3).open()
    finally:
        os.close(master)
        os.close(slave)


def test_the_sample_decoding_matches_the_plant(emulator: Emulator) -> None:
    """What comes through the firmware's time stamps is the plant's own encoder."""
    dev = _device(emulator, watchdog_ms=1000.0, stall_periods=1000)
    try:
        r = dev.read()
        truth = emulator.truth()
        assert dev.timebase_hz == 80e6
        assert r.edge_ticks == -1 or r.edge_ticks <= round(r.t * 80e6)
        assert abs(r.count * 2 * np.pi / dev.counts_per_rev - truth.theta) < 0.05
        assert wire.Status.STREAMING & emulator.status
    finally:
        dev.close()


def test_a_silent_device_faults_the_loop_and_a_reset_brings_it_back(tmp_path: Path) -> None:
    """``hbox emulate`` stopped (SIGSTOP) for longer than ``stall_periods``: the target sees no
    sample, faults with zero torque; when the device streams again, hbox reset re-arms it and a
    start runs again. Telemetry is recorded by ``hbox record`` (a real file) meanwhile."""
    from hapticbox.host.cli.main import main as hbox
    from hapticbox.host.recording import load

    emu = EmulateProcess(tmp_path / "link", "--set", "sim.operator.script=regions")
    try:
        # this test is about the stall: on a loaded machine an overrun storm (the loop falling
        # behind) would latch first and hide it, so the storm bound is the largest allowed
        pset = _serial_set(
            tmp_path / "link", **{"device.settings.stall_periods": 20, "loop.overrun_storm": 10000}
        )
        with Rig(pset, loop_in_process=False) as rig:
            c, dev = rig.client, rig.device_id
            statuses: list[Status] = []
            c.subscribe_status(dev, statuses.append)
            c.command(dev, CommandKind.START)
            c.start_heartbeat(dev)
            _wait(lambda: any(s.state == "running" for s in statuses), 20, "running")
            run = tmp_path / "run.h5"
            assert hbox(["record", dev, "--connect", rig.endpoint, "--seconds", "1.5", "-o", str(run)]) == 0
            rec = load(run)
            assert rec.n > 1000
            assert rec.lost == 0
            os.kill(emu.proc.pid, signal.SIGSTOP)
            try:
                _wait(lambda: any(s.state == "fault" for s in statuses), 20, "the stall fault")
            finally:
                os.kill(emu.proc.pid, signal.SIGCONT)
            _wait(
                lambda: any("stopped streaming" in f for f in statuses[-1].faults),
                20,
                f"the reason (faults: {statuses[-1].faults if statuses else None})",
            )
            # the device's own words reach the host: "device: the device stopped streaming: ..."
            assert statuses[-1].faults[0].startswith("device: the device stopped streaming")
            c.stop_heartbeat()
            deadline = time.monotonic() + 20
            while True:  # reset is refused until the device streams again, then re-arms it
                c.command(dev, CommandKind.RESET, check=False)
                time.sleep(0.2)
                if statuses[-1].state == "idle":
                    break
                if time.monotonic() > deadline:
                    pytest.fail(f"reset did not bring the target back: {statuses[-1]}")
            n = len(statuses)
            c.command(dev, CommandKind.START)
            c.start_heartbeat(dev)
            _wait(lambda: any(s.state == "running" for s in statuses[n:]), 20, "running again")
            c.stop_heartbeat()
    finally:
        emu.close()


def _described() -> SerialDevice:
    """A serial device that has read a Haptic Box INFO (no line: the sample decoding alone)."""
    dev = SerialDevice("/nonexistent", 1e-3)
    dev._describe(
        wire.Info(
            board=b"TEST",
            timer_hz=80_000_000,
            counts_num=128000,
            counts_den=9,
            dac_full_scale_uv=10_000_000,
            adc_bits=16,
            adc_min_uv=-10_000_000,
            adc_max_uv=10_000_000,
            torque_per_volt_unm=-273789,
            transducer_unm_per_v=1_000_000,
        )
    )
    return dev


def test_edge_stamps_and_counts_are_unwrapped_on_the_samples_own_clock() -> None:
    """An edge stamped before the 32-bit timer wrapped, read after it (a knob at rest across the
    wrap): its time is the sample's time minus the edge's age, never 53.7 s in the future."""
    dev = _described()
    r = dev._reading
    m = 2**32
    streaming = int(wire.Status.STREAMING)
    s = wire.Sample(seq=1, t=1000, count=-5, edge_t=m - 3000, edge_count=-5, status=streaming)
    dev._fill(r, s, 0)
    assert r.edge_ticks == 1000 - 4000  # 4000 ticks (50 µs) before the sample
    assert r.edge_ticks < round(r.t * 80e6)
    s = wire.Sample(seq=2, t=81000, count=2**31 - 1, edge_t=80000, edge_count=2**31 - 1, status=streaming)
    dev._fill(r, s, 0)
    before = r.count
    s = wire.Sample(seq=3, t=161000, count=-(2**31), edge_t=160000, edge_count=-(2**31), status=streaming)
    dev._fill(r, s, 0)
    assert r.count == before + 1  # the i32 count wrapped: one count on, not 2^32 back
    assert r.edge_count == r.count
    assert r.edge_ticks == 160000
    stale = wire.Sample(
        seq=4, t=241000, count=-(2**31), edge_t=0, status=streaming | int(wire.Status.EDGE_STALE)
    )
    dev._fill(r, stale, 0)
    assert r.edge_ticks == 160000  # a stale stamp cannot be unwrapped: the last one stands


def test_a_latched_device_faults_the_host_side() -> None:
    """A line pulse the loop never saw (in a skipped sample) latched the device: FAULT_LATCHED
    stays in every sample until ARM, and the host side faults on it."""
    dev = _described()
    dev.activate()
    streaming = int(wire.Status.STREAMING)
    dev._fill(dev._reading, wire.Sample(seq=1, t=80000, status=streaming | int(wire.Status.FAULT_LATCHED)), 0)
    assert dev.lifecycle.value == "fault"
    assert "latched" in dev.fault_reason
    assert dev.output_enable is False


def test_registry_apply_keeps_or_clears_the_arg() -> None:
    serial = ParameterSet.default().with_values({"device.name": "serial", "device.arg": "/dev/ttyACM0"})
    assert registry.apply(serial, "serial").device.arg == "/dev/ttyACM0"  # no ARG: the set's stays
    assert registry.apply(serial, "serial:/dev/ttyUSB1").device.arg == "/dev/ttyUSB1"
    assert registry.apply(serial, "sim").device == ParameterSet.default().device  # another backend: cleared


@pytest.mark.parametrize(("bits", "full_scale_uv"), [(16, 10_000_000), (12, 5_000_000), (10, 2_500_000)])
def test_the_ticks_dac_code_is_the_wire_info_s_bit_for_bit(bits: int, full_scale_uv: int) -> None:
    """commit() converts with the figures kept at connect, not wire.Info.dac_code's properties
    (a scale recomputed and a range tuple built every tick): the same code for every voltage."""
    info = wire.Info(
        timer_hz=80_000_000,
        counts_num=128000,
        counts_den=9,
        dac_bits=bits,
        dac_full_scale_uv=full_scale_uv,
        adc_min_uv=-10_000_000,
        adc_max_uv=10_000_000,
        torque_per_volt_unm=-273789,
        transducer_unm_per_v=1_000_000,
    )
    wire.check_info(info)
    dev = SerialDevice("unused", 1e-3)
    dev._describe(info)
    fs = full_scale_uv * 1e-6
    volts = np.concatenate([np.linspace(-1.5 * fs, 1.5 * fs, 20001), [0.0, -0.0, fs, -fs]])
    rng = np.random.default_rng(7)
    volts = np.concatenate([volts, rng.uniform(-fs, fs, 20000)])
    got = [dev._dac_code(float(v)) for v in volts]
    assert got == [info.dac_code(float(v)) for v in volts]
    lo, hi = info.dac_code_range
    assert min(got) == lo
    assert max(got) == hi
