"""excavation_env.render: what the labels of the frame say (#26); tests/test_excavation_env.py has the rest."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from excavation_env import geometry as geo
from excavation_env import render
from excavation_env.excavation import ExcavationEnv

MAP_H, MAP_W = geo.N_ROWS * render.SCALE, geo.N_COLS * render.SCALE
BOTTOM = MAP_H - 8  # bottom of the bars and of the height scale
SCALE_LEFT = MAP_W + 120


def flat(env: ExcavationEnv, height: float) -> Any:
    """``env`` with flat soil of ``height`` metres everywhere and no stroke yet, as ``draw_frame`` reads it."""
    return SimpleNamespace(
        heights=np.full((geo.N_ROWS, geo.N_COLS), height), last_scoop=None, _last_info={}, _steps=0, config=env.config
    )


@pytest.mark.parametrize("height", [0.4, 0.8, 1.2])
def test_the_height_scale_gives_the_colour_of_the_map(height: float) -> None:
    frame = render.draw_frame(flat(ExcavationEnv(), height))
    x, y = 0.0, 6.0  # straight ahead, inside the target area, outside the retention zone
    row, col = int((geo.Y_MAX - y) / geo.CELL * render.SCALE), int((x + geo.X_MAX) / geo.CELL * render.SCALE)
    on_map = frame[row, col].astype(int)
    span = BOTTOM - 36
    mark = BOTTOM - round(height / render.SOIL_SCALE_M * span)
    on_scale = frame[mark - 3, SCALE_LEFT + 6].astype(int)  # 3 px above the tick: 0.02 m higher
    assert np.abs(on_map - on_scale).max() <= 6, (on_map, on_scale)


def test_the_height_scale_runs_from_the_floor_colour_up_to_the_darkest_soil() -> None:
    frame = render.draw_frame(flat(ExcavationEnv(), 0.0))
    column = frame[36:BOTTOM, SCALE_LEFT + 6].astype(int)
    np.testing.assert_array_equal(column[-1], render.FLOOR.astype(int))
    np.testing.assert_array_equal(column[0], render.SOIL_HIGH.astype(int))
    brightness = column[:-1].sum(axis=1)  # soil part, top to bottom: from dark to pale
    assert np.all(np.diff(brightness) >= 0)


def white_text(region: np.ndarray) -> int:
    return int((region.min(axis=2) == 255).sum())


def test_bar_ticks_side_view_axes_and_retention_edge_are_labelled() -> None:
    env = ExcavationEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.0, 0.5, 1.0], np.float32))
    frame = env.render()
    assert frame is not None
    span = BOTTOM - 36
    for left, tick in ((MAP_W + 8, env.config.min_fill), (MAP_W + 60, 0.9)):
        mark = BOTTOM - round(tick * span)
        # the tick label (MIN, GOAL) right of the bar, level with the tick
        assert white_text(frame[mark - 5 : mark + 5, left + 20 : left + 52]) > 20
    # the scale's labels 0 to 1.6 right of the height scale
    assert white_text(frame[36:BOTTOM, SCALE_LEFT + 19 :]) > 5 * 20
    top = MAP_H + 44
    plot_top, plot_h = top + 14, render.PROFILE - 28
    grey = frame[..., 0] == 200
    # height labels left of the side view, distance labels under it at every metre from 3 to 8
    assert grey[plot_top : plot_top + plot_h, :28].sum() > 3 * 10
    below = grey[plot_top + plot_h + 4 : plot_top + plot_h + 14]
    metres = [render.PROFILE_R[0] + (c - 28 + 0.5) / (MAP_W - 36) * 6.0 for c in np.flatnonzero(below.any(axis=0))]
    assert {round(m) for m in metres} >= {3, 4, 5, 6, 7, 8}
    # the blue line is labelled: blue text right of it in the plot's top rows
    blue = np.all(frame == render.RETENTION_BLUE.astype(np.uint8), axis=2)
    line = 28 + int((geo.R_RETENTION - render.PROFILE_R[0]) / 6.0 * (MAP_W - 36))
    assert blue[plot_top + 2 : plot_top + 12, line + 4 :].sum() > 50
    # the top view says where the machine is: at its bottom centre
    assert white_text(frame[MAP_H - 12 : MAP_H - 2, MAP_W // 2 - 40 : MAP_W // 2 + 40]) > 40
