"""sb3_qtopt.animation: the GIF shows the episode's own frames (a trained agent's GIF: tests/test_trained_agents.py)."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image, ImageSequence

from excavation_env.policies import ScriptedPolicy
from sb3_qtopt.animation import animate, main


def decoded(path: Path) -> list[np.ndarray]:
    with Image.open(path) as image:
        return [np.asarray(frame.convert("RGB")).astype(int) for frame in ImageSequence.Iterator(image)]


def test_the_gif_holds_the_rendered_frames_of_the_episode(tmp_path: Path) -> None:
    result = animate("scripted", tmp_path / "scripted.gif", seed=3, fps=4.0)
    env = gym.make("Excavation-v0", render_mode="rgb_array")
    policy = ScriptedPolicy(env, seed=3)
    obs, _ = env.reset(seed=3)
    expected: list[Any] = [env.render()]
    done, total = False, 0.0
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.predict(obs, deterministic=True)[0])
        expected.append(env.render())
        total += float(reward)
        done = terminated or truncated
    frames = decoded(result.path)
    assert result.frames == len(frames) == len(expected) > 2
    assert result.episode_return == pytest.approx(total) and result.task_progress == pytest.approx(info["task_progress"])
    for frame, rendered in zip(frames, expected, strict=True):
        error = np.abs(frame - rendered.astype(int))
        # 63 colours: the soil shades are approximated, every other pixel exact
        assert error.mean() < 4.0 and (error.max(axis=2) == 0).mean() > 0.5
        # the text, bars and legend exactly: the status line and legend, the fill and progress bars
        assert error[300:344].max() == 0 and error[:300, 384 : 384 + 110].max() == 0
    # consecutive frames differ where the episode changed them (a GIF of the first frame repeated would not)
    assert all(np.abs(a - b).max() > 0 for a, b in itertools.pairwise(frames))
    with Image.open(result.path) as image:
        assert image.info["loop"] == 0 and image.info["duration"] == 250


def test_bad_arguments_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown policy 'planer'"):
        animate("planer", tmp_path / "x.gif")
    with pytest.raises(ValueError, match="`fps`"):
        animate("random", tmp_path / "x.gif", fps=0)
    with pytest.raises(SystemExit):
        main(["--policy", "random", "--algo", "qtopt", "-o", str(tmp_path / "x.gif")])
