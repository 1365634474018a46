!!python/object/apply:collections.OrderedDict
- - - batch_size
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
          checkpoint_dir: /work/main/logs/sweeps/cpu_long_order/checkpoints/td3/seed2
          save_freq: 2500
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
  - - noise_std
    - 0.1
  - - noise_type
    - normal
  - - policy
    - CnnPolicy
  - - policy_kwargs
    - dict(net_arch=dict(pi=[256, 256], qf=[256, 256]))
  - - tau
    - 0.005
  - - train_freq
    - 1
