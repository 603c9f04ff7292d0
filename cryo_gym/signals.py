"""Names, orders, units, ranges and reference values of the cold box's signals: the one table.

Everything else (the env, the scenarios, the controllers, the command line) reads the
inputs' order, units and actuator ranges, the regulated outputs, the set-points' names,
units and operating ranges, the load range and the reference operating point from here;
nothing else spells a range or a reference value. Conversions between the three input
orders (the env's action, the plant's input, each controlled subsystem's own, e.g. S1:
NCR22_a, CV155) go through ``action_to_plant``, ``plant_to_action`` and
``subsystem_inputs``/``plant_from_subsystems``, so no controller re-orders inputs by hand.

Units: the env's action is (CV155 %, NCR22_a W, DeltaP156 bar); the plant (and the local
NMPCs) work in SI: DeltaP156 in Pa. ``unit_word`` spells a unit for error messages (the
percent sign is avoided there: Gymnasium's logger %-formats vector-env tracebacks).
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
HEATER_RANGE = (INPUTS["NCR22_a"].lo, INPUTS["NCR22_a"].hi)  # W, NCR22_a (paper: [0, 55])
CV155_RANGE = (INPUTS["CV155"].lo, INPUTS["CV155"].hi)  # %, the JT valve's opening
OUTPUTS = {"LTB131": "%", "TTb108": "K", "M_out": "kg/s", "TTb130": "K"}
SETPOINT_ORDER = ("LTB131", "TTb108", "TTb130")  # r = (r_1, r_4) of the coordinator
SETPOINT_NAMES = SETPOINT_ORDER
SETPOINT_UNITS = {"LTB131": "%", "TTb108": "K", "TTb130": "K"}
SETPOINT_RANGES: dict[str, tuple[float, float]] = {
    "LTB131": (5.0, 95.0), "TTb108": (4.4, 8.0), "TTb130": (6.0, 14.0),
}  # fmt: skip
"""Operating ranges of the set-points (scenario definitions and set-point overrides are
checked against them; the env's observation bounds contain them)."""
LOAD_NAME, LOAD_UNIT = "NCR22_w", "W"
CONTROL_PERIOD_RANGE = (0.01, 600.0)  # s, the env's dt and a controller's period
LOAD_RANGE = (0.0, 800.0)  # W, the heat load NCR22_w a scenario may ask for
OBSERVATION_NOISE_RANGE = (0.0, 10.0)  # the env's sensor noise, a multiple of SENSOR_NOISE_STD

# Ranges the local NMPCs optimise over (plant units). All are the paper's actuator ranges
# except CV155 >= 45 %: below it the JT stream leaves NEF1 colder than the bath and the
# return gas turns wet beyond the LP tables (docs/plant.md, docs/nmpc.md).
NMPC_INPUT_RANGES: dict[str, tuple[float, float]] = {
    "NCR22_a": HEATER_RANGE,
    "CV155": (45.0, 100.0),
    "DeltaP156": (0.0, 12.0 * BAR),
}

# -- the reference operating point (plant-model.md, section 5) ------------------------------
REFERENCE_LEVEL = 60.5  # %, LTB131 held (the paper's usual set-point)
REFERENCE_CV155 = 55.0  # %, the JT valve
REFERENCE_CV156 = 50.0  # %, the CV156 opening (cv156_mode "direct")
REFERENCE_DP156 = 0.7212 * BAR  # Pa, DeltaP156 of the reference operating point
NOMINAL_DP156 = 0.72 * BAR
"""Pa, the reference drop rounded to 0.72 bar (plant-model.md's "about 0.72 bar"): where
the steady-state solver starts, and the point of the NMPC's Jacobi scaling and the plant
benchmark."""
REFERENCE_ACTION = np.array([REFERENCE_CV155, 0.0, REFERENCE_DP156 / BAR])  # env units
NOMINAL_INPUTS = {"CV155": REFERENCE_CV155, "DeltaP156": NOMINAL_DP156}
"""Inputs of the nominal steady state of the plant with the CV156 PI loop (level held)."""
UNIT_WORDS = {"%": "percent"}


def unit_word(unit: str) -> str:
    """``unit`` as error messages spell it ("percent" for %)."""
    return UNIT_WORDS.get(unit, unit)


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
