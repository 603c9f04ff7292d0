"""A helium stream at a node: pressure, enthalpy, temperature and mass flow."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass
class Stream:
    """Node state carried between components.

    P [Pa], h [J/kg], T [K], m [kg/s] (positive in the flow direction of the flow sheet).
    Fields are floats or CasADi expressions.
    """

    P: Any
    h: Any
    T: Any
    m: Any


class DomainChecks:
    """Collects the property-table margins of every query made while a model is built.

    Each entry is (label, margin) with margin >= 0 inside the table's domain and < 0 outside
    (see ``cryo_gym.properties``). The simulator evaluates ``min`` of all margins after each
    step to detect, and report, property-domain exits instead of extrapolating silently.
    """

    def __init__(self) -> None:
        self.entries: list[tuple[str, Any]] = []

    def add(self, label: str, margin: Any) -> None:
        self.entries.append((label, margin))

    @property
    def labels(self) -> list[str]:
        return [label for label, _ in self.entries]

    def margins(self) -> list[Any]:
        return [m for _, m in self.entries]
