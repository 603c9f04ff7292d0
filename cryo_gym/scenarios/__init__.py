"""Disturbance scenarios: heat-load and set-point profiles (see ``base.py``).

``cryo_gym.scenarios.list()`` names the registered ones; ``register_scenario`` adds yours;
``get_scenario`` also accepts a YAML/TOML file path.
"""

from cryo_gym.scenarios import builtin as _builtin  # noqa: F401  (registers the built-ins)
from cryo_gym.scenarios.base import (
    PRBS,
    SETPOINT_NAMES,
    SETPOINT_RANGES,
    Scenario,
    ScenarioError,
    ScenarioInstance,
    check_setpoint,
    reference_setpoints,
)
from cryo_gym.scenarios.files import load_scenario_file
from cryo_gym.scenarios.registry import (
    builtin_scenarios,
    get_scenario,
    list_scenarios,
    register_scenario,
)

list = list_scenarios  # noqa: A001  (the documented name: cryo_gym.scenarios.list())

__all__ = [
    "PRBS",
    "SETPOINT_NAMES",
    "SETPOINT_RANGES",
    "Scenario",
    "ScenarioError",
    "ScenarioInstance",
    "builtin_scenarios",
    "check_setpoint",
    "get_scenario",
    "list_scenarios",
    "load_scenario_file",
    "reference_setpoints",
    "register_scenario",
]
