# RL Zoo hyperparameters for stock SB3 TD3 on Excavation-v0, read by `python -m rl_zoo3.train --algo td3`
# (other environments keep the Zoo's own td3.yml). The critic is the one of qtopt.yml: NatureCNN
# features + qf net_arch [256, 256], two critics; the actor gets the same layer sizes.
# Learning rate, batch size, tau, gamma, buffer and learning_starts are those of qtopt.yml.

Excavation-v0:
  n_timesteps: !!float 250000
  policy: 'CnnPolicy'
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
