"""Thermophysical properties: helium tables (CasADi B-splines) and aluminium heat capacity.

All functions accept floats, numpy arrays and CasADi SX/MX symbols; see
:mod:`cryo_gym.properties.helium` and ``docs/properties.md``.
"""

from cryo_gym.properties.aluminium import cp_aluminium
from cryo_gym.properties.helium import (
    MOLAR_MASS,
    PROPS_KEYS,
    R_SPECIFIC,
    SATURATION_KEYS,
    WET_QUALITY_MIN,
    LowPressureTable,
    StreamTable,
    hp,
    lp,
    metadata,
    saturation,
    saturation_margin,
)

__all__ = [
    "MOLAR_MASS",
    "PROPS_KEYS",
    "R_SPECIFIC",
    "SATURATION_KEYS",
    "WET_QUALITY_MIN",
    "LowPressureTable",
    "StreamTable",
    "cp_aluminium",
    "hp",
    "lp",
    "metadata",
    "saturation",
    "saturation_margin",
]
