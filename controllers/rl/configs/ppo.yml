# PPO hyperparameters for CryoColdBox-v0, in the rl-zoo3 format (one section per env id).
# Keys other than the rl-zoo3 ones below go to stable_baselines3.PPO(...) as they are.
# rl-zoo3 keys understood: n_envs, n_timesteps, policy, normalize, policy_kwargs,
# learning_rate / clip_range as "lin_<value>" (linear schedule to 0).
# cryo-gym extensions (not in rl-zoo3): env_kwargs (passed to CryoColdBox-v0) and
# termination_cost (J per simulated second left when the plant leaves its domain;
# docs/rl.md).
CryoColdBox-v0:
  n_envs: 4
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  vf_coef: 0.5
  policy_kwargs: "dict(log_std_init=-1.5, net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=nn.Tanh)"
  env_kwargs:
    dt: 2.0
    reward_scale: !!float 1e-5
  termination_cost: !!float 1e6
