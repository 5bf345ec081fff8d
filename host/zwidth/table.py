"""The thesis' stability table (sec. 6.4) beside the simulator's limits.

Every simulator row is :func:`hapticbox.host.zwidth.limits.limits` of one
configuration: the default rigid plant (``sim.plant`` defaults: no chain or
transducer compliance, transducer noise 0.02 V, seed 0), the ``firm``
operator case (the calibrated hand; every excitation of the case, the worst
deciding), 2 s per cell, safety torque limit 2.5 N·m, criterion of
:mod:`hapticbox.host.zwidth.criterion`. b_max sweeps b alone (k = I = 0),
I_max sweeps I alone, k_max sweeps k alone. Two estimator settings:

* **thesis**: ``kf_ca_thesis`` (Q = diag(0.1²), R = diag(0.01, 0.1, 1), n = 20),
  K_p = −0.2 for force feedback;
* **ours**: :data:`BEST` (the estimator and settings that rendered the
  widest range on this plant), the same K_p.

Each without the passivity controller, and with it (max damping 2 N·m·s/rad)
observing the motor port and the transducer port
(:mod:`hapticbox.target.control.passivity`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from hapticbox.common.params import Scalar
from hapticbox.host.zwidth import limits, sweep

THESIS_KP = -0.2
THESIS_ESTIMATOR: tuple[str, Mapping[str, Scalar]] = ("kf_ca_thesis", {})
#: our best estimator on this plant (see BENCHMARKS.md, "Stability (Z-width)")
BEST: tuple[str, Mapping[str, Scalar]] = ("kf_ca_thesis", {"q": 0.01})

#: the passivity controller's rows: off, then each port
PC_VARIANTS: tuple[str | None, ...] = (None, "motor", "transducer")

THESIS_ROWS = {
    "impedance": "oscillation from b ≈ 1.5, I ≈ 0.0045; no stiffness limit found (6.4.1)",
    "impedance-ff": "K_p = −0.2: stable up to b = 2, I = 0.005 (6.4.2)",
    "admittance": "spring works; damping and inertia unstable (6.4.3)",
}


@dataclass(frozen=True)
class Row:
    mode: str
    label: str
    config: sweep.Config
    limits: limits.Limits


def configurations(
    seconds: float = 2.0, case: str = "firm", rate: float | None = None
) -> list[tuple[str, sweep.Config]]:
    out = []
    for label, (est, settings) in (("thesis", THESIS_ESTIMATOR), ("ours", BEST)):
        for mode in ("impedance", "impedance-ff", "admittance"):
            for pc in PC_VARIANTS:
                cfg = sweep.Config(
                    mode=mode,
                    estimator=est,
                    settings=dict(settings),
                    kp_force=THESIS_KP if mode == "impedance-ff" else None,
                    passivity=pc is not None,
                    passivity_port=pc or "motor",
                    case=case,
                    seconds=seconds,
                    rate=rate,
                )
                out.append((label, cfg))
    # issue 15's best in every case (BENCHMARKS.md "Every operator case"): force feedback,
    # kf_ca_thesis q = 0.03, the motor-port PC with passivity.energy_bound = 30 mJ
    # (deploy/params/issue15-ff-energy-bound.toml)
    out.append(
        (
            "issue 15 (PC E_b = 30 mJ)",
            sweep.Config(
                mode="impedance-ff",
                estimator="kf_ca_thesis",
                settings={"q": 0.03},
                kp_force=THESIS_KP,
                passivity=True,
                passivity_port="motor",
                case=case,
                seconds=seconds,
                rate=rate,
                overrides={"passivity.energy_bound": 0.03},
            ),
        )
    )
    return out


def compute(
    seconds: float = 2.0,
    case: str = "firm",
    progress: Callable[[str], None] | None = None,
    rate: float | None = None,
) -> list[Row]:
    rows = []
    for label, cfg in configurations(seconds, case, rate):
        if progress is not None:
            progress(f"{label}: {cfg.describe()}")
        rows.append(Row(cfg.mode, label, cfg, limits.limits(cfg)))
    return rows


def _fmt(v: float, top: float, digits: int) -> str:
    return f"≥ {top:.{digits}f}" if math.isinf(v) else f"{v:.{digits}f}"


def render(rows: list[Row]) -> str:
    """The table as markdown."""
    lines = [
        "| mode | thesis (sec. 6.4) | estimator | passivity "
        "| b_max [N·m·s/rad] | I_max [N·m·s²/rad] | k_max [N·m/rad] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c = r.config
        est = c.estimator + (
            "(" + ", ".join(f"{k}={v}" for k, v in c.settings.items()) + ")" if c.settings else ""
        )
        mode = c.mode + (f" K_p={c.kp_force:g}" if c.kp_force is not None else "")
        L = r.limits
        pc = c.passivity_port if c.passivity else "off"
        lines.append(
            f"| {mode} | {THESIS_ROWS[c.mode]} | {r.label}: {est} | {pc} | "
            f"{_fmt(L.b_max, L.b_top, 2)} | {_fmt(L.I_max, L.I_top, 5)} | {_fmt(L.k_max, L.k_top, 0)} |"
        )
    return "\n".join(lines)


SETTINGS_TEXT = (
    "Simulator: default rigid plant (no chain/transducer compliance, transducer noise 0.02 V rms, seed 0), "
    "operator case 'firm' (calibrated hand J_h=4e-4 kg·m², B_g=0.04 N·m·s/rad, K_g=0.5 N·m/rad), every "
    "excitation of the case (the worst decides: hbox zwidth --help lists them), 2 s per cell and "
    "excitation, 1 kHz, safety torque limit 2.5 N·m, velocity "
    "limit 30 rad/s; b_max with k = I = 0 on b = 0:0.05:8, I_max with b = k = 0 on I = 0:0.00025:0.03, "
    "k_max with b = I = 0 on k = 0..500; limit = last value before the first unstable cell; "
    "admittance PD K_p = 20 N·m/rad, K_d = 0.2 N·m·s/rad; passivity max damping 2 N·m·s/rad."
)


# --- every operator case side by side (``hbox stability --operator all``) -------------------------

#: the cases of ``--operator all``, in column order
ALL_CASES = ("firm", "light", "released")


@dataclass(frozen=True)
class MultiRow:
    """One configuration's limits in every case of :data:`ALL_CASES`."""

    mode: str
    label: str
    config: sweep.Config  # its ``case`` is the first case's
    limits: Mapping[str, limits.Limits]


def _is_thesis(r: MultiRow) -> bool:
    c = r.config
    return r.label == "thesis" and c.mode == "impedance" and not c.passivity


def ratio(L: limits.Limits, ref: limits.Limits) -> float:
    """The weakest direction of ``L`` against ``ref``: min(b/b_ref, I/I_ref, k/k_ref).

    A limit at the grid's top (inf) counts as the top; a reference of 0 makes that
    direction inf (nothing to lose against), unless ``L``'s is 0 too (ratio 1).
    """

    def one(v: float, r: float, top: float) -> float:
        v = top if math.isinf(v) else v
        r = top if math.isinf(r) else r
        if r == 0.0:
            return 1.0 if v == 0.0 else math.inf
        return v / r

    return min(
        one(L.b_max, ref.b_max, L.b_top), one(L.I_max, ref.I_max, L.I_top), one(L.k_max, ref.k_max, L.k_top)
    )


def compute_all(
    seconds: float = 2.0,
    case_names: tuple[str, ...] = ALL_CASES,
    progress: Callable[[str], None] | None = None,
    rate: float | None = None,
) -> list[MultiRow]:
    """The table's configurations, each measured in every case of ``case_names``."""
    per_case = {c: configurations(seconds, c, rate) for c in case_names}
    rows = []
    for i, (label, cfg) in enumerate(per_case[case_names[0]]):
        lims = {}
        for c in case_names:
            cfg_c = per_case[c][i][1]
            if progress is not None:
                progress(f"{label}: {cfg_c.describe()}")
            lims[c] = limits.limits(cfg_c)
        rows.append(MultiRow(cfg.mode, label, cfg, lims))
    return rows


def weakest(rows: list[MultiRow]) -> list[tuple[str, dict[str, float]]]:
    """Per row: its weakest case, and per case the ratio of its weakest direction (min over b, I, k)
    to the thesis configuration's (open-loop impedance, kf_ca_thesis, no passivity) limits in the
    **firm** case (the thesis' experiment). The weakest case has the smallest ratio."""
    ref_row = next((r for r in rows if _is_thesis(r)), None)
    out = []
    for r in rows:
        ref = ref_row.limits["firm"] if ref_row is not None and "firm" in ref_row.limits else None
        ratios = {c: ratio(L, ref) if ref is not None else math.nan for c, L in r.limits.items()}
        worst = min(ratios, key=lambda c: ratios[c]) if ref is not None else ""
        out.append((worst, ratios))
    return out


def render_all(rows: list[MultiRow]) -> str:
    """Every case side by side, as markdown: b_max / I_max / k_max per case, the weakest case marked
    (``◀``) and named, with each case's ratio to the thesis configuration in the same case."""
    case_names = list(rows[0].limits) if rows else list(ALL_CASES)
    head = " | ".join(f"{c}: b_max / I_max / k_max" for c in case_names)
    lines = [
        f"| mode | estimator | passivity | {head} | weakest case | × thesis, same case (min of b, I, k) |",
        "|---|---|---|" + "---|" * len(case_names) + "---|---|",
    ]
    ref_row = next((r for r in rows if _is_thesis(r)), None)
    for r, (worst, _) in zip(rows, weakest(rows), strict=True):
        c = r.config
        est = c.estimator + (
            "(" + ", ".join(f"{k}={v}" for k, v in c.settings.items()) + ")" if c.settings else ""
        )
        mode = c.mode + (f" K_p={c.kp_force:g}" if c.kp_force is not None else "")
        pc = c.passivity_port if c.passivity else "off"
        cells = []
        same = []
        for name in case_names:
            L = r.limits[name]
            mark = " ◀" if name == worst else ""
            b, I, k = _fmt(L.b_max, L.b_top, 2), _fmt(L.I_max, L.I_top, 5), _fmt(L.k_max, L.k_top, 0)
            cells.append(f"{b} / {I} / {k}{mark}")
            if ref_row is not None:
                same.append(f"{name} {ratio(L, ref_row.limits[name]):.2f}×")
        lines.append(
            f"| {mode} | {r.label}: {est} | {pc} | " + " | ".join(cells) + f" | {worst} | {', '.join(same)} |"
        )
    return "\n".join(lines)


WEAKEST_TEXT = (
    "◀ marks each configuration's weakest case: the case whose weakest direction (min over b_max, I_max, "
    "k_max) is the smallest fraction of the thesis configuration's (open-loop impedance, kf_ca_thesis, no "
    "passivity) in the firm case, the thesis' own experiment. The last column is the ratio of the weakest "
    "direction to the thesis configuration's in the same case (the issue's 2× goal is ≥ 2 in every case)."
)
