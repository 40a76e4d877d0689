# SAC hyperparameters per environment (RL Zoo style; see ppo.yaml).
default:
  n_envs: 1
  normalize: true
  learning_rate: 3.0e-4
  buffer_size: 200000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [128, 128]}
TensegGym/X-v0: {}
TensegGym/XPaper-v0: {}
TensegGym/Prism-v0: {}
TensegGym/Icosahedron-v0: {}
