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
from excavation_env.render import draw_text
from sb3_qtopt.animation import GAP, TITLE, TITLE_RGB, agent_label, animate, episode, main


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


def test_beside_shows_both_episodes_on_the_same_landscape_under_their_titles(tmp_path: Path) -> None:
    result = animate("scripted", tmp_path / "two.gif", seed=3, beside="greedy", labels=("scripted", "greedy (2)"))
    left, scripted = episode("scripted", "Excavation-v0", 3)
    right, greedy = episode("greedy", "Excavation-v0", 3)
    assert left[0].tobytes() == right[0].tobytes()  # the same landscape at the reset
    assert result.beside is not None and result.beside.label == "greedy (2)"
    assert (result.beside.task_progress, result.beside.steps) == (greedy.task_progress, greedy.steps)
    assert result.task_progress == scripted.task_progress
    frames = decoded(result.path)
    height, width, _ = left[0].shape
    assert result.frames == len(frames) == max(len(left), len(right))
    assert frames[0].shape == (TITLE + height, 2 * width + GAP, 3)
    for step, frame in enumerate(frames):
        for panel, (episode_frames, label) in enumerate(((left, "scripted"), (right, "greedy (2)"))):
            x = panel * (width + GAP)
            title = np.empty((TITLE, width, 3), dtype=np.uint8)
            title[:] = TITLE_RGB
            draw_text(title, label, 6, 6)
            assert np.array_equal(frame[:TITLE, x : x + width], title)  # the title strip exactly
            # the panel's own frame, the shorter episode's last one held (bars and status line exact)
            rendered = episode_frames[min(step, len(episode_frames) - 1)].astype(int)
            error = np.abs(frame[TITLE:, x : x + width] - rendered)
            assert error.mean() < 4.0 and error[300:344].max() == 0 and error[:300, 384 : 384 + 110].max() == 0
        assert (frame[:, width : width + GAP] == TITLE_RGB).all()
    # the command line's --label titles the first panel
    main(["--policy", "scripted", "--seed", "3", "--beside", "greedy", "--label", "mine", "-o", str(tmp_path / "cli.gif")])
    cli = decoded(tmp_path / "cli.gif")
    title = np.empty((TITLE, width, 3), dtype=np.uint8)
    title[:] = TITLE_RGB
    draw_text(title, "mine", 6, 6)
    assert np.array_equal(cli[0][:TITLE, :width], title)


def test_bad_arguments_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown policy 'planer'"):
        animate("planer", tmp_path / "x.gif")
    with pytest.raises(ValueError, match="`fps`"):
        animate("random", tmp_path / "x.gif", fps=0)
    with pytest.raises(SystemExit):
        main(["--policy", "random", "--algo", "qtopt", "-o", str(tmp_path / "x.gif")])
    with pytest.raises(SystemExit):  # a title for a panel that a single-episode GIF does not have
        main(["--policy", "random", "--label", "mine", "-o", str(tmp_path / "x.gif")])
    with pytest.raises(ValueError, match="unknown policy beside 'planer'"):
        animate("random", tmp_path / "x.gif", beside="planer")


@pytest.mark.parametrize(
    ("algo", "kwargs", "label"),
    [
        ("qtopt", {}, "QtOpt + maxmin + CAT agent"),  # QtOpt's defaults
        ("qtopt", {"critic_regularizer": None}, "QtOpt + maxmin agent"),
        ("qtopt", {"critic_regularizer": None, "policy_kwargs": {"action_selection": "single"}}, "QtOpt agent"),
        ("sac", {}, "SAC agent"),
    ],
)
def test_an_agent_is_titled_by_its_configuration(algo: str, kwargs: dict[str, Any], label: str) -> None:
    from stable_baselines3 import SAC

    from sb3_qtopt import QtOpt

    model = {"qtopt": QtOpt, "sac": SAC}[algo]("MlpPolicy", "Pendulum-v1", buffer_size=10, seed=0, **kwargs)
    assert agent_label(model) == label
    for char in set(label) - {" "}:  # the title's bitmap font draws every character (unknown ones are blank)
        strip = np.zeros((TITLE, 20, 3), dtype=np.uint8)
        draw_text(strip, char, 0, 0)
        assert strip.any(), f"{char!r} is drawn as a blank"
