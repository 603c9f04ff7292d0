"""Shared fixtures: plants are built once per test session (building takes about 1 s, a
compiled step function about 20 s the first time on a machine, then it is cached)."""

from __future__ import annotations

import pytest

from cryo_gym.parameters import BAR
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.steady_state import SteadyState, solve_steady_state


@pytest.fixture(scope="session")
def plant_direct() -> ColdBoxPlant:
    return ColdBoxPlant(cv156_mode="direct")


@pytest.fixture(scope="session")
def plant_pi() -> ColdBoxPlant:
    return ColdBoxPlant(cv156_mode="pi")


@pytest.fixture(scope="session")
def plant_pi_vm() -> ColdBoxPlant:
    """Not compiled: for short runs at unusual step sizes (no compilation per step size)."""
    return ColdBoxPlant(cv156_mode="pi", jit=False)


@pytest.fixture(scope="session")
def ref_ss(plant_direct: ColdBoxPlant) -> SteadyState:
    """The reference operating point: CV155 55 %, CV156 50 %, level held at 60.5 %."""
    return solve_steady_state(plant_direct, {"CV155": 55.0, "CV156": 50.0}, level=60.5)


@pytest.fixture(scope="session")
def ref_ss_pi(plant_pi: ColdBoxPlant, ref_ss: SteadyState) -> SteadyState:
    """The same point with CV156 driven by its PI loop at the reference drop."""
    dp = ref_ss.outputs.tags["DeltaP156_measured"]
    return solve_steady_state(plant_pi, {"CV155": 55.0, "DeltaP156": dp}, level=60.5)


__all__ = ["BAR"]
