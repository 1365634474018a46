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
          checkpoint_dir: /work/main/logs/sweeps/when_qtopt-tuning/checkpoints/tuning/Excavation-v0/qtopt_maxmin_cat/setting2/seed100
          run_id: tuning/Excavation-v0/qtopt_maxmin_cat/setting2/seed100
          save_freq: 2500
  - - critic_regularizer
    - cat
  - - critic_regularizer_kwargs
    - adversary: max_q
      epsilon: 1.0
      epsilon_reference_shape: null
      virtual_target: conservative
      xi: 1.0e-06
  - - env_kwargs
    - image_size:
      - 36
      - 44
  - - exploration_final_eps
    - 0.05
  - - exploration_fraction
    - 1.0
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
    - 20000
  - - policy
    - CnnPolicy
  - - policy_kwargs
    - action_selection: maxmin
      cem:
        elites: 5
        iterations: 2
        output: best
        samples: 64
      net_arch:
      - 256
      - 256
      separate_critic_networks: true
  - - target_update_interval
    - 1
  - - tau
    - 0.005
  - - train_freq
    - 1
