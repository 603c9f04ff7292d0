"""Closed-loop data for the DNN of S1 (paper, section 4.1): one episode, one shard.

An episode (``hierarchy_episode``, the ``source`` of ``ShardedDataset.generate``):

1. draws PRBS profiles of the heat load and of S1's set-points (LTB131, TTb108) in the
   operating ranges of ``config`` (TTb130 at the reference), with levels held for a random
   time in [min_hold, max_hold];
2. draws a physically meaningful initial state: the steady state at the profiles' t = 0
   load, at a random CV155 opening and a level near the LTB131 set-point, the heater solving
   for the level (redrawn, up to 200 times, until the heater lies in [0, 55] W);
3. runs the hierarchical controller (S1 and S4 by the fast gradient, the paper's choice
   for the data; in the setting ``hierarchy_setting``, by default the hierarchy's current
   defaults) on the plant, and records every S1 local solve made during the
   fixed-point iterations: z = (r_S1, x_S1, v_in_S1 profile, load profile), the target u_S1
   profile (N x 2), J_loc, the solver status and success (failed solves are kept, flagged,
   and never trained on).

Every random draw comes from the episode's ``SeedSequence``, so the data set depends only
on (seed, episode, config), not on the workers.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

from controllers.dnn.agent import input_bounds
from controllers.dnn.features import FeatureSpec
from cryo_gym.signals import REFERENCE_DP156, plant_to_action

# The hierarchy settings data can be recorded with (config key ``hierarchy_setting``):
# "defaults", the hierarchy's current defaults (docs/hierarchy.md: S1's CV155 bound
# ``HIER_CV155_MIN`` = 25 %, S4's input term R4 = 1e4, seidel sweep); "issue10", the first
# setting, which recorded the first shipped data set (CV155 >= 45 %, R4 = 0, Jacobi sweep).
# The config's ``hierarchy`` overrides single keys on top of the setting.
HIERARCHY_SETTINGS: dict[str, dict[str, Any]] = {
    "defaults": {},
    "issue10": {"cv155_min": 45.0, "R4": 0.0, "sweep": "jacobi"},
}

DEFAULT_CONFIG: dict[str, Any] = {
    "subsystem": "S1",
    "N": 6,
    "step": 10.0,
    "dt": 2.0,
    "episode_length": 600.0,
    "load_range": [300.0, 420.0],
    "load_hold": [60.0, 300.0],
    "LTB131_range": [55.0, 66.0],
    "TTb108_range": [5.0, 5.6],
    "setpoint_hold": [100.0, 400.0],
    "cv155_range": [50.0, 65.0],
    "level_offset": 3.0,
    "hierarchy_setting": "defaults",
    "hierarchy": {},
}


def make_config(**overrides: Any) -> dict[str, Any]:
    """DEFAULT_CONFIG with ``overrides``; checks the ranges (ValueError naming the key)."""
    unknown = set(overrides) - set(DEFAULT_CONFIG)
    if unknown:
        raise ValueError(f"unknown data-generation keys {sorted(unknown)}")
    cfg = {**DEFAULT_CONFIG, **overrides}
    for key in ("load_range", "load_hold", "LTB131_range", "TTb108_range", "setpoint_hold",
                "cv155_range"):  # fmt: skip
        lo, hi = cfg[key]
        if not lo <= hi:
            raise ValueError(f"{key} must be [low, high] with low <= high, got {cfg[key]}")
    if cfg["hierarchy_setting"] not in HIERARCHY_SETTINGS:
        raise ValueError(f"hierarchy_setting must be one of {sorted(HIERARCHY_SETTINGS)}, got "
                         f"{cfg['hierarchy_setting']!r}")  # fmt: skip
    if cfg["load_hold"][0] <= 0 or cfg["setpoint_hold"][0] <= 0:
        raise ValueError("holds must be > 0 s")
    if not cfg["episode_length"] > 0 or not cfg["dt"] > 0:
        raise ValueError("episode_length and dt must be > 0 s")
    return cfg


@cache
def _plant() -> Any:
    from cryo_gym.plant import ColdBoxPlant

    return ColdBoxPlant(cv156_mode="pi")


def hierarchy_kwargs(config: dict[str, Any]) -> dict[str, Any]:
    """The ``HierarchicalController`` keywords the data are recorded with: the config's
    ``hierarchy_setting`` (``HIERARCHY_SETTINGS``) with its ``hierarchy`` on top."""
    return HIERARCHY_SETTINGS[config.get("hierarchy_setting", "defaults")] | dict(
        config.get("hierarchy", {})
    )


def feature_config(config: dict[str, Any]) -> dict[str, Any]:
    """The data set's layout (names and output bounds), stored in its config. The output
    bounds are S1's local-problem box in the recorded hierarchy: the NMPC's input ranges,
    CV155 from the hierarchy's ``cv155_min`` (e.g. 25-100 % with the defaults)."""
    from controllers.hierarchy.controller import HIER_CV155_MIN

    sub = _plant().subsystems[config["subsystem"]]
    spec = FeatureSpec.for_subsystem(sub, config["N"])
    lo, hi = input_bounds(sub, config["N"])
    if config["subsystem"] == "S1":
        cv_min = float(hierarchy_kwargs(config).get("cv155_min", HIER_CV155_MIN))
        names = spec.output_feature_names
        lo = np.array([cv_min if n.endswith(":CV155") else v for n, v in zip(names, lo)])
    return {
        "input_names": spec.input_feature_names,
        "output_names": spec.output_feature_names,
        "u_lo": lo.tolist(),
        "u_hi": hi.tolist(),
    }


def _prbs(rng: np.random.Generator, name: str, lo: float, hi: float, hold: list, T: float):
    """A drawn PRBS profile of ``name`` (the scenarios' own ``PRBS.draw``)."""
    from cryo_gym.scenarios.base import PRBS

    return PRBS(name, lo, hi, *hold).draw(rng, T)


def _initial_state(rng: np.random.Generator, load: float, level: float, cfg: dict) -> dict:
    from cryo_gym.steady_state import SteadyStateError, solve_steady_state

    plant = _plant()
    # Up to 200 draws: near 300 W the heater is in range only for CV155 in about [58, 61] %
    # (20 draws, the first limit, missed it for 1 of 64 episodes); episodes that found a state
    # within 20 draws are unchanged.
    for _ in range(200):
        cv = float(rng.uniform(*cfg["cv155_range"]))
        lev = float(np.clip(level + rng.uniform(-1, 1) * cfg["level_offset"], 5.0, 95.0))
        try:
            ss = solve_steady_state(plant, {"CV155": cv, "DeltaP156": REFERENCE_DP156},
                                    load=load, level=lev, solve_for="heater")  # fmt: skip
        except SteadyStateError:
            continue
        if 0.0 <= ss.u[1] <= 55.0:
            action = plant_to_action(ss.u)
            return {"x": ss.x.copy(), "action": action, "CV155": cv, "level": lev}
    raise RuntimeError(f"no steady state with the heater in range near {load:.0f} W")


def hierarchy_episode(
    episode: int, seq: np.random.SeedSequence, config: dict[str, Any]
) -> dict[str, np.ndarray]:
    """One closed-loop episode's S1 samples (see the module docstring)."""
    import gymnasium as gym

    import cryo_gym  # noqa: F401  (registers the env)
    from controllers.hierarchy import HierarchicalController
    from cryo_gym.scenarios.base import Scenario

    cfg = make_config(**{k: v for k, v in config.items() if k in DEFAULT_CONFIG})
    rng = np.random.default_rng(seq)
    T = float(cfg["episode_length"])
    load = _prbs(rng, "load", *cfg["load_range"], cfg["load_hold"], T)
    ltb = _prbs(rng, "LTB131", *cfg["LTB131_range"], cfg["setpoint_hold"], T)
    ttb = _prbs(rng, "TTb108", *cfg["TTb108_range"], cfg["setpoint_hold"], T)
    init = _initial_state(rng, load[0][1], ltb[0][1], cfg)
    scenario = Scenario(f"dnn-data-{episode}", T, load, {"LTB131": ltb, "TTb108": ttb})
    spec = FeatureSpec.for_subsystem(_plant().subsystems[cfg["subsystem"]], cfg["N"])
    rows: dict[str, list] = {k: [] for k in ("z", "u", "J_loc", "status", "success", "t")}
    clock = [0.0]

    def record(sample: dict[str, Any]) -> None:
        if sample["subsystem"] != cfg["subsystem"]:
            return
        rows["z"].append(spec.build(sample["r"], sample["x"], sample["v_in"], sample["d"]))
        rows["u"].append(np.asarray(sample["u"], float).ravel())
        rows["J_loc"].append(float(sample["J_loc"]))
        rows["status"].append(str(sample["status"]))
        ok = sample["status"] in ("ok", "max_iter") and np.all(np.isfinite(sample["u"]))
        rows["success"].append(bool(ok and np.isfinite(sample["J_loc"])))
        rows["t"].append(clock[0])

    ctrl = HierarchicalController(
        period=cfg["dt"], solver="fast_gradient", N=cfg["N"], step=cfg["step"],
        recorder=record, **hierarchy_kwargs(cfg),
    )  # fmt: skip
    env = gym.make("CryoColdBox-v0", scenario=scenario, dt=cfg["dt"],
                   initial_state={"x": init["x"], "action": init["action"]}).unwrapped  # fmt: skip
    obs, info = env.reset(seed=int(rng.integers(2**31)))
    ctrl.reset(obs, info, env)
    terminated = truncated = False
    while not (terminated or truncated):
        clock[0] = float(info.get("time", 0.0))
        obs, _, terminated, truncated, info = env.step(ctrl.act(obs, info))
    env.close()
    n = len(rows["z"])
    return {
        "z": np.array(rows["z"]).reshape(n, spec.n_in),
        "u": np.array(rows["u"]).reshape(n, spec.n_out),
        "J_loc": np.array(rows["J_loc"]),
        "status": np.array(rows["status"], dtype="U32"),
        "success": np.array(rows["success"], bool),
        "t": np.array(rows["t"]),
        "episode": np.full(n, episode),
        "terminated": np.full(n, bool(terminated)),
    }
