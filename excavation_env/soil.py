"""Soil model: settling to the angle of repose and random initial landscapes (plain numpy).

The soil is a height map ``h >= 0`` (m above the hard floor) on the grid of :mod:`excavation_env.geometry`.
"""

from __future__ import annotations

import numpy as np

from excavation_env import geometry as geo
from excavation_env.config import ExcavationConfig


def max_step(angle_of_repose_deg: float) -> float:
    """Largest stable height difference (m) between two neighbouring cells."""
    return float(np.tan(np.radians(angle_of_repose_deg)) * geo.CELL)


# Over-relaxation factor of the pairwise update: 1 makes each pair exactly stable, 1.5 moves half as much
# again, which reaches a stable state in ~6 instead of ~40 sweeps after a 0.4 m cut (the stable state
# differs by ~2 mm on average). Below 2, a donor never gives more than its own height.
OVER_RELAXATION = 1.5


def settle(
    heights: np.ndarray,
    limit: float,
    sweeps: int,
    rows: tuple[int, int] | None = None,
    cols: tuple[int, int] | None = None,
) -> None:
    """Let slopes steeper than the angle of repose slump, in place, by ``sweeps`` relaxation sweeps.

    A sweep relaxes the even and the odd column pairs, then the even and the odd row pairs. The pairs of
    one half-sweep are disjoint, so each is updated by an exact transfer (what leaves one cell enters
    the other: volume is conserved) and the update is vectorized. The higher cell of a pair gives
    ``OVER_RELAXATION / 2`` times the excess of the difference over ``limit``, never more than it has,
    so no height goes below the hard floor. Pair parity is taken from global indices (and the column
    count is even), which keeps the scheme exactly mirror-symmetric left-right. ``rows``/``cols``
    restrict the sweeps to a window (the neighbourhood of the last cut); no soil crosses its border.

    :param heights: height map, modified in place.
    :param limit: largest stable height difference between neighbours (:func:`max_step`).
    :param sweeps: number of sweeps.
    :param rows: ``(start, stop)`` row window, default all rows.
    :param cols: ``(start, stop)`` column window, default all columns.
    """
    r0, r1 = rows if rows is not None else (0, heights.shape[0])
    c0, c1 = cols if cols is not None else (0, heights.shape[1])
    win = np.ascontiguousarray(heights[r0:r1, c0:c1])  # contiguous copy: faster strided views below
    n_rows, n_cols = win.shape
    pairs = []
    for parity in (0, 1):
        start = (parity - c0) % 2
        n_pairs = (n_cols - start) // 2
        if n_pairs > 0:
            stop = start + 2 * n_pairs
            pairs.append((win[:, start:stop:2], win[:, start + 1 : stop : 2]))
    for parity in (0, 1):
        start = (parity - r0) % 2
        n_pairs = (n_rows - start) // 2
        if n_pairs > 0:
            stop = start + 2 * n_pairs
            pairs.append((win[start:stop:2, :], win[start + 1 : stop : 2, :]))
    buffers = [(np.empty(a.shape), np.empty(a.shape)) for a, _ in pairs]
    gain = 0.5 * OVER_RELAXATION
    for _ in range(sweeps):
        moved = False
        for (a, b), (diff, flux) in zip(pairs, buffers, strict=True):
            np.subtract(a, b, out=diff)
            np.minimum(diff, limit, out=flux)
            np.maximum(flux, -limit, out=flux)
            np.subtract(diff, flux, out=flux)  # signed excess over the stable difference
            flux *= gain
            a -= flux
            b += flux
            moved = moved or bool(flux.any())
        if not moved:  # stable: further sweeps would change nothing
            break
    heights[r0:r1, c0:c1] = win


def settle_until_stable(heights: np.ndarray, limit: float, tol: float = 1e-4, max_sweeps: int = 2000) -> int:
    """Sweep the whole grid until no neighbour difference exceeds ``limit + tol``; returns the sweep count."""
    for done in range(0, max_sweeps, 10):
        if max_excess(heights, limit) <= tol:
            return done
        settle(heights, limit, 10)
    return max_sweeps


def max_excess(heights: np.ndarray, limit: float) -> float:
    """Largest amount by which a neighbour height difference exceeds ``limit`` (0 when stable)."""
    dx = np.abs(np.diff(heights, axis=1)).max(initial=0.0)
    dy = np.abs(np.diff(heights, axis=0)).max(initial=0.0)
    return float(max(dx, dy) - limit) if max(dx, dy) > limit else 0.0


def _smooth_noise(rng: np.random.Generator, x: np.ndarray, y: np.ndarray, n_waves: int = 4) -> np.ndarray:
    """Low-frequency noise in [-1, 1]: a sum of random plane waves with 2-6 m wavelength."""
    out = np.zeros_like(x)
    for _ in range(n_waves):
        angle = rng.uniform(0, np.pi)
        wavelength = rng.uniform(2.0, 6.0)
        phase = rng.uniform(0, 2 * np.pi)
        out += np.cos(2 * np.pi * (x * np.cos(angle) + y * np.sin(angle)) / wavelength + phase)
    return out / n_waves


def _target_taper(x: np.ndarray, y: np.ndarray, width: float = 0.6) -> np.ndarray:
    """1 well inside the target area, falling linearly to 0 at its border over ``width`` metres."""
    r, phi = geo.polar(x, y)
    lateral = (geo.SWING_MAX_DEG - np.abs(phi)) * np.radians(1.0) * r  # arc distance to the side border
    inside = np.minimum.reduce([r - geo.R_RETENTION, geo.R_TARGET - r, lateral])
    return np.clip(inside / width, 0.0, 1.0)


def _trench_mask(rng: np.random.Generator, x: np.ndarray, y: np.ndarray, width: float) -> np.ndarray:
    """1 on the blocks, 0 in two radial trenches ``width`` wide (arc distance, 1.8 m on the order levels)
    along swing angles drawn from U(-14, -6) and U(6, 14) deg, with a 0.3 m linear taper at the walls.
    They split the target area into three blocks; the middle one narrows towards the machine and may
    vanish near the retention zone."""
    left = rng.uniform(-14.0, -6.0)
    right = rng.uniform(6.0, 14.0)
    r, phi = geo.polar(x, y)
    mask = np.ones_like(x)
    for angle in (left, right):
        lateral = np.abs(np.radians(phi - angle)) * r  # arc distance to the trench's centre line
        mask = np.minimum(mask, np.clip((lateral - width / 2) / 0.3, 0.0, 1.0))
    return mask


def random_landscape(rng: np.random.Generator, config: ExcavationConfig, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A random settled landscape: a pile of ``config.soil_volume`` m^3 in the target area plus a layer of
    ``config.retention_height`` m in the retention zone, settled to the angle of repose."""
    shape = config.pile_shape
    if shape == "mixed":
        shape = "mounds" if rng.random() < 0.5 else "layer"
    if shape == "mounds":
        field = np.zeros_like(x)
        for _ in range(int(rng.integers(1, 4))):
            rc = rng.uniform(4.8, 6.8)
            pc = np.radians(rng.uniform(-18.0, 18.0))
            cx, cy = rc * np.sin(pc), rc * np.cos(pc)
            a, b = rng.uniform(1.6, 2.6), rng.uniform(2.0, 3.5)  # radial and lateral semi-axes
            u = (x - cx) * np.sin(pc) + (y - cy) * np.cos(pc)
            v = (x - cx) * np.cos(pc) - (y - cy) * np.sin(pc)
            rho = np.sqrt((u / a) ** 2 + (v / b) ** 2)
            field += rng.uniform(0.6, 1.0) * np.clip(2.0 * (1.0 - rho), 0.0, 1.0)  # flat-topped heap
        field *= 1.0 + 0.15 * _smooth_noise(rng, x, y)
    elif shape == "layer":
        field = 1.0 + 0.3 * _smooth_noise(rng, x, y)
    else:  # "trenches" (ExcavationOrder-v0, #12): the uneven layer cut into blocks by radial trenches
        layer = 1.0 + 0.3 * _smooth_noise(rng, x, y)  # drawn first: the order of ExcavationOrder-v0's draws
        field = layer * _trench_mask(rng, x, y, config.trench_width)
    field = np.clip(field, 0.0, None) * _target_taper(x, y, config.pile_margin)
    heights = field * (config.soil_volume / (field.sum() * geo.CELL**2))
    limit = max_step(config.angle_of_repose)
    settle_until_stable(heights, limit)
    if config.retention_height > 0:
        heights[geo.retention_mask(x, y)] += config.retention_height
        settle_until_stable(heights, limit)
    return heights
