# RL Zoo hyperparameters for QtOpt (sb3_qtopt.QtOpt), read by `python -m rl_zoo3.train --algo qtopt`.
# Excavation-v0 follows the paper (Osa & Aizawa 2022, Section V) where it says: 250k steps, the same
# critic as td3.yml / sac.yml (NatureCNN features + net_arch [256, 256], two critics), one gradient
# step and one soft target update per environment step, linearly decreasing epsilon-greedy
# exploration, maxmin action selection, CEM with N=64, M=5, 2 iterations and the best sample as
# output, conservative adversarial training (max-Q adversary, conservative virtual target).
# Values the paper does not give (learning rate, batch size, tau, gamma, epsilon schedule, CAT
# epsilon) are ours and are the same for TD3 and SAC where they share a meaning.

# For environments not listed below, as in the Zoo's own td3.yml / sac.yml (`--algo qtopt --env <any Box-action
# env>` trains with these and QtOpt's defaults, printing "Using 'default' hyperparameters"). QtOpt's default
# buffer_size (SB3's 1M transitions) suits vector observations; size it down for images with -params buffer_size:N.
default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  train_freq: 1
  gradient_steps: 1

Excavation-v0: &excavation
  n_timesteps: !!float 250000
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
  target_update_interval: 1
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.4
  critic_regularizer: 'cat'
  # epsilon is the L2 norm of the perturbation of the whole normalized 1x65x84 image (pixels in [0, 1]):
  # 1.0 is about 0.014 (3.5 grey levels) per pixel on average, concentrated where Q is most sensitive.
  critic_regularizer_kwargs:
    epsilon: 1.0
    xi: !!float 1e-6
    adversary: 'max_q'
    virtual_target: 'conservative'
  # The policy's settings (sb3_qtopt.qtopt.policies.QtOptPolicy): the critic layers, the CEM search
  # (sb3_qtopt.CEMSettings: N candidates, M elites, iterations, output) and what it maximizes.
  policy_kwargs:
    net_arch: [256, 256]
    cem: {samples: 64, elites: 5, iterations: 2, output: 'best'}
    action_selection: 'maxmin'

# The other registered levels (docs/environment.md, "Levels"): the same settings, so that one training
# configuration fits every level of the ladder from Excavation-v0 to ExcavationOrder-v1.
ExcavationOrder-v0: *excavation
ExcavationTrench80cm-v0: *excavation
ExcavationTrench100cm-v0: *excavation
ExcavationOrder-v1: *excavation

# The settings of benchmarks/checks/pendulum.py and tests/test_qtopt_learning.py (docs/algorithm.md gives their figures).
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  buffer_size: 200000
  learning_starts: 1000
  batch_size: 256
  learning_rate: !!float 1e-3
  gamma: 0.98
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.1
  critic_regularizer: 'cat'
  critic_regularizer_kwargs:
    epsilon: 0.01
  policy_kwargs:
    net_arch: [64, 64]
    cem: {output: 'best'}
    action_selection: 'maxmin'

# Not benchmarked yet: a starting point (sparse reward, so exploration settings matter most).
MountainCarContinuous-v0:
  n_timesteps: 50000
  policy: 'MlpPolicy'
  buffer_size: 50000
  learning_starts: 10000
  batch_size: 256
  learning_rate: !!float 1e-3
  gamma: 0.99
  tau: 0.005
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.1
  exploration_fraction: 0.5
  critic_regularizer: null
  policy_kwargs:
    net_arch: [64, 64]
    action_selection: 'maxmin'
