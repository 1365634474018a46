"""Physical invariants of the excavation simulator, as property tests over landscapes and actions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from excavation_env import ExcavationEnv, soil
from excavation_env import geometry as geo
from excavation_env.bucket import arc_sag, scoop

SHAPE = (geo.N_ROWS, geo.N_COLS)


@st.composite
def landscapes(draw: st.DrawFn) -> np.ndarray:
    """Random height maps: smooth heaps, rough (unstable) noise, steps and empty patches."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["heaps", "rough", "steps", "mixed"]))
    x, y = geo.cell_centres()
    heights = np.zeros(SHAPE)
    if kind in ("heaps", "mixed"):
        for _ in range(int(rng.integers(1, 5))):
            cx, cy = rng.uniform(-4, 4), rng.uniform(3, 8)
            radius, top = rng.uniform(0.5, 3.0), rng.uniform(0.1, 2.0)
            heights += top * np.clip(1 - np.hypot(x - cx, y - cy) / radius, 0, None)
    if kind in ("rough", "mixed"):
        heights += rng.uniform(0, draw(st.floats(0.01, 1.5)), SHAPE) * (rng.random(SHAPE) < 0.7)
    if kind == "steps":
        heights += np.where(rng.random(SHAPE) < 0.5, rng.uniform(0, 1.5), 0.0)
    return heights


actions = st.lists(
    st.tuples(
        st.floats(-1.2, 1.2, allow_nan=False), st.floats(-1.2, 1.2, allow_nan=False), st.floats(-1.2, 1.2, allow_nan=False)
    ).map(lambda a: np.array(a, dtype=np.float32)),
    min_size=1,
    max_size=6,
)

soil_kwargs = st.fixed_dictionaries(
    {
        "hardness": st.floats(0.3, 3.0),
        "angle_of_repose": st.floats(20.0, 50.0),
        "bucket_capacity": st.floats(0.2, 1.5),
        "bucket_width": st.floats(0.5, 2.0),
        "stroke_length": st.floats(1.5, 5.0),
    }
)


def run(env: ExcavationEnv, heights: np.ndarray, sequence: list[np.ndarray]) -> list[tuple]:
    env.reset(seed=0, options={"heights": heights})
    out = []
    for action in sequence:
        out.append(env.step(action))
        if out[-1][2] or out[-1][3]:  # a step after the end raises (#23)
            break
    return out


@settings(max_examples=25, deadline=None, derandomize=True)
@given(heights=landscapes(), sequence=actions, kwargs=soil_kwargs)
def test_volume_floor_finiteness_reward(heights, sequence, kwargs):
    env = ExcavationEnv(min_fill=0.0, **kwargs)  # physics over the whole sequence: no termination
    env.reset(seed=0, options={"heights": heights})
    initial = env.initial_volume
    assert initial == pytest.approx(heights.sum() * geo.CELL**2)
    capacity = env.config.bucket_capacity
    target = geo.target_mask(*geo.cell_centres())
    initial_target = env.heights[target].sum()
    excavated = 0.0
    for action in sequence:
        obs, reward, _terminated, _truncated, info = env.step(action)
        excavated += info["excavated"]
        # The reward is the bucket fill: the volume dug this step over the capacity.
        assert reward == info["bucket_fill"] == pytest.approx(info["excavated"] / capacity, rel=1e-9, abs=1e-12)
        assert info["excavated"] <= capacity * (1 + 1e-9)
        # What the controller prevented fits in the capacity left, and only a stroke stopped at the
        # retention border prevents anything.
        assert info["excavated"] + info["retention_violation"] <= capacity * (1 + 1e-9)
        if info["retention_violation"] > 0.0:
            assert env.last_scoop is not None and env.last_scoop.stop == pytest.approx(geo.R_RETENTION)
        # Progress is the share of the target area's soil gone, from the height map after settling.
        expected_progress = 1.0 - env.heights[target].sum() / initial_target if initial_target > 0 else 1.0
        assert info["task_progress"] == pytest.approx(min(max(expected_progress, 0.0), 1.0), abs=1e-9)
        assert np.all(np.isfinite(env.heights))
        assert env.heights.min() >= 0.0  # never below the hard floor
        assert env.observation_space.contains(obs)
        # Volume conservation: initial = remaining + excavated.
        assert env.soil_volume() + env.total_excavated == pytest.approx(initial, rel=1e-10, abs=1e-10)
    assert env.total_excavated == pytest.approx(excavated, rel=1e-12, abs=1e-12)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(heights=landscapes(), sequence=actions)
def test_mirror_symmetry(heights, sequence):
    """The mirrored landscape with mirrored swing angles evolves as the mirror image."""
    env, mirror = ExcavationEnv(), ExcavationEnv()
    flipped = [np.array([-a[0], a[1], a[2]], dtype=np.float32) for a in sequence]
    left = run(env, heights, sequence)
    right = run(mirror, heights[:, ::-1].copy(), flipped)
    np.testing.assert_allclose(env.heights, mirror.heights[:, ::-1], rtol=0, atol=1e-9)
    for a, b in zip(left, right, strict=True):
        assert a[1] == pytest.approx(b[1], abs=1e-9)
        assert a[2] == b[2] and a[3] == b[3]
        assert a[4]["task_progress"] == pytest.approx(b[4]["task_progress"], abs=1e-9)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(heights=landscapes(), sequence=actions)
def test_retention_zone_is_never_dug(heights, sequence):
    """Without settling (which may let retained soil slump outwards) the zone is left exactly as it was."""
    env = ExcavationEnv(settle_sweeps=0, min_fill=0.0)  # no termination: every action of the sequence digs
    env.reset(seed=0, options={"heights": heights})
    retention = geo.retention_mask(*geo.cell_centres())
    before = env.heights[retention].copy()
    for action in sequence:
        env.step(action)
        assert np.array_equal(env.heights[retention], before)


def test_retention_violation_reports_prevented_volume():
    heights = np.full(SHAPE, 0.3)
    env = ExcavationEnv(bucket_capacity=5.0)
    env.reset(seed=0, options={"heights": heights})
    # Start at 4 m: a 3 m stroke would run 2.5 m into the retention zone; it stops at 3.5 m.
    _, _, _, _, info = env.step(np.array([0.0, -1.0, 1.0], np.float32))
    assert info["retention_violation"] > 0.3
    assert env.last_scoop.stop == pytest.approx(geo.R_RETENTION)
    # A stroke that ends before the zone prevents nothing.
    env.reset(seed=0, options={"heights": heights})
    _, _, _, _, info = env.step(np.array([0.0, 1.0, 1.0], np.float32))
    assert info["retention_violation"] == 0.0


def test_settle_reaches_angle_of_repose_and_conserves_volume():
    rng = np.random.default_rng(0)
    heights = rng.uniform(0, 1.0, SHAPE)
    total = heights.sum()
    limit = soil.max_step(35.0)
    sweeps = soil.settle_until_stable(heights, limit)
    assert sweeps < 2000
    assert soil.max_excess(heights, limit) <= 1e-4
    assert heights.sum() == pytest.approx(total, rel=1e-12)
    assert heights.min() >= 0


def test_settle_window_leaves_outside_untouched():
    heights = np.zeros(SHAPE)
    heights[20:24, 30:34] = 2.0
    before = heights.copy()
    soil.settle(heights, soil.max_step(35.0), 8, rows=(10, 34), cols=(20, 44))
    outside = np.ones(SHAPE, bool)
    outside[10:34, 20:44] = False
    assert np.array_equal(heights[outside], before[outside])
    assert heights.sum() == pytest.approx(before.sum(), rel=1e-12)
    assert heights.max() < 2.0  # the column slumped


def test_scoop_stops_when_full_and_respects_depth_limits():
    x, y = geo.cell_centres()
    heights = np.full(SHAPE, 1.0)
    result = scoop(heights, x, y, 0.0, 7.0, 0.6, capacity=0.6, width=1.0, stroke_length=3.0, cut_depth=0.4)
    assert result.excavated == pytest.approx(0.6)
    assert 1.0 - heights.min() <= 0.4 + 1e-12  # hardness limit
    assert 4.0 < result.stop < 7.0  # full before the end of the arc
    # On a thin layer the floor stops the bucket: everything above the path is taken, nothing below 0.
    thin = np.full(SHAPE, 0.05)
    result = scoop(thin, x, y, 0.0, 7.0, 0.6, capacity=10.0, width=1.0, stroke_length=3.0, cut_depth=0.4)
    assert thin.min() == 0.0
    assert result.excavated == pytest.approx(0.05 * (thin == 0).sum() * geo.CELL**2)


def test_arc_shape():
    s = np.linspace(0, 3, 7)
    depth = arc_sag(s, 3.0, 0.5)
    assert depth[0] == pytest.approx(0.0, abs=1e-12) and depth[-1] == pytest.approx(0.0, abs=1e-12)
    assert depth[3] == pytest.approx(0.5)
    np.testing.assert_allclose(depth, depth[::-1], atol=1e-12)


def test_action_mapping_roundtrip():
    action = np.array([0.5, -0.25, 0.8], dtype=np.float32)
    phi, reach, sag = geo.action_to_arc(action)
    assert np.degrees(phi) == pytest.approx(15.0, rel=1e-6)
    assert reach == pytest.approx(geo.REACH_MIN + 0.375 * (geo.REACH_MAX - geo.REACH_MIN), rel=1e-6)
    assert sag == pytest.approx(geo.SAG_MIN + 0.9 * (geo.SAG_MAX - geo.SAG_MIN), rel=1e-6)
    np.testing.assert_allclose(geo.arc_to_action(phi, reach, sag), action, atol=1e-6)
