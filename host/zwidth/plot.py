"""The stable/unstable map of a sweep, as a PNG (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hapticbox.host.zwidth.grid import UNITS, Grid
from hapticbox.host.zwidth.sweep import Result


def stability_map(result: Result, grid: Grid, path: str | Path, title: str = "") -> Path:
    """Draw stable (green) and unstable (red) cells over the swept axes, in units."""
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
    from matplotlib.patches import Patch

    ax.legend(
        handles=[Patch(color="#2ca02c", label="stable"), Patch(color="#d62728", label="unstable")],
        loc="upper right",
        fontsize=8,
    )
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
