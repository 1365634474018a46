"""Return, task progress and success rate of the reference policies on Excavation-v0.

Usage::

    python -m benchmarks.env_studies.reference_policies                       # 100 episodes each, seeds 0..99
    python -m benchmarks.env_studies.reference_policies --episodes 20 --policies scripted greedy
    python -m benchmarks.env_studies.reference_policies --env-kwargs '{"pile_shape": "layer"}' --tag layer

Writes ``reference_policies[_TAG].json`` and ``.md`` (a Markdown table) to ``--out-dir``
(default ``benchmarks/env_studies/results/``). Episode ``i`` of every policy starts from ``reset(seed=seed + i)``,
so all policies face the same landscapes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from excavation_env.policies import POLICIES, evaluate_excavation


def markdown_table(rows: list[dict], command: str) -> str:
    lines = [
        "| policy | episodes | return (mean ± std) | task progress (mean ± std) | success rate | episode length |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['policy']} | {r['n_episodes']} | {r['mean_return']:.2f} ± {r['std_return']:.2f} "
            f"| {r['mean_task_progress']:.3f} ± {r['std_task_progress']:.3f} | {r['success_rate']:.2f} "
            f"| {r['mean_ep_length']:.1f} |"
        )
    return "\n".join(lines) + f"\n\nProduced by `{command}`.\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policies", nargs="+", default=["random", "scripted", "greedy"], choices=sorted(POLICIES))
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON dict of Excavation-v0 kwargs")
    parser.add_argument("--greedy-candidates", type=int, default=32, help="candidate actions of the greedy planner")
    parser.add_argument("--tag", default="", help="suffix of the output file names")
    parser.add_argument("--out-dir", type=Path, default=Path(__file__).parent / "results")
    args = parser.parse_args()

    rows = []
    for name in args.policies:
        start = time.perf_counter()
        policy_kwargs = {"n_candidates": args.greedy_candidates} if name == "greedy" else {}
        result = evaluate_excavation(name, args.episodes, args.seed, policy_kwargs, **args.env_kwargs)
        if name == "greedy":
            result["policy"] = f"greedy (K={args.greedy_candidates})"
        result["wall_time_s"] = time.perf_counter() - start
        rows.append(result)
        print(
            f"{name:9s} return {result['mean_return']:6.2f} ± {result['std_return']:5.2f}  "
            f"progress {result['mean_task_progress']:.3f} ± {result['std_task_progress']:.3f}  "
            f"success {result['success_rate']:.2f}  length {result['mean_ep_length']:5.1f}  "
            f"({result['wall_time_s']:.0f} s)"
        )
    command = "python -m benchmarks.env_studies.reference_policies " + " ".join(
        [f"--episodes {args.episodes}", f"--seed {args.seed}", "--policies " + " ".join(args.policies)]
        + ([f"--greedy-candidates {args.greedy_candidates}"] if "greedy" in args.policies else [])
        + ([f"--env-kwargs '{json.dumps(args.env_kwargs)}'"] if args.env_kwargs else [])
        + ([f"--tag {args.tag}"] if args.tag else [])
    )
    stem = "reference_policies" + (f"_{args.tag}" if args.tag else "")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    payload = {"command": command, "env_kwargs": args.env_kwargs, "results": rows}
    (args.out_dir / f"{stem}.json").write_text(json.dumps(payload, indent=2) + "\n")
    table = markdown_table(rows, command)
    (args.out_dir / f"{stem}.md").write_text(table)
    print(table)


if __name__ == "__main__":
    main()
