!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 64
  - - buffer_size
    - 20000
  - - callback
    - - sb3_qtopt.experiments.callbacks.TaskEvalCallback:
          eval_freq: 2500
          final_eval_seed: 5000000
          final_n_eval_episodes: 100
          n_eval_episodes: 10
          n_q_states: 20
      - sb3_qtopt.experiments.checkpoint.TrialCheckpointCallback:
          checkpoint_dir: /work/main/logs/sweeps/when_qtopt-tuning/checkpoints/tuning/Excavation-v0/sac/setting0/seed100
          run_id: tuning/Excavation-v0/sac/setting0/seed100
          save_freq: 2500
  - - ent_coef
    - auto
  - - env_kwargs
    - image_size:
      - 36
      - 44
  - - gamma
    - 0.99
  - - gradient_steps
    - 1
  - - learning_rate
    - 0.0003
  - - learning_starts
    - 500
  - - n_timesteps
    - 20000
  - - policy
    - sb3_qtopt.baselines.SACCnnPolicy
  - - policy_kwargs
    - net_arch:
        pi:
        - 256
        - 256
        qf:
        - 256
        - 256
      separate_critic_networks: true
      use_sde: false
  - - tau
    - 0.005
  - - train_freq
    - 1
