# SAC hyperparameters in the rl-zoo3 format (see ppo.yml for the layout).
CryoColdBoxNormalized-v0:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 2
  ent_coef: 'auto'
  use_sde: False
  policy_kwargs: "dict(log_std_init=-2, net_arch=[64, 64])"
  env_kwargs:
    dt: 2.0
    reward_scale: !!float 5e-6

CryoColdBox-v0:
  n_envs: 1
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  normalize: true
  learning_rate: !!float 3e-4
  buffer_size: 200000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.99
  policy_kwargs: "dict(log_std_init=-2, net_arch=[64, 64])"
  env_kwargs:
    dt: 2.0
    reward_scale: !!float 1e-5

cryo-gym:
  residual: pi
  residual_scale: [0.1, 0.2, 0.5]
  termination_penalty: 1.0
