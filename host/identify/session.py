"""One identification from start to end: design the plays from the set's limits, play them on a
:class:`~.driver.Player`, fit, build the twin and replay it. ``hbox identify`` and the tests use
:func:`identify_sim`; a running target's :class:`~.remote.TargetPlayer` goes through
:func:`identify_played`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hapticbox.common.params import ParameterSet
from hapticbox.host.identify import fit, signals, twin
from hapticbox.host.identify.driver import Player, Progress, Record, SimPlayer
from hapticbox.target.device.plant import PlantModel


@dataclass(frozen=True, slots=True)
class Outcome:
    """Everything one identification produced."""

    identified: fit.Identified
    free: Record
    held: Record | None
    fragment: str
    twin: ParameterSet
    replay: Record
    error: float  # twin replay's normalised RMS velocity error


def plays(
    pset: ParameterSet, *, inertia_min: float = signals.DEFAULT_INERTIA_MIN, **design: Any
) -> tuple[signals.Excitation, signals.Excitation]:
    """The free and held plays within the set's ``safety.torque_limit`` and ``velocity_limit``;
    ``design``: further arguments of :func:`.signals.design` (``periods``, ``kicks``, ...)."""
    kw: dict[str, Any] = {
        "torque_limit": pset.safety.torque_limit,
        "velocity_limit": pset.safety.velocity_limit,
        "rate": pset.loop.rate,
        "inertia_min": inertia_min,
        **design,
    }
    return signals.design(**kw), signals.design(held=True, **kw)


def run(
    player: Player,
    pset: ParameterSet,
    *,
    held: bool = True,
    held_first: bool = False,
    assume_torque_per_volt: float | None = None,
    progress: Progress | None = None,
    design: dict[str, Any] | None = None,
    assume_declared: bool = False,
) -> tuple[fit.Identified, Record, Record | None]:
    """Play and fit (no twin): the part a real device needs. Without a held play,
    ``assume_torque_per_volt`` (or, with ``assume_declared``, the free record's declared one)
    gives absolute values (marked as assumed). ``held_first``:
    the held play before the free one (a hand that holds the knob first, then lets go)."""
    free_x, held_x = plays(pset, **(design or {}))
    say = progress or (lambda _m: None)
    free: Record | None = None
    rec_h: Record | None = None

    def play_free() -> Record:
        say(f"identify: free play, {free_x.duration:.1f} s (nobody touches the knob)")
        return player.play(free_x, progress)

    def play_held() -> Record:
        say(f"identify: held play, {held_x.duration:.1f} s (the knob held)")
        return player.play(held_x, progress)

    if held and held_first:
        rec_h = play_held()
    free = play_free()
    if held and not held_first:
        rec_h = play_held()
    settle = getattr(player, "settle", None)  # a figure the later play gave (TargetPlayer)
    if settle is not None:
        free = settle(free)
        rec_h = settle(rec_h) if rec_h is not None else None
    say("identify: fitting")
    if not held and assume_declared and assume_torque_per_volt is None:
        assume_torque_per_volt = free.torque_per_volt_declared  # what the record declares
    return (
        fit.identify(free, rec_h, assume_torque_per_volt=None if held else assume_torque_per_volt),
        free,
        rec_h,
    )


def identify_sim(
    pset: ParameterSet,
    *,
    transducer: bool = True,
    held: bool = True,
    progress: Progress | None = None,
    design: dict[str, Any] | None = None,
) -> Outcome:
    """Identify the simulated plant of ``pset`` in-process and replay its twin. Without a
    transducer (or a held play) the twin's absolute values assume the declared torque per volt."""
    player = SimPlayer(pset.sim, rate=pset.loop.rate, transducer=transducer)
    ident, free, rec_h = run(
        player,
        pset,
        held=held and transducer,
        assume_torque_per_volt=player.k_declared,
        progress=progress,
        design=design,
    )
    return _with_twin(ident, free, rec_h, pset, progress)


def identify_played(
    player: Player,
    pset: ParameterSet,
    *,
    held: bool = True,
    held_first: bool = False,
    assume_torque_per_volt: float | None = None,
    design: dict[str, Any] | None = None,
    progress: Progress | None = None,
) -> Outcome:
    """Identify through any :class:`Player` (a running target's :class:`~.remote.TargetPlayer`)
    with the plays designed from ``pset`` (its limits and rate), and replay the twin
    (offline, on the simulator) against the free record. Without a held play the absolute
    values assume the torque per volt the record declares (unless one is given)."""
    ident, free, rec_h = run(
        player,
        pset,
        held=held,
        held_first=held_first,
        assume_torque_per_volt=assume_torque_per_volt,
        progress=progress,
        design=design,
        assume_declared=True,
    )
    return _with_twin(ident, free, rec_h, pset, progress)


def _with_twin(
    ident: fit.Identified, free: Record, rec_h: Record | None, pset: ParameterSet, progress: Progress | None
) -> Outcome:
    """The outcome of a fit: the twin's fragment and set, and its replay against the free record."""
    frag = twin.fragment(ident, pset)
    tw = twin.twin_set(frag, pset)
    if progress:
        progress("identify: replaying the twin")
    rep = twin.replay(tw, free)
    return Outcome(ident, free, rec_h, frag, tw, rep, twin.response_error(free, rep))


def truth(pset: ParameterSet) -> dict[str, float]:
    """The simulator's own figures for the report and the tests (never read by the fit).

    ``breakaway`` is (motor + chain friction) × stiction_ratio: the rigid plant's. A
    chain-compliant plant sticks per body and breaks away below it (the rotor first)."""
    m = PlantModel(pset.sim)
    p = pset.sim.plant
    J = sum(m.J)
    fc = p.motor_friction + p.chain_friction
    out = {
        "J": J,
        "J_k": p.knob_inertia,
        "K": m.torque_per_volt(),
        "b": p.viscous_friction,
        "f_c": fc,
        "breakaway": fc * p.stiction_ratio,
        "lag": p.current_lag,
    }
    if p.chain_compliance:
        jr = p.rotor_inertia * p.gear_ratio**2
        js = J - jr
        m_eff = jr * js / J
        out["f_n"] = math.sqrt(p.chain_stiffness / m_eff) / (2.0 * math.pi)
        out["zeta"] = p.chain_damping / (2.0 * math.sqrt(p.chain_stiffness * m_eff))
        out["k"] = p.chain_stiffness
    return out
