"""A GIF of one episode of a policy digging an ``Excavation-v0`` landscape (#26)::

    python -m sb3_qtopt.animation --policy planner -o planner.gif           # the rollout planner
    python -m sb3_qtopt.animation --policy scripted -o scripted.gif         # the scripted policy
    python -m sb3_qtopt.animation --algo qtopt -f rl-trained-agents/ -o qtopt.gif   # a trained agent, as enjoy finds it
    python -m sb3_qtopt.animation --algo sac --agent logs/sac/Excavation-v0_1/Excavation-v0.zip -o sac.gif
    python -m sb3_qtopt.animation --algo qtopt -f rl-trained-agents/ --beside planner -o qtopt_planner.gif

Every frame is the env's own ``render()`` (:mod:`excavation_env.render`), one per step from the reset to
the end of the episode (the last one held longer); ``--seed`` picks the landscape, so runs with the same
seed dig the same landscape; ``--beside`` puts a reference policy's episode on the same landscape next to
it, each panel titled, the shorter episode's last frame held. A trained agent acts deterministically on the
env kwargs it was trained with (the Zoo's ``config.yml`` and ``args.yml`` next to the model, read as
``rl_zoo3.enjoy`` reads them, e.g. its image size). Needs Pillow (the ``video`` extra).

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


#: height of the title strip above each panel of a side-by-side GIF, and the gap between the panels (pixels)
TITLE, GAP = 22, 6
TITLE_RGB, TITLE_TEXT_RGB = (30, 30, 30), (255, 255, 255)  # colours of write_gif's fixed palette


@dataclass(frozen=True)
class Episode:
    """One policy's episode in a GIF: its panel's title and its figures."""

    label: str
    steps: int
    episode_return: float
    task_progress: float
    is_success: bool


@dataclass(frozen=True)
class Animation:
    """What :func:`animate` wrote: the file, its frame count and the episode's figures (of ``beside``'s episode
    too, if any)."""

    path: Path
    frames: int
    episode_return: float
    task_progress: float
    is_success: bool
    bytes: int
    beside: Episode | None = None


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
    :param agent: the model's zip; its env kwargs come from the Zoo's ``<env>/config.yml`` and ``<env>/args.yml``
        beside it, if any, as ``rl_zoo3.enjoy`` reads them.
    :param folder: instead of ``agent``, a Zoo log or trained-agents folder, searched as ``rl_zoo3.enjoy`` does
        (the latest run ``<folder>/<algo>/<env>_<n>/<env>.zip``).
    :return: ``(model, env_kwargs)``.
    """
    import rl_zoo3
    from rl_zoo3.utils import EnvironmentName, get_model_path, get_saved_hyperparams

    if (agent is None) == (folder is None):
        raise ValueError("give exactly one of `agent` (a model zip) and `folder` (a Zoo folder)")
    if agent is None:
        _, model_path, _ = get_model_path(0, str(folder), algo, EnvironmentName(env_id))
        agent = model_path
    agent = Path(agent)
    if algo not in rl_zoo3.ALGOS:
        raise ValueError(f"unknown algo {algo!r}; the Zoo knows {sorted(rl_zoo3.ALGOS)}")
    # The env kwargs as rl_zoo3.enjoy reads them: the run's hyperparameters (config.yml, e.g. a sweep's
    # generated YAML), replaced by the training command's --env-kwargs (args.yml) when it gave some
    hyperparams, _ = get_saved_hyperparams(str(agent.parent / env_id), test_mode=True)
    env_kwargs: dict[str, Any] = dict(hyperparams.get("env_kwargs") or {})
    args_file = agent.parent / env_id / "args.yml"
    if args_file.is_file():
        with open(args_file) as file:
            given = yaml.unsafe_load(file).get("env_kwargs")  # the Zoo writes python tags
        if given is not None:
            env_kwargs = dict(given)
    # buffer_size=1: acting needs no replay buffer (rl_zoo3.enjoy does the same for its off-policy algos)
    model = rl_zoo3.ALGOS[algo].load(agent, buffer_size=1, device="cpu")
    return model, env_kwargs


def agent_label(model: Any) -> str:
    """A trained agent's panel title, read from the model's configuration, not from where it was found: its
    class name, then QtOpt's maxmin action selection and its critic regularizer where it has them
    (``"QtOpt + maxmin + CAT agent"``, ``"QtOpt agent"``, ``"SAC agent"``)."""
    parts = [type(model).__name__]
    if getattr(model.policy, "action_selection", None) == "maxmin":
        parts.append("maxmin")
    regularizer = getattr(model, "regularizer", None)
    if regularizer is not None:
        parts.append(type(regularizer).__name__)
    return " + ".join(parts) + " agent"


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


def _check_policy(policy: str | Any) -> None:
    if isinstance(policy, str) and policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; choose one of {POLICIES} or pass a model")


def episode(
    policy: str | Any, env_id: str, seed: int, env_kwargs: dict[str, Any] | None = None, label: str | None = None
) -> tuple[list[np.ndarray], Episode]:
    """The rendered frames (reset, then one per step) and the figures of one deterministic episode of
    ``policy`` (see :func:`animate`) from ``reset(seed=seed)``; ``label`` defaults to the policy's name."""
    _check_policy(policy)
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
    name = label or (policy if isinstance(policy, str) else type(policy).__name__)
    figures = Episode(name, len(frames) - 1, total, float(info.get("task_progress", 0.0)), bool(info.get("is_success", False)))
    return frames, figures


def side_by_side(panels: Sequence[tuple[Sequence[np.ndarray], str]]) -> list[np.ndarray]:
    """Frames of several episodes next to each other, each under a title strip with its label; a shorter
    episode's last frame is held until the longest one ends."""
    from excavation_env.render import draw_text

    length = max(len(frames) for frames, _ in panels)
    columns = []
    for frames, label in panels:
        width = frames[0].shape[1]
        title = np.empty((TITLE, width, 3), dtype=np.uint8)
        title[:] = TITLE_RGB
        draw_text(title, label, 6, (TITLE - 10) // 2, TITLE_TEXT_RGB)
        held = [*frames, *[frames[-1]] * (length - len(frames))]
        columns.append([np.concatenate([title, frame]) for frame in held])
    gap = np.empty((columns[0][0].shape[0], GAP, 3), dtype=np.uint8)
    gap[:] = TITLE_RGB
    out = []
    for step in range(length):
        parts = [part for column in columns for part in (column[step], gap)][:-1]
        out.append(np.concatenate(parts, axis=1))
    return out


def animate(
    policy: str | Any,
    out: Path | str,
    env_id: str = "Excavation-v0",
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    fps: float = 2.0,
    hold: int = 4,
    beside: str | None = None,
    labels: tuple[str, str] | None = None,
) -> Animation:
    """Run one deterministic episode of ``policy`` from ``reset(seed=seed)`` and write its frames as a GIF.

    :param policy: one of :data:`POLICIES` or an object with SB3's ``predict`` (a trained model).
    :param out: the GIF's path.
    :param env_kwargs: keyword arguments of the env (a trained agent's, e.g. its ``image_size``); ``beside``'s
        episode runs on the same env.
    :param fps: frames per second.
    :param hold: how many frame durations the last frame stays.
    :param beside: one of :data:`POLICIES`, whose episode on the same landscape is shown to the right.
    :param labels: the panels' titles with ``beside`` (default: the policies' names).
    """
    if fps <= 0 or not np.isfinite(fps):
        raise ValueError(f"`fps` must be a positive number, got {fps!r}")
    _check_policy(policy)
    if beside is not None and beside not in POLICIES:
        raise ValueError(f"unknown policy beside {beside!r}; choose one of {POLICIES}")
    first, second = labels or (None, None)
    frames, figures = episode(policy, env_id, seed, env_kwargs, first)
    other = None
    if beside is not None:
        other_frames, other = episode(beside, env_id, seed, env_kwargs, second)
        frames = side_by_side([(frames, figures.label), (other_frames, other.label)])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    durations = [round(1000 / fps)] * (len(frames) - 1) + [round(hold * 1000 / fps)]
    write_gif(frames, out, durations)
    return Animation(
        path=out,
        frames=len(frames),
        episode_return=figures.episode_return,
        task_progress=figures.task_progress,
        is_success=figures.is_success,
        bytes=out.stat().st_size,
        beside=other,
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
    parser.add_argument("--beside", choices=POLICIES, help="a reference policy on the same landscape, to the right")
    parser.add_argument("-o", "--out", type=Path, required=True, help="the GIF to write")
    parser.add_argument(
        "--label", help="the first panel's title with --beside (default: the policy's name, or the agent's "
        "configuration: 'QtOpt + maxmin + CAT agent')",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if (args.policy is None) == (args.algo is None):
        parser.error("give either --policy or --algo (with --agent or -f)")
    if args.label is not None and args.beside is None:
        parser.error(f"--label {args.label!r} titles the first of two panels: give --beside too")
    if args.policy is not None:
        policy: Any = args.policy
        env_kwargs: dict[str, Any] = {}
    else:
        policy, env_kwargs = trained_agent(args.algo, args.agent, args.folder, args.env)
    labels = None
    if args.beside is not None:
        other = args.beside + (" (the ceiling)" if args.beside == "planner" else "")
        labels = (args.label or args.policy or agent_label(policy), other)
    result = animate(
        policy, args.out, env_id=args.env, seed=args.seed, env_kwargs=env_kwargs, fps=args.fps, beside=args.beside,
        labels=labels,
    )  # fmt: skip
    print(
        f"Wrote {result.path} ({result.frames} frames, {result.bytes / 1e3:.0f} kB): return {result.episode_return:.2f},"
        f" task progress {100 * result.task_progress:.0f} %, success {'yes' if result.is_success else 'no'}"
        f" ({args.env}, reset(seed={args.seed}))"
    )
    if result.beside is not None:
        b = result.beside
        print(
            f"Beside it, {b.label}: return {b.episode_return:.2f}, task progress {100 * b.task_progress:.0f} %,"
            f" success {'yes' if b.is_success else 'no'}"
        )


if __name__ == "__main__":
    main()
