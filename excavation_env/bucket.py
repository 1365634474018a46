"""Bucket model: one scoop along an arc trajectory through the soil height map (plain numpy).

The planned trajectory lies in the vertical plane at swing angle ``phi``. The bucket enters the soil at
reach ``reach`` at the level ``z0`` of the soil surface there and is pulled towards the machine along a
circular arc of chord ``stroke_length`` and sagitta ``sag`` (the penetration depth), ending at ``z0``
again. The predefined controller tracks it as far as the soil allows: the cutting edge cannot go more than
``cut_depth`` below the local surface (hardness) nor below the hard floor, so its actual level along the
stroke is ``max(arc, surface - cut_depth, 0)``. The edge is straight and ``bucket_width`` wide; it takes
all soil above its level, in the order it meets it, until the bucket holds ``capacity``; then it lifts
and dumps the load outside the workspace. The controller stops the stroke where the cutting edge would
enter the retention zone (``r < R_RETENTION``), so soil there is never dug; what the stroke would have
taken there is reported as ``prevented``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from excavation_env import geometry as geo


@dataclass(frozen=True)
class ScoopResult:
    """Outcome of one scoop.

    :param excavated: soil volume removed from the grid and dumped (m^3).
    :param prevented: soil volume the planned stroke would have dug in the retention zone had the
        controller not stopped it there (m^3, at most the capacity left at that point).
    :param reach: start reach of the stroke (m).
    :param stop: reach where the bucket left the soil: full, end of the arc, or the retention border (m).
    :param phi: swing angle (rad).
    :param rows: row window touched by the cut ``(start, stop)``.
    :param cols: column window touched by the cut ``(start, stop)``.
    :param entry_level: soil level ``z0`` (m) where the bucket entered, the top of the planned arc (0 when
        the stroke met no soil); the renderer's side profile draws the arc from it.
    :param sag: penetration depth (sagitta of the planned arc, m).
    """

    excavated: float
    prevented: float
    reach: float
    stop: float
    phi: float
    rows: tuple[int, int]
    cols: tuple[int, int]
    entry_level: float = 0.0
    sag: float = 0.0


def arc_sag(s: np.ndarray, stroke_length: float, sag: float) -> np.ndarray:
    """Depth below the entry level of a circular arc with the given chord and sagitta, at distance
    ``s`` along the chord (0 outside ``[0, stroke_length]``)."""
    half = stroke_length / 2.0
    radius = (half**2 + sag**2) / (2.0 * sag)
    offset = np.clip(s - half, -half, half)
    return np.sqrt(np.maximum(radius**2 - offset**2, 0.0)) - (radius - sag)


def strip_window(phi: float, reach: float, end: float, half_width: float) -> tuple[tuple[int, int], tuple[int, int]]:
    """Row/column index window containing the rectangle swept by the cutting edge."""
    ux, uy = math.sin(phi), math.cos(phi)  # along the stroke
    nx, ny = math.cos(phi), -math.sin(phi)  # across the bucket
    xs = [p * ux + q * nx for p in (end, reach) for q in (-half_width, half_width)]
    ys = [p * uy + q * ny for p in (end, reach) for q in (-half_width, half_width)]
    # Column bounds measured from the centre line (x = 0 is a cell border) so that the mirrored action
    # gets exactly the mirrored window.
    c0 = geo.N_COLS // 2 + math.floor(min(xs) / geo.CELL) - 1
    c1 = geo.N_COLS // 2 + math.ceil(max(xs) / geo.CELL) + 1
    r0 = math.floor((geo.Y_MAX - max(ys)) / geo.CELL) - 1
    r1 = math.ceil((geo.Y_MAX - min(ys)) / geo.CELL) + 1
    clamp_r = (max(r0, 0), min(max(r1, 0), geo.N_ROWS))
    clamp_c = (max(c0, 0), min(max(c1, 0), geo.N_COLS))
    return clamp_r, clamp_c


def scoop(
    heights: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    phi: float,
    reach: float,
    sag: float,
    *,
    capacity: float,
    width: float,
    stroke_length: float,
    cut_depth: float,
) -> ScoopResult:
    """Dig one scoop in place on ``heights`` (see the module docstring for the model).

    :param heights: soil height map (m), modified in place.
    :param x: cell-centre x coordinates (m), same shape.
    :param y: cell-centre y coordinates (m), same shape.
    :param phi: swing angle (rad, positive to the right).
    :param reach: start reach (m).
    :param sag: penetration depth = sagitta of the arc (m).
    :param capacity: bucket capacity (m^3).
    :param width: bucket width (m).
    :param stroke_length: chord of the arc (m).
    :param cut_depth: deepest cut below the local surface the soil hardness allows (m).
    :return: the :class:`ScoopResult`.
    """
    half_width = width / 2.0
    end = reach - stroke_length
    rows, cols = strip_window(phi, reach, end, half_width)
    empty = ScoopResult(0.0, 0.0, reach, reach, phi, rows, cols, 0.0, sag)
    if rows[0] >= rows[1] or cols[0] >= cols[1]:
        return empty
    win = heights[rows[0] : rows[1], cols[0] : cols[1]]
    wx = x[rows[0] : rows[1], cols[0] : cols[1]]
    wy = y[rows[0] : rows[1], cols[0] : cols[1]]
    along = wx * math.sin(phi) + wy * math.cos(phi)
    across = wx * math.cos(phi) - wy * math.sin(phi)
    inside = (np.abs(across) <= half_width) & (along <= reach) & (along > end)
    if not inside.any():
        return empty
    n_bins = math.ceil(stroke_length / geo.CELL)
    dist = reach - along[inside]  # distance travelled along the stroke when the edge reaches the cell
    bins = np.minimum((dist / geo.CELL).astype(np.intp), n_bins - 1)
    h = win[inside]
    # The edge is rigid across its width: its level in a bin follows the bin's mean surface.
    counts = np.bincount(bins, minlength=n_bins)
    mean_surface = np.bincount(bins, h, minlength=n_bins) / np.maximum(counts, 1)
    first = int(np.argmax(counts > 0))
    z0 = mean_surface[first]
    s = (np.arange(n_bins) + 0.5) * geo.CELL
    level = np.maximum.reduce([z0 - arc_sag(s, stroke_length, sag), mean_surface - cut_depth, np.zeros(n_bins)])
    cut = np.maximum(h - level[bins], 0.0)
    allowed = along[inside] >= geo.R_RETENTION  # the controller stops the edge at the retention border
    blocked_volume = float(cut[~allowed].sum()) * geo.CELL**2
    cut = np.where(allowed, cut, 0.0)
    per_bin = np.bincount(bins, cut, minlength=n_bins) * geo.CELL**2
    total = np.cumsum(per_bin)
    if total[-1] > capacity:
        full_at = int(np.searchsorted(total, capacity))
        before = total[full_at - 1] if full_at > 0 else 0.0
        scale = np.zeros(n_bins)
        scale[:full_at] = 1.0
        scale[full_at] = (capacity - before) / per_bin[full_at]
        cut = cut * scale[bins]
        stop = reach - (full_at + 1) * geo.CELL
        prevented = 0.0
    else:
        stop = max(end, geo.R_RETENTION)
        prevented = min(blocked_volume, capacity - float(total[-1]))
    win[inside] = h - cut
    excavated = float(cut.sum()) * geo.CELL**2
    return ScoopResult(excavated, max(prevented, 0.0), reach, max(stop, end), phi, rows, cols, float(z0), sag)
