"""Gymnasium environments of cryo-gym."""

from cryo_gym.envs.cold_box import CryoColdBoxEnv
from cryo_gym.envs.wrappers import NormalizedActions

__all__ = ["CryoColdBoxEnv", "NormalizedActions"]
