"""Split (tee) with no volume: the branches leave at the inlet's P, h and T."""

from __future__ import annotations

from typing import Any

from cryo_gym.components.stream import Stream


def split(inlet_P: Any, inlet_h: Any, inlet_T: Any, branch_flows: list[Any]) -> list[Stream]:
    """Branch streams of a split fed at (P Pa, h J/kg, T K); the inlet flow is the sum."""
    return [Stream(inlet_P, inlet_h, inlet_T, m) for m in branch_flows]


def inlet_flow(branch_flows: list[Any]) -> Any:
    """Flow [kg/s] into the split: the sum of the branch flows (mass balance)."""
    return sum(branch_flows)
