# SAC hyperparameters for CryoColdBox-v0, in the rl-zoo3 format (see ppo.yml for the keys).
CryoColdBox-v0:
  n_envs: 1
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  learning_rate: !!float 3e-4
  buffer_size: 200000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.99
  tau: 0.005
  train_freq: 2
  gradient_steps: 1
  ent_coef: 'auto'
  use_sde: False
  policy_kwargs: "dict(log_std_init=-2, net_arch=[128, 128])"
  env_kwargs:
    dt: 2.0
    reward_scale: !!float 1e-5
  termination_cost: !!float 1e6
