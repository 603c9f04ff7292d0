"""Names, orders, units and ranges of the cold box's inputs, outputs and set-points.

One place for what controllers used to repeat: the env's action order and units, the plant's
input order and units, each controlled subsystem's own input order (S1: NCR22_a, CV155), the
regulated outputs and the set-points. Conversions between the three input orders go through
``action_to_plant``, ``plant_to_action`` and ``subsystem_inputs``/``plant_from_subsystems``,
so no controller re-orders inputs by hand.

Units: the env's action is (CV155 %, NCR22_a W, DeltaP156 bar); the plant (and the local
NMPCs) work in SI: DeltaP156 in Pa.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cryo_gym.parameters import BAR


@dataclass(frozen=True)
class InputSpec:
    """One manipulated input: name, unit in the plant (SI) and in the env's action, the
    factor plant = factor x action, and the actuator range (plant units)."""

    name: str
    plant_unit: str
    action_unit: str
    action_to_plant: float
    lo: float
    hi: float


INPUTS: dict[str, InputSpec] = {
    "CV155": InputSpec("CV155", "%", "%", 1.0, 0.0, 100.0),
    "NCR22_a": InputSpec("NCR22_a", "W", "W", 1.0, 0.0, 55.0),
    "DeltaP156": InputSpec("DeltaP156", "Pa", "bar", BAR, 0.0, 12.0 * BAR),
}
ACTION_ORDER = ("CV155", "NCR22_a", "DeltaP156")  # env action and plant input order
OUTPUTS = {"LTB131": "%", "TTb108": "K", "M_out": "kg/s", "TTb130": "K"}
SETPOINT_ORDER = ("LTB131", "TTb108", "TTb130")  # r = (r_1, r_4) of the coordinator
SETPOINT_UNITS = {"LTB131": "%", "TTb108": "K", "TTb130": "K"}
LOAD_NAME, LOAD_UNIT = "NCR22_w", "W"

# Ranges the local NMPCs optimise over (plant units). All are the paper's actuator ranges
# except CV155 >= 45 %: below it the JT stream leaves NEF1 colder than the bath and the
# return gas turns wet beyond the LP tables (docs/plant.md, docs/nmpc.md).
NMPC_INPUT_RANGES: dict[str, tuple[float, float]] = {
    "NCR22_a": (0.0, 55.0),
    "CV155": (45.0, 100.0),
    "DeltaP156": (0.0, 12.0 * BAR),
}
REFERENCE_DP156 = 0.7212 * BAR  # Pa, DeltaP156 of the reference operating point
REFERENCE_ACTION = np.array([55.0, 0.0, REFERENCE_DP156 / BAR])  # env units


def action_to_plant(action: np.ndarray) -> np.ndarray:
    """Plant input (CV155 %, NCR22_a W, DeltaP156 Pa) from an env action (DeltaP156 bar)."""
    a = np.asarray(action, dtype=float).reshape(len(ACTION_ORDER))
    return a * np.array([INPUTS[n].action_to_plant for n in ACTION_ORDER])


def plant_to_action(u: np.ndarray) -> np.ndarray:
    """Env action (DeltaP156 bar) from a plant input (DeltaP156 Pa)."""
    u = np.asarray(u, dtype=float).reshape(len(ACTION_ORDER))
    return u / np.array([INPUTS[n].action_to_plant for n in ACTION_ORDER])


def subsystem_inputs(u_plant: np.ndarray, input_names: list[str]) -> np.ndarray:
    """A subsystem's inputs, in its own ``input_names`` order, from a plant input vector."""
    u = np.asarray(u_plant, dtype=float).reshape(len(ACTION_ORDER))
    return np.array([u[ACTION_ORDER.index(n)] for n in input_names])


def plant_from_subsystems(parts: dict[str, float]) -> np.ndarray:
    """Plant input vector (plant units) from a name -> value mapping of all three inputs."""
    missing = [n for n in ACTION_ORDER if n not in parts]
    if missing:
        raise KeyError(f"missing inputs: {missing}")
    return np.array([float(parts[n]) for n in ACTION_ORDER])


# -- the env's observation (cryo_gym.envs): measured tags, sensor noise, bounds ----------
MEASURED_TAGS = ("LTB131", "TTb108", "TTb130", "M_out", "PTb207", "PTb218", "TTb128", "Feb150")
"""The plant tags the env observes, in observation order (then the set-points, then
optionally the load)."""
SENSOR_NOISE_STD = {  # one sensor standard deviation, SI
    "LTB131": 0.1, "TTb108": 0.01, "TTb130": 0.01, "M_out": 1e-4,
    "PTb207": 200.0, "PTb218": 50.0, "TTb128": 0.01, "Feb150": 1e-4,
}  # fmt: skip
OBSERVATION_BOUNDS = {
    "LTB131": (-50.0, 150.0), "TTb108": (0.0, 100.0), "TTb130": (0.0, 100.0),
    "M_out": (-1.0, 1.0), "PTb207": (0.0, 3.0e6), "PTb218": (0.0, 5.0e5),
    "TTb128": (0.0, 100.0), "Feb150": (-1.0, 1.0),
}  # fmt: skip
"""Bounds of the measured tags' observations, SI: they contain every value a state inside
the property domain (3.5-85 K, HP P <= 20 bar, LP P <= 2.2 bar) and the level (0-100 %)
can show with up to 10 sensor standard deviations of noise, so observations are never
clipped. The set-points' bounds are their ranges, the load's its range
(``cryo_gym.scenarios``)."""
