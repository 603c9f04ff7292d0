"""The paper's four subsystems S1..S4 (plant-model.md section 4, paper Table 1)."""

from cryo_gym.subsystems.base import Signal, Subsystem, SubsystemEquations
from cryo_gym.subsystems.s1_jt import S1JouleThomson
from cryo_gym.subsystems.s2_nef2 import S2Nef2Mixer
from cryo_gym.subsystems.s3_nef34 import S3Nef34
from cryo_gym.subsystems.s4_brayton import S4BraytonBranch

__all__ = [
    "Signal",
    "Subsystem",
    "SubsystemEquations",
    "S1JouleThomson",
    "S2Nef2Mixer",
    "S3Nef34",
    "S4BraytonBranch",
]
