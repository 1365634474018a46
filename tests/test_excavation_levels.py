"""Tests of the registered levels (#23): registration, defining settings, versions, fingerprints, the dial."""

from __future__ import annotations

import hashlib
import importlib
import json
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from test_excavation_env import _episode_digest

import excavation_env
from excavation_env import ExcavationEnv
from excavation_env.levels import LEVELS, MAX_EPISODE_STEPS, level_of

ROOT = Path(__file__).resolve().parent.parent
DIAL = ("ExcavationTrench80cm-v0", "ExcavationTrench100cm-v0")


@pytest.mark.parametrize("level_id", list(LEVELS))
def test_every_level_is_registered_with_its_settings_and_the_same_spaces(level_id):
    spec = gym.spec(level_id)
    assert spec.kwargs == dict(LEVELS[level_id].settings)
    assert spec.max_episode_steps == MAX_EPISODE_STEPS == 40
    module, name = str(spec.entry_point).split(":")  # the level builds the env
    assert getattr(importlib.import_module(module), name) is LEVELS[level_id]
    env = gym.make(level_id)
    for key, value in LEVELS[level_id].settings.items():
        assert getattr(env.unwrapped.config, key) == value
    # one training configuration fits every level
    assert env.observation_space == gym.spaces.Box(0, 255, (1, 65, 84), np.uint8)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    assert level_of(env) is LEVELS[level_id] and level_of(level_id) is LEVELS[level_id]
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["task_progress"] == 0.0


def test_version_is_the_spec_id():
    assert LEVELS["ExcavationOrder-v1"].version == 1 and LEVELS["ExcavationOrder-v0"].version == 0
    assert level_of(gym.make("ExcavationOrder-v1", image_size=(36, 44))).id == "ExcavationOrder-v1"
    with pytest.raises(ValueError, match=r"^None is not a registered excavation level; registered: "):
        level_of(ExcavationEnv())
    registered = re.escape(str(list(LEVELS)))
    with pytest.raises(ValueError, match=f"^'Pendulum-v1' is not a registered excavation level; registered: {registered}"):
        level_of("Pendulum-v1")


@pytest.mark.parametrize(
    "level_id, override, changed",
    [
        ("ExcavationOrder-v0", {"pile_shape": "mounds"}, {"pile_shape": "mounds"}),
        ("ExcavationOrder-v1", {"min_fill": 0.5, "hardness": 1.2}, {"min_fill": 0.5}),  # hardness is free
        ("ExcavationOrder-v1", {"soil_volume": 13.2}, {"soil_volume": 13.2}),
        ("ExcavationTrench80cm-v0", {"trench_width": 1.8}, {"trench_width": 1.8}),
        # would draw soil_volume from U(12, 14.4); hardness and angle_of_repose are free to draw
        ("ExcavationOrder-v1", {"domain_randomization": True}, {"domain_randomization['soil_volume']": (12.0, 14.4)}),
        (
            "ExcavationOrder-v1",
            {"domain_randomization": {"soil_volume": (8.0, 10.0), "hardness": (0.8, 1.2)}},
            {"domain_randomization['soil_volume']": (8.0, 10.0)},
        ),
    ],
)
def test_defining_settings_cannot_be_overridden(level_id, override, changed):
    """#23: gym.make("ExcavationOrder-v0", pile_shape="mounds") ran the mounds under the order level's name."""
    # the message names exactly the settings that would change (its first part lists all defining settings)
    message = f"{level_id} is defined by {dict(LEVELS[level_id].settings)}, so {changed} would play another level"
    with pytest.raises(ValueError, match=f"^{re.escape(message)} under its name"):
        gym.make(level_id, **override)


def test_other_settings_stay_free_and_the_registered_value_is_accepted():
    env = gym.make("ExcavationOrder-v1", image_size=(36, 44), hardness=1.2, min_fill=0.2, domain_randomization=SOIL_ONLY)
    assert env.unwrapped.config.image_size == (36, 44) and env.unwrapped.config.hardness == 1.2
    assert gym.make("ExcavationOrder-v0", pile_shape="trenches").unwrapped.config.pile_shape == "trenches"
    # Excavation-v0 is the configurable base env: its piles are keywords, as before
    assert gym.make("Excavation-v0", pile_shape="layer").unwrapped.config.pile_shape == "layer"


def test_dial_levels_differ_from_the_order_level_by_one_pile_parameter():
    order = dict(LEVELS["ExcavationOrder-v1"].settings)
    widths = []
    for level_id in DIAL:
        settings = dict(LEVELS[level_id].settings)
        assert {k for k in settings if settings[k] != order.get(k)} == {"trench_width"}
        widths.append(settings["trench_width"])
    assert widths == sorted(widths) == [0.8, 1.0] and order["trench_width"] == 1.8


def test_trench_width_narrows_the_trenches():
    """Along the arc r = 6.5 m, the stretches thinner than half the arc's median soil grow with the width."""
    phi = np.radians(np.linspace(-28, 28, 400))
    x, y = 6.5 * np.sin(phi), 6.5 * np.cos(phi)
    rows = np.clip(((excavation_env.geometry.Y_MAX - y) / 0.15).astype(int), 0, 49)
    cols = np.clip(((x + excavation_env.geometry.X_MAX) / 0.15).astype(int), 0, 63)
    bare = []
    for level_id in (*DIAL, "ExcavationOrder-v1"):
        env = gym.make(level_id)
        shares = []
        for seed in range(4):
            env.reset(seed=seed)
            soil = env.unwrapped.heights[rows, cols]
            shares.append(np.mean(soil < 0.5 * np.median(soil)))
        bare.append(float(np.mean(shares)))
    assert bare == sorted(bare) and bare[-1] > bare[0] + 0.1, bare


# ---------------------------------------------------------------- fingerprints of every registered version
# the soil parameters that the v1 levels let domain randomization draw (their soil_volume is defining)
SOIL_ONLY = {"hardness": (0.8, 1.25), "angle_of_repose": (30.0, 40.0)}
# ExcavationOrder-v0's digests were recorded with the code before #23 (commit 299f6b7), so they pin that
# its episodes did not change when the levels were added; the others were recorded when each was registered.
LEVEL_FINGERPRINTS = [
    ("ExcavationOrder-v0", {}, 0, "sweep", ("33d7ab502545903c", 1, True, False)),
    ("ExcavationOrder-v0", {}, 1, "random", ("a90f09be7f03782a", 2, True, False)),
    ("ExcavationOrder-v0", {"min_fill": 0.0}, 2, "sweep", ("21518ca17db83556", 40, False, True)),
    ("ExcavationOrder-v0", {}, 3, "greedy", ("256d91b91947adc9", 20, True, False)),
    ("ExcavationOrder-v0", {"domain_randomization": True}, 4, "greedy", ("f5cba1a931164155", 21, True, False)),
    ("ExcavationTrench80cm-v0", {}, 0, "sweep", ("2a2071ba65ecf3f4", 8, True, False)),
    ("ExcavationTrench80cm-v0", {}, 1, "random", ("a7dccc842bb3eab4", 3, True, False)),
    ("ExcavationTrench80cm-v0", {}, 2, "greedy", ("0c7402418009e5bc", 19, True, False)),
    ("ExcavationTrench80cm-v0", {"domain_randomization": SOIL_ONLY}, 3, "greedy", ("a5604dc1dd597091", 20, True, False)),
    ("ExcavationTrench100cm-v0", {}, 0, "sweep", ("10d10c4484fd4038", 8, True, False)),
    ("ExcavationTrench100cm-v0", {}, 1, "random", ("be79a621285bad85", 3, True, False)),
    ("ExcavationTrench100cm-v0", {}, 2, "greedy", ("6ea54398f66327a3", 19, True, False)),
    ("ExcavationTrench100cm-v0", {"domain_randomization": SOIL_ONLY}, 3, "greedy", ("60347f9bcedd6cd9", 19, True, False)),
    ("ExcavationOrder-v1", {}, 0, "sweep", ("e804cac1d7578fdc", 1, True, False)),
    ("ExcavationOrder-v1", {}, 1, "random", ("5429ba78745e2a6c", 2, True, False)),
    ("ExcavationOrder-v1", {}, 2, "greedy", ("a4ffccbe0e2cc60b", 19, True, False)),
    ("ExcavationOrder-v1", {"domain_randomization": SOIL_ONLY}, 3, "greedy", ("600f96ef78762ee4", 18, True, False)),
]


@pytest.mark.parametrize("level_id, kwargs, seed, kind, expected", LEVEL_FINGERPRINTS)
def test_level_fingerprint(level_id, kwargs, seed, kind, expected):
    assert _episode_digest(gym.make(level_id, **kwargs), seed, kind) == expected


LANDSCAPE_FINGERPRINTS = {
    "ExcavationOrder-v0": "eb5843604e35c1ba",
    "ExcavationTrench80cm-v0": "088d46d9aa40ea74",
    "ExcavationTrench100cm-v0": "a305e96a7036329f",
    "ExcavationOrder-v1": "4cfe6c6e66c12e38",
}


@pytest.mark.parametrize("level_id", list(LANDSCAPE_FINGERPRINTS))
def test_level_landscape_fingerprint(level_id):
    """The initial landscapes of seeds 0-9."""
    digest = hashlib.sha256()
    env = gym.make(level_id)
    for seed in range(10):
        env.reset(seed=seed)
        digest.update(np.round(env.unwrapped.heights, 10).tobytes())
    assert digest.hexdigest()[:16] == LANDSCAPE_FINGERPRINTS[level_id]


def test_every_registered_version_is_pinned():
    pinned = {f[0] for f in LEVEL_FINGERPRINTS} | {"Excavation-v0"}  # Excavation-v0: test_excavation_env.py
    assert pinned == set(LEVELS) == set(LANDSCAPE_FINGERPRINTS) | {"Excavation-v0"}


# ---------------------------------------------------------------- the generated table of levels
def test_table_of_levels_in_the_docs_is_generated_from_the_result():
    import importlib.util

    spec = importlib.util.spec_from_file_location("levels_table", ROOT / "benchmarks" / "env_studies" / "levels_table.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    result = json.loads(module.RESULT.read_text())
    text = module.DOC.read_text()
    assert module.replace_block(text, module.render(result)) == text, "run python -m benchmarks.env_studies.levels_table"
    assert list(result["levels"]) == list(LEVELS)  # every level measured, in the registry's order


def test_gymnasium_check_env_on_the_order_level():
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("ExcavationOrder-v1").unwrapped)
    assert [str(w.message) for w in caught] == []
