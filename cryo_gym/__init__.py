"""cryo-gym: a Gymnasium benchmark of the 4.5 K cold box of a 400 W helium refrigerator.

The plant (helium properties, components, subsystems S1..S4, coupled plant, steady state) is
written once as CasADi expressions; the simulator, the steady-state solver, the NMPCs and the
tests all consume that one model. Units are SI everywhere in code (Pa, K, J/kg, kg/s, W);
valve openings and the bath level are in %.
"""

__version__ = "0.1.0"

from gymnasium.envs.registration import register as _register

from cryo_gym.scenarios import get_scenario, list_scenarios, register_scenario

_register(
    id="CryoColdBox-v0",
    entry_point="cryo_gym.envs.cold_box:CryoColdBoxEnv",
    vector_entry_point="cryo_gym.envs.vector:CryoColdBoxVectorEnv",
    kwargs={"scenario": "paper-pulses", "dt": 2.0},
)
_register(  # actions in [-1, 1]^3, observations and rewards of order one (envs/wrappers.py)
    id="CryoColdBoxNormalized-v0",
    entry_point="cryo_gym.envs.wrappers:CryoColdBoxNormalizedEnv",
    vector_entry_point="cryo_gym.envs.vector:CryoColdBoxNormalizedVectorEnv",
    kwargs={"scenario": "paper-pulses", "dt": 2.0},
)

__all__ = ["get_scenario", "list_scenarios", "register_scenario", "__version__"]
