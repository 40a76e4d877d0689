# PPO hyperparameters per environment, in the manner of RL Zoo. `default` applies to
# every env; an env entry overrides it. Keys other than n_envs / normalize /
# policy_kwargs go to stable_baselines3.PPO.
default:
  n_envs: 4
  normalize: true          # VecNormalize on observations (readings are ~1 m +- mm)
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  # A linear policy (no hidden layer: a = W obs + b on the normalised observation, the
  # structure of an LQR gain) with a small initial action noise (std e^-2 = 0.14 of
  # the action range); the critic keeps two hidden layers. On X-v0 with the EKF
  # estimate this beat a [64, 64] tanh policy with log_std_init -1 by a wide margin
  # (README, "Agents"; benchmarks/ppo_ablation.py).
  policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}, log_std_init: -2.0}
TensegGym/X-v0: {}
TensegGym/XPaper-v0: {}
TensegGym/Prism-v0: {}
TensegGym/Icosahedron-v0:
  policy_kwargs: {net_arch: {pi: [], vf: [128, 128]}, log_std_init: -2.0}
# The locomotion envs: rolling needs a non-linear policy (which cables to pull depends on
# the face the robot rests on and on the goal), so both networks have two hidden layers.
TensegGym/IcosahedronRoll-v0: &roll
  n_envs: 8
  n_steps: 256
  batch_size: 256
  gamma: 0.99
  policy_kwargs: {net_arch: {pi: [128, 128], vf: [128, 128]}, log_std_init: -1.0}
TensegGym/PrismRoll-v0: *roll
