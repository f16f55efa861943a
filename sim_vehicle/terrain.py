"""Rough lunar-analogue terrain maps, generated deterministically from documented parameters.

A map is a sum of ``num_waves`` plane waves with random directions, wavelengths around
``1 / frequency_per_m`` and random phases (seeded), scaled so that the height's standard deviation
is ``amplitude_m``. That gives isotropic, smooth bumps whose size (amplitude) and spacing
(frequency) are the two knobs the paper varies between its maps. The surface is sampled on a
regular grid for Bullet's heightfield; the same grid answers height queries, so spawning, plots
and off-map checks see the surface the physics sees.

| map        | amplitude (std) | frequency   | RMS slope | seed |
|------------|-----------------|-------------|-----------|------|
| 1 (train)  | 0.045 m         | 0.35 /m     | ~5.6 deg  | 1    |
| 2 (flatter)| 0.020 m         | 0.20 /m     | ~1.4 deg  | 2    |
| 3 (bumpier)| 0.070 m         | 0.50 /m     | ~12 deg   | 3    |
| random:S   | U[0.020, 0.070] | U[0.20, 0.50] | between | S    |
| flat       | 0               | -           | 0         | -    |
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class TerrainParams:
    name: str
    amplitude_m: float
    frequency_per_m: float
    seed: int
    num_waves: int = 24
    half_extent_m: float = 21.0
    cell_m: float = 0.1

    def __post_init__(self) -> None:
        if not (self.amplitude_m >= 0 and math.isfinite(self.amplitude_m)):
            raise ValueError(f"amplitude_m must be >= 0, got {self.amplitude_m}")
        if self.amplitude_m > 0 and not self.frequency_per_m > 0:
            raise ValueError(f"frequency_per_m must be > 0, got {self.frequency_per_m}")
        if self.num_waves < 1:
            raise ValueError(f"num_waves must be >= 1, got {self.num_waves}")
        if not self.half_extent_m >= 14.0:
            raise ValueError(
                f"half_extent_m must be >= 14 (test cases reach 12 m), got {self.half_extent_m}"
            )
        if not 0.02 <= self.cell_m <= 0.5:
            raise ValueError(f"cell_m must be in [0.02, 0.5], got {self.cell_m}")

    @property
    def rms_slope(self) -> float:
        """Root-mean-square gradient magnitude: sigma * 2 pi f (waves are isotropic)."""
        return self.amplitude_m * 2.0 * math.pi * self.frequency_per_m


MAPS: dict[str, TerrainParams] = {
    "1": TerrainParams("1", amplitude_m=0.045, frequency_per_m=0.35, seed=1),
    "2": TerrainParams("2", amplitude_m=0.020, frequency_per_m=0.20, seed=2),
    "3": TerrainParams("3", amplitude_m=0.070, frequency_per_m=0.50, seed=3),
    "flat": TerrainParams("flat", amplitude_m=0.0, frequency_per_m=0.0, seed=0),
}
_RANDOM = re.compile(r"random:(\d+)")


def map_params(name: str | int) -> TerrainParams:
    """Parameters for map ``1``, ``2``, ``3``, ``flat`` or ``random:SEED`` (an unseen map whose
    roughness lies between Map 2 and Map 3)."""
    key = str(name).strip()
    if key in MAPS:
        return MAPS[key]
    match = _RANDOM.fullmatch(key)
    if match:
        seed = int(match.group(1))
        rng = np.random.default_rng([7919, seed])
        lo, hi = MAPS["2"], MAPS["3"]
        return TerrainParams(
            key,
            amplitude_m=float(rng.uniform(lo.amplitude_m, hi.amplitude_m)),
            frequency_per_m=float(rng.uniform(lo.frequency_per_m, hi.frequency_per_m)),
            seed=1000 + seed,
        )
    raise ValueError(f"unknown map {name!r}; use 1, 2, 3, flat or random:SEED")


class Terrain:
    """A height grid over [-half_extent, half_extent]^2, centred on the map origin."""

    def __init__(self, params: TerrainParams) -> None:
        self.params = params
        n = round(2 * params.half_extent_m / params.cell_m) + 1
        self.num_points = n
        self.axis_m = np.linspace(-params.half_extent_m, params.half_extent_m, n)
        self.heights_m = _generate(params, self.axis_m)  # [iy, ix]

    @property
    def name(self) -> str:
        return self.params.name

    @property
    def half_extent_m(self) -> float:
        return self.params.half_extent_m

    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        limit = self.params.half_extent_m - margin_m
        return abs(x_m) <= limit and abs(y_m) <= limit

    def height(self, x_m: float, y_m: float) -> float:
        """Surface height at (x, y), interpolated on Bullet's triangles; ValueError off the map."""
        tx, ty, (z00, z10, z01, z11) = self._cell(x_m, y_m)
        if tx + ty <= 1.0:
            return float(z00 + (z10 - z00) * tx + (z01 - z00) * ty)
        return float(z11 + (z01 - z11) * (1.0 - tx) + (z10 - z11) * (1.0 - ty))

    def slope(self, x_m: float, y_m: float) -> float:
        """The ground's slope at (x, y): its rise per metre of run up the steepest way across
        Bullet's triangle there. A wheel of friction mu climbs a slope of at most mu."""
        tx, ty, (z00, z10, z01, z11) = self._cell(x_m, y_m)
        rise_x, rise_y = (z10 - z00, z01 - z00) if tx + ty <= 1.0 else (z11 - z01, z11 - z10)
        return math.hypot(rise_x, rise_y) / self.params.cell_m

    def scan(
        self, centre_xy_m: Sequence[float], points_xy_m: Iterable[Sequence[float]]
    ) -> list[float]:
        """The ground at each point minus the ground at the centre (m): an exact ground scan.
        A point beyond the map's edge reads the height at the nearest point of the edge."""
        h = self.params.half_extent_m

        def at(x_m: float, y_m: float) -> float:
            return self.height(min(max(x_m, -h), h), min(max(y_m, -h), h))

        base = at(centre_xy_m[0], centre_xy_m[1])
        return [at(x_m, y_m) - base for x_m, y_m in points_xy_m]

    def _cell(self, x_m: float, y_m: float) -> tuple[float, float, tuple[float, ...]]:
        """(x, y) in its grid cell, as fractions of the cell, and the cell's corner heights
        (z00, z10, z01, z11). Bullet splits each cell along one diagonal (tx + ty = 1); a plane
        per triangle matches its surface. ValueError off the map."""
        if not self.contains(x_m, y_m):
            raise ValueError(f"({x_m:.2f}, {y_m:.2f}) m is off map {self.name!r}")
        cell = self.params.cell_m
        h = self.params.half_extent_m
        fx = min((x_m + h) / cell, self.num_points - 1.000001)
        fy = min((y_m + h) / cell, self.num_points - 1.000001)
        ix, iy = int(fx), int(fy)
        z = self.heights_m
        corners = (
            float(z[iy, ix]),
            float(z[iy, ix + 1]),
            float(z[iy + 1, ix]),
            float(z[iy + 1, ix + 1]),
        )
        return fx - ix, fy - iy, corners


@cache
def load_terrain(name: str | int) -> Terrain:
    """The terrain for a map name, generated once per process."""
    return Terrain(map_params(name))


def _generate(params: TerrainParams, axis_m: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    n = axis_m.size
    if params.amplitude_m == 0.0:
        return np.zeros((n, n))
    rng = np.random.default_rng(params.seed)
    k = params.num_waves
    angles = rng.uniform(0.0, 2.0 * math.pi, k)
    freqs = params.frequency_per_m * rng.uniform(0.6, 1.4, k)
    phases = rng.uniform(0.0, 2.0 * math.pi, k)
    xx, yy = np.meshgrid(axis_m, axis_m)  # [iy, ix]
    z = np.zeros((n, n))
    for a, f, ph in zip(angles, freqs, phases, strict=True):
        z += np.sin(2.0 * math.pi * f * (math.cos(a) * xx + math.sin(a) * yy) + ph)
    z *= params.amplitude_m / z.std()
    origin: float = z[n // 2, n // 2]
    return z - origin  # the origin (the start) at height 0
