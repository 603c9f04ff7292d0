# TD3 hyperparameters for CryoColdBox-v0, in the rl-zoo3 format (see ppo.yml for the keys).
# noise_type / noise_std: Gaussian ("normal") or Ornstein-Uhlenbeck ("ornstein-uhlenbeck")
# exploration noise on the [-1, 1] actions, as in rl-zoo3.
CryoColdBox-v0:
  n_envs: 1
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  learning_rate: !!float 1e-3
  buffer_size: 200000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.99
  tau: 0.005
  train_freq: 2
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[128, 128])"
  env_kwargs:
    dt: 2.0
    reward_scale: !!float 1e-5
  termination_cost: !!float 1e6
