"""Reinforcement learning on CryoColdBox-v0 with Stable-Baselines3 (docs/rl.md).

- ``controllers.rl.hyperparams``: rl-zoo3-format hyperparameter files (shipped in
  ``configs/``);
- ``controllers.rl.wrappers``: termination penalty, episode score, scenario cycle, frozen
  observation normalisation;
- ``controllers.rl.train``: ``train`` (``cryo-gym rl train``);
- ``controllers.rl.policy.RLPolicy``: a saved policy as a controller (``rl:DIR``).
"""

import controllers.rl.scenarios  # noqa: F401  (registers the RL scenarios)
