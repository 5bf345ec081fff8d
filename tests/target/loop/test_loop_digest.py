"""The loop replays bit for bit: its telemetry over whole runs hashes to digests pinned from the code.

Pinned before the tick was profiled and sped up (issue 11, benchmarks/tick/): every speed-up
of the tick must leave each row of the telemetry as it was, bit for bit, in every control mode,
with the passivity controller on either port, the limit-cycle and saturation faults, a
teleoperation coupling without its peer, the main estimators, and the commands (stop, start,
e-stop, reset) and live deploys that switch sets (teleoperation → impedance included: the
teleoperation channels go back to NaN). The
simulated device, the virtual clock; the ``body`` channel (a time) is left out, the rest is
hashed as stored (float64 bytes).
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import INDEX
from hapticbox.target.device.sim import SimDevice
from hapticbox.target.loop.loop import Loop
from hapticbox.target.loop.telemetry import TelemetryRing
from hapticbox.target.safety.layer import Fault, SafetyState

TICKS = 1500
BASE: dict[str, Any] = {
    "sim.operator.script": "fast-sweep",
    "sim.seed": 3,
    "safety.watchdog": True,
    "safety.heartbeat_timeout": 2.0,
    "environment.inertia": 0.001,
    "environment.damping": 0.05,
    "environment.stiffness": 2.0,
}

#: name → overrides of BASE
CASES: dict[str, dict[str, Any]] = {
    "impedance-kf_ca": {},
    "impedance-ff": {"controller.mode": "impedance-ff"},
    "admittance": {"controller.mode": "admittance"},
    "passivity-motor": {"passivity.enabled": True, "environment.damping": 0.6},
    "passivity-transducer": {"passivity.enabled": True, "passivity.port": "transducer"},
    "teleop-pp-no-peer": {"controller.mode": "teleop-position-position", "teleop.peer": "peer"},
    "kf_ca_thesis": {"estimator.name": "kf_ca_thesis"},
    "kf_edge": {"estimator.name": "kf_edge"},
    "kf_ca_ss": {"estimator.name": "kf_ca_ss"},
    "edge_fit": {"estimator.name": "edge_fit"},
    "lsf": {"estimator.name": "lsf", "estimator.settings.order": 2},
    "wall": {"environment.kind": "wall", "environment.inertia": 0.0, "environment.stiffness": 20.0},
    "saturation": {
        "environment.kind": "wall",
        "environment.inertia": 0.0,
        "environment.stiffness": 200.0,
        "safety.saturation_time": 0.02,
    },
}

#: a run with commands and deploys: tick → what happens before it
SCRIPTED = "commands-and-deploys"

PINNED = {
    "impedance-kf_ca": "07e89e1c9398a45ec115891fcd149183c5286743e9ca465681f4e68b55ed305e",
    "impedance-ff": "760d3360f26d98611365a513762c55ef499ad6581cf3c502527e95aeee008efd",
    "admittance": "94960ea635782acc2c6c5aefaabf6818ecfb543f61ec9c92f08b9a0704683129",
    "passivity-motor": "789eb9e49615ff57010d2bc712c2dfd1da89686ac41838133ede4ae8f0b8964b",
    "passivity-transducer": "924e6a5cea322f88ef095324fbebf3a50e6a8d6422148d00e4527fbee03ca24b",
    "teleop-pp-no-peer": "0560976b5bb40f8eaab2af44236d97f738fb38b9a4e4bba68fa29b707900a45d",
    "kf_ca_thesis": "7c4cd1a1dcde4b5d140777c7c895c174e30d3e7814b98a44000bb397e3773f9f",
    "kf_edge": "d3b536b87afad06cad3334cdc0a15266c3d5079bf8970816ef3a7474c3695597",
    "kf_ca_ss": "920789eadb96fb65499642595faf21aa69771188c3e9f41fae31ef210594bde8",
    "edge_fit": "73f5834d24ebdcff4092aec17846deac10e5282f35e692bb93771e5511c11508",
    "lsf": "b0713e06600088d35e341a4b1aabb79091352a7b865a91a3a3f4d484c40fe369",
    "wall": "a13e361abf9fbc286c1dcfbb9d3d533e216d42ac9566bf155f45c8fbba2d804d",
    "saturation": "3ca89e8f279184a910326d5d2b0cd7a76b6cdc44efe24fd9773a0f24ff4ec2d3",
    "commands-and-deploys": "0bd2aafc78318542b52a52b43c44c5ff3acf22e8f5003e65018b51fa67bb3c45",
}

_KEEP = [i for n, i in INDEX.items() if n != "body"]


def _set(overrides: dict[str, Any]) -> ParameterSet:
    return ParameterSet.default().with_values({**BASE, **overrides})


#: what some runs must go through, so that their digest covers it: name → (faults, states) seen
EXERCISES: dict[str, tuple[set[Fault], set[SafetyState]]] = {
    "passivity-motor": ({Fault.LIMIT_CYCLE}, set()),
    "edge_fit": ({Fault.LIMIT_CYCLE}, set()),
    "saturation": ({Fault.SATURATION}, set()),
    SCRIPTED: (
        {Fault.ESTOP_COMMAND, Fault.VELOCITY},
        {SafetyState.IDLE, SafetyState.STOPPING, SafetyState.ESTOP, SafetyState.FAULT},
    ),
}


def _digest(loop: Loop, ring: TelemetryRing) -> str:
    rows = ring.latest(ring.capacity)
    assert len(rows) == loop.ticks
    h = hashlib.sha256(np.ascontiguousarray(rows[:, _KEEP]).tobytes())
    h.update(np.ascontiguousarray(ring.header[:4]).tobytes())  # rows, misses, max lateness, ticks
    return h.hexdigest()


def run_digest(name: str) -> str:
    """sha256 of the telemetry of one run (every row but ``body``, and the ring's counters)."""
    return _run(name)[0]


def _run(name: str) -> tuple[str, np.ndarray]:
    scripted = name == SCRIPTED
    pset = _set({} if scripted else CASES[name])
    if scripted:
        pset = _set(CASES["teleop-pp-no-peer"])
    dev = SimDevice(pset.sim, period=1.0 / pset.loop.rate)
    dev.open()
    ring = TelemetryRing(capacity=4096)
    loop = Loop(dev, pset, ring=ring)
    loop.start()
    for k in range(TICKS):
        if k % 50 == 0:
            loop.heartbeat()
        if scripted:
            if k == 300:
                loop.deploy(_set(CASES["passivity-motor"]), 2)  # teleoperation → impedance, live
            elif k == 500:
                loop.stop()
            elif k == 700:
                loop.start()
            elif k == 800:
                loop.deploy(_set(CASES["admittance"]), 3)
            elif k == 900:
                loop.estop()
            elif k == 1000:
                loop.reset()
            elif k == 1050:
                loop.deploy(_set(CASES["teleop-pp-no-peer"]), 4)
                loop.start()
            elif k == 1300:
                loop.deploy(_set(CASES["kf_edge"]), 5)
        loop.tick()
    return _digest(loop, ring), ring.latest(ring.capacity)


@pytest.mark.parametrize("name", [*CASES, SCRIPTED])
def test_telemetry_is_bit_identical_to_the_pinned_digest(name: str) -> None:
    got, rows = _run(name)
    faults, states = EXERCISES.get(name, (set(), set()))
    assert faults <= {Fault(int(f)) for f in np.unique(rows[:, INDEX["fault"]])}, (
        f"{name}: not every fault met"
    )
    assert states <= {SafetyState(int(x)) for x in np.unique(rows[:, INDEX["safety_state"]])}
    if name == SCRIPTED:  # the teleoperation channels are NaN exactly while another mode runs
        teleop = rows[:, INDEX["mode"]] >= 4
        assert np.isnan(rows[~teleop, INDEX["coupling_gain"]]).all()
        assert not np.isnan(rows[teleop, INDEX["coupling_gain"]]).any()
    assert got == PINNED[name], f"{name}: the loop's telemetry changed (digest now {got})"


def test_the_digest_sees_a_one_ulp_change() -> None:
    pset = _set({})
    a, b = (Loop(SimDevice(pset.sim), pset, ring=TelemetryRing(capacity=64)) for _ in range(2))
    for loop in (a, b):
        loop.start()
        loop.run(ticks=10)
    b.ring.view[3, INDEX["tau_out"]] = np.nextafter(b.ring.view[3, INDEX["tau_out"]], np.inf)
    assert _digest(a, a.ring) != _digest(b, b.ring)


def test_the_teleop_channels_are_nan_in_every_other_row_when_a_small_ring_wraps() -> None:
    """The tick writes the seven teleoperation channels only while a ring slot may still hold a
    coupling's row (a countdown of one ring's length after the last teleoperation tick). Over a
    64-row ring that wraps several times, switching teleoperation ↔ impedance: every row of a
    non-teleoperation mode holds NaN in all seven, every teleoperation row holds numbers."""
    names = [
        n
        for n in INDEX
        if n
        in {
            "peer_position",
            "peer_force",
            "peer_age",
            "coupling_gain",
            "channel_energy_in",
            "channel_energy_out",
            "round_trip",
        }
    ]
    assert len(names) == 7
    cols = [INDEX[n] for n in names]
    teleop, plain = _set(CASES["teleop-pp-no-peer"]), _set({})
    dev = SimDevice(teleop.sim, period=1.0 / teleop.loop.rate)
    dev.open()
    ring = TelemetryRing(capacity=64)
    loop = Loop(dev, teleop, ring=ring)
    loop.start()
    rev = 1
    seen_plain = seen_teleop = 0
    for pset, ticks in ((plain, 100), (teleop, 10), (plain, 70), (teleop, 100), (plain, 64), (plain, 3)):
        rev += 1
        loop.deploy(pset, rev)
        for _ in range(ticks):
            loop.heartbeat()
            loop.tick()
            row = ring.latest(1)[0]
            code = row[INDEX["mode"]]
            if code >= 4:  # a teleoperation mode's row (the swap lands at a tick)
                seen_teleop += 1
                assert np.isfinite(row[INDEX["coupling_gain"]])
            else:
                seen_plain += 1
                assert np.all(np.isnan(row[cols])), dict(zip(names, row[cols], strict=True))
        # and every row still in the ring agrees with its own mode
        rows = ring.latest(ring.capacity)
        other = rows[rows[:, INDEX["mode"]] < 4]
        assert np.all(np.isnan(other[:, cols]))
    assert seen_plain > 200
    assert seen_teleop > 100
    dev.close()
