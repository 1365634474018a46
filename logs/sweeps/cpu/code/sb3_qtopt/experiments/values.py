"""The value a method's critic assigns to a state under the method's own action selection (paper Fig. 11).

The paper (Section V-C) plots, during training, the mean Q-value "estimated for the initial state ...
computed using the trained critic, determining the action using the action selection strategy of each
method". This module computes that number for QtOpt, TD3 and SAC:

- **QtOpt**: the action is the CEM maximizer the method acts with (``model.policy`` without
  epsilon-greedy): ``argmax_a min_i Q_i(s, a)`` for ``action_selection="maxmin"`` (eq. 22) and
  ``argmax_a Q_1(s, a)`` for ``"single"`` (eq. 4).
- **TD3 / SAC**: the action is the deterministic actor output (SAC: ``tanh`` of the mean).

The estimate is ``min_i Q_i(s, a)`` at that action for every method: the value each of them bootstraps
with (QtOpt's eq. 24 and eq. 3, and the clipped double-Q target of TD3 and SAC). SAC's entropy bonus is
left out: the paper compares raw critic outputs with returns. ``Q_1(s, a)`` is returned as well.
All values come from the *online* critics (``model.critic``), the "current critic" of the paper.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm


def critic_values(model: BaseAlgorithm, observations: Any) -> dict[str, np.ndarray]:
    """Values the online critics assign to a batch of raw observations under the method's own action.

    :param model: a trained or training QtOpt, TD3 or SAC model (anything with ``policy`` and ``critic``
        whose ``policy._predict(obs, deterministic=True)`` returns actions in the critic's action space).
    :param observations: a batch of raw observations, as returned by the env (leading batch axis).
    :return: dict with ``"q_estimate"`` (``min_i Q_i`` at the method's action, see module docstring),
        ``"q1"``, ``"q_min"`` (each shape ``(n,)``) and ``"actions"`` (``(n, action_dim)``, in the policy's [-1, 1] space).
    """
    critic = getattr(model, "critic", None)
    if critic is None:
        raise ValueError(f"{type(model).__name__} has no `critic`: Q estimates need QtOpt, TD3 or SAC")
    policy = model.policy
    was_training = policy.training
    policy.set_training_mode(False)
    try:
        with th.no_grad():
            obs_tensor, _ = policy.obs_to_tensor(observations)
            # Same code path as model.predict(deterministic=True), before unscaling to env bounds:
            # the critics are trained on the policy's scaled actions.
            actions = policy._predict(obs_tensor, deterministic=True)
            q_values = th.cat(critic(obs_tensor, actions), dim=1)
    finally:
        policy.set_training_mode(was_training)
    q1 = q_values[:, 0].cpu().numpy()
    q_min = q_values.min(dim=1).values.cpu().numpy()
    return {
        "q_estimate": q_min,
        "q1": q1,
        "q_min": q_min,
        "actions": actions.cpu().numpy(),
    }
