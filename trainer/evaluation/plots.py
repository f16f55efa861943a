"""Pictures people look at: paths over a shaded height map (the paper's Figs. 3, 5 and 6)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import LightSource
from matplotlib.patches import Rectangle

from sim_vehicle.terrain import Terrain

Path2 = Sequence[Sequence[float]]


def draw_terrain(ax: Axes, terrain: Terrain, extent_m: float = 14.0) -> None:
    """Hill-shaded heights within +-extent_m, with a colour bar in centimetres."""
    h = terrain.half_extent_m
    lo = round((h - extent_m) / terrain.params.cell_m)
    hi = terrain.num_points - lo
    z = terrain.heights_m[lo:hi, lo:hi]
    shade = LightSource(azdeg=315, altdeg=35).hillshade(z, vert_exag=40, dx=1, dy=1)
    ax.imshow(shade, cmap="gray", origin="lower", extent=(-extent_m, extent_m) * 2, alpha=0.6)
    im = ax.imshow(
        z * 100, cmap="terrain", origin="lower", extent=(-extent_m, extent_m) * 2, alpha=0.45
    )
    plt.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="height (cm)")


def draw_mission(
    ax: Axes, waypoints: Sequence[Sequence[float]], perimeter_half_m: float, box_m: float = 0.5
) -> None:
    """The training perimeter (black) and waypoints: green intermediate, red final squares."""
    p = perimeter_half_m
    ax.add_patch(Rectangle((-p, -p), 2 * p, 2 * p, fill=False, ec="black", lw=1.5))
    for i, (x, y) in enumerate(waypoints):
        color = "red" if i == len(waypoints) - 1 else "green"
        ax.add_patch(
            Rectangle((x - box_m, y - box_m), 2 * box_m, 2 * box_m, color=color, alpha=0.8)
        )
    ax.plot([0], [0], "k^", ms=7)


def plot_paths(
    path_png: Path,
    terrain: Terrain,
    paths: Sequence[Path2],
    waypoints: Sequence[Sequence[float]],
    perimeter_half_m: float,
    title: str,
    extent_m: float = 14.0,
) -> Path:
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    draw_terrain(ax, terrain, extent_m)
    draw_mission(ax, waypoints, perimeter_half_m)
    for path in paths:
        xy = np.asarray(path)
        ax.plot(xy[:, 0], xy[:, 1], lw=1.0, color="tab:blue", alpha=0.7)
    ax.set(xlabel="x east (m)", ylabel="y north (m)", title=title, aspect="equal")
    fig.tight_layout()
    path_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path_png, dpi=110)
    plt.close(fig)
    return path_png
