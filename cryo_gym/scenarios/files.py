"""Scenario files (YAML or TOML).

    name: my-step              # optional, defaults to the file name
    description: a 100 W step down at 5 min
    duration: 900              # s
    load: [[0, 407.39], [300, 307.39]]   # NCR22_w [W], or a number
    setpoints:                 # optional; "reference" or a number or [[t, value], ...]
      LTB131: 60.5
      TTb108: reference
      TTb130: [[0, 10.0], [600, 10.5]]
    prbs:                      # optional, drawn at each reset from the episode seed
      - {signal: load, low: 250, high: 450, min_hold: 60, max_hold: 300}

TOML takes the same keys (``[setpoints]``, ``[[prbs]]``).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from cryo_gym.scenarios.base import Scenario, ScenarioError

_KEYS = {"name", "description", "duration", "load", "setpoints", "prbs"}


def load_scenario_file(path: str | Path) -> Scenario:
    """Read and validate a scenario file; ScenarioError names the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        if path.suffix == ".toml":
            if sys.version_info >= (3, 11):
                import tomllib
            else:  # pragma: no cover
                import tomli as tomllib
            data = tomllib.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as err:  # parse errors of either format
        raise ScenarioError(f"{path}: cannot parse: {err}") from err
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: expected a mapping of scenario fields")
    unknown = set(data) - _KEYS
    if unknown:
        raise ScenarioError(f"{path}: unknown fields {sorted(unknown)}; allowed {sorted(_KEYS)}")
    if "duration" not in data:
        raise ScenarioError(f"{path}: 'duration' (s) is required")
    fields: dict[str, Any] = dict(data)
    fields.setdefault("name", path.stem)
    try:
        return Scenario(**fields)
    except ScenarioError as err:
        raise ScenarioError(f"{path}: {err}") from err
    except TypeError as err:
        raise ScenarioError(f"{path}: {err}") from err
