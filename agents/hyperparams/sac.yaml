# SAC hyperparameters per environment, in RL Zoo's own format (one full entry per env ID;
# see ppo.yaml), read by `python -m rl_zoo3.train --algo sac ... -conf
# agents/hyperparams/sac.yaml` and by `tenseg train --algo sac`.

TensegGym/X-v0:
  n_envs: 1
  n_timesteps: 60000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: body}
  learning_rate: 3.0e-4
  buffer_size: 200000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [128, 128]}

TensegGym/XPaper-v0:
  n_envs: 1
  n_timesteps: 60000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: body}
  learning_rate: 3.0e-4
  buffer_size: 200000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [128, 128]}

TensegGym/Prism-v0:
  n_envs: 1
  n_timesteps: 60000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: body}
  learning_rate: 3.0e-4
  buffer_size: 200000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [128, 128]}

TensegGym/Icosahedron-v0:
  n_envs: 1
  n_timesteps: 60000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: body}
  learning_rate: 3.0e-4
  buffer_size: 200000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [128, 128]}
