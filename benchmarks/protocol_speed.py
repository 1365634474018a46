"""Training speed at the CPU protocol's own configuration (issue #10, item 2).

The configuration of ``sb3_qtopt.experiments.protocols`` ``"cpu"`` / ``"cpu_long"``: Excavation-v0 with
``image_size=(36, 44)``, ``CnnPolicy`` with ``policy_kwargs=dict(net_arch=[256, 256])`` (the same critic
for all four algorithms), batch 64, ``train_freq = gradient_steps = 1``, one torch thread. Compared:
QtOpt + maxmin + CAT (``epsilon=1.0``, as in ``hyperparams/qtopt.yml``), plain QtOpt
(``action_selection="single"``, no regularizer), stock SB3 TD3 and SAC.

Every repeat runs ``learn(steps)`` (acting, env step, replay buffer, gradient step, SB3 bookkeeping) of
each model in turn, the order alternating between repeats, and records the wall time and the process CPU
time (``time.process_time``, more robust than wall time on a shared machine) per step. It prints the
median [min, max] over repeats and the ratios of the medians against the goals (QtOpt + maxmin + CAT
>= 0.8x TD3's steps/s, plain QtOpt >= 1.5x), and writes them to ``--output``::

    OMP_NUM_THREADS=1 python benchmarks/protocol_speed.py --repeats 7 --steps 40 \\
        --output benchmarks/results/protocol_speed.json

``--breakdown`` instead runs each model for ``--steps`` steps with every stage of the loop wrapped in a
CPU-time accumulator (exclusive times: a stage's time excludes the stages nested in it) and prints where
the time of one step goes: acting (``predict``), env step, replay buffer add / sample, the regions of
``QtOpt.train`` (TD target with its CEM, TD forward, CAT prepare, TD update, CAT loss and update),
backward passes, optimizer steps, soft updates, logging, the rest of SB3's loop; and the cost of one
``TaskEvalCallback`` evaluation (10 episodes, 20 Q states), amortized over the protocol's 2,500 steps::

    OMP_NUM_THREADS=1 python benchmarks/protocol_speed.py --breakdown --steps 150 \\
        --output benchmarks/results/protocol_speed_breakdown.json

``--head-chunks`` times the CEM head alone (``SplitQHead``, 64 states x 64 candidates, the TD target's
search) for several ``SplitQHead.CHUNK_ELEMENTS``, interleaved, and checks that all give the same bits::

    OMP_NUM_THREADS=1 python benchmarks/protocol_speed.py --head-chunks --repeats 25 \\
        --output benchmarks/results/protocol_speed_head_chunks.json
"""

import argparse
import contextlib
import functools
import json
import os
import platform
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3 import SAC, TD3

from sb3_qtopt import QtOpt
from sb3_qtopt.qtopt.policies import SplitQHead, critic_features, preprocess_critic_obs

IMAGE_SIZE = (36, 44)
POLICY_KWARGS: dict[str, Any] = dict(net_arch=[256, 256])
COMMON: dict[str, Any] = dict(batch_size=64, learning_rate=3e-4, gamma=0.99, tau=0.005, train_freq=1, gradient_steps=1)
CAT_KWARGS: dict[str, Any] = dict(epsilon=1.0, xi=1e-6, adversary="max_q", virtual_target="conservative")
CAT_MAXMIN: dict[str, Any] = dict(action_selection="maxmin", critic_regularizer="cat", critic_regularizer_kwargs=CAT_KWARGS)
PLAIN: dict[str, Any] = dict(action_selection="single", critic_regularizer=None)
FUSED_ADAM: dict[str, Any] = dict(policy_kwargs=dict(optimizer_kwargs=dict(fused=True)))
#: The QtOpt variants by name: QtOpt arguments on top of COMMON; a "policy_kwargs" entry is merged into POLICY_KWARGS
QTOPT_VARIANTS: dict[str, dict[str, Any]] = {
    "qtopt_maxmin_cat": CAT_MAXMIN,
    "qtopt_plain": PLAIN,
    # opt-in, changes numerics: bfloat16 CEM scoring; torch's fused Adam (rounding-level differences)
    "qtopt_maxmin_cat_bf16": {**CAT_MAXMIN, "cem_dtype": "bfloat16"},
    "qtopt_plain_bf16": {**PLAIN, "cem_dtype": "bfloat16"},
    "qtopt_maxmin_cat_fused_adam": {**CAT_MAXMIN, **FUSED_ADAM},
    "qtopt_plain_fused_adam": {**PLAIN, **FUSED_ADAM},
    # issue #10 item 4 ablation: one CNN per critic
    "qtopt_maxmin_cat_separate": {**CAT_MAXMIN, "policy_kwargs": dict(separate_critic_networks=True)},
    # the CEM head's chunk size before issue #10 (4 MB instead of 1 MB; same numbers): an in-process A/B
    "qtopt_maxmin_cat_chunk4mb": {**CAT_MAXMIN, "chunk_elements": 1 << 20},
    "qtopt_plain_chunk4mb": {**PLAIN, "chunk_elements": 1 << 20},
}
#: SplitQHead.CHUNK_ELEMENTS of each QtOpt model (a class attribute: set before each of the model's calls)
CHUNK_ELEMENTS: dict[int, int] = {}
GOALS = {"qtopt_maxmin_cat/td3": 0.8, "qtopt_plain/td3": 1.5}


def make_env() -> gym.Env:
    import excavation_env  # noqa: F401  (registers Excavation-v0)

    return gym.make("Excavation-v0", image_size=IMAGE_SIZE)


def build(name: str, learning_starts: int, seed: int = 0) -> Any:
    kwargs: dict[str, Any] = dict(
        COMMON, buffer_size=learning_starts + 20_000, learning_starts=learning_starts, seed=seed, device="cpu"
    )
    if name in QTOPT_VARIANTS:
        variant = dict(QTOPT_VARIANTS[name])
        policy_kwargs = {**POLICY_KWARGS, **variant.pop("policy_kwargs", {})}
        chunk_elements = variant.pop("chunk_elements", SplitQHead.CHUNK_ELEMENTS)
        model = QtOpt("CnnPolicy", make_env(), policy_kwargs=policy_kwargs, **variant, **kwargs)
        CHUNK_ELEMENTS[id(model)] = chunk_elements
        return model
    algos: dict[str, Any] = {"td3": TD3, "sac": SAC}
    if name in algos:
        return algos[name]("CnnPolicy", make_env(), policy_kwargs=dict(POLICY_KWARGS), **kwargs)
    raise ValueError(f"unknown algorithm {name!r}: one of {[*QTOPT_VARIANTS, *algos]}")


def summary(values: list[float]) -> dict[str, Any]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "all": values}


def learn(model: Any, steps: int) -> None:
    default = SplitQHead.CHUNK_ELEMENTS
    SplitQHead.CHUNK_ELEMENTS = CHUNK_ELEMENTS.get(id(model), default)
    try:
        model.learn(steps, reset_num_timesteps=False)
    finally:
        SplitQHead.CHUNK_ELEMENTS = default


def time_interleaved(models: dict[str, Any], repeats: int, steps: int) -> dict[str, dict[str, Any]]:
    names = list(models)
    wall: dict[str, list[float]] = {name: [] for name in names}
    cpu: dict[str, list[float]] = {name: [] for name in names}
    for rep in range(repeats):
        for name in names if rep % 2 == 0 else reversed(names):
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            learn(models[name], steps)
            wall[name].append(steps / (time.perf_counter() - start_wall))
            cpu[name].append(1e3 * (time.process_time() - start_cpu) / steps)
        print(f"repeat {rep}: " + ", ".join(f"{n} {wall[n][-1]:.2f}/s {cpu[n][-1]:.1f} ms" for n in names), flush=True)
    return {name: {"steps_per_s": summary(wall[name]), "cpu_ms_per_step": summary(cpu[name])} for name in names}


class StageTimer:
    """Exclusive CPU time per stage: wrapped callables and ``region`` blocks, nested ones subtracted."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list[Any]] = []  # [stage, start, time of nested stages]

    @contextlib.contextmanager
    def region(self, stage: str) -> Iterator[None]:
        frame: list[Any] = [stage, time.process_time(), 0.0]
        self._stack.append(frame)
        try:
            yield
        finally:
            self._stack.pop()
            elapsed = time.process_time() - frame[1]
            self.totals[stage] += elapsed - frame[2]
            self.calls[stage] += 1
            if self._stack:
                self._stack[-1][2] += elapsed

    def wrap(self, stage: str, func: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            with self.region(stage):
                return func(*args, **kwargs)

        return wrapper


def instrument(model: Any, timer: StageTimer) -> None:
    """Wrap the stages of ``model``'s loop (instance attributes, so other models stay untouched)."""
    from sb3_qtopt.qtopt import qtopt as qtopt_module

    model.train = timer.wrap("gradient step: other (forward passes, losses, bookkeeping)", model.train)
    model.predict = timer.wrap("acting (predict)", model.predict)
    env = model.get_env()
    env.step_wait = timer.wrap("env step (VecEnv)", env.step_wait)
    model.replay_buffer.add = timer.wrap("replay buffer add", model.replay_buffer.add)
    model.replay_buffer.sample = timer.wrap("replay buffer sample", model.replay_buffer.sample)
    model.logger.dump = timer.wrap("logging (logger.dump)", model.logger.dump)
    optimizers = [model.critic.optimizer] + ([model.actor.optimizer] if hasattr(model, "actor") else [])
    for optimizer in optimizers:
        optimizer.step = timer.wrap("optimizer step (Adam)", optimizer.step)
    if isinstance(model, QtOpt):
        # The record_function regions of QtOpt.train become timed regions
        # record_function is a class: mypy rejects assigning a function to it
        qtopt_module.record_function = lambda name: timer.region(f"QtOpt.train region {name}")  # type: ignore[assignment,misc]


@contextlib.contextmanager
def global_stages(timer: StageTimer) -> Iterator[None]:
    """Stages reached through module functions: backward passes and soft updates."""
    import stable_baselines3.sac.sac as sac_module
    import stable_baselines3.td3.td3 as td3_module

    from sb3_qtopt.qtopt import qtopt as qtopt_module

    saved = (th.Tensor.backward, th.autograd.grad, qtopt_module.polyak_update, td3_module.polyak_update)
    th.Tensor.backward = timer.wrap("backward passes (autograd)", th.Tensor.backward)  # type: ignore[method-assign]
    th.autograd.grad = timer.wrap("backward passes (autograd)", th.autograd.grad)
    soft = timer.wrap("soft target update (polyak_update)", qtopt_module.polyak_update)
    qtopt_module.polyak_update = td3_module.polyak_update = sac_module.polyak_update = soft  # type: ignore[assignment]
    try:
        yield
    finally:
        th.Tensor.backward, th.autograd.grad, qtopt_module.polyak_update, td3_module.polyak_update = saved  # type: ignore[method-assign]
        sac_module.polyak_update = saved[2]


def evaluation_ms(model: Any) -> float:
    """CPU ms of one TaskEvalCallback evaluation as in the protocol (10 episodes, 20 Q states)."""
    import tempfile

    from sb3_qtopt.experiments.callbacks import TaskEvalCallback

    with tempfile.TemporaryDirectory() as log_dir:
        callback = TaskEvalCallback(eval_freq=10**9, n_eval_episodes=10, n_q_states=20, log_path=log_dir)
        callback.init_callback(model)
        start = time.process_time()
        callback._evaluate()
        return 1e3 * (time.process_time() - start)


def breakdown(names: list[str], steps: int, learning_starts: int) -> dict[str, Any]:
    results: dict[str, Any] = {}
    for name in names:
        model = build(name, learning_starts)
        model.learn(learning_starts + 2)
        learn(model, 20)  # warm-up
        timer = StageTimer()
        instrument(model, timer)
        with global_stages(timer):
            start = time.process_time()
            with timer.region("SB3 loop: other (collect_rollouts, callbacks, schedules)"):
                learn(model, steps)
            total = 1e3 * (time.process_time() - start) / steps
        stages = {stage: 1e3 * t / steps for stage, t in sorted(timer.totals.items(), key=lambda kv: -kv[1])}
        try:
            eval_ms = evaluation_ms(model)
        except Exception as error:  # the evaluation needs the experiments package
            print(f"{name}: evaluation not timed ({error!r})", file=sys.stderr)
            eval_ms = float("nan")
        results[name] = {
            "cpu_ms_per_step": total,
            "stages_ms_per_step": stages,
            "evaluation_cpu_ms": eval_ms,
            "evaluation_ms_per_step_at_eval_freq_2500": eval_ms / 2500,
        }
        print(
            f"== {name}: {total:.1f} CPU ms per step (learn), one evaluation {eval_ms:.0f} CPU ms "
            f"({eval_ms / 2500:.2f} ms per step at eval_freq 2500)"
        )
        for stage, ms in stages.items():
            print(f"  {stage:66s} {ms:7.2f} ms {100 * ms / total:5.1f} %")
    return results


def head_chunks(repeats: int, learning_starts: int) -> dict[str, Any]:
    """Seconds per CEM-head call (64 states x 64 candidates) by chunk size, interleaved; bit-identity checked."""
    model = build("qtopt_maxmin_cat", learning_starts)
    model.learn(learning_starts + 2)
    data = model.replay_buffer.sample(COMMON["batch_size"])
    critic = model.critic_target
    generator = th.Generator().manual_seed(0)
    candidates = th.rand(COMMON["batch_size"], 64, 3, generator=generator) * 2 - 1
    heads: dict[tuple[int, tuple[int, ...]], SplitQHead] = {}
    with th.no_grad():
        features = critic_features(critic, preprocess_critic_obs(critic, data.next_observations))
        for chunk_elements in (1 << 16, 1 << 17, 1 << 18, 1 << 19, 1 << 20, 1 << 22):
            indices: tuple[int, ...]
            for indices in ((0, 1), (0,)):
                head = SplitQHead(critic, features, indices)
                head.CHUNK_ELEMENTS = chunk_elements
                heads[(chunk_elements, indices)] = head
        reference: dict[tuple[int, ...], th.Tensor] = {
            indices: heads[(1 << 20, indices)](candidates) for indices in ((0, 1), (0,))
        }
        identical = all(th.equal(head(candidates), reference[key[1]]) for key, head in heads.items())
        times: dict[tuple[int, tuple[int, ...]], list[float]] = {key: [] for key in heads}
        for _ in range(repeats):
            for key, head in heads.items():
                start = time.process_time()
                head(candidates)
                times[key].append(1e3 * (time.process_time() - start))
    results: dict[str, Any] = {"bit_identical_to_4mb": identical, "cpu_ms_per_call": {}}
    print(f"CEM head, {COMMON['batch_size']} states x 64 candidates; all chunk sizes bit-identical: {identical}")
    for (chunk_elements, indices), values in times.items():
        states = max(1, chunk_elements // (len(indices) * 256 * 64))
        label = f"{len(indices)} critic(s), chunk {chunk_elements * 4 >> 10} KB = {states} states"
        results["cpu_ms_per_call"][label] = summary(values)
        print(f"  {label:44s} {statistics.median(values):6.2f} [{min(values):.2f}, {max(values):.2f}] CPU ms")
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--steps", type=int, default=40, help="timed steps per repeat and algorithm")
    parser.add_argument("--learning-starts", type=int, default=200)
    parser.add_argument("--algos", nargs="+", default=["qtopt_maxmin_cat", "qtopt_plain", "td3", "sac"])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the protocol uses 1)")
    parser.add_argument("--breakdown", action="store_true", help="CPU time per stage of the loop instead of steps/s")
    parser.add_argument("--head-chunks", action="store_true", help="time the CEM head by chunk size instead")
    parser.add_argument("--output", default="benchmarks/results/protocol_speed.json")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)
    results: dict[str, Any] = {
        "config": {"image_size": IMAGE_SIZE, "policy_kwargs": POLICY_KWARGS, "common": COMMON, "cat_kwargs": CAT_KWARGS},
        "machine": {
            "python": platform.python_version(),
            "torch": th.__version__,
            "threads": th.get_num_threads(),
            "cpu": platform.processor() or platform.machine(),
            "load_average_start": os.getloadavg(),
        },
        "args": vars(args),
    }
    if args.head_chunks:
        results["head_chunks"] = head_chunks(args.repeats, args.learning_starts)
    elif args.breakdown:
        results["breakdown"] = breakdown(args.algos, args.steps, args.learning_starts)
    else:
        models = {}
        for name in args.algos:
            model = build(name, args.learning_starts)
            model.learn(args.learning_starts + 2)
            learn(model, 10)  # warm-up
            models[name] = model
        timings = time_interleaved(models, args.repeats, args.steps)
        results["timings"] = timings
        print(f"\nmedian [min, max] over {args.repeats} repeats of {args.steps} steps, {args.threads} torch thread(s):")
        for name, t in timings.items():
            w, c = t["steps_per_s"], t["cpu_ms_per_step"]
            print(
                f"  {name:28s} {w['median']:6.2f} [{w['min']:.2f}, {w['max']:.2f}] steps/s   "
                f"{c['median']:6.1f} [{c['min']:.1f}, {c['max']:.1f}] CPU ms/step"
            )
        ratios: dict[str, dict[str, float]] = {}
        for base in ("td3", "sac"):
            if base not in timings:
                continue
            for name in timings:
                if name.startswith("qtopt"):
                    ratios[f"{name}/{base}"] = {
                        "steps_per_s": timings[name]["steps_per_s"]["median"] / timings[base]["steps_per_s"]["median"],
                        "cpu": timings[base]["cpu_ms_per_step"]["median"] / timings[name]["cpu_ms_per_step"]["median"],
                    }
        results["ratios"] = ratios
        print("ratios of medians (steps/s; CPU time per step, inverted):")
        for key, ratio in ratios.items():
            goal = GOALS.get(key)
            status = "" if goal is None else f"  goal >= {goal}: {'met' if min(ratio.values()) >= goal else 'NOT met'}"
            print(f"  {key:34s} {ratio['steps_per_s']:.2f} (wall)  {ratio['cpu']:.2f} (CPU){status}")
    results["machine"]["load_average_end"] = os.getloadavg()
    with open(args.output, "w") as f:
        json.dump(results, f, indent=2)
    print(f"load average {results['machine']['load_average_start']} -> {results['machine']['load_average_end']}")


if __name__ == "__main__":
    main()
