# PPO hyperparameters in the rl-zoo3 format: one section per env id, rl-zoo3's keys only, so
# rl-zoo3 loads this file unchanged (python -m rl_zoo3.train --algo ppo --env ID
# --gym-packages cryo_gym --conf-file THIS_FILE). `cryo-gym rl train` reads the section
# CryoColdBoxNormalized-v0 and cryo-gym's extensions from the section `cryo-gym`, which
# rl-zoo3 never reads (docs/rl.md). Keys other than rl-zoo3's own go to
# stable_baselines3.PPO(...) as they are.
CryoColdBoxNormalized-v0:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  vf_coef: 0.5
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=nn.Tanh)"
  env_kwargs:
    dt: 2.0
    reward_scale: !!float 5e-6

# the physical env (rl-zoo3 only): rewards in J, normalised by VecNormalize
CryoColdBox-v0:
  n_envs: 4
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 512
  batch_size: 128
  gamma: 0.99
  learning_rate: !!float 3e-4
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=nn.Tanh)"
  env_kwargs:
    dt: 2.0
    reward_scale: !!float 1e-5

# cryo-gym's extensions (rl-zoo3 ignores this section): residual actions around the PI
cryo-gym:
  residual: pi
  residual_scale: [0.1, 0.2, 0.5]
  termination_penalty: 1.0
