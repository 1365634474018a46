!!python/object/apply:collections.OrderedDict
- - - action_selection
    - maxmin
  - - batch_size
    - 64
  - - buffer_size
    - 37500
  - - callback
    - - sb3_qtopt.experiments.callbacks.TaskEvalCallback:
          eval_freq: 2500
          final_n_eval_episodes: 100
          n_eval_episodes: 10
          n_q_states: 20
      - sb3_qtopt.experiments.checkpoint.TrialCheckpointCallback:
          checkpoint_dir: /work/main/logs/sweeps/cpu_long_ablations/checkpoints/qtopt_maxmin_separate/seed1
          save_freq: 2500
  - - cem_elites
    - 5
  - - cem_iterations
    - 2
  - - cem_output
    - best
  - - cem_samples
    - 64
  - - critic_regularizer
    - null
  - - critic_regularizer_kwargs
    - null
  - - exploration_final_eps
    - 0.05
  - - exploration_fraction
    - 0.037333333333333336
  - - exploration_initial_eps
    - 1.0
  - - gamma
    - 0.99
  - - gradient_steps
    - 1
  - - learning_rate
    - 0.0003
  - - learning_starts
    - 500
  - - n_timesteps
    - 250000.0
  - - policy
    - CnnPolicy
  - - policy_kwargs
    - dict(net_arch=[256, 256], separate_critic_networks=True)
  - - target_update_interval
    - 1
  - - tau
    - 0.005
  - - train_freq
    - 1
