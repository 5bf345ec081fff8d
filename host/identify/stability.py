"""Predicted ``hbox stability`` limits for an identified plant: the Z-width sweeps
(:mod:`hapticbox.host.zwidth.limits`) run on the twin's ``[sim.plant]`` fields.

Same criterion, grids and operator cases as ``hbox stability``; the thesis' estimator
(``kf_ca_thesis``) and K_p = −0.2 for force feedback, no passivity controller. The limits are
those of the *twin*: as good as the identification and the simulator's model of the rest
(hand, estimator, loop), which is what the sweep already assumes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from hapticbox.host.zwidth import limits, sweep, table

MODES = ("impedance", "impedance-ff")


@dataclass(frozen=True, slots=True)
class Predicted:
    mode: str
    case: str
    limits: limits.Limits


def predict(
    plant: Mapping[str, float | bool],
    *,
    case: str = "firm",
    workers: int | None = 1,
    progress: Callable[[str], None] | None = None,
) -> list[Predicted]:
    """b_max, I_max, k_max per mode for a plant given as ``sim.plant`` fields."""
    overrides = {f"sim.plant.{k}": v for k, v in plant.items()}
    est, settings = table.THESIS_ESTIMATOR
    out = []
    for mode in MODES:
        cfg = sweep.Config(
            mode=mode,
            estimator=est,
            settings=dict(settings),
            kp_force=table.THESIS_KP if mode == "impedance-ff" else None,
            case=case,
            overrides=overrides,
        )
        if progress is not None:
            progress(f"identify: stability sweep, {cfg.describe()}")
        out.append(Predicted(mode, case, limits.limits(cfg, workers=workers)))
    return out


def markdown(rows: list[Predicted]) -> str:
    """A table for the report (≥ marks the grid's top: no instability found up to there)."""

    def fmt(v: float, top: float) -> str:
        return f"≥ {top:g}" if v == float("inf") else f"{v:g}"

    lines = [
        "| mode | operator | b_max [N·m·s/rad] | I_max [kg·m²] | k_max [N·m/rad] |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        L = r.limits
        cells = (fmt(L.b_max, L.b_top), fmt(L.I_max, L.I_top), fmt(L.k_max, L.k_top))
        lines.append(f"| {r.mode} | {r.case} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
