"""Fixed geometry of the workspace: the soil grid, the zones, the sensor sector and the action ranges.

Coordinates: the excavator's swing axis is the origin, ``y`` points forward (away from the machine),
``x`` to the right, ``z`` up from the hard floor (``z = 0``). Polar coordinates ``(r, phi)`` measure the
distance from the swing axis and the swing angle from the ``+y`` axis, positive to the right.
The soil grid is a Cartesian height map with row 0 at the far edge (like the image) and an even number
of columns placed symmetrically about ``x = 0`` so that the left-right mirror is an exact column flip.
"""

from __future__ import annotations

import math

import numpy as np

CELL = 0.15  # m, side of a soil cell
N_ROWS = 50  # forward extent: y in [Y_MIN, Y_MAX]
N_COLS = 64  # lateral extent: x in [-X_MAX, X_MAX]; must stay even (mirror symmetry)
Y_MAX = 8.5
Y_MIN = Y_MAX - N_ROWS * CELL  # 1.0 m
X_MAX = N_COLS * CELL / 2  # 4.8 m

R_RETENTION = 3.5  # soil closer than this to the swing axis must be retained
R_TARGET = 8.0  # outer radius of the target area
SWING_MAX_DEG = 30.0  # half-angle of the target area and of the swing range

SENSOR_R_MIN = 1.5  # m, the machine itself hides what is closer
SENSOR_R_MAX = 8.5
SENSOR_HALF_ANGLE_DEG = 34.0
HEIGHT_RANGE = 2.0  # m of soil height mapped onto pixel values 1..255

# Action mapping (each action component in [-1, 1] maps linearly onto these ranges).
REACH_MIN = R_RETENTION + 0.5
REACH_MAX = R_TARGET
SAG_MIN = 0.05  # m, penetration depth (sagitta of the arc) for a3 = -1
SAG_MAX = 0.6  # m, for a3 = +1


def cell_centres() -> tuple[np.ndarray, np.ndarray]:
    """``(X, Y)`` arrays of shape ``(N_ROWS, N_COLS)`` with the cell-centre coordinates in metres."""
    x = (np.arange(N_COLS) - (N_COLS - 1) / 2) * CELL
    y = Y_MAX - (np.arange(N_ROWS) + 0.5) * CELL
    return np.meshgrid(x, y)


def polar(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radius (m) and swing angle (degrees, positive to the right) of points."""
    return np.hypot(x, y), np.degrees(np.arctan2(x, y))


def target_mask(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    r, phi = polar(x, y)
    return (r >= R_RETENTION) & (r <= R_TARGET) & (np.abs(phi) <= SWING_MAX_DEG)


def retention_mask(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    r, phi = polar(x, y)
    return (r < R_RETENTION) & (r >= SENSOR_R_MIN) & (np.abs(phi) <= SENSOR_HALF_ANGLE_DEG)


def sensor_mask(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    r, phi = polar(x, y)
    return (r >= SENSOR_R_MIN) & (r <= SENSOR_R_MAX) & (np.abs(phi) <= SENSOR_HALF_ANGLE_DEG)


def action_to_arc(action: np.ndarray) -> tuple[float, float, float]:
    """Map a clipped action in ``[-1, 1]^3`` to ``(swing angle rad, start reach m, penetration depth m)``."""
    a1, a2, a3 = (float(v) for v in action)
    phi = math.radians(a1 * SWING_MAX_DEG)
    reach = REACH_MIN + (a2 + 1.0) / 2.0 * (REACH_MAX - REACH_MIN)
    sag = SAG_MIN + (a3 + 1.0) / 2.0 * (SAG_MAX - SAG_MIN)
    return phi, reach, sag


def arc_to_action(phi: float, reach: float, sag: float) -> np.ndarray:
    """Inverse of :func:`action_to_arc` (values outside the ranges give actions outside [-1, 1])."""
    a1 = math.degrees(phi) / SWING_MAX_DEG
    a2 = 2.0 * (reach - REACH_MIN) / (REACH_MAX - REACH_MIN) - 1.0
    a3 = 2.0 * (sag - SAG_MIN) / (SAG_MAX - SAG_MIN) - 1.0
    return np.array([a1, a2, a3], dtype=np.float32)


def interpolation_matrix(n_out: int, src_coords: np.ndarray, out_coords: np.ndarray) -> np.ndarray:
    """Linear interpolation weights ``M`` (n_out x n_src) with ``M @ f(src) ~= f(out)`` (edges clamped)."""
    n_src = len(src_coords)
    step = src_coords[1] - src_coords[0]
    pos = np.clip((out_coords - src_coords[0]) / step, 0.0, n_src - 1.0)
    lo = np.minimum(np.floor(pos).astype(int), n_src - 2)
    frac = pos - lo
    mat = np.zeros((n_out, n_src))
    mat[np.arange(n_out), lo] = 1.0 - frac
    mat[np.arange(n_out), lo + 1] += frac
    return mat
