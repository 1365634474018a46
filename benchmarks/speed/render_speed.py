"""Time of one ``render()`` frame (rgb_array) of Excavation-v0, optionally against another renderer (#13).

    python -m benchmarks.speed.render_speed
    git show 7817ced:excavation_env/render.py > /tmp/render_before.py  # the renderer before #13's labels
    python -m benchmarks.speed.render_speed --compare /tmp/render_before.py   # before/after on the same machine

The frames are drawn on the states of a scripted episode (seed 0); with ``--compare`` the two renderers
alternate frame by frame, so that a change of the machine's load affects both alike. Prints the median
and p90 time per frame and writes ``benchmarks/speed/results/render_speed.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from excavation_env import ExcavationEnv
from excavation_env import render as current
from excavation_env.policies import ScriptedPolicy

RESULTS = Path(__file__).resolve().parent / "results"


def load(path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location("render_compared", path)
    if spec is None or spec.loader is None:
        raise ValueError(f"`--compare` must be a Python file, got {path!r}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--compare", default=None, help="path of another render.py to time alongside")
    args = parser.parse_args()

    env = ExcavationEnv(render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    policy = ScriptedPolicy(env)
    states = [env.get_state()]
    for _ in range(12):
        out = policy.predict(obs)
        obs, _, terminated, truncated, _ = env.step(out[0] if isinstance(out, tuple) else out)
        states.append(env.get_state())
        if terminated or truncated:
            break
    renderers: dict[str, ModuleType] = {"current": current}
    if args.compare:
        renderers["compared"] = load(args.compare)
    times: dict[str, list[float]] = {name: [] for name in renderers}
    shapes = {}
    for k in range(args.frames):
        env.set_state(states[k % len(states)])
        for name, module in renderers.items():
            t0 = time.perf_counter_ns()
            frame = module.draw_frame(env)
            times[name].append((time.perf_counter_ns() - t0) / 1e6)
            shapes[name] = list(frame.shape)
    result: dict[str, Any] = {"frames": args.frames, "load_avg_1min": os.getloadavg()[0], "renderers": {}}
    for name, values in times.items():
        row: dict[str, Any] = {
            "median_ms": float(np.median(values)),
            "p90_ms": float(np.percentile(values, 90)),
            "frame_shape": shapes[name],
        }
        result["renderers"][name] = row
        print(f"{name:9s} {row['median_ms']:.1f} ms median, {row['p90_ms']:.1f} ms p90, frame {tuple(row['frame_shape'])}")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "render_speed.json").write_text(json.dumps(result, indent=1))
    print(f"load average {result['load_avg_1min']:.1f}; wrote {RESULTS / 'render_speed.json'}")


if __name__ == "__main__":
    main()
