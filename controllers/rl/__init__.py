"""Reinforcement learning on CryoColdBox-v0 with Stable-Baselines3 (docs/rl.md).

- ``cryo_gym.controllers.rl.hyperparams``: rl-zoo3-format hyperparameter files (shipped in
  ``configs/``);
- ``cryo_gym.controllers.rl.wrappers``: termination penalty, episode score, scenario cycle, frozen
  observation normalisation;
- ``cryo_gym.controllers.rl.train``: ``train`` (``cryo-gym rl train``);
- ``cryo_gym.controllers.rl.policy.RLPolicy``: a saved policy as a controller (``rl:DIR``).
"""

import cryo_gym.controllers.rl.scenarios  # noqa: F401  (registers the RL scenarios)
