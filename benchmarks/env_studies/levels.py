"""Measure every registered excavation level the same way (#23): multimodality, reference policies, speed.

For each level of :data:`excavation_env.levels.LEVELS` and each of ``--landscapes`` unseen landscapes
(reset seeds ``--seed-start`` ...; the default 600000-600099 is used by no training run, no intermediate
evaluation (1,000,000+), no Q-estimate (2,000,000+), no final evaluation (3,000,000 + i) and no other
result in the repository):

- **Policies.** One episode each of the random, greedy (32 candidates), scripted policies and the rollout
  planner (:class:`excavation_env.planning.RolloutPlanner`, default settings), through the package's
  evaluation loop: success rate and task progress (mean, worst episode).
- **States.** The scripted policy's episode is replayed, timing every ``reset`` and ``step`` (unwrapped
  env), and ``--states`` (3) of the states it visits are drawn uniformly at random (seeded by the
  landscape), so that the fractions are shares of visited states; each is put in its episode phase by
  its task progress (early < 0.3, mid 0.3-0.7, late >= 0.7).
- **One-step multimodality.** For every drawn state, the bucket fill of a ``--fill-grid`` grid of actions
  over (a1, a2, a3); the state is multimodal when the actions within ``--tolerance`` (5 %) of the best
  fill form two or more connected regions (6-neighbour, each at least ``--min-cells`` cells). The
  first drawn state of every ``--detail-every``-th landscape (every 2nd: 50 states of 100 landscapes) is
  scored again on the finer ``--fine-grid``. (Sized to fit an hour on a shared 2-core machine: the
  value measure of one state costs as many simulated steps as a planner episode.)
- **Value multimodality.** For that first state, each action of the coarser ``--value-grid`` is scored by
  its fill plus the return of the scripted policy afterwards (the value the planner maximizes at depth
  1, a fixed policy's action value), with the same region count.

Fractions come with 95 % intervals from a bootstrap over landscapes (``scipy.stats.bootstrap``, states of
one landscape resampled together). The result is one file, ``benchmarks/env_studies/results/levels.json``, written
after every level; ``python -m benchmarks.env_studies.levels_table`` regenerates the table of levels in
``docs/environment.md`` from it.

    OMP_NUM_THREADS=1 python -m benchmarks.env_studies.levels                    # all levels, 100 landscapes
    python -m benchmarks.env_studies.levels --landscapes 3 --out /tmp/levels.json  # a cost estimate
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
from scipy import ndimage, stats

import excavation_env  # noqa: F401  (registers the levels)
from excavation_env import ExcavationEnv, evaluation
from excavation_env.levels import LEVELS
from excavation_env.planning import RolloutPlanner
from excavation_env.policies import GreedyPolicy, RandomPolicy, ScriptedPolicy

RESULTS = Path(__file__).resolve().parent / "results"
PHASES = ("early", "mid", "late")  # task progress < 0.3, 0.3-0.7, >= 0.7
POLICIES = ("planner", "scripted", "greedy", "random")
SIX_NEIGHBOURS = ndimage.generate_binary_structure(3, 1)


def phase_of(progress: float) -> str:
    return "early" if progress < 0.3 else ("mid" if progress < 0.7 else "late")


def action_grid(shape: tuple[int, int, int]) -> np.ndarray:
    axes = [np.linspace(-1.0, 1.0, n) for n in shape]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)


def regions(scores: np.ndarray, tolerance: float, min_cells: int) -> int:
    """Connected regions (6-neighbour) of at least ``min_cells`` grid cells within ``tolerance`` of the best."""
    best = scores.max()
    if best <= 0:
        return 0
    labels, _ = ndimage.label(scores >= (1 - tolerance) * best, structure=SIX_NEIGHBOURS)
    sizes = np.bincount(labels.ravel())[1:]
    return int(np.sum(sizes >= min_cells))


def fill_scores(env: ExcavationEnv, state: dict, shape: tuple[int, int, int]) -> np.ndarray:
    env.set_state(state)
    return np.array([env.predict_fill(a) for a in action_grid(shape)]).reshape(shape)


def value_scores(env: ExcavationEnv, planner: RolloutPlanner, state: dict, shape: tuple[int, int, int]) -> np.ndarray:
    """Fill of each action plus the scripted policy's return afterwards (the planner's rollout value)."""
    planner._limit = planner.step_limit()
    values = []
    for action in action_grid(shape):
        env.set_state(state)
        _, fill, terminated, _, _ = env.step(action)
        child = env.get_state()
        done = terminated or child["steps"] >= planner._limit
        values.append(float(fill) + (0.0 if done else planner._rollout(child)))
    return np.array(values).reshape(shape)


def policy_episodes(env: gym.Env, seed: int) -> dict[str, dict[str, Any]]:
    out = {}
    for name in POLICIES:
        actor: Any = {
            "planner": lambda: RolloutPlanner(env, seed),
            "scripted": lambda: ScriptedPolicy(env, seed),
            "greedy": lambda: GreedyPolicy(env, seed, n_candidates=32),
            "random": lambda: RandomPolicy(env, seed),
        }[name]()
        start = time.perf_counter()
        episode = evaluation.run_episode(actor, env, seed)
        out[name] = {
            "task_progress": episode.task_progress,
            "success": bool(episode.is_success),
            "return": episode.total_return,
            "length": episode.length,
            "seconds": time.perf_counter() - start,
        }
    return out


def scripted_states(env: gym.Env, seed: int) -> tuple[list[tuple[str, float, dict]], float, list[float]]:
    """The states the scripted policy visits (phase, progress, state), its reset time and its step times."""
    base = cast(ExcavationEnv, env.unwrapped)
    start = time.perf_counter()
    obs, info = base.reset(seed=seed)
    reset_seconds = time.perf_counter() - start
    policy = ScriptedPolicy(env)
    states, step_seconds = [], []
    limit = env.spec.max_episode_steps if env.spec is not None else None
    while True:
        states.append((phase_of(info["task_progress"]), info["task_progress"], base.get_state()))
        action = policy.predict(obs)[0]
        start = time.perf_counter()
        obs, _, terminated, _, info = base.step(action)
        step_seconds.append(time.perf_counter() - start)
        if terminated or (limit is not None and len(step_seconds) >= limit):
            return states, reset_seconds, step_seconds


def fraction(per_landscape: list[tuple[int, int]]) -> dict[str, Any]:
    """Share of multimodal states with a 95 % bootstrap interval over landscapes: (multimodal, states) pairs."""
    pairs = np.array([p for p in per_landscape if p[1] > 0], dtype=float).reshape(-1, 2)
    if len(pairs) == 0:
        return {"states": 0, "fraction": None, "interval": None}
    value = float(pairs[:, 0].sum() / pairs[:, 1].sum())
    if len(pairs) < 2 or value in (0.0, 1.0):
        interval = [value, value]  # (no spread to resample)
    else:
        result = stats.bootstrap(
            (pairs[:, 0], pairs[:, 1]),
            lambda m, n: m.sum() / n.sum(),
            paired=True,
            vectorized=False,
            n_resamples=2000,
            method="percentile",
            random_state=np.random.default_rng(0),
        )
        interval = [float(result.confidence_interval.low), float(result.confidence_interval.high)]
    return {"states": int(pairs[:, 1].sum()), "fraction": value, "interval": interval}


def summarise(records: list[dict]) -> dict[str, Any]:
    summary: dict[str, Any] = {"landscapes": len(records), "policies": {}, "multimodal": {}}
    for name in POLICIES:
        progress = np.array([r["policies"][name]["task_progress"] for r in records])
        summary["policies"][name] = {
            "success_rate": float(np.mean([r["policies"][name]["success"] for r in records])),
            "mean_task_progress": float(progress.mean()),
            "worst_task_progress": float(progress.min()),
            "mean_length": float(np.mean([r["policies"][name]["length"] for r in records])),
            "mean_seconds": float(np.mean([r["policies"][name]["seconds"] for r in records])),
        }
    for measure in ("fill", "fill_fine", "value"):
        out = {}
        for phase in ("all", *PHASES):
            pairs = []
            for r in records:
                chosen = [s for s in r["states"] if measure in s and (phase == "all" or s["phase"] == phase)]
                pairs.append((sum(s[measure] >= 2 for s in chosen), len(chosen)))
            out[phase] = fraction(pairs)
        summary["multimodal"][measure] = out
    # the same states at both resolutions: does the count depend on the grid?
    both = [s for r in records for s in r["states"] if "fill_fine" in s]
    summary["multimodal"]["coarse_vs_fine_same_states"] = {
        "states": len(both),
        "coarse": float(np.mean([s["fill"] >= 2 for s in both])) if both else None,
        "fine": float(np.mean([s["fill_fine"] >= 2 for s in both])) if both else None,
        "agree": float(np.mean([(s["fill"] >= 2) == (s["fill_fine"] >= 2) for s in both])) if both else None,
    }
    resets = [r["reset_seconds"] for r in records]
    steps = [t for r in records for t in r["step_seconds"]]
    summary["speed"] = {
        "reset_median_ms": 1e3 * float(np.median(resets)),
        "step_median_ms": 1e3 * float(np.median(steps)),
        "step_mean_ms": 1e3 * float(np.mean(steps)),
        "steps_timed": len(steps),
    }
    return summary


def measure_level(level_id: str, args: argparse.Namespace) -> dict[str, Any]:
    env = gym.make(level_id)
    base = cast(ExcavationEnv, env.unwrapped)
    value_planner = RolloutPlanner(env, seed=0)  # only its rollout of the scripted policy is used
    records = []
    for k in range(args.landscapes):
        seed = args.seed_start + k
        record: dict[str, Any] = {"seed": seed, "policies": policy_episodes(env, seed)}
        visited, record["reset_seconds"], record["step_seconds"] = scripted_states(env, seed)
        # states drawn uniformly from the visited ones, so that the fractions are shares of visited states
        rng = np.random.default_rng(seed)
        drawn = rng.choice(len(visited), size=min(args.states, len(visited)), replace=False)
        record["states"] = []
        for rank, index in enumerate(drawn):
            phase, progress, state = visited[int(index)]
            entry: dict[str, Any] = {"phase": phase, "task_progress": progress, "step": state["steps"]}
            entry["fill"] = regions(fill_scores(base, state, args.fill_grid), args.tolerance, args.min_cells)
            if rank == 0 and k % args.detail_every == 0:  # the costly measures: one state, some landscapes
                fine = fill_scores(base, state, args.fine_grid)
                entry["fill_fine"] = regions(fine, args.tolerance, args.min_cells)
                values = value_scores(base, value_planner, state, args.value_grid)
                entry["value"] = regions(values, args.tolerance, args.min_cells)
            record["states"].append(entry)
        records.append(record)
        if args.verbose:
            p = record["policies"]
            print(
                f"  {level_id} seed {seed}: planner {p['planner']['task_progress']:.3f}"
                f" scripted {p['scripted']['task_progress']:.3f} greedy {p['greedy']['task_progress']:.3f}"
                f" states {[(s['phase'], s['fill'], s.get('value')) for s in record['states']]}",
                flush=True,
            )
    env.close()
    level = LEVELS[level_id]
    return {
        "settings": dict(level.settings),
        "pile": level.pile,
        "differs": level.differs,
        "summary": summarise(records),
        "landscapes": records,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", default=list(LEVELS), choices=list(LEVELS))
    parser.add_argument("--landscapes", type=int, default=100)
    parser.add_argument("--seed-start", type=int, default=600_000)
    parser.add_argument("--states", type=int, default=3, help="visited states drawn per landscape")
    parser.add_argument(
        "--detail-every", type=int, default=2, help="fine grid and value measure on every k-th landscape's first state"
    )
    parser.add_argument("--fill-grid", type=int, nargs=3, default=[31, 25, 5])
    parser.add_argument("--fine-grid", type=int, nargs=3, default=[41, 33, 5])
    parser.add_argument("--value-grid", type=int, nargs=3, default=[11, 9, 2])
    parser.add_argument("--tolerance", type=float, default=0.05)
    parser.add_argument("--min-cells", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "levels.json")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args()
    for name in ("fill_grid", "fine_grid", "value_grid"):
        setattr(args, name, tuple(getattr(args, name)))

    out: dict[str, Any] = {
        "command": "python -m benchmarks.env_studies.levels " + " ".join(sys.argv[1:]),
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "seeds": [args.seed_start, args.seed_start + args.landscapes - 1],
        "host": {"cpus": os.cpu_count(), "python": platform.python_version(), "load_avg_1min_at_start": os.getloadavg()[0]},
        "levels": {},
    }
    started = time.perf_counter()
    for level_id in args.levels:
        level_start = time.perf_counter()
        result = measure_level(level_id, args)
        result["wall_seconds"] = time.perf_counter() - level_start
        result["load_avg_1min_at_end"] = os.getloadavg()[0]
        out["levels"][level_id] = result
        out["wall_seconds"] = time.perf_counter() - started
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1))
        s = result["summary"]
        mm = s["multimodal"]
        print(
            f"{level_id:22s} fill {mm['fill']['all']['fraction']:.2f} {mm['fill']['all']['interval']}"
            f" value {mm['value']['all']['fraction']} {mm['value']['all']['interval']} | "
            + " ".join(f"{p} {q['success_rate']:.2f}/{q['mean_task_progress']:.3f}" for p, q in s["policies"].items())
            + f" | reset {s['speed']['reset_median_ms']:.1f} ms step {s['speed']['step_median_ms']:.2f} ms"
            + f" ({result['wall_seconds'] / 60:.1f} min)",
            flush=True,
        )
    print(f"wrote {args.out} ({out['wall_seconds'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
