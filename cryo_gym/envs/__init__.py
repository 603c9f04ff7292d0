"""Gymnasium environments of cryo-gym: the physical cold box and its normalised variant."""

from cryo_gym.envs.cold_box import CryoColdBoxEnv
from cryo_gym.envs.errors import ResetNeeded
from cryo_gym.envs.wrappers import CryoColdBoxNormalizedEnv, NormalizedActions

__all__ = ["CryoColdBoxEnv", "CryoColdBoxNormalizedEnv", "NormalizedActions", "ResetNeeded"]
