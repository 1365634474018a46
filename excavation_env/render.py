"""Numpy-only drawing of ``Excavation-v0`` frames (no plotting library, so it is fast enough for videos).

The frame is a top view of the workspace (far side at the top, the machine below the bottom centre,
marked MACHINE): soil heights shaded from pale (low) to dark brown (high) on the scale of the SOIL
column at the right (metres; the hill shading from the upper left lightens slopes that face it and darkens
the others), the bare floor pale grey, black outside the sensor's sector, the retention zone in blue,
the target area outlined in white, the last bucket stroke in red (the part dug) and orange (the rest of
the planned arc). On the right, two bars: the last bucket fill (green; the tick MIN is ``min_fill``:
a scoop that fills less ends the episode) and the task progress (blue; the tick GOAL is the 90 % that
counts as success). Below, a status line (step, last reward, progress), a legend of the colours, and a
side view of the soil along the last stroke with the planned arc in it (#13): distance from the swing
axis along the stroke in metres on the x axis (the machine is to the left of it), height in metres on
the y axis, and the edge of the retention zone as the labelled blue line (#26).
"""

from __future__ import annotations

from functools import cache, lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from excavation_env import geometry as geo

if TYPE_CHECKING:
    from excavation_env.excavation import ExcavationEnv

SCALE = 6  # frame pixels per soil cell
PANEL = 164  # width of the panel of bars and the height scale (pixels)
PROFILE = 88  # height of the side view along the last stroke, its title and x-axis labels (pixels)
FOOTER = 44 + PROFILE  # status line, legend and side view below the map (pixels)
PROFILE_R = (2.5, 8.5)  # distances from the swing axis (m) that the side view spans, machine on the left
PROFILE_Z = 2.0  # height (m) at the top of the side view
FLOOR = np.array([222, 214, 196], dtype=np.float64)
SOIL_LOW = np.array([238, 204, 128], dtype=np.float64)
SOIL_HIGH = np.array([96, 52, 20], dtype=np.float64)
# The retention zone keeps 30 % of the soil colour under 70 % of this blue: with less blue, pale soil
# mixed with it read grey (#13).
RETENTION_BLUE = np.array([40, 110, 235], dtype=np.float32)
RETENTION_MIX = 0.7
SOIL_SCALE_M = 1.6  # soil height (m) drawn darkest; higher soil is drawn as dark
FILL_RGB = (60, 190, 60)
PROGRESS_RGB = (60, 110, 230)
DUG_RGB = (230, 20, 20)
PLANNED_RGB = (255, 160, 0)

# A 3 x 5 bitmap font for the labels, drawn at 2x. Built in so that rendering needs numpy only (no PIL
# or pygame font, which would add a dependency and cost milliseconds per frame). Only the characters the
# frame uses; anything else is drawn as a blank.
_GLYPHS = {
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
    "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001010010010",
    "8": "111101111101111", "9": "111101111001111", ".": "000000000000010", "%": "101001010100101",
    "/": "001001010100100", "-": "000000111000000", ":": "000010000010000", "A": "010101111101101",
    "B": "110101110101110", "C": "011100100100011", "D": "110101101101110", "E": "111100110100111",
    "F": "111100110100100", "G": "011100101101011", "I": "111010010010111", "L": "100100100100111",
    "N": "110101101101101", "O": "010101101101010", "P": "110101110100100", "R": "110101110101101",
    "S": "011100010001110", "T": "111010010010010", "U": "101101101101111", "W": "101101111111101",
    "K": "101101110101101", "M": "101111111101101", "H": "101101111101101", "Y": "101101010010010",
    "V": "101101101101010", ",": "000000000010100", "(": "010100100100010", ")": "010001001001010",
    "<": "001010100010001", ">": "100010001010100", "X": "101101010101101", "Z": "111001010100111",
    "Q": "010101101110011", "J": "001001001101010", "+": "000010111010000",
}  # fmt: skip
TEXT_SCALE = 2
CHAR_ADVANCE = 4 * TEXT_SCALE  # 3 columns + 1 of spacing


def _axis_weights(n_out: int, n_src: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices and weights of a separable linear interpolation from ``n_src`` cells to ``n_out`` pixels."""
    pos = np.clip((np.arange(n_out) + 0.5) / SCALE - 0.5, 0.0, n_src - 1.0)
    lo = np.minimum(np.floor(pos).astype(int), n_src - 2)
    frac = (pos - lo).astype(np.float32)
    return lo, lo + 1, frac


@lru_cache(maxsize=1)
def _layout() -> dict[str, Any]:
    """Pixel geometry of the frame (computed once)."""
    height, width = geo.N_ROWS * SCALE, geo.N_COLS * SCALE
    px = -geo.X_MAX + (np.arange(width) + 0.5) * (2 * geo.X_MAX / width)
    py = geo.Y_MAX - (np.arange(height) + 0.5) * ((geo.Y_MAX - geo.Y_MIN) / height)
    x, y = np.meshgrid(px, py)
    target = geo.target_mask(x, y)
    border = np.zeros_like(target)
    border[1:-1, 1:-1] = target[1:-1, 1:-1] & ~(target[:-2, 1:-1] & target[2:, 1:-1] & target[1:-1, :-2] & target[1:-1, 2:])
    # Colour table: index 0 is bare floor, 1..255 soil from low (pale) to high (dark).
    ramp = np.linspace(0.0, 1.0, 255)[:, None]
    palette = np.vstack([FLOOR, SOIL_LOW + (SOIL_HIGH - SOIL_LOW) * ramp]).astype(np.float32)
    return {
        "rows": _axis_weights(height, geo.N_ROWS),
        "cols": _axis_weights(width, geo.N_COLS),
        "x": x,
        "y": y,
        # Flat pixel indices: indexing with them is several times faster than with boolean masks.
        "outside": np.flatnonzero(~geo.sensor_mask(x, y)),
        "retention": np.flatnonzero(geo.retention_mask(x, y)),
        "border": np.flatnonzero(border),
        "palette": palette,
    }


def _upsample(heights: np.ndarray, lay: dict[str, Any]) -> np.ndarray:
    r0, r1, fr = lay["rows"]
    c0, c1, fc = lay["cols"]
    h = heights.astype(np.float32)
    rows = h[r0] * (1.0 - fr)[:, None] + h[r1] * fr[:, None]
    return rows[:, c0] * (1.0 - fc) + rows[:, c1] * fc


@cache
def _glyph(char: str) -> np.ndarray:
    bits = _GLYPHS.get(char, "0" * 15)
    mask = np.array([c == "1" for c in bits]).reshape(5, 3)
    return np.kron(mask, np.ones((TEXT_SCALE, TEXT_SCALE), dtype=bool))


def draw_text(frame: np.ndarray, text: str, left: int, top: int, rgb: tuple[int, int, int] = (255, 255, 255)) -> int:
    """Draw ``text`` (upper case; see ``_GLYPHS``) into ``frame`` in place; returns the x after it."""
    for char in text.upper():
        glyph = _glyph(char)
        h, w = glyph.shape
        window = frame[top : top + h, left : left + w]
        window[glyph[: window.shape[0], : window.shape[1]]] = rgb
        left += CHAR_ADVANCE
    return left


def draw_frame(env: ExcavationEnv) -> np.ndarray:
    """An ``(432, 548, 3)`` uint8 picture of the current state of ``env``: the map, the bar panel on its
    right, and the status line, legend and side view below."""
    lay = _layout()
    heights = _upsample(np.asarray(env.heights), lay)
    index = np.clip(heights * (254.0 / SOIL_SCALE_M), 0.0, 254.0).astype(np.intp) + 1
    index[heights < 0.01] = 0
    colour = lay["palette"][index]
    # Hill shading from the upper left makes ridges and pockets visible.
    gy, gx = np.gradient(heights, np.float32(geo.CELL / SCALE))
    shade = np.clip(1.0 + 0.35 * (gy - gx) * 0.7 / np.sqrt(1.0 + gx * gx + gy * gy), 0.6, 1.3)
    colour *= shade[..., None]
    flat = colour.reshape(-1, 3)
    retention = lay["retention"]
    flat[retention] = (1.0 - RETENTION_MIX) * flat[retention] + RETENTION_MIX * RETENTION_BLUE
    flat[lay["outside"]] = 0.0
    flat[lay["border"]] = 255.0
    last = env.last_scoop
    if last is not None:
        along = lay["x"] * np.sin(last.phi) + lay["y"] * np.cos(last.phi)
        across = np.abs(lay["x"] * np.cos(last.phi) - lay["y"] * np.sin(last.phi))
        half = env.config.bucket_width / 2
        pixel = geo.CELL / SCALE
        end = last.reach - env.config.stroke_length
        edge = np.abs(across - half) <= pixel
        lateral = across <= half + pixel
        planned = (edge & (along >= end) & (along <= last.reach)) | (
            lateral & ((np.abs(along - end) <= pixel) | (np.abs(along - last.reach) <= pixel))
        )
        dug = (edge & (along >= last.stop) & (along <= last.reach)) | (
            lateral & ((np.abs(along - last.stop) <= 1.5 * pixel) | (np.abs(along - last.reach) <= 1.5 * pixel))
        )
        colour[planned] = PLANNED_RGB
        colour[dug] = DUG_RGB
    map_h, map_w = colour.shape[:2]
    frame = np.zeros((map_h + FOOTER, map_w + PANEL, 3), dtype=np.uint8)
    frame[:map_h, :map_w] = np.clip(colour, 0, 255).astype(np.uint8)
    info = env._last_info
    fill = float(info.get("bucket_fill", 0.0))
    progress = float(info.get("task_progress", 0.0))
    _bar(frame, map_w + 8, fill, FILL_RGB, tick=env.config.min_fill, label="FILL", tick_label="MIN", bottom=map_h - 8)
    _bar(frame, map_w + 60, progress, PROGRESS_RGB, tick=0.9, label="PROG", tick_label="GOAL", bottom=map_h - 8)
    _height_scale(frame, map_w + 120, lay["palette"], bottom=map_h - 8)
    # The machine (the swing axis) is below the map's bottom centre.
    draw_text(frame, "MACHINE", map_w // 2 - 7 * CHAR_ADVANCE // 2, map_h - 12)
    # status line: step counter (and the env's own limit, if it has one), last reward, task progress
    limit = env.config.max_steps
    step = f"STEP {env._steps}" + (f"/{limit}" if limit is not None else "")
    status = f"{step}   REWARD {fill:.2f}   PROGRESS {100 * progress:.0f}%"
    draw_text(frame, status, 8, map_h + 6)
    x = 8
    for rgb, name in (
        (tuple(RETENTION_BLUE.astype(int)), "RETENTION"),
        ((255, 255, 255), "TARGET"),
        (DUG_RGB, "DUG"),
        (PLANNED_RGB, "PLANNED"),
    ):
        frame[map_h + 26 : map_h + 36, x : x + 10] = rgb
        x = draw_text(frame, name, x + 14, map_h + 26) + 10
    _side_view(frame, env, top=map_h + 44, width=map_w)
    return frame


def _side_view(frame: np.ndarray, env: ExcavationEnv, top: int, width: int) -> None:
    """The soil surface (now) in the vertical plane of the last stroke, with its axes (distance from the
    swing axis and height, in metres; the machine to the left), the retention zone's edge (the labelled
    blue line) and the planned arc: red where the bucket dug, orange for the rest."""
    last = env.last_scoop
    phi = last.phi if last is not None else 0.0
    label = "SIDE VIEW OF THE LAST STROKE" if last is not None else "SIDE VIEW STRAIGHT AHEAD"
    draw_text(frame, label + ", MACHINE AT LEFT", 8, top + 2, (200, 200, 200))
    plot_top, plot_h = top + 14, PROFILE - 28
    left = 28  # room for the height labels
    span = width - left - 8
    frame[plot_top : plot_top + plot_h, left : left + span] = 30
    r0, r1 = PROFILE_R
    r = r0 + (np.arange(span) + 0.5) * ((r1 - r0) / span)
    rows = ((geo.Y_MAX - r * np.cos(phi)) / geo.CELL).astype(np.intp)
    cols = ((r * np.sin(phi) + geo.X_MAX) / geo.CELL).astype(np.intp)
    inside = (rows >= 0) & (rows < geo.N_ROWS) & (cols >= 0) & (cols < geo.N_COLS)
    surface = np.zeros(span)
    surface[inside] = np.asarray(env.heights)[rows[inside], cols[inside]]
    scale = plot_h / PROFILE_Z
    z_of_row = (plot_h - 0.5 - np.arange(plot_h)) / scale  # height (m) at the centre of each plot row
    soil = z_of_row[:, None] <= surface[None, :]
    region = frame[plot_top : plot_top + plot_h, left : left + span]
    region[soil] = SOIL_LOW.astype(np.uint8)
    # axes: height ticks every metre on the left, distance ticks every metre below
    grey = (200, 200, 200)
    for z in range(int(PROFILE_Z) + 1):
        y = plot_top + min(plot_h - 1, round(plot_h - 1 - z * scale))
        frame[y, left - 4 : left] = grey
        text = f"{z}M" if z == int(PROFILE_Z) else str(z)
        draw_text(frame, text, left - 5 - CHAR_ADVANCE * len(text), max(top + 14, min(y - 4, plot_top + plot_h - 10)), grey)
    for metre in range(int(np.ceil(r0)), int(r1) + 1):
        x = left + round((metre - r0) / (r1 - r0) * span)
        frame[plot_top + plot_h : plot_top + plot_h + 3, x] = grey
        text = f"{metre}M" if metre == int(r1) else str(metre)
        draw_text(frame, text, x - 3, plot_top + plot_h + 4, grey)
    border = int((geo.R_RETENTION - r0) / (r1 - r0) * span)
    blue = tuple(int(c) for c in RETENTION_BLUE)
    region[:, border : border + 2] = blue
    draw_text(frame, "RETENTION EDGE", left + border + 5, plot_top + 2, blue)  # type: ignore[arg-type]
    if last is None or last.sag <= 0.0:
        return
    from excavation_env.bucket import arc_sag

    stroke = env.config.stroke_length
    on_arc = (r <= last.reach) & (r >= last.reach - stroke)
    level = last.entry_level - arc_sag(last.reach - r, stroke, last.sag)
    y = np.clip(np.rint(plot_h - 1 - level * scale), 0, plot_h - 1).astype(np.intp)
    for dy in (0, 1):
        yy = np.clip(y + dy, 0, plot_h - 1)
        region[yy[on_arc], np.flatnonzero(on_arc)] = PLANNED_RGB
        dug = on_arc & (r >= last.stop)
        region[yy[dug], np.flatnonzero(dug)] = DUG_RGB


def _height_scale(frame: np.ndarray, left: int, palette: np.ndarray, bottom: int) -> None:
    """The colour scale of the soil heights: the map's palette from the floor (bottom) up to
    ``SOIL_SCALE_M`` (top), with ticks every 0.4 m."""
    draw_text(frame, "SOIL", left - 8, 6)
    draw_text(frame, "M", left - 8, 20)
    top = 36
    span = bottom - top
    heights = (span - 0.5 - np.arange(span)) * (SOIL_SCALE_M / span)
    index = np.clip(heights * (254.0 / SOIL_SCALE_M), 0.0, 254.0).astype(np.intp) + 1
    index[heights < 0.01] = 0
    frame[top:bottom, left : left + 12] = palette[index][:, None, :].astype(np.uint8)
    for step in range(5):
        metres = step * SOIL_SCALE_M / 4
        mark = bottom - round(step / 4 * span)
        frame[max(top, mark - 1) : mark + 1, left + 12 : left + 15] = 255
        draw_text(frame, f"{metres:.1f}".removesuffix(".0"), left + 19, min(max(top, mark - 5), bottom - 10))


def _bar(
    frame: np.ndarray,
    left: int,
    value: float,
    rgb: tuple[int, int, int],
    tick: float,
    label: str,
    tick_label: str,
    bottom: int,
) -> None:
    """A vertical bar of ``value`` in [0, 1] with a white tick at ``tick`` labelled ``tick_label`` on its
    right, its label above and its value in per cent below the label."""
    draw_text(frame, label, left - 8, 6)
    draw_text(frame, f"{100 * np.clip(value, 0.0, 1.0):.0f}%", left - 8, 20)
    left += 4
    top = 36
    span = bottom - top
    frame[top:bottom, left : left + 12] = 60
    filled = round(np.clip(value, 0.0, 1.0) * span)
    if filled > 0:
        frame[bottom - filled : bottom, left : left + 12] = rgb
    mark = bottom - round(tick * span)
    frame[mark - 1 : mark + 1, left - 2 : left + 14] = 255
    draw_text(frame, tick_label, left + 16, mark - 5)
