"""Strict JSON for everything cryo-gym writes: no NaN or Infinity tokens.

``json.dumps`` writes ``NaN`` and ``Infinity`` by default, which are not JSON (RFC 8259)
and which strict parsers (``jq``, JavaScript's ``JSON.parse``, ``json.loads`` with
``parse_constant`` raising) refuse. ``dumps`` writes an undefined value (a non-finite
float) as ``null``, numpy scalars and arrays as numbers and lists, tuples as lists, and
raises (``allow_nan=False``) on anything it cannot turn into strict JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def plain(obj: Any) -> Any:
    """``obj`` with non-finite floats as None, numpy scalars and arrays as Python numbers and
    lists, tuples as lists, Paths as strings and mapping keys as strings."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """Strict JSON text of ``obj`` (see ``plain``); keyword arguments as ``json.dumps``'s."""
    return json.dumps(plain(obj), allow_nan=False, **kwargs)


def write(path: str | Path, obj: Any, **kwargs: Any) -> Path:
    """``dumps(obj)`` written to ``path`` atomically (a temporary file renamed over it, so a
    reader never sees half a file); returns the path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{np.random.default_rng().integers(1 << 62)}.tmp")
    try:
        tmp.write_text(dumps(obj, **kwargs) + "\n")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def loads_strict(text: str) -> Any:
    """``json.loads`` that refuses NaN and Infinity tokens (ValueError)."""

    def refuse(token: str) -> Any:
        raise ValueError(f"not strict JSON: {token}")

    return json.loads(text, parse_constant=refuse)


__all__ = ["dumps", "loads_strict", "plain", "write"]
