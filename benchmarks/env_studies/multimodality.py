"""How often do states of real episodes have several separated near-optimal actions? (#12)

For states visited by the scripted policy (every ``--every``-th step of ``--episodes`` episodes per
level, reset seeds from ``--seed-start``), it scores a dense action grid and counts the connected
regions (6-neighbour connectivity on the grid) of near-optimal actions, those within ``--tolerance``
(5 %) of the best one:

- by the one-step bucket fill (``predict_fill``) on a ``--fill-grid`` grid over (a1, a2, a3);
- by the planner's value, fill + the return of the scripted policy afterwards (the value the
  :class:`excavation_env.planning.RolloutPlanner` maximizes at depth 1), on the coarser ``--value-grid``
  grid, for ``--value-states`` states of each level spread over its episodes.

Regions smaller than ``--min-cells`` grid cells are not counted (single cells at the edge of the
tolerance would otherwise count as modes). Prints, for every level and episode phase, the mean number
of regions and the fraction of states with two or more, and writes ``benchmarks/env_studies/results/multimodality.json``.

    python -m benchmarks.env_studies.multimodality
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import deque
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

import excavation_env  # noqa: F401
from excavation_env import ExcavationEnv
from excavation_env.planning import RolloutPlanner
from excavation_env.policies import ScriptedPolicy

RESULTS = Path(__file__).resolve().parent / "results"

LEVELS: dict[str, tuple[str, dict[str, Any]]] = {
    "Excavation-v0 mounds": ("Excavation-v0", {"pile_shape": "mounds"}),
    "Excavation-v0 layer": ("Excavation-v0", {"pile_shape": "layer"}),
    "ExcavationOrder-v0": ("ExcavationOrder-v0", {}),
}


def grid(shape: tuple[int, int, int]) -> np.ndarray:
    axes = [np.linspace(-1.0, 1.0, n) for n in shape]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).astype(np.float32)


def count_regions(mask: np.ndarray, min_cells: int) -> int:
    """Connected regions (6-neighbour) of ``True`` cells with at least ``min_cells`` cells."""
    seen = np.zeros_like(mask, dtype=bool)
    regions = 0
    for start in zip(*np.nonzero(mask), strict=True):
        if seen[start]:
            continue
        seen[start] = True
        queue, size = deque([start]), 0
        while queue:
            cell = queue.popleft()
            size += 1
            for axis in range(mask.ndim):
                for delta in (-1, 1):
                    nxt = list(cell)
                    nxt[axis] += delta
                    if 0 <= nxt[axis] < mask.shape[axis]:
                        t = tuple(nxt)
                        if mask[t] and not seen[t]:
                            seen[t] = True
                            queue.append(t)
        regions += size >= min_cells
    return regions


def _action(out: object) -> np.ndarray:
    return np.asarray(out[0] if isinstance(out, tuple) else out, dtype=np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", default=list(LEVELS))
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--every", type=int, default=4, help="score every k-th state of an episode")
    parser.add_argument("--seed-start", type=int, default=300_000)
    parser.add_argument("--fill-grid", type=int, nargs=3, default=[31, 25, 5])
    parser.add_argument("--value-grid", type=int, nargs=3, default=[11, 9, 2])
    parser.add_argument("--value-states", type=int, default=5)
    parser.add_argument("--tolerance", type=float, default=0.05)
    parser.add_argument("--min-cells", type=int, default=2)
    parser.add_argument("--tag", default="")
    args = parser.parse_args()

    fill_actions = grid(tuple(args.fill_grid)).reshape(-1, 3)
    value_actions = grid(tuple(args.value_grid)).reshape(-1, 3)
    out: dict = {"args": vars(args), "load_avg_1min_at_start": os.getloadavg()[0], "levels": {}}
    started = time.perf_counter()
    for name in args.levels:
        env_id, kwargs = LEVELS[name]
        env = gym.make(env_id, **kwargs)
        base = cast(ExcavationEnv, env.unwrapped)
        planner = RolloutPlanner(env, seed=0)  # only its rollout value is used here
        states = []
        for episode in range(args.episodes):
            obs, info = env.reset(seed=args.seed_start + episode)
            policy = ScriptedPolicy(env)
            step, done = 0, False
            while not done:
                if step % args.every == 0:
                    states.append((episode, step, info["task_progress"], base.get_state()))
                obs, _, terminated, truncated, info = env.step(_action(policy.predict(obs)))
                step += 1
                done = terminated or truncated
        records = []
        # the value grid is costly (a rollout per action): spread its states over the episodes and phases
        valued = set(np.linspace(0, len(states) - 1, min(args.value_states, len(states))).astype(int).tolist())
        for k, (episode, step, progress, state) in enumerate(states):
            base.set_state(state)
            fills = np.array([base.predict_fill(a) for a in fill_actions]).reshape(args.fill_grid)
            best = fills.max()
            record = {"episode": episode, "step": step, "task_progress": progress, "best_fill": float(best)}
            record["fill_regions"] = count_regions(fills >= (1 - args.tolerance) * best, args.min_cells) if best > 0 else 0
            record["fill_near_optimal_fraction"] = float(np.mean(fills >= (1 - args.tolerance) * best)) if best > 0 else 0.0
            if args.value_states > 0 and k in valued:
                planner._limit = planner.step_limit()
                values = []
                for a in value_actions:
                    base.set_state(state)
                    _, fill, terminated, truncated, _ = base.step(a)
                    child = base.get_state()
                    done = terminated or truncated or child["steps"] >= planner._limit
                    values.append(float(fill) + (0.0 if done else planner._rollout(child)))
                values_arr = np.array(values).reshape(args.value_grid)
                top = values_arr.max()
                record["best_value"] = float(top)
                record["value_regions"] = count_regions(values_arr >= (1 - args.tolerance) * top, args.min_cells)
            records.append(record)
        base.set_state(states[0][3])
        env.close()

        def phase(r: dict) -> str:
            return (
                "early (progress < 0.3)"
                if r["task_progress"] < 0.3
                else ("mid (0.3-0.7)" if r["task_progress"] < 0.7 else "late (>= 0.7)")
            )

        summary = {}
        for label in ("all", "early (progress < 0.3)", "mid (0.3-0.7)", "late (>= 0.7)"):
            chosen = [r for r in records if label == "all" or phase(r) == label]
            if not chosen:
                continue
            row = {
                "states": len(chosen),
                "mean_fill_regions": float(np.mean([r["fill_regions"] for r in chosen])),
                "fraction_fill_multimodal": float(np.mean([r["fill_regions"] >= 2 for r in chosen])),
                "mean_near_optimal_fraction": float(np.mean([r["fill_near_optimal_fraction"] for r in chosen])),
            }
            valued_records = [r for r in chosen if "value_regions" in r]
            if valued_records:
                row["value_states"] = len(valued_records)
                row["mean_value_regions"] = float(np.mean([r["value_regions"] for r in valued_records]))
                row["fraction_value_multimodal"] = float(np.mean([r["value_regions"] >= 2 for r in valued_records]))
            summary[label] = row
            line = (
                f"{name:22s} {label:22s} {row['states']:3d} states: fill regions {row['mean_fill_regions']:.2f},"
                f" >= 2 regions in {row['fraction_fill_multimodal']:.0%},"
                f" near-optimal {row['mean_near_optimal_fraction']:.1%} of the grid"
            )
            if valued_records:
                line += (
                    f" | value ({row['value_states']} states): regions {row['mean_value_regions']:.2f},"
                    f" >= 2 in {row['fraction_value_multimodal']:.0%}"
                )
            print(line, flush=True)
        out["levels"][name] = {"env_id": env_id, "env_kwargs": kwargs, "summary": summary, "states": records}
        out["wall_seconds"] = time.perf_counter() - started
        RESULTS.mkdir(exist_ok=True)
        path = RESULTS / (f"multimodality_{args.tag}.json" if args.tag else "multimodality.json")
        path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path} ({out['wall_seconds'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
