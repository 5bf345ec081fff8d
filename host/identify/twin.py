"""The identified plant as a simulator twin: a ``[sim.plant]`` fragment, its replay, the report.

**Fragment.** TOML with a ``[sim.plant]`` table of the identified fields, to be merged onto a
base set (:func:`twin_set`; ``ParameterSet.from_toml`` of the fragment alone merges it onto
the defaults). What is not identifiable keeps the base set's value:

- J = J_r + J_s + J_k: ``knob_inertia`` = J_k (transducer); with a compliant mode
  ``rotor_inertia``·N² = J_r = (J_r/J)·J and ``sprocket_inertia`` = J − J_r − J_k; without one
  the rotor/sprocket split of the base set is kept (a rigid plant cannot tell them apart);
- Coulomb: the mean of the two directions, split between ``motor_friction`` and
  ``chain_friction`` in the base set's proportion (rigid: equivalent); ``stiction_ratio`` =
  breakaway / Coulomb (clipped to the simulator's [1, 5]);
- ``viscous_friction`` = b, ``current_lag`` = τ_i;
- K_τ = K_a·N·K_av: ``amp_gain`` = K_τ/(K_a·N) with the base set's torque constant and gear
  ratio (K_a alone also sets the back-EMF, which these plays do not reach);
- with a mode, ``chain_compliance = true``, ``chain_stiffness`` = k, ``chain_damping`` = c.

**Replay.** The twin plays the same excitation; the measured and predicted encoder velocities
(both through the same zero-phase low-pass) are compared over the steady periods: the
normalised RMS error e = ‖ω_meas − ω_twin‖ / ‖ω_meas‖.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from hapticbox.common.errors import IdentificationError
from hapticbox.common.params import ParameterSet, dumps_toml
from hapticbox.host.identify.driver import FloatArray, Record, SimPlayer
from hapticbox.host.identify.fit import Estimate, Identified, _d1

MAX_STICTION = 5.0


def plant_fields(ident: Identified, base: ParameterSet) -> dict[str, Any]:
    """The identified ``sim.plant`` fields (see the module). Refuses a fit without absolute units."""
    if (
        ident.inertia is None
        or ident.torque_per_volt is None
        or ident.coulomb is None
        or ident.viscous is None
    ):
        raise IdentificationError(
            "no absolute values (no held play with a transducer, no assumed torque per volt): "
            "a simulator twin needs J, K_τ, b and f_c"
        )
    p = base.sim.plant
    N = p.gear_ratio
    J = ident.inertia.value
    jk = ident.knob_inertia.value if ident.knob_inertia is not None else p.knob_inertia
    out: dict[str, Any] = {}
    if (
        ident.mode is not None
        and ident.mode.stiffness is not None
        and ident.mode.damping_coefficient is not None
    ):
        jr = ident.mode.rotor_fraction.value * J
        js = J - jr - jk
        out["chain_compliance"] = True
        out["chain_stiffness"] = ident.mode.stiffness.value
        out["chain_damping"] = ident.mode.damping_coefficient.value
    else:
        base_r = p.rotor_inertia * N * N
        share = base_r / (base_r + p.sprocket_inertia)
        jr = share * (J - jk)
        js = J - jk - jr
        out["chain_compliance"] = False
    if js <= 0.0 or jr <= 0.0 or jk <= 0.0:
        raise IdentificationError(
            f"the identified inertias do not split: J = {J:.3g}, J_k = {jk:.3g}, J_r = {jr:.3g} kg·m²"
        )
    out["rotor_inertia"] = jr / (N * N)
    out["sprocket_inertia"] = js
    out["knob_inertia"] = jk
    fc = max(ident.coulomb.value, 0.0)
    base_fc = p.motor_friction + p.chain_friction
    m_share = p.motor_friction / base_fc if base_fc > 0.0 else 0.5
    out["motor_friction"] = fc * m_share
    out["chain_friction"] = fc * (1.0 - m_share)
    brk = [b.value for b in (ident.breakaway_pos, ident.breakaway_neg) if b is not None]
    ratio = (sum(brk) / len(brk)) / fc if brk and fc > 0.0 else 1.0
    out["stiction_ratio"] = min(max(ratio, 1.0), MAX_STICTION)
    out["viscous_friction"] = max(ident.viscous.value, 0.0)
    out["amp_gain"] = ident.torque_per_volt.value / (p.torque_constant * N)
    out["current_lag"] = max(ident.lag.value, 0.0)
    return out


def fragment(ident: Identified, base: ParameterSet) -> str:
    """The parameter-set fragment (TOML text) a simulator accepts."""
    head = "# hbox identify: the identified plant (merge onto a set; the rest keeps its values)\n"
    return head + "[sim.plant]\n" + dumps_toml(plant_fields(ident, base))


def twin_set(fragment_text: str, base: ParameterSet) -> ParameterSet:
    """``base`` with the fragment's fields merged in, validated like any set."""
    try:
        data = tomllib.loads(fragment_text)
    except tomllib.TOMLDecodeError as e:
        raise IdentificationError(f"fragment: not valid TOML: {e}") from None
    plant = data.get("sim", {}).get("plant", {})
    if not isinstance(plant, dict) or set(data) - {"sim"} or set(data.get("sim", {})) - {"plant"}:
        raise IdentificationError("fragment: expected only a [sim.plant] table")
    return base.with_values({f"sim.plant.{k}": v for k, v in plant.items()})


def replay(twin: ParameterSet, measured: Record) -> Record:
    """The twin's record of the same excitation (same rate, transducer and declared K_τ)."""
    player = SimPlayer(
        twin.sim,
        rate=1.0 / measured.period,
        transducer=measured.transducer is not None,
        declared_torque_per_volt=measured.torque_per_volt_declared,
    )
    return player.play(measured.excitation)


def _velocity(rec: Record, cutoff: float = 60.0) -> FloatArray:
    from scipy import signal

    sos = signal.butter(4, cutoff, fs=1.0 / rec.period, output="sos")
    return _d1(signal.sosfiltfilt(sos, rec.theta), rec.period)


def response_error(measured: Record, predicted: Record) -> float:
    """Normalised RMS error of the encoder velocity over the steady periods (see the module)."""
    t0, t1 = measured.excitation.steady()
    sel = (measured.t >= t0) & (measured.t < t1)
    wm = _velocity(measured)[sel]
    wp = _velocity(predicted)[sel]
    return float(np.linalg.norm(wm - wp) / np.linalg.norm(wm))


def _fmt(e: Estimate | None, scale: float = 1.0) -> str:
    if e is None:
        return "not identifiable"
    ci = "" if not math.isfinite(e.se) else f" ± {e.ci95 * scale:.3g}"
    return f"{e.value * scale:.5g}{ci}"


def report(
    ident: Identified,
    *,
    fragment_text: str,
    error: float | None = None,
    truth: dict[str, float] | None = None,
    png: str | None = None,
    context: str = "",
    stability_md: str = "",
) -> str:
    """The report as markdown: estimates with 95 % intervals, residuals, notes, the fragment."""
    rows: list[tuple[str, str, Estimate | None, float, str]] = [
        ("J (whole inertia at the knob)", "kg·m²", ident.inertia, 1.0, "J"),
        ("J_k (knob, in front of the transducer)", "kg·m²", ident.knob_inertia, 1.0, "J_k"),
        ("K_τ (torque per reference volt)", "N·m/V", ident.torque_per_volt, 1.0, "K"),
        ("b (viscous)", "N·m·s/rad", ident.viscous, 1.0, "b"),
        ("f_c+ (Coulomb, towards +θ)", "N·m", ident.coulomb_pos, 1.0, "f_c"),
        ("f_c− (Coulomb, towards −θ)", "N·m", ident.coulomb_neg, 1.0, "f_c"),
        ("breakaway +", "N·m", ident.breakaway_pos, 1.0, "breakaway"),
        ("breakaway −", "N·m", ident.breakaway_neg, 1.0, "breakaway"),
        ("τ_i (current-loop lag, frequency response)", "ms", ident.lag, 1e3, "lag"),
        ("τ_i (time-domain fit, cross-check)", "ms", ident.lag_time_domain, 1e3, "lag"),
    ]
    if ident.mode is not None:
        rows += [
            ("f_n (first compliant mode)", "Hz", ident.mode.frequency, 1.0, "f_n"),
            ("ζ (its damping ratio)", "1", ident.mode.damping, 1.0, "zeta"),
            ("k (chain stiffness)", "N·m/rad", ident.mode.stiffness, 1.0, "k"),
        ]
    lines = ["# hbox identify: report", ""]
    if context:
        lines += [context, ""]
    lines += [
        f"Absolute units: **{ident.absolute}** (held: measured through the transducer while the knob "
        "was held; assumed: from a declared torque per volt; none: ratios only).",
        "",
        "| quantity | unit | estimate ± 95 % | " + ("simulator's truth |" if truth else ""),
        "|---|---|---|" + ("---|" if truth else ""),
    ]
    for name, unit, est, scale, key in rows:
        tv = ""
        if truth is not None:
            v = truth.get(key)
            tv = f" {v * scale:.5g} |" if v is not None else " |"
        lines.append(f"| {name} | {unit} | {_fmt(est, scale)} |{tv}")
    lines += ["", "Ratios (always identifiable from the free play):", ""]
    for k, e in ident.ratios.items():
        lines.append(f"- {k} = {_fmt(e)} {e.unit}")
    lines += ["", "Fit residuals:", ""]
    for k, v in ident.residuals.items():
        lines.append(f"- {k}: {v:.4g}")
    if error is not None:
        lines.append(f"- twin replay, normalised RMS velocity error over the steady periods: {error:.4f}")
    lines += [
        "",
        "Method: least squares; standard errors σ̂²(XᵀX)⁻¹ from the residuals (samples decimated to the "
        "filter's bandwidth), derived values by the delta method, lag and mode by nonlinear least "
        "squares on the frequency response (covariance from the Jacobian); ±1.96 σ.",
        "",
        "Notes:",
        "",
    ]
    lines += [f"- {n}" for n in ident.notes]
    if truth is not None and "f_n" in truth:
        lines.append(
            "- the breakaway 'truth' is the rigid plant's (Coulomb × stiction_ratio): a compliant "
            "plant sticks per body, the rotor breaks away first and frees the rest below it"
        )
    if stability_md:
        lines += [
            "",
            "Predicted `hbox stability` limits of the twin (thesis estimator kf_ca_thesis, K_p = −0.2, "
            "no passivity controller; criterion and grids as `hbox stability`):",
            "",
            stability_md,
        ]
    if png:
        lines += ["", f"![measured vs twin]({png})"]
    lines += ["", "Fragment:", "", "```toml", fragment_text.rstrip(), "```", ""]
    return "\n".join(lines)


def figure(measured: Record, predicted: Record, path: str | Path) -> None:
    """PNG: measured and twin-predicted response side by side (velocity over one steady period;
    encoder frequency response at the excited lines)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from hapticbox.host.identify.fit import _frf

    t0, _ = measured.excitation.steady()
    sel = (measured.t >= t0) & (measured.t < t0 + measured.excitation.period)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.plot(measured.t[sel], _velocity(measured)[sel], label="measured")
    a.plot(predicted.t[sel], _velocity(predicted)[sel], "--", label="twin")
    a.set_xlabel("t [s]")
    a.set_ylabel("encoder velocity [rad/s]")
    a.set_title("free knob, one steady period")
    a.legend()
    fm, fp = _frf(measured), _frf(predicted)
    scale = 1.0 / measured.period
    b.loglog(fm.f, np.abs(fm.enc) * scale, "o", ms=3, label="measured")
    b.loglog(fp.f, np.abs(fp.enc) * scale, "-", label="twin")
    b.set_xlabel("f [Hz]")
    b.set_ylabel("|ω/u| [rad/s per V]")
    b.set_title("frequency response at the multisine lines")
    b.legend()
    fig.tight_layout()
    fig.savefig(str(path), dpi=100)
    plt.close(fig)
