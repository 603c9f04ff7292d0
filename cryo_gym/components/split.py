"""Split (tee) with no volume after NEF34 hot: both branches (NEF2 hot, CV156) leave at the
inlet's P, h and T, which S3 sends to S2 and S4 as T_H, P_H; the inlet flow is the sum."""

from __future__ import annotations

from typing import Any


def inlet_flow(branch_flows: list[Any]) -> Any:
    """Flow [kg/s] into the split: the sum of the branch flows (mass balance)."""
    return sum(branch_flows)
