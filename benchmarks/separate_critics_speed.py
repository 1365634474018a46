"""Cost of separate critic networks (one CNN per critic, issue #24 item 1) against SB3's shared critic CNN.

At the CPU protocol's configuration (Excavation-v0 with ``image_size=(36, 44)``, NatureCNN features and a
``[256, 256]`` critic head, two critics, batch 64, ``train_freq = gradient_steps = 1``, a replay buffer that
holds the whole run, one torch thread), for TD3, SAC, plain QtOpt and QtOpt + maxmin + CAT, each with the
shared critic CNN (SB3's ``ContinuousCritic``; stock ``CnnPolicy``) and with separate critic networks
(``separate_critic_networks=True``: :class:`sb3_qtopt.baselines.TD3CnnPolicy` / ``SACCnnPolicy``, QtOpt's
``CnnPolicy``), it reports

- the process CPU time of one training step (``model.train(1, 64)``: sampling, TD target, critic and actor
  updates, soft updates), timed ``--steps`` steps at a time, the models interleaved in an order that
  alternates between repeats; the median [min, max] over ``--repeats``;
- the FLOPs of one training step (``torch.utils.flop_counter.FlopCounterMode``, forward and backward,
  averaged over two steps for TD3's delayed actor update);
- per algorithm, the ratio separate / shared of both;
- the CPU time of the work separate critics add, timed in the same loop: one more NatureCNN (critic 2's)
  forward pass on the batch without gradient (the TD target) and forward + backward passes with gradient
  (the TD loss; SAC's actor loss too), with its Adam step; and the separate step it predicts, the shared
  step plus those passes (:data:`EXTRA_PASSES`); and two CNNs run one after the other against one grouped
  convolution (:class:`ExtraCNNPasses`). A measured separate step near the prediction leaves no
  overhead to remove; it can exceed the FLOP ratio because a convolution FLOP costs more CPU time than a
  FLOP of the CEM's large matrix products, which dominate QtOpt's shared step.

::

    OMP_NUM_THREADS=1 python benchmarks/separate_critics_speed.py --repeats 9 --steps 20 \\
        --output benchmarks/results/separate_critics_speed.json
"""

import argparse
import functools
import json
import os
import platform
import statistics
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.torch_layers import NatureCNN
from torch.nn import functional as F
from torch.utils.flop_counter import FlopCounterMode

import excavation_env  # noqa: F401  (registers Excavation-v0)
from sb3_qtopt import QtOpt
from sb3_qtopt.baselines import SACCnnPolicy, TD3CnnPolicy

IMAGE_SIZE = (36, 44)
COMMON: dict[str, Any] = dict(batch_size=64, learning_rate=3e-4, gamma=0.99, tau=0.005, train_freq=1, gradient_steps=1)
QTOPT_NET: dict[str, Any] = dict(net_arch=[256, 256])
ACTOR_CRITIC_NET: dict[str, Any] = dict(net_arch=dict(pi=[256, 256], qf=[256, 256]))
SEPARATE: dict[str, Any] = dict(separate_critic_networks=True)
CAT_MAXMIN: dict[str, Any] = dict(
    critic_regularizer="cat",
    critic_regularizer_kwargs=dict(epsilon=1.0, xi=1e-6, adversary="max_q", virtual_target="conservative"),
)
PLAIN: dict[str, Any] = dict(critic_regularizer=None)
MAXMIN: dict[str, Any] = dict(action_selection="maxmin")  # the policy's (policy_kwargs)
SINGLE: dict[str, Any] = dict(action_selection="single")
#: name -> (algorithm, policy, policy_kwargs, algorithm arguments on top of COMMON)
CONFIGS: dict[str, tuple[Any, Any, dict[str, Any], dict[str, Any]]] = {
    "td3": (TD3, "CnnPolicy", ACTOR_CRITIC_NET, {}),
    "td3_separate": (TD3, TD3CnnPolicy, {**ACTOR_CRITIC_NET, **SEPARATE}, {}),
    "sac": (SAC, "CnnPolicy", ACTOR_CRITIC_NET, {}),
    "sac_separate": (SAC, SACCnnPolicy, {**ACTOR_CRITIC_NET, **SEPARATE}, {}),
    "qtopt_plain": (QtOpt, "CnnPolicy", {**QTOPT_NET, **SINGLE}, PLAIN),
    "qtopt_plain_separate": (QtOpt, "CnnPolicy", {**QTOPT_NET, **SINGLE, **SEPARATE}, PLAIN),
    "qtopt_maxmin_cat": (QtOpt, "CnnPolicy", {**QTOPT_NET, **MAXMIN}, CAT_MAXMIN),
    "qtopt_maxmin_cat_separate": (QtOpt, "CnnPolicy", {**QTOPT_NET, **MAXMIN, **SEPARATE}, CAT_MAXMIN),
}


#: The critic-2 CNN passes a separate-critic training step adds: (forward without gradient, forward + backward)
EXTRA_PASSES: dict[str, tuple[int, int]] = {
    "td3": (1, 1),  # TD target; TD loss (the actor loss uses critic 1 only, as in SB3)
    "sac": (1, 2),  # TD target; TD loss and actor loss (min over both critics, SB3 backpropagates into both)
    "qtopt_plain": (1, 1),  # TD target; TD loss
}


class ExtraCNNPasses:
    """
    Times the passes of one more critic CNN (NatureCNN, 512 features) on a batch of protocol observations.

    Also two CNNs fused into one grouped convolution (``groups=2``, the first layer's input repeated): the
    one way to run both critics' CNNs as one pass, since they have different weights; it gives the same
    features (to float rounding) and is timed against the two CNNs run one after the other.
    """

    def __init__(self, batch_size: int, seed: int = 0) -> None:
        env = gym.make("Excavation-v0", image_size=IMAGE_SIZE)
        env.observation_space.seed(seed)
        th.manual_seed(seed)
        self.cnns = [NatureCNN(env.observation_space, features_dim=512) for _ in range(2)]
        self.optimizer = th.optim.Adam(self.cnns[0].parameters(), lr=3e-4)
        obs = np.stack([env.observation_space.sample() for _ in range(batch_size)])
        self.obs = th.as_tensor(obs).float() / 255.0
        separate, grouped = self._two_separate(), self._two_grouped()
        for a, b in zip(separate, grouped, strict=True):
            th.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)

    def forward(self) -> None:
        with th.no_grad():
            self.cnns[0](self.obs)

    def forward_backward(self) -> None:
        self.optimizer.zero_grad()
        self.cnns[0](self.obs).pow(2).mean().backward()
        self.optimizer.step()

    def _two_separate(self) -> list[th.Tensor]:
        return [cnn(self.obs) for cnn in self.cnns]

    def _two_grouped(self) -> list[th.Tensor]:
        layers = [[m for m in cnn.cnn if isinstance(m, th.nn.Conv2d)] for cnn in self.cnns]
        x = self.obs.repeat(1, len(self.cnns), 1, 1)
        for convs in zip(*layers, strict=True):
            weight, bias = th.cat([c.weight for c in convs]), th.cat([c.bias for c in convs])
            x = th.relu(F.conv2d(x, weight, bias, stride=convs[0].stride, groups=len(convs)))
        return [cnn.linear(part.flatten(1)) for cnn, part in zip(self.cnns, x.chunk(len(self.cnns), dim=1), strict=True)]

    def two_separate_forward_backward(self) -> None:
        sum(f.pow(2).mean() for f in self._two_separate()).backward()  # type: ignore[union-attr]

    def two_grouped_forward_backward(self) -> None:
        sum(f.pow(2).mean() for f in self._two_grouped()).backward()  # type: ignore[union-attr]


def build(name: str, fill: int, timed_steps: int, seed: int = 0) -> Any:
    """The model ``name`` of :data:`CONFIGS` with ``fill`` random transitions in its buffer (which holds the run)."""
    algo, policy, policy_kwargs, kwargs = CONFIGS[name]
    env = gym.make("Excavation-v0", image_size=IMAGE_SIZE)
    model = algo(
        policy,
        env,
        policy_kwargs=dict(policy_kwargs),
        buffer_size=fill + timed_steps + 10,
        learning_starts=fill,
        seed=seed,
        device="cpu",
        **COMMON,
        **kwargs,
    )
    model.learn(fill)  # random actions, no training (num_timesteps never exceeds learning_starts): sets up the logger
    return model


def train_flops(model: Any, steps: int = 2) -> float:
    """FLOPs of one ``model.train(1, 64)`` (forward and backward), averaged over ``steps`` steps."""
    counter = FlopCounterMode(display=False)
    with counter:
        for _ in range(steps):
            model.train(1, COMMON["batch_size"])
    return counter.get_total_flops() / steps


def summary(values: list[float]) -> dict[str, Any]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "all": values}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--steps", type=int, default=20, help="training steps per model and repeat")
    parser.add_argument("--fill", type=int, default=300, help="random transitions in each buffer before timing")
    parser.add_argument("--models", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--output", default="benchmarks/results/separate_critics_speed.json")
    args = parser.parse_args()
    th.set_num_threads(1)
    load_start = os.getloadavg()
    models = {name: build(name, args.fill, args.repeats * args.steps + 4) for name in args.models}
    flops = {name: train_flops(model) for name, model in models.items()}
    extra = ExtraCNNPasses(COMMON["batch_size"])
    steps: dict[str, Any] = {name: functools.partial(model.train, 1, COMMON["batch_size"]) for name, model in models.items()}
    steps.update(
        {
            "cnn_forward": extra.forward,
            "cnn_forward_backward": extra.forward_backward,
            "two_cnns_separate_forward_backward": extra.two_separate_forward_backward,
            "two_cnns_grouped_forward_backward": extra.two_grouped_forward_backward,
        }
    )
    cpu_ms: dict[str, list[float]] = {name: [] for name in steps}
    names = list(steps)
    for rep in range(args.repeats):
        for name in names if rep % 2 == 0 else names[::-1]:
            start = time.process_time()
            for _ in range(args.steps):
                steps[name]()
            cpu_ms[name].append(1e3 * (time.process_time() - start) / args.steps)
        print(f"repeat {rep}: " + ", ".join(f"{n} {cpu_ms[n][-1]:.1f} ms" for n in names), flush=True)
    median = {name: statistics.median(values) for name, values in cpu_ms.items()}
    names, names_extra = list(models), [name for name in steps if name not in models]
    timings: dict[str, Any] = {
        name: {"cpu_ms_per_train_step": summary(cpu_ms[name]), "gflops_per_train_step": flops[name] / 1e9} for name in names
    }
    timings.update({name: {"cpu_ms": summary(cpu_ms[name])} for name in names_extra})
    ratios = {}
    for name in names:
        separate = f"{name}_separate"
        if separate in timings:
            time_ratio = (
                timings[separate]["cpu_ms_per_train_step"]["median"] / timings[name]["cpu_ms_per_train_step"]["median"]
            )
            flop_ratio = flops[separate] / flops[name]
            ratios[name] = {"time_ratio": time_ratio, "flop_ratio": flop_ratio}
            if name in EXTRA_PASSES:
                n_forward, n_backward = EXTRA_PASSES[name]
                added = n_forward * median["cnn_forward"] + n_backward * median["cnn_forward_backward"]
                ratios[name]["predicted_separate_ms"] = median[name] + added
                ratios[name]["measured_over_predicted"] = median[separate] / (median[name] + added)
    print(f"{'model':28s} {'CPU ms/train step':>26s} {'GFLOP/step':>11s}")
    for name in names:
        t = timings[name]["cpu_ms_per_train_step"]
        print(f"{name:28s} {t['median']:8.1f} [{t['min']:6.1f}, {t['max']:6.1f}] {flops[name] / 1e9:11.3f}")
    for name, r in ratios.items():
        predicted = r.get("predicted_separate_ms")
        extra_text = (
            f"; predicted separate step {predicted:.1f} ms (measured/predicted {r['measured_over_predicted']:.3f})"
            if predicted
            else ""
        )
        print(f"{name}: separate/shared time {r['time_ratio']:.3f}x, FLOPs {r['flop_ratio']:.3f}x{extra_text}")
    forward, backward = median["cnn_forward"], median["cnn_forward_backward"]
    print(f"one more critic CNN: forward {forward:.2f} ms, forward + backward + Adam {backward:.2f} ms")
    two, grouped = median["two_cnns_separate_forward_backward"], median["two_cnns_grouped_forward_backward"]
    print(f"two CNNs forward + backward: one after the other {two:.2f} ms, as one grouped convolution {grouped:.2f} ms")
    result = {
        "config": {"image_size": IMAGE_SIZE, "common": COMMON, "configs": {n: repr(CONFIGS[n]) for n in names}},
        "machine": {
            "python": platform.python_version(),
            "torch": th.__version__,
            "threads": th.get_num_threads(),
            "cpu": platform.processor() or platform.machine(),
            "load_average_start": load_start,
            "load_average_end": os.getloadavg(),
        },
        "args": vars(args),
        "timings": timings,
        "ratios": ratios,
    }
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)
    with open(args.output, "w") as file:
        json.dump(result, file, indent=2)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
