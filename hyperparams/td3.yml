# RL Zoo hyperparameters for stock SB3 TD3 on Excavation-v0, read by `python -m rl_zoo3.train --algo td3`
# (other environments keep the Zoo's own td3.yml). The critic is the one of qtopt.yml: NatureCNN
# features + qf net_arch [256, 256], two critics; the actor gets the same layer sizes.
# Learning rate, batch size, tau, gamma, buffer and learning_starts are those of qtopt.yml.

Excavation-v0: &excavation
  n_timesteps: !!float 250000
  # Stock SB3 critic: the twin q-networks share one CNN. The paper's critic (one CNN per critic, as
  # QtOpt's separate_critic_networks=True): policy 'sb3_qtopt.baselines.TD3CnnPolicy' with
  # separate_critic_networks=True in policy_kwargs (docs/zoo.md).
  policy: 'CnnPolicy'
  # The paper's evaluation (Section V-B): every 5,000 steps, 10 episodes without exploration; also
  # task progress, success and the Q estimate of 20 fixed initial states (Fig. 11), in task_eval.csv.
  callback:
    - sb3_qtopt.experiments.callbacks.TaskEvalCallback:
        eval_freq: 5000
        n_eval_episodes: 10
        n_q_states: 20
  buffer_size: 250000
  learning_starts: 5000
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], qf=[256, 256]))"

# The other registered levels (docs/environment.md, "Levels"): the same settings, so that one training
# configuration fits every level of the ladder from Excavation-v0 to ExcavationOrder-v1.
ExcavationOrder-v0: *excavation
ExcavationTrench80cm-v0: *excavation
ExcavationTrench100cm-v0: *excavation
ExcavationOrder-v1: *excavation
