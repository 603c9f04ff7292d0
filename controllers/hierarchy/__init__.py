"""The fixed-point hierarchical controller (paper, section 2): local agents, routing G_in,
fixed-point iteration, central cost J_c and the Py-BOBYQA set-point optimiser."""

from cryo_gym.controllers.hierarchy.agents import (
    AgentAnswer,
    AgentQuery,
    LocalAgent,
    NMPCAgent,
    OpenLoopAgent,
    stage_cost,
)
from cryo_gym.controllers.hierarchy.controller import HierarchicalController
from cryo_gym.controllers.hierarchy.coordinator import Context, Coordinator, CoordinatorSettings
from cryo_gym.controllers.hierarchy.fixed_point import (
    FixedPointResult,
    FixedPointSettings,
    fixed_point,
)
from cryo_gym.controllers.hierarchy.routing import Routing

__all__ = [
    "AgentAnswer",
    "AgentQuery",
    "Context",
    "Coordinator",
    "CoordinatorSettings",
    "FixedPointResult",
    "FixedPointSettings",
    "HierarchicalController",
    "LocalAgent",
    "NMPCAgent",
    "OpenLoopAgent",
    "Routing",
    "fixed_point",
    "stage_cost",
]
