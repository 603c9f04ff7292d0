"""Plugins: objects that installed packages declare as entry points, or that a spec
``module:attr`` names, found on demand by the controller and scenario registries.

An installed distribution adds a controller or a scenario by declaring an entry point in
its ``pyproject.toml``::

    [project.entry-points."cryo_gym.controllers"]
    level-p = "my_pkg.control:LevelP"
    [project.entry-points."cryo_gym.scenarios"]
    my-day = "my_pkg.days:MY_DAY"

``cryo-gym run --controller level-p`` then finds it; so does ``--controller
my_pkg.control:LevelP`` without any entry point, and ``--import my_pkg`` imports a module
whose import registers things itself (``register_controller``, ``register_scenario``).
"""

from __future__ import annotations

import importlib
import re
from importlib.metadata import entry_points
from typing import Any

_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def entry_point_names(group: str) -> list[str]:
    """The names declared by installed distributions in the entry-point ``group``."""
    return sorted({ep.name for ep in entry_points(group=group)})


def is_spec(text: str) -> bool:
    """Whether ``text`` has the form ``module:attr`` (dotted names)."""
    return bool(_SPEC.match(text))


def load_spec(spec: str) -> Any:
    """The object ``attr`` of ``module`` named by ``module:attr``; ValueError naming the
    spec if the module does not import or has no such attribute."""
    module, _, attr = spec.partition(":")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as err:
        raise ValueError(f"{spec!r}: cannot import {module!r} ({err})") from err
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(f"{spec!r}: {module!r} has no {attr!r}") from None
    return obj


def plugin_object(group: str, name: str) -> Any | None:
    """The object ``name`` refers to in the entry-point ``group``, or through a
    ``module:attr`` spec; None when it is neither. An entry point or module that fails to
    import raises ValueError naming it."""
    for ep in entry_points(group=group):
        if ep.name == name:
            try:
                return ep.load()
            except Exception as err:  # noqa: BLE001  (a broken plugin: name it)
                raise ValueError(
                    f"the {group} entry point {name!r} ({ep.value}) failed to load: {err}"
                ) from err
    if is_spec(name):
        return load_spec(name)
    return None


def import_modules(names: list[str]) -> None:
    """Import each module of ``names`` (``--import``): their registrations take effect;
    ValueError naming a module that does not import."""
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise ValueError(f"--import {name}: {err}") from err


__all__ = ["entry_point_names", "import_modules", "is_spec", "load_spec", "plugin_object"]
