"""Tests of the Excavation-v0 Gymnasium interface: registration, checkers, spaces, determinism, errors."""

from __future__ import annotations

import pickle
import warnings
from typing import cast

import gymnasium as gym
import numpy as np
import pytest

import excavation_env
from excavation_env import ENV_ID, ExcavationEnv
from excavation_env import geometry as geo

INFO_KEYS = {
    "task_progress",
    "is_success",
    "bucket_fill",
    "excavated",
    "retention_violation",
    "retained_fraction",
    "total_excavated",
}


def rollout(env: gym.Env, actions: np.ndarray, seed: int) -> list:
    obs, info = env.reset(seed=seed)
    out: list[tuple] = [(obs.tobytes(), info)]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        out.append((obs.tobytes(), reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


def test_registered_with_gymnasium_time_limit():
    """#11: the step limit is Gymnasium's TimeLimit, and the env's own limit cannot disagree with it."""
    spec = gym.spec(ENV_ID)
    assert spec.entry_point == "excavation_env.levels:EXCAVATION_V0"  # a Level, which calls make_registered_env
    assert spec.max_episode_steps == 40
    env = gym.make(ENV_ID)
    assert isinstance(env.unwrapped, ExcavationEnv)
    assert isinstance(env, gym.wrappers.TimeLimit) and env.spec.max_episode_steps == 40
    assert env.unwrapped.config.max_steps is None  # the env sets no second limit
    assert gym.make(ENV_ID, max_episode_steps=7).spec.max_episode_steps == 7
    with pytest.raises(ValueError, match=r"max_steps.*max_episode_steps=3"):
        gym.make(ENV_ID, max_steps=3)
    # a directly constructed env keeps its own limit (40 by default), or none
    assert ExcavationEnv().config.max_steps == 40
    assert ExcavationEnv(max_steps=None).config.max_steps is None
    env.close()


def test_registration_is_idempotent():
    """Importing the package again neither re-registers (Gymnasium warns when an id is overridden) nor
    replaces the registered specs."""
    import importlib

    before = {env_id: gym.registry[env_id] for env_id in (ENV_ID, excavation_env.ORDER_ENV_ID)}
    snapshot = {env_id: (spec.entry_point, dict(spec.kwargs), spec.max_episode_steps) for env_id, spec in before.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "Overriding environment ... already in registry" would raise
        importlib.reload(excavation_env)
    for env_id, spec in before.items():
        assert gym.registry[env_id] is spec
        assert (spec.entry_point, spec.kwargs, spec.max_episode_steps) == snapshot[env_id]


def test_gymnasium_check_env_without_warnings():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(ENV_ID, render_mode="rgb_array").unwrapped, skip_render_check=False)
    assert [str(w.message) for w in caught] == []


def test_sb3_check_env_without_warnings():
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(gym.make(ENV_ID).unwrapped, warn=True)
    assert [str(w.message) for w in caught] == []


def test_spaces_and_observation_mapping():
    env = ExcavationEnv()
    assert env.observation_space == gym.spaces.Box(0, 255, (1, 65, 84), np.uint8)
    assert env.action_space == gym.spaces.Box(-1, 1, (3,), np.float32)
    heights = np.zeros((geo.N_ROWS, geo.N_COLS))
    heights[:, :] = 0.5  # a flat 0.5 m layer everywhere maps to 1 + round(254 * 0.25) = 65
    obs, _ = env.reset(seed=0, options={"heights": heights})
    assert obs.shape == (1, 65, 84) and obs.dtype == np.uint8
    values = set(np.unique(obs).tolist())
    assert values == {0, 65}
    # Outside the sensor's sector (the image corners) the pixels are 0, the centre column sees soil.
    assert obs[0, 0, 0] == 0 and obs[0, 0, -1] == 0 and obs[0, -1, 0] == 0
    assert obs[0, 30, 42] == 65
    # Left-right symmetric sector.
    assert np.array_equal(obs[0] == 0, (obs[0] == 0)[:, ::-1])


def test_observation_encodes_height():
    env = ExcavationEnv(image_size=(50, 64))  # same resolution as the soil grid: pixel = cell
    heights = np.zeros((geo.N_ROWS, geo.N_COLS))
    heights[20, 32] = 1.0
    heights[20, 31] = 3.0  # above the 2 m range: saturates at 255
    obs, _ = env.reset(seed=0, options={"heights": heights})
    assert obs[0, 20, 32] == 1 + 127
    assert obs[0, 20, 31] == 255
    assert obs[0, 25, 32] == 1  # bare floor inside the sector


def test_image_size_kwarg():
    env = gym.make(ENV_ID, image_size=(33, 42))
    obs, _ = env.reset(seed=1)
    assert obs.shape == (1, 33, 42)
    assert env.observation_space.shape == (1, 33, 42)
    obs, *_ = env.step(np.array([0.3, -0.2, 0.5], dtype=np.float32))
    assert env.observation_space.contains(obs)


def test_info_keys_every_step():
    env = gym.make(ENV_ID)
    _, info = env.reset(seed=0)
    assert set(info) == INFO_KEYS
    assert info["task_progress"] == 0.0 and info["is_success"] is False
    target = geo.target_mask(*geo.cell_centres())
    initial_target = env.unwrapped.heights[target].sum()
    for _ in range(3):
        _, reward, terminated, truncated, info = env.step(np.array([0.0, 0.4, 1.0], np.float32))
        assert set(info) == INFO_KEYS
        assert all(isinstance(v, (bool, float)) for v in info.values())
        assert isinstance(info["is_success"], bool)
        assert info["bucket_fill"] == reward
        assert info["excavated"] == pytest.approx(reward * env.unwrapped.config.bucket_capacity)
        # the share of the target area's soil dug away, from the height map after the step
        remaining = env.unwrapped.heights[target].sum() / initial_target
        assert info["task_progress"] == pytest.approx(1.0 - remaining, abs=1e-12) and info["task_progress"] > 0.0
        if terminated or truncated:
            break


def test_reward_and_termination():
    env = ExcavationEnv()
    x, y = geo.cell_centres()
    target = geo.target_mask(x, y)
    # Nothing to dig where the bucket goes (soil only on the far left of the target area: a map without soil
    # there raises; the scoop goes straight ahead): fill 0 < 0.5 terminates.
    heights = np.where(target & (x < -2.0), 0.3, 0.0)
    env.reset(seed=0, options={"heights": heights})
    _, reward, terminated, truncated, info = env.step(np.zeros(3, np.float32))
    assert reward == 0.0 and info["excavated"] == 0.0 and terminated and not truncated
    # A 1 mm layer: a small fill, the volume the scoop took from the height map over the bucket's capacity,
    # below 0.5: terminates.
    heights = np.where(target, 0.001, 0.0)
    env.reset(seed=0, options={"heights": heights})
    _, reward, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
    removed = float(heights.sum() - env.heights.sum()) * geo.CELL**2
    assert 0.0 < reward < env.config.min_fill and terminated and not truncated
    assert reward == pytest.approx(removed / env.config.bucket_capacity, rel=1e-9)
    # A thick layer: a deep scoop fills the bucket exactly (reward capped at 1).
    heights[:, :] = 1.0
    env.reset(seed=0, options={"heights": heights})
    _, reward, terminated, _, _info = env.step(np.array([0.0, 0.5, 1.0], np.float32))
    assert reward == pytest.approx(1.0) and not terminated
    assert env.total_excavated == pytest.approx(env.config.bucket_capacity)


@pytest.mark.parametrize("make", [lambda: gym.make(ENV_ID, max_episode_steps=3), lambda: ExcavationEnv(max_steps=3)])
def test_truncation_at_max_steps(make):
    env = make()
    heights = np.ones((geo.N_ROWS, geo.N_COLS))
    env.reset(seed=0, options={"heights": heights})
    flags = []
    for k in range(3):
        _, _, terminated, truncated, _ = env.step(np.array([(k - 1) * 0.6, 0.5, 1.0], np.float32))
        flags.append((terminated, truncated))
    assert flags == [(False, False), (False, False), (False, True)]


def test_no_own_limit_with_max_steps_none():
    env = ExcavationEnv(max_steps=None, min_fill=0.0, soil_volume=0.5)
    env.reset(seed=0)
    for _ in range(45):
        *_, truncated, _ = env.step(np.zeros(3, np.float32))
        assert not truncated


def test_seeded_determinism_bit_identical():
    actions = np.random.default_rng(3).uniform(-1, 1, (12, 3)).astype(np.float32)
    actions[:, 2] = 1.0  # deep scoops so that the episodes last
    first = rollout(gym.make(ENV_ID), actions, seed=7)
    second = rollout(gym.make(ENV_ID), actions, seed=7)
    assert first == second
    other = rollout(gym.make(ENV_ID), actions, seed=8)
    assert first[0][0] != other[0][0]


def test_same_env_reset_same_seed_repeats():
    env = gym.make(ENV_ID)
    a, _ = env.reset(seed=5)
    env.step(np.array([0.3, -0.2, 0.5], dtype=np.float32))
    b, _ = env.reset(seed=5)
    assert np.array_equal(a, b)
    c, _ = env.reset()  # continues the seeded generator: a new landscape
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("restore", ["set_state", "_restore"])  # _restore: the planners' unchecked path
def test_state_snapshot_restores_exactly(restore):
    env = ExcavationEnv()
    env.reset(seed=2)
    action = np.array([0.1, 0.2, 0.9], np.float32)
    state = env.get_state()
    first = env.step(action)
    env.step(np.array([-0.5, 0.0, 0.5], np.float32))
    getattr(env, restore)(state)
    second = env.step(action)
    assert first[0].tobytes() == second[0].tobytes()
    assert first[1:] == second[1:]
    # The snapshot is a copy: stepping did not change it.
    getattr(env, restore)(state)
    assert np.array_equal(env.heights, state["heights"])
    assert not env.heights.flags.writeable
    restored = env.get_state()
    assert restored.keys() == state.keys() and restored["rng"] == state["rng"]
    assert all(restored[k] == state[k] for k in state if k not in ("heights", "rng"))


def test_pickle_roundtrip_continues_identically():
    env = ExcavationEnv()
    env.reset(seed=4)
    clone = pickle.loads(pickle.dumps(env))
    action = np.array([0.3, 0.1, 0.8], np.float32)
    a = env.step(action)
    b = clone.step(action)
    assert a[0].tobytes() == b[0].tobytes() and a[1:] == b[1:]


def test_subproc_vec_env():
    vec_env_mod = pytest.importorskip("stable_baselines3.common.vec_env")
    venv = vec_env_mod.SubprocVecEnv([lambda: gym.make(ENV_ID) for _ in range(2)], start_method="spawn")
    try:
        venv.seed(0)
        obs = venv.reset()
        assert obs.shape == (2, 1, 65, 84) and obs.dtype == np.uint8
        obs, rewards, _dones, infos = venv.step(np.zeros((2, 3), np.float32))
        assert rewards.shape == (2,) and all("task_progress" in i for i in infos)
    finally:
        venv.close()


@pytest.mark.parametrize(
    "action, error",
    [
        (np.array([0.0, np.nan, 0.0], np.float32), ValueError),
        (np.array([0.0, np.inf, 0.0]), ValueError),
        (np.zeros(2, np.float32), ValueError),
        (np.zeros((1, 3), np.float32), ValueError),
        (np.zeros(3, np.int64), TypeError),
        (np.array(["a", "b", "c"]), TypeError),
    ],
)
def test_bad_actions_raise(action, error):
    env = ExcavationEnv()
    env.reset(seed=0)
    with pytest.raises(error, match="Excavation-v0 actions"):
        env.step(action)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        ExcavationEnv().step(np.zeros(3, np.float32))


def test_out_of_range_actions_are_clipped():
    env = ExcavationEnv()
    env.reset(seed=3)
    state = env.get_state()
    big = env.step(np.array([5.0, -3.0, 2.0], np.float32))
    env.set_state(state)
    clipped = env.step(np.array([1.0, -1.0, 1.0], np.float32))
    assert big[0].tobytes() == clipped[0].tobytes() and big[1:] == clipped[1:]


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"image_size": (65,)}, "image_size"),
        ({"image_size": (4, 84)}, "image_size"),
        ({"image_size": (65.0, 84.0)}, "image_size"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_steps": 2.5}, "max_steps"),
        ({"soil_volume": -1.0}, "soil_volume"),
        ({"soil_volume": 100.0}, "soil_volume"),
        ({"soil_volume": "a lot"}, "soil_volume"),
        ({"pile_shape": "pyramid"}, "pile_shape"),
        ({"hardness": 0.0}, "hardness"),
        ({"hardness": float("nan")}, "hardness"),
        ({"hardness": "1"}, "hardness"),
        ({"angle_of_repose": 80.0}, "angle_of_repose"),
        ({"bucket_capacity": 0.0}, "bucket_capacity"),
        ({"bucket_width": 5.0}, "bucket_width"),
        ({"stroke_length": -2.0}, "stroke_length"),
        ({"stroke_length": 1.0}, "stroke_length"),
        ({"retention_height": -0.1}, "retention_height"),
        ({"min_fill": 1.5}, "min_fill"),
        ({"settle_sweeps": -1}, "settle_sweeps"),
        ({"domain_randomization": {"gravity": (1, 2)}}, "domain_randomization"),
        ({"domain_randomization": {"hardness": (2.0, 1.0)}}, "domain_randomization"),
        # the ranges obey the bounds of the plain parameters
        ({"domain_randomization": {"hardness": (1.0, 1000.0)}}, "domain_randomization"),
        ({"domain_randomization": {"angle_of_repose": (5.0, 40.0)}}, "domain_randomization"),
        ({"domain_randomization": {"soil_volume": (10.0, 61.0)}}, "domain_randomization"),
        ({"domain_randomization": "yes"}, "domain_randomization"),
        ({"render_mode": "ansi"}, "render_mode"),
        ({"colour": "red"}, "colour"),
    ],
)
@pytest.mark.filterwarnings("ignore:.*render_mode.*:UserWarning")  # gymnasium's own warning for 'ansi'
def test_invalid_kwargs_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        gym.make(ENV_ID, **kwargs)


def test_bad_heights_option():
    env = ExcavationEnv()
    with pytest.raises(ValueError, match="heights"):
        env.reset(options={"heights": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="heights"):
        env.reset(options={"heights": -np.ones((geo.N_ROWS, geo.N_COLS))})


def test_soil_parameter_kwargs_change_the_physics():
    heights = np.ones((geo.N_ROWS, geo.N_COLS))
    action = np.array([0.0, 0.5, 1.0], np.float32)
    results = {}
    for hardness in (1.0, 4.0):
        env = ExcavationEnv(hardness=hardness, bucket_capacity=5.0)
        env.reset(seed=0, options={"heights": heights})
        env.step(action)
        results[hardness] = 1.0 - env.heights.min()  # deepest cut
    # Hardness 4 allows a 0.1 m cut, hardness 1 a 0.4 m cut.
    assert results[1.0] == pytest.approx(0.4, abs=1e-9)
    assert results[4.0] == pytest.approx(0.1, abs=1e-9)


def test_soil_volume_and_pile_shapes():
    landscapes = {}
    for shape in ("mounds", "layer", "mixed"):
        env = ExcavationEnv(pile_shape=shape, soil_volume=10.0, retention_height=0.0)
        env.reset(seed=0)
        assert env.initial_volume == pytest.approx(10.0, rel=1e-9)
        assert np.all(env.heights >= 0)
        landscapes[shape] = env.heights.copy()
    # the shapes are different landscapes from the same seed (the option is not ignored)
    assert not np.allclose(landscapes["mounds"], landscapes["layer"])
    assert not np.allclose(landscapes["layer"], landscapes["mixed"])
    # a layer is flatter than mounds of the same volume
    assert landscapes["layer"].std() < landscapes["mounds"].std()


def test_domain_randomization_draws_per_episode():
    env = ExcavationEnv(domain_randomization={"hardness": (0.5, 2.0), "angle_of_repose": (30.0, 40.0)})
    drawn = []
    for seed in range(4):
        env.reset(seed=seed)
        params = env.soil_parameters
        assert 0.5 <= params["hardness"] <= 2.0 and 30.0 <= params["angle_of_repose"] <= 40.0
        drawn.append(params["hardness"])
    assert len(set(drawn)) == 4
    env.reset(seed=2)
    assert env.soil_parameters["hardness"] == drawn[2]
    fixed = ExcavationEnv()
    fixed.reset(seed=0)
    assert fixed.soil_parameters["hardness"] == 1.0
    default = ExcavationEnv(domain_randomization=True)
    default.reset(seed=0)
    assert set(default.soil_parameters) == {"hardness", "angle_of_repose", "soil_volume"}
    # the drawn soil volume reaches the landscape
    volumes = ExcavationEnv(domain_randomization={"soil_volume": (8.0, 16.0)}, retention_height=0.0)
    for seed in range(3):
        volumes.reset(seed=seed)
        assert volumes.initial_volume == pytest.approx(volumes.soil_parameters["soil_volume"], rel=1e-9)


def test_initial_landscape_size_matches_episode_length():
    """About 22 buckets of soil in the target area at the default parameters."""
    env = ExcavationEnv()
    for seed in range(3):
        env.reset(seed=seed)
        buckets = env._initial_target / env.config.bucket_capacity
        assert 19.0 < buckets < 23.0


def test_rgb_array_render():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    before = env.render()
    assert before.dtype == np.uint8 and before.ndim == 3 and before.shape[2] == 3
    env.step(np.array([0.0, 0.5, 1.0], np.float32))
    after = env.render()
    assert after.shape == before.shape

    # The stroke is drawn in red, which the landscape palette never uses (the legend's red swatch is
    # below the map).
    def red(frame):
        top = frame[:300, :384]
        return (top[..., 0] > 200) & (top[..., 1] < 60) & (top[..., 2] < 60)

    assert red(after).sum() > 50 and not red(before).any()


def test_rendered_frame_is_labelled_and_the_retention_zone_blue():
    """#13: a legend, a status line that follows the episode, labelled bars, a blue retention zone."""
    from excavation_env import render

    env = ExcavationEnv(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (300 + render.FOOTER, 384 + render.PANEL, 3)
    x, y = 0.0, 2.5  # straight ahead, inside the retention zone
    row, col = int((geo.Y_MAX - y) / geo.CELL * render.SCALE), int((x + geo.X_MAX) / geo.CELL * render.SCALE)
    r, g, b = first[row, col].astype(int)
    assert b > r + 60 and b > g + 30  # reads blue, not grey
    footer = first[300:]
    assert (footer.max(axis=2) > 0).sum() > 500  # status line and legend drawn
    env.step(np.array([0.0, 0.5, 1.0], np.float32))
    second = env.render()
    status = slice(300, 300 + 2 * 5 + 6)  # the status line (glyphs 10 px high from row 306)
    assert not np.array_equal(first[status], second[status])  # step counter, reward and progress changed
    # the bar labels are drawn above the bars, in the panel
    assert (second[:30, 384:].max(axis=2) == 255).sum() > 50
    # the side view shows the planned arc of the stroke (red/orange pixels) only after a stroke
    side = slice(300 + 44, 300 + render.FOOTER)

    def arc_pixels(frame):
        view = frame[side, :384].astype(int)
        return ((view[..., 0] > 200) & (view[..., 2] < 60) & (view[..., 1] < 180)).sum()

    assert arc_pixels(first) == 0 and arc_pixels(second) > 50


def test_bitmap_text_draws_known_glyphs_only():
    from excavation_env.render import draw_text

    frame = np.zeros((20, 60, 3), np.uint8)
    end = draw_text(frame, "1%", 0, 0)
    assert end == 16 and frame[..., 0].sum() > 0
    blank = np.zeros_like(frame)
    draw_text(blank, "~~", 0, 0)  # unknown characters leave a blank
    assert not blank.any()
    ones = np.zeros_like(frame)
    draw_text(ones, "1", 0, 0)
    eights = np.zeros_like(frame)
    draw_text(eights, "8", 0, 0)
    assert (ones > 0).sum() < (eights > 0).sum()


def test_render_without_mode_warns_and_returns_none():
    env = ExcavationEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_human_render_opens_window(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = ExcavationEnv(render_mode="human")
    env.metadata = {**env.metadata, "render_fps": 1000}
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    assert env._window is not None
    env.close()
    assert env._window is None


def test_import_is_light_and_numpy_gymnasium_only():
    """The env package pulls in neither torch/SB3 nor the optional render libraries (the sb3-qtopt start-up
    hook, which registers the env on ``import gymnasium``, is switched off to see the package alone)."""
    import os
    import subprocess
    import sys

    code = (
        "import sys, gymnasium as gym, excavation_env\n"
        "env = gym.make('Excavation-v0', render_mode='rgb_array'); env.reset(seed=0); env.render()\n"
        "print(sorted(m for m in ('torch', 'stable_baselines3', 'sb3_qtopt', 'matplotlib', 'pygame') if m in sys.modules))\n"
    )
    env = {**os.environ, "SB3_QTOPT_NO_AUTOLOAD": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]"


def test_predict_fill_is_the_reward_of_step_and_changes_nothing():
    env = ExcavationEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.predict_fill(np.zeros(3, np.float32))
    env.reset(seed=4)
    env.step(np.array([0.2, 0.6, 1.0], np.float32))
    rng = np.random.default_rng(0)
    for action in rng.uniform(-1.2, 1.2, (12, 3)).astype(np.float32):  # out-of-box values are clipped alike
        before = env.get_state()
        fill = env.predict_fill(action)
        after = env.get_state()
        assert np.array_equal(after["heights"], before["heights"]) and after["steps"] == before["steps"]
        assert fill == env.step(action)[1]
        env.set_state(before)


# ---------------------------------------------------------------- fingerprint of Excavation-v0 (#12, #11)
# Excavation-v0's dynamics, reward, observations and landscapes must never change (a sweep of results is
# produced on them). These digests were recorded before the TimeLimit registration, the input checks and
# the new level were added; any change to what Excavation-v0 returns for a seed and an action sequence
# fails here. Floats are hashed at 12 significant digits (heights rounded to 1e-10 m), so that the
# digests do not depend on the last bit of a BLAS or SIMD reduction; uint8 observations are exact.
def _fmt(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return repr(bool(value))
    return f"{float(value):.12g}"


def _sweep_actions(n: int = 40) -> np.ndarray:
    k = np.arange(n)
    return np.stack([np.sin(0.7 * k) * 0.95, np.cos(1.3 * k) * 0.9, 1.0 - 0.6 * (k % 3 == 2)], axis=1).astype(np.float32)


def _episode_digest(env: gym.Env, seed: int, kind: str) -> tuple[str, int, bool, bool]:
    import hashlib

    digest = hashlib.sha256()
    unwrapped_env = cast(ExcavationEnv, env.unwrapped)
    obs, info = env.reset(seed=seed)
    digest.update(obs.tobytes())
    digest.update(np.round(unwrapped_env.heights, 10).tobytes())
    digest.update(repr(sorted((k, _fmt(v)) for k, v in info.items())).encode())
    random_actions = np.random.default_rng(seed).uniform(-1, 1, (40, 3)).astype(np.float32)
    actions = _sweep_actions() if kind == "sweep" else random_actions
    grid = np.stack(np.meshgrid(np.linspace(-0.9, 0.9, 7), np.linspace(-1, 1, 5), [1.0], indexing="ij"), -1)
    grid = grid.reshape(-1, 3).astype(np.float32)
    for step in range(45):
        if kind == "greedy":  # a deterministic one-step planner over a fixed grid: long episodes
            action = grid[int(np.argmax([unwrapped_env.predict_fill(a) for a in grid]))]
        else:
            action = actions[step % 40]
        obs, reward, terminated, truncated, info = env.step(action)
        digest.update(obs.tobytes())
        # rl_zoo3, once imported (by another test module of the same process), replaces Gymnasium's TimeLimit
        # with its PatchedTimeLimit, which adds this key on the 40th step; the env's own output is pinned here
        items = sorted((k, _fmt(v)) for k, v in info.items() if k != "TimeLimit.truncated")
        digest.update(repr((step, _fmt(reward), bool(terminated), bool(truncated), items)).encode())
        if terminated or truncated:
            break
    digest.update(np.round(unwrapped_env.heights, 10).tobytes())
    return digest.hexdigest()[:16], step + 1, bool(terminated), bool(truncated)


FINGERPRINTS = [
    # (gym.make kwargs, reset seed, actions) -> (digest, episode length, terminated, truncated)
    ({}, 0, "sweep", ("2bd39213b7b74703", 3, True, False)),
    ({}, 1, "random", ("16b4dae54a52dff5", 2, True, False)),
    ({"min_fill": 0.0}, 2, "sweep", ("9838bfe65d673427", 40, False, True)),
    ({"pile_shape": "layer"}, 3, "sweep", ("5b734eb09d032e94", 3, True, False)),
    ({"pile_shape": "layer", "min_fill": 0.0}, 4, "sweep", ("23003f482135457e", 40, False, True)),
    ({"pile_shape": "layer"}, 5, "random", ("0d1a6324f18ba997", 2, True, False)),
    ({"pile_shape": "mixed", "min_fill": 0.0}, 6, "sweep", ("70bb21d68ba23b23", 40, False, True)),
    ({"pile_shape": "mixed"}, 7, "random", ("c6c61b1867011cfe", 4, True, False)),
    ({"domain_randomization": True, "min_fill": 0.0}, 8, "sweep", ("fa9cdc8167601016", 40, False, True)),
    ({}, 9, "greedy", ("c35b8de849296263", 22, True, False)),
    ({"pile_shape": "layer"}, 10, "greedy", ("ec8a7dd5901b9fe3", 20, True, False)),
    ({"pile_shape": "mixed", "domain_randomization": True}, 11, "greedy", ("5a2c1eefe1c79011", 22, True, False)),
]


@pytest.mark.parametrize("kwargs, seed, kind, expected", FINGERPRINTS)
def test_excavation_v0_fingerprint(kwargs, seed, kind, expected):
    """gym.make (TimeLimit at 40) and a directly constructed env (its own limit of 40) give the recorded
    episodes: observations, rewards, flags, infos and final heights."""
    assert _episode_digest(gym.make(ENV_ID, **kwargs), seed, kind) == expected
    assert _episode_digest(ExcavationEnv(**kwargs), seed, kind) == expected


def test_excavation_v0_landscape_fingerprint():
    """The initial landscapes of seeds 0-9 for every pile shape of Excavation-v0."""
    import hashlib

    digest = hashlib.sha256()
    for shape in ("mounds", "layer", "mixed"):
        env = ExcavationEnv(pile_shape=shape)
        for seed in range(10):
            env.reset(seed=seed)
            digest.update(np.round(env.heights, 10).tobytes())
    assert digest.hexdigest()[:16] == "038b7cc63fe7a76e"


# ---------------------------------------------------------------- bad input (#12)
@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"soil_volume": True}, "soil_volume"),
        ({"hardness": True}, "hardness"),
        ({"min_fill": np.bool_(False)}, "min_fill"),
        ({"max_steps": True}, "max_steps"),
        ({"bucket_width": 1e-6}, "bucket_width"),
        ({"bucket_width": 0.29}, "bucket_width"),
        ({"soil_volume": 1e-9}, "soil_volume"),
        ({"bucket_capacity": 1e-9}, "bucket_capacity"),
        ({"max_cut_depth": 1e-6}, "max_cut_depth"),
        ({"hardness": 1e-6}, "hardness"),
        ({"domain_randomization": {"hardness": (True, 2.0)}}, "domain_randomization"),
        ({"domain_randomization": {"soil_volume": (1e-9, 2.0)}}, "domain_randomization"),
    ],
)
def test_degenerate_and_boolean_parameters_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ExcavationEnv(**kwargs)


def test_lower_bounds_are_accepted():
    env = ExcavationEnv(bucket_width=0.3, soil_volume=0.5, bucket_capacity=0.05, max_cut_depth=0.05, hardness=0.01)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([0.0, 0.0, 1.0], np.float32))
    # the narrowest bucket still catches cells and digs, and its fill is relative to the tiny capacity
    assert reward > 0.0
    assert info["excavated"] == pytest.approx(reward * 0.05, rel=1e-12)


def test_unknown_reset_options_raise():
    env = ExcavationEnv()
    with pytest.raises(ValueError, match="hieghts"):
        env.reset(seed=0, options={"hieghts": np.zeros((geo.N_ROWS, geo.N_COLS))})
    with pytest.raises(TypeError, match="options"):
        env.reset(seed=0, options=[("heights", None)])
    env.reset(seed=0, options={})  # empty options are fine
    env.reset(seed=0, options={"heights": None})  # None means a random landscape, as before


def test_set_state_with_missing_keys_names_them():
    env = ExcavationEnv()
    env.reset(seed=0)
    state = env.get_state()
    before = env.get_state()
    del state["rng"], state["steps"]
    with pytest.raises(ValueError, match=r"\['steps', 'rng'\]"):
        env.set_state(state)
    with pytest.raises(TypeError, match="state"):
        env.set_state([1, 2])  # type: ignore[arg-type]
    # nothing was restored half-way
    assert np.array_equal(env.heights, before["heights"]) and env.get_state()["steps"] == before["steps"]


# ---------------------------------------------------------------- ExcavationOrder-v0 (#12)
def test_order_level_is_registered_with_its_own_id_and_time_limit():
    from excavation_env import ORDER_ENV_ID, ORDER_KWARGS

    spec = gym.spec(ORDER_ENV_ID)
    assert spec.max_episode_steps == 40 and spec.kwargs == ORDER_KWARGS
    env = gym.make(ORDER_ENV_ID)
    assert env.unwrapped.config.pile_shape == "trenches"
    # Excavation-v0 is untouched by the level: its default pile stays "mounds"
    assert gym.make(ENV_ID).unwrapped.config.pile_shape == "mounds"
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("seed", range(4))
def test_trenches_split_the_pile_into_separate_blocks(seed):
    env = ExcavationEnv(pile_shape="trenches")
    env.reset(seed=seed)
    # along the arc r = 7 m across the target area, soil thicker than 0.2 m comes in >= 2 separate runs
    phi = np.radians(np.linspace(-28, 28, 200))
    x, y = 7.0 * np.sin(phi), 7.0 * np.cos(phi)
    rows = np.clip(((geo.Y_MAX - y) / geo.CELL).astype(int), 0, geo.N_ROWS - 1)
    cols = np.clip(((x + geo.X_MAX) / geo.CELL).astype(int), 0, geo.N_COLS - 1)
    soil_on_arc = env.heights[rows, cols] > 0.2
    runs = int(soil_on_arc[0]) + int(np.sum(soil_on_arc[1:] & ~soil_on_arc[:-1]))
    assert runs >= 2
    assert env.initial_volume == pytest.approx(13.2 + env._initial_retention, rel=0.02)


# ---------------------------------------------------------------- bad input (#23)
@pytest.mark.parametrize(
    "randomization",
    [
        {"hardness": "12"},  # was read character by character as the pair (1.0, 2.0)
        {"hardness": b"12"},  # was (49, 50)
        {"soil_volume": "13"},  # was 1-3 m^3
        {"hardness": ("0.9", "1.1")},  # strings as numbers
        {"hardness": (b"1", 1.1)},
        {"hardness": 1.0},  # a number is not a pair
        {"hardness": (0.9, 1.0, 1.1)},
    ],
)
def test_strings_are_never_ranges_or_numbers_in_domain_randomization(randomization):
    with pytest.raises(ValueError, match=r"domain_randomization\['(hardness|soil_volume)'\]"):
        gym.make(ENV_ID, domain_randomization=randomization)


def test_numeric_pairs_are_still_accepted_in_domain_randomization():
    env = ExcavationEnv(domain_randomization={"hardness": [0.9, 1.1], "soil_volume": np.array([12.0, 13.0])})
    assert env.config.domain_randomization == {"hardness": (0.9, 1.1), "soil_volume": (12.0, 13.0)}


@pytest.mark.parametrize(
    "key, value",
    [
        ("steps", "3"),
        ("steps", 2.0),
        ("initial_total", "14.7"),
        ("initial_target", b"12"),
        ("total_excavated", None),
        ("soil", {"hardness": "1", "angle_of_repose": 35.0, "soil_volume": 13.2}),
        ("soil", {"hardness": 1.0}),
        ("last_info", {"bucket_fill": "0.4"}),
    ],
)
def test_set_state_refuses_strings_and_wrong_types_before_restoring(key, value):
    env = ExcavationEnv()
    env.reset(seed=0)
    env.step(np.array([0.0, 0.0, 1.0], np.float32))
    state, before = env.get_state(), env.get_state()
    state[key] = value
    with pytest.raises(ValueError, match=key):
        env.set_state(state)
    assert env.get_state()["steps"] == before["steps"] and np.array_equal(env.heights, before["heights"])


def test_reset_refuses_heights_without_soil_in_the_target_area():
    """#23: reset(options={"heights": zeros}) started an episode that already reported success."""
    env = ExcavationEnv()
    with pytest.raises(ValueError, match="no soil in the target area"):
        env.reset(seed=0, options={"heights": np.zeros((geo.N_ROWS, geo.N_COLS))})
    x, y = geo.cell_centres()
    only_retention = np.where(geo.retention_mask(x, y), 0.25, 0.0)
    with pytest.raises(ValueError, match="already successful"):
        env.reset(seed=0, options={"heights": only_retention})
    # soil in the target area starts at zero progress, not at success
    _, info = env.reset(seed=0, options={"heights": only_retention + 0.3 * geo.target_mask(x, y)})
    assert info["task_progress"] == 0.0 and not info["is_success"]
    # the limit is a volume (m^3) of soil in the target area: on one of its cells, 0.9 cm^3 is none, 1.1 cm^3 is soil
    row, col = np.argwhere(geo.target_mask(x, y))[0]
    for volume, refused in ((0.9e-6, True), (1.1e-6, False)):
        one_cell = only_retention.copy()
        one_cell[row, col] = volume / geo.CELL**2
        if refused:
            with pytest.raises(ValueError, match=r"at most 1e-06 m\^3"):
                env.reset(seed=0, options={"heights": one_cell})
        else:
            _, info = env.reset(seed=0, options={"heights": one_cell})
            assert info["task_progress"] == 0.0


def test_step_after_termination_raises_until_reset():
    """#23: Gymnasium's convention is that a step after terminated=True is an error (or a warning)."""
    env = gym.make(ENV_ID)
    env.reset(seed=1)
    terminated = False
    while not terminated:
        _, _, terminated, _, _ = env.step(np.array([-1.0, -1.0, -1.0], np.float32))
    ended = env.unwrapped.get_state()
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(np.array([0.0, 0.0, 1.0], np.float32))
    env.unwrapped.predict_fill(np.zeros(3, np.float32))  # the look-ahead stays available
    env.reset(seed=1)
    env.step(np.array([0.0, 0.0, 1.0], np.float32))  # a new episode steps again
    env.unwrapped.set_state(ended)  # the end is part of the state
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(np.array([0.0, 0.0, 1.0], np.float32))


def test_step_after_the_envs_own_truncation_raises():
    env = ExcavationEnv(max_steps=2, min_fill=0.0)
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    _, _, _, truncated, _ = env.step(np.zeros(3, np.float32))
    assert truncated
    with pytest.raises(RuntimeError, match="truncated=True"):
        env.step(np.zeros(3, np.float32))


def test_a_typo_in_an_env_keyword_gets_a_did_you_mean():
    """#26: image_sise= named no valid keyword."""
    with pytest.raises(ValueError, match=r"'image_sise' \(did you mean 'image_size'\?\).*valid names: \[.*'pile_shape'"):
        gym.make(ENV_ID, image_sise=(36, 44))
    with pytest.raises(ValueError, match=r"'hieghts' \(did you mean 'heights'\?\)"):
        ExcavationEnv().reset(seed=0, options={"hieghts": None})
