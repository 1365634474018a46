"""A GIF of one episode of a policy digging an ``Excavation-v0`` landscape (#26)::

    python -m sb3_qtopt.animation --policy planner -o planner.gif           # the rollout planner
    python -m sb3_qtopt.animation --policy scripted -o scripted.gif         # the scripted policy
    python -m sb3_qtopt.animation --algo qtopt -f rl-trained-agents/ -o qtopt.gif   # a trained agent, as enjoy finds it
    python -m sb3_qtopt.animation --algo sac --agent logs/sac/Excavation-v0_1/Excavation-v0.zip -o sac.gif

Every frame is the env's own ``render()`` (:mod:`excavation_env.render`), one per step from the reset to
the end of the episode (the last one held longer); ``--seed`` picks the landscape, so runs with the same
seed dig the same landscape. A trained agent acts deterministically on the env kwargs it was trained
with (the Zoo's ``args.yml`` next to the model, e.g. its image size). Needs Pillow (the ``video`` extra).

rl_zoo3.record_video writes MP4s of a Zoo agent but neither GIFs nor the reference policies, hence this.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

#: the reference policies of excavation_env besides trained agents
POLICIES = ("planner", "scripted", "greedy", "random")


@dataclass(frozen=True)
class Animation:
    """What :func:`animate` wrote: the file, its frame count and the episode's figures."""

    path: Path
    frames: int
    episode_return: float
    task_progress: float
    is_success: bool
    bytes: int


def _reference_policy(name: str, env: gym.Env, seed: int) -> Any:
    if name == "planner":
        from excavation_env.planning import RolloutPlanner

        return RolloutPlanner(env, seed=seed)
    from excavation_env.policies import make_policy

    return make_policy(name, env, seed)


def trained_agent(
    algo: str, agent: Path | str | None = None, folder: Path | str | None = None, env_id: str = "Excavation-v0"
) -> tuple[Any, dict[str, Any]]:
    """Load a trained agent and the env kwargs it was trained with.

    :param algo: the Zoo's algorithm name (``qtopt``, ``sac``, ``td3``, ...).
    :param agent: the model's zip; its env kwargs come from the Zoo's ``<env>/args.yml`` beside it, if any.
    :param folder: instead of ``agent``, a Zoo log or trained-agents folder, searched as ``rl_zoo3.enjoy`` does
        (the latest run ``<folder>/<algo>/<env>_<n>/<env>.zip``).
    :return: ``(model, env_kwargs)``.
    """
    import rl_zoo3
    from rl_zoo3.utils import EnvironmentName, get_model_path

    if (agent is None) == (folder is None):
        raise ValueError("give exactly one of `agent` (a model zip) and `folder` (a Zoo folder)")
    if agent is None:
        _, model_path, _ = get_model_path(0, str(folder), algo, EnvironmentName(env_id))
        agent = model_path
    agent = Path(agent)
    if algo not in rl_zoo3.ALGOS:
        raise ValueError(f"unknown algo {algo!r}; the Zoo knows {sorted(rl_zoo3.ALGOS)}")
    args_file = agent.parent / env_id / "args.yml"
    env_kwargs: dict[str, Any] = {}
    if args_file.is_file():
        with open(args_file) as file:
            env_kwargs = dict(yaml.unsafe_load(file).get("env_kwargs") or {})  # the Zoo writes python tags
    # buffer_size=1: acting needs no replay buffer (rl_zoo3.enjoy does the same for its off-policy algos)
    model = rl_zoo3.ALGOS[algo].load(agent, buffer_size=1, device="cpu")
    return model, env_kwargs


def write_gif(frames: Sequence[np.ndarray], path: Path, durations: Sequence[int], colors: int = 63) -> None:
    """Write RGB ``frames`` as a looping GIF, each frame storing only the pixels that changed.

    Hand-rolled on Pillow (which imageio's GIF writer also uses) because those writers store the whole
    bounding box of what changed, and here the bars and the status line change at every step, so the box
    is most of the frame: 2.3x the size. One palette for all frames: the frame's fixed colours (text, bars,
    legend, stroke) exactly, and ``colors`` minus those from a median cut of the first, middle and last
    frames, without dithering; the pixels equal to the previous frame's are transparent.
    """
    from PIL import Image

    from excavation_env import render

    fixed = [(255, 255, 255), (200, 200, 200), (60, 60, 60), (30, 30, 30), (0, 0, 0), tuple(render.RETENTION_BLUE.astype(int))]
    fixed += [render.FILL_RGB, render.PROGRESS_RGB, render.DUG_RGB, render.PLANNED_RGB]
    montage = Image.fromarray(np.concatenate([frames[0], frames[len(frames) // 2], frames[-1]]))
    cut = montage.quantize(colors=colors - len(fixed), method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    palette = [int(c) for rgb in fixed for c in rgb] + cut.getpalette()[: 3 * (colors - len(fixed))]  # type: ignore[index]
    # the last index, transparent, and the rest of the 256: a magenta that no frame uses, so none maps there
    palette += [255, 0, 255] * (256 - len(palette) // 3)
    reference = Image.new("P", (1, 1))
    reference.putpalette(palette)
    images, previous = [], None
    for frame in frames:
        index = np.asarray(Image.fromarray(frame).quantize(palette=reference, dither=Image.Dither.NONE))
        assert index.max() < colors, "a frame colour mapped to the transparent index"
        stored = index.copy()
        if previous is not None:
            stored[index == previous] = colors
        previous = index
        image = Image.frombytes("P", (index.shape[1], index.shape[0]), stored.astype(np.uint8).tobytes())
        image.putpalette(palette)
        images.append(image)
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=list(durations), loop=0, transparency=colors, disposal=1
    )


def animate(
    policy: str | Any,
    out: Path | str,
    env_id: str = "Excavation-v0",
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    fps: float = 2.0,
    hold: int = 4,
) -> Animation:
    """Run one deterministic episode of ``policy`` from ``reset(seed=seed)`` and write its frames as a GIF.

    :param policy: one of :data:`POLICIES` or an object with SB3's ``predict`` (a trained model).
    :param out: the GIF's path.
    :param env_kwargs: keyword arguments of the env (a trained agent's, e.g. its ``image_size``).
    :param fps: frames per second.
    :param hold: how many frame durations the last frame stays.
    """
    if fps <= 0 or not np.isfinite(fps):
        raise ValueError(f"`fps` must be a positive number, got {fps!r}")
    if isinstance(policy, str) and policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; choose one of {POLICIES} or pass a model")
    env = gym.make(env_id, render_mode="rgb_array", **(env_kwargs or {}))
    actor = _reference_policy(policy, env, seed) if isinstance(policy, str) else policy
    obs, info = env.reset(seed=seed)
    frames: list[Any] = [env.render()]
    total, done = 0.0, False
    while not done:
        action, _ = actor.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        frames.append(env.render())
        done = terminated or truncated
    env.close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    durations = [round(1000 / fps)] * (len(frames) - 1) + [round(hold * 1000 / fps)]
    write_gif(frames, out, durations)
    return Animation(
        path=out,
        frames=len(frames),
        episode_return=total,
        task_progress=float(info.get("task_progress", 0.0)),
        is_success=bool(info.get("is_success", False)),
        bytes=out.stat().st_size,
    )


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", choices=POLICIES, help="a reference policy of excavation_env")
    parser.add_argument("--algo", help="a trained agent's algorithm (qtopt, sac, td3, ...), with --agent or -f")
    parser.add_argument("--agent", type=Path, help="the trained agent's model zip")
    parser.add_argument("-f", "--folder", type=Path, help="a Zoo log / trained-agents folder, searched as enjoy does")
    parser.add_argument("--env", default="Excavation-v0", help="env id (default: Excavation-v0)")
    parser.add_argument("--seed", type=int, default=0, help="the landscape: reset(seed=SEED) (default: 0)")
    parser.add_argument("--fps", type=float, default=2.0, help="frames per second (default: 2)")
    parser.add_argument("-o", "--out", type=Path, required=True, help="the GIF to write")
    args = parser.parse_args(argv)
    if (args.policy is None) == (args.algo is None):
        parser.error("give either --policy or --algo (with --agent or -f)")
    if args.policy is not None:
        policy: Any = args.policy
        env_kwargs: dict[str, Any] = {}
    else:
        policy, env_kwargs = trained_agent(args.algo, args.agent, args.folder, args.env)
    result = animate(policy, args.out, env_id=args.env, seed=args.seed, env_kwargs=env_kwargs, fps=args.fps)
    print(
        f"Wrote {result.path} ({result.frames} frames, {result.bytes / 1e3:.0f} kB): return {result.episode_return:.2f},"
        f" task progress {100 * result.task_progress:.0f} %, success {'yes' if result.is_success else 'no'}"
        f" ({args.env}, reset(seed={args.seed}))"
    )


if __name__ == "__main__":
    main()
