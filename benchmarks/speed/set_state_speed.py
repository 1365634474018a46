"""The cost of restoring a simulator state: ``ExcavationEnv.set_state`` (checked, for user calls) and the
planner's unchecked ``_restore``, and what it is in a :class:`~excavation_env.planning.RolloutPlanner` decision.

Usage::

    python -m benchmarks.speed.set_state_speed [--decisions 6] [--repeats 5000]

Prints the median time of one restore of each kind, the restores and the wall time per planner decision on
``ExcavationOrder-v1`` (seed 0), and a digest of the planner's actions, which must not change with the path.
Run it on the code before a change too (e.g. ``git archive <commit> excavation_env | tar -x -C /tmp/before``,
then from the repository root ``PYTHONPATH=/tmp/before:$PWD python -P -m benchmarks.speed.set_state_speed``:
``-P`` keeps the current folder, whose ``excavation_env`` would come first, off ``sys.path``).
"""

from __future__ import annotations

import argparse
import hashlib
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import excavation_env
from excavation_env.planning import RolloutPlanner


def median_us(fn: Callable[[], object], repeats: int) -> float:
    times = np.empty(repeats)
    for k in range(repeats):
        start = time.perf_counter_ns()
        fn()
        times[k] = time.perf_counter_ns() - start
    return float(np.median(times) / 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--decisions", type=int, default=6, help="planner decisions timed")
    parser.add_argument("--repeats", type=int, default=5000, help="restores timed")
    args = parser.parse_args()
    print(f"excavation_env from {excavation_env.__file__}")
    env = gym.make("ExcavationOrder-v1")
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    assert isinstance(base, excavation_env.ExcavationEnv)
    base.step(np.array([0.0, 0.3, 1.0], np.float32))
    state = base.get_state()
    print(f"set_state (checked): {median_us(lambda: base.set_state(state), args.repeats):.1f} us")
    restore = getattr(base, "_restore", None)
    if restore is not None:
        print(f"_restore (the planner's, unchecked): {median_us(lambda: restore(state), args.repeats):.1f} us")
    obs, _ = env.reset(seed=0)
    planner = RolloutPlanner(env, seed=0)
    calls = {"n": 0}
    for name in ("set_state", "_restore"):
        method = getattr(base, name, None)
        if method is not None:

            def counted(s: dict[str, Any], method: Callable[[dict[str, Any]], None] = method) -> None:
                calls["n"] += 1
                method(s)

            setattr(base, name, counted)
    actions, seconds = [], []
    for _ in range(args.decisions):
        start = time.perf_counter()
        action, _ = planner.predict(obs)
        seconds.append(time.perf_counter() - start)
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    digest = hashlib.sha256(np.concatenate(actions).tobytes()).hexdigest()[:16]
    print(
        f"planner: {calls['n'] / len(actions):.0f} restores and {np.median(seconds) * 1e3:.0f} ms (median) per "
        f"decision over {len(actions)} decisions; actions digest {digest}"
    )


if __name__ == "__main__":
    main()
