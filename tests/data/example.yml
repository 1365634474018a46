# A small registration used by the tests only (tests/test_experiments_registration.py and the sweep's
# tests): the format of registrations/*.yml (sb3_qtopt.experiments.registration), with smoke-sized runs.
name: example
description: Smoke-sized example of a registration, for the tests.
hypotheses:
  - id: H1
    statement: With equal critics and tuned exploration, SAC beats Qt-Opt + maxmin + CAT on Excavation-v0, or it does not.
methods:
  qtopt_maxmin_cat:
    algo: qtopt
    label: Qt-Opt + maxmin action + cat
    hyperparams:
      critic_regularizer: cat
      critic_regularizer_kwargs: {adversary: max_q, virtual_target: conservative}
      policy_kwargs: {net_arch: [64, 64], action_selection: maxmin}
  sac:
    algo: sac
    hyperparams: {}
levels: [Excavation-v0]
seeds: [0, 1]
run:
  n_timesteps: 300
  eval_freq: 150
  n_eval_episodes: 2
  n_q_states: 2
  env_kwargs: {image_size: [36, 44]}
  hyperparams: {batch_size: 16, learning_starts: 100, buffer_size: 300}
  algo_hyperparams: {qtopt: {exploration_fraction: 0.4}}
  num_threads: 1
  checkpoint_freq: 150
metrics: [last_task_progress, last_success_rate]
reading_rule: >-
  H1 holds if the mean over seeds of the last evaluation's task progress of SAC exceeds Qt-Opt + maxmin + CAT's
  and the 95% stratified-bootstrap interval of the difference excludes 0; otherwise it does not.
compute_plan: 2 methods x 1 level x 2 seeds = 4 runs of 300 steps, about a minute each on one core.
tuning:
  seeds: [100]
  settings:
    qtopt_maxmin_cat: [{exploration_fraction: 0.1}, {exploration_fraction: 0.4}]
    sac: [{learning_rate: 0.0003}, {learning_rate: 0.001}]
  selection_rule: {metric: last_task_progress, aggregate: mean}
