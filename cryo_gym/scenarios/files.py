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

TOML takes the same keys (``[setpoints]``, ``[[prbs]]``). The format follows the suffix,
in any case (``.toml``/``.TOML``: TOML; anything else: YAML). A file is UTF-8 text of at
most ``cryo_gym.fileio.MAX_TEXT_BYTES`` (64 MiB); a key given twice is refused, and so are
YAML aliases that expand to more than ``cryo_gym.fileio.MAX_ALIAS_EXPANSION`` values.

A file is read and checked once per content: ``load_scenario_file`` keeps the last few
scenarios read, keyed by the file's resolved path, size, modification time and inode, so
the checks of the command line and the env's own reading cost one parse (a week-long load
profile at 1 s, 604,800 points in 13 MB of YAML, takes about 3 s of CPU to read and
check).
"""

from __future__ import annotations

import sys
from collections import OrderedDict
from pathlib import Path
from typing import Any

from cryo_gym.fileio import TextFileError, bound, load_yaml, quote, quote_names, read_text
from cryo_gym.scenarios.base import Scenario, ScenarioError

_KEYS = {"name", "description", "duration", "load", "setpoints", "prbs"}
_CACHE: OrderedDict[tuple, Scenario] = OrderedDict()
_CACHE_SIZE = 4


def _parse(path: Path, text: str) -> Any:
    if path.suffix.lower() == ".toml":
        if sys.version_info >= (3, 11):
            import tomllib
        else:  # pragma: no cover
            import tomli as tomllib
        return tomllib.loads(text)  # refuses a key given twice
    return load_yaml(text, str(path))


def load_scenario_file(path: str | Path) -> Scenario:
    """Read and validate a scenario file; ScenarioError names the file and the field (a
    missing file, a directory, a file that is not UTF-8 text or not valid YAML/TOML, a
    duplicate key, a bad field)."""
    path = Path(path)
    try:
        st = path.stat()
        key: tuple | None = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino)
    except OSError:
        key = None
    if key is not None and key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    try:
        text = read_text(path, "scenario file")
    except TextFileError as err:
        raise ScenarioError(str(err)) from None
    try:
        data = _parse(path, text)
    except TextFileError as err:
        raise ScenarioError(str(err)) from None
    except Exception as err:  # noqa: BLE001  (TOML's parse errors, named with the file)
        raise ScenarioError(f"{path}: cannot parse: {bound(str(err))}") from err
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: expected a mapping of scenario fields, got {quote(data)}")
    unknown = set(data) - _KEYS
    if unknown:
        raise ScenarioError(
            f"{path}: unknown fields {quote_names(unknown)}; allowed {sorted(_KEYS)}"
        )
    if "duration" not in data:
        raise ScenarioError(f"{path}: 'duration' (s) is required")
    fields: dict[str, Any] = dict(data)
    fields.setdefault("name", path.stem)
    try:
        scenario = Scenario(**fields)
    except (ScenarioError, TypeError) as err:
        raise ScenarioError(f"{path}: {err}") from err
    if key is not None:
        _CACHE[key] = scenario
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return scenario
