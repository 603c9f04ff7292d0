"""Scenario registry: built-in scenarios, users' own, plugins, and scenario files by path.

``get_scenario(name)`` resolves, in order: a registered name (the built-ins and whatever
``register_scenario`` added in this process); an entry point of the group
``cryo_gym.scenarios`` of an installed package; ``module:NAME`` (a Scenario, or a
zero-argument factory of one, importable from ``module``); a .yaml/.yml/.toml file path.
``runtime_registrations()`` gives what was registered beyond the built-ins, which the
sweeps ship to their workers."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from cryo_gym.fileio import quote
from cryo_gym.plugins import plugin_object
from cryo_gym.scenarios.base import Scenario, ScenarioError

_REGISTRY: dict[str, Scenario] = {}
BUILTIN: tuple[str, ...] = ()  # set by cryo_gym.scenarios.builtin once it has registered
ENTRY_POINT_GROUP = "cryo_gym.scenarios"


def register_scenario(
    name: str, scenario: Scenario | Callable[[], Scenario] | None = None, *,
    overwrite: bool = False, **definition: object,
) -> Scenario:  # fmt: skip
    """Register a scenario under ``name``.

    Either pass a ``Scenario`` (or a zero-argument factory returning one), or the fields of
    a definition as keywords: ``register_scenario("mine", duration=600, load=[[0, 407.39],
    [100, 300]])``. Raises ScenarioError for a taken name (unless overwrite) or a bad
    definition.
    """
    if name in _REGISTRY and not overwrite:
        raise ScenarioError(
            f"scenario {quote(name)} is already registered (overwrite=True replaces)"
        )
    if scenario is None:
        try:
            scenario = Scenario(name=name, **definition)  # type: ignore[arg-type]
        except TypeError as err:  # an unknown keyword
            raise ScenarioError(f"register_scenario({quote(name)}): {err}") from err
    elif callable(scenario) and not isinstance(scenario, Scenario):
        scenario = scenario()
    if not isinstance(scenario, Scenario):
        raise ScenarioError(f"register_scenario({quote(name)}): expected a Scenario")
    if scenario.name != name:
        scenario = Scenario(
            name=name, duration=scenario.duration, load=scenario.load,
            setpoints=scenario.setpoints, prbs=scenario.prbs, description=scenario.description,
        )  # fmt: skip
    _REGISTRY[name] = scenario
    return scenario


def unregister_scenario(name: str) -> None:
    """Remove the registration of ``name`` (a built-in cannot be removed: ScenarioError)."""
    if name in BUILTIN:
        raise ScenarioError(f"scenario {quote(name)} is built in: it cannot be unregistered")
    _REGISTRY.pop(name, None)


def runtime_registrations() -> dict[str, Scenario]:
    """The scenarios registered in this process beyond the built-ins (name -> Scenario)."""
    return {k: v for k, v in _REGISTRY.items() if k not in BUILTIN}


def mark_builtin() -> None:
    """Record the scenarios registered so far as the built-ins."""
    global BUILTIN
    BUILTIN = tuple(_REGISTRY)


def builtin_scenarios() -> list[str]:
    """Names of the built-in scenarios, sorted (not those registered at run time)."""
    return sorted(BUILTIN)


def list_scenarios() -> list[str]:
    """Names of the registered scenarios, sorted."""
    return sorted(_REGISTRY)


def get_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """A registered scenario by name, a scenario file (.yaml/.yml/.toml, in any case) by
    path, or a Scenario passed through."""
    if isinstance(name_or_path, Scenario):
        return name_or_path
    key = str(name_or_path)
    if key in _REGISTRY:
        return _REGISTRY[key]
    try:
        found = plugin_object(ENTRY_POINT_GROUP, key)
    except ValueError as err:
        raise ScenarioError(str(err)) from err
    if found is not None:
        if callable(found) and not isinstance(found, Scenario):
            found = found()
        if not isinstance(found, Scenario):
            raise ScenarioError(
                f"scenario {quote(key)}: the plugin gave a {type(found).__name__}, not a Scenario"
            )
        return register_scenario(key, found, overwrite=True)
    if key.lower().endswith((".yaml", ".yml", ".toml")) or Path(key).is_file():
        from cryo_gym.scenarios.files import load_scenario_file

        return load_scenario_file(key)
    raise ScenarioError(
        f"unknown scenario {quote(key)}: registered are {list_scenarios()}, or give a "
        ".yaml/.toml path"
    )
