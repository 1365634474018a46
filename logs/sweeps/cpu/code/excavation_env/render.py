"""Numpy-only drawing of ``Excavation-v0`` frames (no plotting library, so it is fast enough for videos).

The frame is a top view of the workspace (far side at the top, the machine at the bottom centre):
hill-shaded soil heights (pale = bare floor, darker brown = higher soil), black outside the sensor's
sector, the retention zone tinted blue, the target area outlined in white, the last bucket stroke in red
(the part dug) and orange (the rest of the planned arc), and on the right two bars: the last bucket fill
(green) and the task progress (blue, with a white tick at the 90 % success level).
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from excavation_env import geometry as geo

if TYPE_CHECKING:
    from excavation_env.excavation import ExcavationEnv

SCALE = 6  # frame pixels per soil cell
PANEL = 36  # width of the bar panel (pixels)
FLOOR = np.array([222, 214, 196], dtype=np.float64)
SOIL_LOW = np.array([196, 160, 96], dtype=np.float64)
SOIL_HIGH = np.array([92, 56, 28], dtype=np.float64)


@lru_cache(maxsize=1)
def _layout() -> dict[str, np.ndarray]:
    """Pixel geometry of the frame (computed once)."""
    height, width = geo.N_ROWS * SCALE, geo.N_COLS * SCALE
    u = (np.arange(height) + 0.5) / SCALE - 0.5
    v = (np.arange(width) + 0.5) / SCALE - 0.5
    rows = geo.interpolation_matrix(height, np.arange(geo.N_ROWS, dtype=float), u)
    cols = geo.interpolation_matrix(width, np.arange(geo.N_COLS, dtype=float), v).T.copy()
    px = -geo.X_MAX + (np.arange(width) + 0.5) * (2 * geo.X_MAX / width)
    py = geo.Y_MAX - (np.arange(height) + 0.5) * ((geo.Y_MAX - geo.Y_MIN) / height)
    x, y = np.meshgrid(px, py)
    target = geo.target_mask(x, y)
    border = np.zeros_like(target)
    border[1:-1, 1:-1] = target[1:-1, 1:-1] & ~(target[:-2, 1:-1] & target[2:, 1:-1] & target[1:-1, :-2] & target[1:-1, 2:])
    return {
        "rows": rows,
        "cols": cols,
        "x": x,
        "y": y,
        "sensor": geo.sensor_mask(x, y),
        "retention": geo.retention_mask(x, y),
        "border": border,
    }


def draw_frame(env: ExcavationEnv) -> np.ndarray:
    """An ``(300, 420, 3)`` uint8 picture of the current state of ``env``."""
    lay = _layout()
    heights = lay["rows"] @ np.asarray(env.heights) @ lay["cols"]
    level = np.clip(heights / 1.6, 0.0, 1.0)[..., None]
    colour = np.where(level > 0.01 / 1.6, SOIL_LOW + (SOIL_HIGH - SOIL_LOW) * level, FLOOR)
    # Hill shading from the upper left makes ridges and pockets visible.
    gy, gx = np.gradient(heights, geo.CELL / SCALE)
    shade = np.clip(1.0 + 0.35 * (gx * -0.7 + gy * 0.7) / np.sqrt(1.0 + gx**2 + gy**2), 0.6, 1.3)
    colour = colour * shade[..., None]
    retention = lay["retention"]
    colour[retention] = 0.55 * colour[retention] + 0.45 * np.array([70.0, 120.0, 220.0])
    colour[~lay["sensor"]] = 0.0
    colour[lay["border"]] = 255.0
    last = env.last_scoop
    if last is not None:
        along = lay["x"] * np.sin(last.phi) + lay["y"] * np.cos(last.phi)
        across = lay["x"] * np.cos(last.phi) - lay["y"] * np.sin(last.phi)
        half = env.config.bucket_width / 2
        pixel = geo.CELL / SCALE
        end = last.reach - env.config.stroke_length
        edge = np.abs(np.abs(across) - half) <= pixel
        lateral = np.abs(across) <= half + pixel
        planned = (edge & (along >= end) & (along <= last.reach)) | (
            lateral & ((np.abs(along - end) <= pixel) | (np.abs(along - last.reach) <= pixel))
        )
        dug = (edge & (along >= last.stop) & (along <= last.reach)) | (
            lateral & ((np.abs(along - last.stop) <= 1.5 * pixel) | (np.abs(along - last.reach) <= 1.5 * pixel))
        )
        colour[planned] = (255.0, 160.0, 0.0)
        colour[dug] = (230.0, 20.0, 20.0)
    frame = np.zeros((colour.shape[0], colour.shape[1] + PANEL, 3), dtype=np.uint8)
    frame[:, : colour.shape[1]] = np.clip(colour, 0, 255).astype(np.uint8)
    info = env._last_info
    _bar(frame, colour.shape[1] + 4, float(info.get("bucket_fill", 0.0)), (60, 190, 60), tick=env.config.min_fill)
    _bar(frame, colour.shape[1] + 20, float(info.get("task_progress", 0.0)), (60, 110, 230), tick=0.9)
    return frame


def _bar(frame: np.ndarray, left: int, value: float, rgb: tuple[int, int, int], tick: float) -> None:
    top, bottom = 8, frame.shape[0] - 8
    span = bottom - top
    frame[top:bottom, left : left + 12] = 60
    filled = round(np.clip(value, 0.0, 1.0) * span)
    if filled > 0:
        frame[bottom - filled : bottom, left : left + 12] = rgb
    mark = bottom - round(tick * span)
    frame[mark - 1 : mark + 1, left - 2 : left + 14] = 255
