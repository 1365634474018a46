"""How many first-layer units of the CEM head switch their ReLU among one state's candidates (issue #27).

For a state ``s`` and a hidden unit ``j`` of a q-network's first layer, ``z_j = W_s f(s) + b + w_j . a``
is affine in the action. If ``z_j > 0`` for every CEM candidate of ``s`` (or ``<= 0`` for every one), the
unit's contribution to the next layer is affine in ``a`` (or zero) and could be computed once per state
instead of once per candidate. This measures the fraction of units that do switch, on the TD target's
states (next observations from the replay buffer, target critic 1) of a plain QtOpt model trained at the
protocol's configuration (``protocol_speed.py``), for candidates drawn as the CEM draws them: clipped
Gaussians around a per-state mean with the given standard deviations (1 is the first iteration's, the
second iteration's is that of the 5 elites). It prints the mean and largest fraction per state and the
fraction in the union over chunks of 16 states (the head's chunk of one critic)::

    OMP_NUM_THREADS=1 python -m benchmarks.speed.relu_switching --steps 4000
"""

import argparse

import torch as th

from benchmarks.speed.protocol_speed import build
from sb3_qtopt.qtopt.policies import critic_features, preprocess_critic_obs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=4000, help="training steps of the plain QtOpt model")
    parser.add_argument("--learning-starts", type=int, default=200)
    parser.add_argument("--stds", type=float, nargs="+", default=[1.0, 0.3, 0.1])
    args = parser.parse_args()
    th.set_num_threads(1)
    model = build("qtopt_plain", args.learning_starts)
    model.learn(args.steps)
    th.manual_seed(0)
    data = model.replay_buffer.sample(64)
    critic = model.critic_target
    with th.no_grad():
        features = critic_features(critic, preprocess_critic_obs(critic, data.next_observations))
        first = critic.q_networks[0][0]
        state_part = features @ first.weight[:, : features.shape[1]].T + first.bias  # (64, h)
        action_weight = first.weight[:, features.shape[1] :]  # (h, action_dim)
        for std in args.stds:
            mean = th.rand(64, 1, action_weight.shape[1]) * 2 - 1 if std < 1 else th.zeros(64, 1, action_weight.shape[1])
            candidates = th.clamp(mean + std * th.randn(64, 64, action_weight.shape[1]), -1, 1)
            active = state_part.unsqueeze(1) + candidates @ action_weight.T > 0  # (states, candidates, h)
            switching = (active.any(1) & ~active.all(1)).float()  # (states, h)
            per_state = switching.mean(1)
            union = switching.view(4, 16, -1).amax(1).mean()
            print(
                f"std {std}: switching units per state mean {per_state.mean():.2f}, max {per_state.max():.2f}; "
                f"in the union over 16 states {union:.2f}"
            )


if __name__ == "__main__":
    main()
