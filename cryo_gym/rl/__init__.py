"""Reinforcement learning on CryoColdBox-v0 with Stable-Baselines3 (docs/rl.md).

- ``cryo_gym.rl.hyperparams``: rl-zoo3-format hyperparameter files (shipped in ``configs/``);
- ``cryo_gym.rl.wrappers``: termination penalty, episode score, scenario cycle, frozen
  observation normalisation;
- ``cryo_gym.rl.train``: ``train`` (``cryo-gym rl train``);
- ``controllers.rl_policy.RLPolicy``: a saved policy as a controller (``rl:DIR``).
"""
