"""Controllers scored by the cryo-gym runner. Select one by name with ``make_controller``."""

from cryo_gym.controllers.base import Controller
from cryo_gym.controllers.pi import DecentralizedPI, PILoop
from cryo_gym.controllers.registry import CONTROLLERS, make_controller, register_controller

__all__ = [
    "CONTROLLERS",
    "Controller",
    "DecentralizedPI",
    "PILoop",
    "make_controller",
    "register_controller",
]
