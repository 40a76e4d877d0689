# PPO hyperparameters per environment, in RL Zoo's own format: one full entry per env ID
# (RL Zoo reads only the env's entry), read unchanged by both
#   python -m rl_zoo3.train --algo ppo --env TensegGym/X-v0 --gym-packages tenseg_gym \
#       -conf agents/hyperparams/ppo.yaml
#   tenseg train --env TensegGym/X-v0 --algo ppo
# n_envs, n_timesteps, policy, normalize and env_kwargs are RL Zoo's keys (env_kwargs go to
# gym.make: the observation the settings were tuned for, the EKF's estimate in the body
# frame); every other key goes to stable_baselines3.PPO.
#
# The policy is linear (net_arch pi: [], a = W obs + b on the normalised observation, the
# structure of an LQR gain) with a small initial action noise (log_std_init -2: std e^-2 =
# 0.14 of the action range); the critic keeps two hidden layers. On X-v0 with the EKF
# estimate this beat a [64, 64] tanh policy with log_std_init -1 by a wide margin (README,
# "Agents"; benchmarks/ppo_ablation.py). normalize: VecNormalize on observations and
# rewards (readings are ~1 m +- mm).

TensegGym/X-v0:
  n_envs: 4
  n_timesteps: 60000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: body}
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}, log_std_init: -2.0}

TensegGym/XPaper-v0:
  n_envs: 4
  n_timesteps: 60000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: body}
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}, log_std_init: -2.0}

TensegGym/Prism-v0:
  n_envs: 4
  n_timesteps: 60000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: body}
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}, log_std_init: -2.0}

TensegGym/Icosahedron-v0:
  n_envs: 4
  n_timesteps: 60000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: body}
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: {net_arch: {pi: [], vf: [128, 128]}, log_std_init: -2.0}
# The locomotion envs: rolling needs a non-linear policy (which cables to pull depends on
# the face the robot rests on), so both networks have two hidden layers.
# IcosahedronRoll-v0 sees the EKF's estimate in the goal frame (frame: goal: origin on the
# ground below the centre of mass, z up, x along the goal; flat ground looks the same
# from every heading and place, so the policy learns one task, roll along +x, instead of
# one per goal direction; unlike the body frame it keeps which way is down), and explores
# with gSDE (use_sde: state-dependent noise, redrawn every 8 steps, 0.16 s): the action is
# a target rest length that the motors slew to at their rate limit, so white noise on it
# (any std above ~0.03) keeps every motor running at full rate and the energy term costs
# ~0.35 a step (uniform random actions), more than the gait's forward reward (~0.32 a
# step); noise held for 8 steps lets the motors reach it and stop. Tuned on the EKF
# estimate, 3e5 steps, seed 0, the 10 episodes of benchmarks/roll_results.py (`--train
# --configs ekf --steps 300000 [--frame world] --overrides JSON`; README, "Robots on the
# ground: rolling"): this entry 0.252 m/s (world frame: 0.218), and at 1e6 steps 0.340,
# 0.338 and 0.309 m/s (seeds 0, 1, 2; the scripted gait: 0.319); an action hold of 10
# steps (env_wrapper agents.action_hold.ActionHold, white noise, log_std_init -2) 0.043
# (world frame 0.034); in the world frame, white noise with log_std_init -1 needed 1e6
# steps for 0.219 m/s, gSDE with log_std_init -1 0.102 m/s every 8 steps, 0.117 every
# 16; white noise, log_std_init -2.5: 0.047.
TensegGym/IcosahedronRoll-v0:
  n_envs: 8
  n_timesteps: 1000000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: goal}
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  use_sde: true
  sde_sample_freq: 8
  policy_kwargs: {net_arch: {pi: [128, 128], vf: [128, 128]}, log_std_init: -2.0}

# PrismRoll-v0 keeps white noise and the world frame: not tuned with gSDE or the goal
# frame yet.

TensegGym/PrismRoll-v0:
  n_envs: 8
  n_timesteps: 1000000
  policy: MlpPolicy
  normalize: true
  env_kwargs: {observation: measurement, estimator: ekf, frame: world}
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: {net_arch: {pi: [128, 128], vf: [128, 128]}, log_std_init: -1.0}
