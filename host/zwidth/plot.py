"""The stable/unstable map of a sweep, as a PNG (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from hapticbox.host.zwidth.grid import UNITS, Grid
from hapticbox.host.zwidth.sweep import Result
from hapticbox.host.zwidth.theory import Overlay


def stability_map(
    result: Result, grid: Grid, path: str | Path, title: str = "", overlay: Overlay | None = None
) -> Path:
    """Draw stable (green) and unstable (red) cells over the swept axes, in units; ``overlay``'s
    theory lines (:func:`hapticbox.host.zwidth.theory.overlay`) on top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    sw = grid.swept
    stable = result.stable.astype(float)
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    cmap = ListedColormap(["#d62728", "#2ca02c"])
    if len(sw) == 2:
        x, y = np.array(sw[0].values), np.array(sw[1].values)
        z = stable.reshape(len(y), len(x))
        ax.pcolormesh(x, y, z, cmap=cmap, vmin=0, vmax=1, shading="nearest")
        ax.set_xlabel(f"{sw[0].name} [{UNITS[sw[0].name]}]")
        ax.set_ylabel(f"{sw[1].name} [{UNITS[sw[1].name]}]")
    else:
        x = np.array(sw[0].values) if sw else np.array([0.0])
        ax.pcolormesh(
            x, np.array([0.0, 1.0]), np.vstack([stable, stable]), cmap=cmap, vmin=0, vmax=1, shading="nearest"
        )
        ax.set_yticks([])
        ax.set_xlabel(f"{sw[0].name} [{UNITS[sw[0].name]}]" if sw else "single cell")
    fixed = ", ".join(f"{a.name} = {a.values[0]:g} {UNITS[a.name]}" for a in grid.axes if not a.swept)
    ax.set_title((title or result.config.describe()) + (f"\n{fixed}" if fixed else ""), fontsize=9)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Patch | Line2D] = [
        Patch(color="#2ca02c", label="stable"),
        Patch(color="#d62728", label="unstable"),
    ]
    if overlay is not None:
        styles = ["#1f1f1f", "#1f77b4"]
        for i, (label, xs, ys) in enumerate(overlay.lines):
            color = styles[i % 2]
            dash: Literal["--", "-"] = "--" if i % 2 == 0 else "-"
            if ys:
                ax.plot(xs, ys, color=color, linestyle=dash, linewidth=1.6)
            elif np.isfinite(xs[0]):
                ax.axvline(xs[0], color=color, linestyle=dash, linewidth=1.6)
            shown = f" ({xs[0]:.4g})" if not ys else ""
            handles.append(Line2D([], [], color=color, linestyle=dash, label=label + shown))
        if overlay.notes:
            fig.text(0.01, 0.01, "; ".join(overlay.notes), fontsize=6)
    ax.legend(handles=handles, loc="upper right", fontsize=7)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
