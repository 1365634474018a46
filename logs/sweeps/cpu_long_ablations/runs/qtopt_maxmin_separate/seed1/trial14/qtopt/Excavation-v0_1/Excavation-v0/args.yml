!!python/object/apply:collections.OrderedDict
- - - algo
    - qtopt
  - - conf_file
    - null
  - - device
    - auto
  - - env
    - Excavation-v0
  - - env_kwargs
    - image_size: !!python/tuple
      - 36
      - 44
  - - eval_env_kwargs
    - null
  - - eval_episodes
    - 5
  - - eval_freq
    - -1
  - - gym_packages
    - []
  - - hyperparams
    - action_selection: maxmin
      batch_size: 64
      buffer_size: 37500
      callback:
      - sb3_qtopt.experiments.callbacks.TaskEvalCallback:
          eval_freq: 2500
          final_n_eval_episodes: 100
          n_eval_episodes: 10
          n_q_states: 20
      - sb3_qtopt.experiments.checkpoint.TrialCheckpointCallback:
          checkpoint_dir: /work/main/logs/sweeps/cpu_long_ablations/checkpoints/qtopt_maxmin_separate/seed1
          save_freq: 2500
      cem_output: best
      critic_regularizer: null
      critic_regularizer_kwargs: null
      exploration_fraction: 0.037333333333333336
      learning_starts: 500
      policy_kwargs: dict(net_arch=[256, 256], separate_critic_networks=True)
  - - log_folder
    - /work/main/logs/sweeps/cpu_long_ablations/runs/qtopt_maxmin_separate/seed1/trial14
  - - log_interval
    - -1
  - - max_total_trials
    - null
  - - n_eval_envs
    - 1
  - - n_evaluations
    - null
  - - n_jobs
    - 1
  - - n_startup_trials
    - 10
  - - n_timesteps
    - 37500
  - - n_trials
    - 500
  - - no_optim_plots
    - false
  - - num_threads
    - 1
  - - optimization_log_path
    - null
  - - optimize_hyperparameters
    - false
  - - progress
    - false
  - - pruner
    - median
  - - sampler
    - tpe
  - - save_freq
    - -1
  - - save_replay_buffer
    - false
  - - seed
    - 1
  - - storage
    - null
  - - study_name
    - null
  - - tensorboard_log
    - ''
  - - track
    - false
  - - trained_agent
    - ''
  - - trial_id
    - null
  - - truncate_last_trajectory
    - true
  - - uuid
    - false
  - - vec_env
    - dummy
  - - verbose
    - 1
  - - wandb_entity
    - null
  - - wandb_group
    - null
  - - wandb_project_name
    - sb3
  - - wandb_tags
    - []
