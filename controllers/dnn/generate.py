"""Closed-loop data for the DNN of S1 (paper, section 4.1): one episode, one shard.

An episode (``hierarchy_episode``, the ``source`` of ``ShardedDataset.generate``):

1. draws the heat-load profile in the design ``load_signal`` (``load_profile``: by default
   "mixed", per episode either random levels in 170-430 W or pulses down from a 380-430 W
   baseline, the shape of ``paper-pulses``) and PRBS profiles of S1's set-points (LTB131,
   TTb108) in the operating ranges of ``config`` (TTb130 at the reference), with levels
   held for a random time in [min_hold, max_hold];
2. draws a physically meaningful initial state: the steady state at the profiles' t = 0
   load and a level near the LTB131 set-point, by default at a drawn heater power with
   CV155 solving for the level (a steady state at any load of the range); or, as the
   first data sets (``initial_state="cv155"``), at a drawn CV155 with the heater solving
   for the level (``initial_state``);
3. runs the hierarchical controller (S1 and S4 by the fast gradient, the paper's choice
   for the data; in the setting ``hierarchy_setting``, by default the hierarchy's current
   defaults) on the plant, and records every S1 local solve made during the
   fixed-point iterations: z = (r_S1, x_S1, v_in_S1 profile, load profile), the target u_S1
   profile (N x 2), J_loc, the solver status and success (failed solves are kept, flagged,
   and never trained on). With a ``policy`` in the config (DAgger, ``dnn generate
   --policy``: a network as ``DNNModel.to_dict``), the network drives S1 instead
   (``HierarchicalDNN``), and every S1 query it answers is labelled by the fast gradient's
   answer to the same query (``label="fg"``): the states are the network's closed loop's,
   the targets the NMPC's.

Every random draw comes from the episode's ``SeedSequence``, so the data set depends only
on (seed, episode, config), not on the workers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cryo_gym.controllers.dnn.agent import input_bounds
from cryo_gym.controllers.dnn.features import FeatureSpec
from cryo_gym.plant import shared_plant
from cryo_gym.signals import CV155_RANGE, HEATER_RANGE, REFERENCE_DP156, plant_to_action

# The hierarchy settings data can be recorded with (config key ``hierarchy_setting``):
# "defaults", the hierarchy's current defaults (docs/hierarchy.md: S1's CV155 bound
# ``HIER_CV155_MIN`` = 25 %, S4's input term R4 = 1e4, seidel sweep, the tails and S3's
# constraint in the local problems); "plain", the plain local problems (the decentralised
# NMPC's CV155 >= 45 %, R4 = 0) with a Jacobi sweep, the earlier search (budget 4, one
# component of r per update, the local NMPCs' own iteration budgets), no tail and no M_out
# in the local problems. "issue10" is the name "plain" has in data sets written before it
# had one (kept: it is part of their configs and hashes). The config's ``hierarchy``
# overrides single keys on top of the setting.
_PLAIN = {"cv155_min": 45.0, "R4": 0.0, "sweep": "jacobi", "budget": 4, "cyclic": 1,
          "fg_iters": 0, "m_out_local": 0, "tail": 0, "desired": 0}  # fmt: skip
HIERARCHY_SETTINGS: dict[str, dict[str, Any]] = {
    "defaults": {},
    "plain": dict(_PLAIN),
    "issue10": dict(_PLAIN),
}

# The load designs (config key ``load_signal``), each a piecewise-constant profile with
# levels held for a time drawn in ``load_hold``:
# "prbs": binary between the ends of ``load_range`` (the first shipped data sets);
# "levels": each hold at a level drawn uniformly in ``load_range``;
# "pulses": a baseline drawn in ``load_baseline_range``, alternately held and lowered by a
#   pulse of a depth drawn uniformly down to ``load_range``'s low end (the shape of
#   ``paper-pulses``: -225 W and -50 W from 407 W);
# "mixed": per episode "pulses" with probability ``load_pulse_share``, else "levels".
LOAD_SIGNALS = ("prbs", "levels", "pulses", "mixed")
# The initial-state draws (config key ``initial_state``): "heater", a heater power drawn in
# ``initial_heater_range`` with CV155 solving for the level (a steady state at any load of
# ``load_range``); "cv155", a CV155 opening drawn in ``cv155_range`` with the heater solving
# for the level (the first data sets: near 300 W only CV155 in about [58, 61] % fits).
INITIAL_STATES = ("heater", "cv155")

DEFAULT_CONFIG: dict[str, Any] = {
    "subsystem": "S1",
    "N": 6,
    "step": 10.0,
    "dt": 2.0,
    "episode_length": 600.0,
    "load_signal": "mixed",
    "load_range": [170.0, 430.0],
    "load_hold": [60.0, 360.0],
    "load_baseline_range": [380.0, 430.0],
    "load_pulse_share": 0.5,
    "LTB131_range": [55.0, 66.0],
    "TTb108_range": [5.0, 5.6],
    "setpoint_hold": [100.0, 400.0],
    "initial_state": "heater",
    "initial_heater_range": list(HEATER_RANGE),
    "cv155_range": [50.0, 65.0],
    "level_offset": 3.0,
    "hierarchy_setting": "defaults",
    "hierarchy": {},
}

# Named data designs (``dnn generate --data-design``): "cover" (the default config above,
# loads 170-430 W covering paper-pulses), "wide" (loads up to 520 W: through and beyond the
# capacity edge near 420-430 W, as load-step-up's 507 W, capacity-ramp and capacity-pulses
# go; pulses down from a 380-520 W baseline) and "prbs" (the design of the data sets
# recorded before: binary load 300/420 W, CV155 drawn, the heater solving for the level).
# Every design draws S1's set-points as PRBS programmes (LTB131 55-66 %, TTb108 5.0-5.6 K,
# held 100-400 s), the kind of setpoint-programme.
DATA_DESIGNS: dict[str, dict[str, Any]] = {
    "cover": {},
    "wide": {"load_range": [170.0, 520.0], "load_baseline_range": [380.0, 520.0],
             "initial_load_max": 410.0},
    "prbs": {"load_signal": "prbs", "load_range": [300.0, 420.0], "load_hold": [60.0, 300.0],
             "initial_state": "cv155"},
}  # fmt: skip


# Keys a config holds only when given (so that the configs, and the hashes, of the data
# sets written without them stay what they were): ``policy``, the network whose closed loop
# the data record (DAgger), as ``DNNModel.to_dict``; ``initial_load_max`` [W], a cap on the
# profile's first level, where the initial steady state is drawn (above the capacity edge
# the plant has none: "wide" starts at most there and may step beyond it later).
OPTIONAL_KEYS = ("policy", "initial_load_max")


def make_config(**overrides: Any) -> dict[str, Any]:
    """DEFAULT_CONFIG with ``overrides``; checks the ranges (ValueError naming the key)."""
    unknown = set(overrides) - set(DEFAULT_CONFIG) - set(OPTIONAL_KEYS)
    if unknown:
        raise ValueError(f"unknown data-generation keys {sorted(unknown)}")
    cfg = {**DEFAULT_CONFIG, **overrides}
    if cfg.get("policy") is not None and not isinstance(cfg["policy"], dict):
        raise ValueError("policy must be a DNN model as DNNModel.to_dict, or None")
    cap = cfg.get("initial_load_max")
    if cap is not None and not (isinstance(cap, (int, float)) and cap > 0):
        raise ValueError(f"initial_load_max must be a load > 0 W or None, got {cap!r}")
    for key in ("load_range", "load_hold", "load_baseline_range", "LTB131_range",
                "TTb108_range", "setpoint_hold", "cv155_range",
                "initial_heater_range"):  # fmt: skip
        try:
            lo, hi = (float(v) for v in cfg[key])
        except (TypeError, ValueError):
            raise ValueError(f"{key} must be [low, high], got {cfg[key]!r}") from None
        if not lo <= hi:
            raise ValueError(f"{key} must be [low, high] with low <= high, got {cfg[key]}")
    if cfg["hierarchy_setting"] not in HIERARCHY_SETTINGS:
        raise ValueError(f"hierarchy_setting must be one of {sorted(HIERARCHY_SETTINGS)}, got "
                         f"{cfg['hierarchy_setting']!r}")  # fmt: skip
    if cfg["load_signal"] not in LOAD_SIGNALS:
        raise ValueError(f"load_signal must be one of {LOAD_SIGNALS}, got {cfg['load_signal']!r}")
    if cfg["initial_state"] not in INITIAL_STATES:
        raise ValueError(f"initial_state must be one of {INITIAL_STATES}, got "
                         f"{cfg['initial_state']!r}")  # fmt: skip
    if not 0.0 <= float(cfg["load_pulse_share"]) <= 1.0:
        raise ValueError(f"load_pulse_share must be in [0, 1], got {cfg['load_pulse_share']}")
    if not 0.0 < cfg["load_range"][0]:
        raise ValueError(f"load_range must be > 0 W, got {cfg['load_range']}")
    b_lo, b_hi = cfg["load_baseline_range"]
    if cfg["load_signal"] in ("pulses", "mixed") and not (
        cfg["load_range"][0] <= b_lo and b_hi <= cfg["load_range"][1]
    ):
        raise ValueError(f"load_baseline_range {cfg['load_baseline_range']} must lie inside "
                         f"load_range {cfg['load_range']}")  # fmt: skip
    h_lo, h_hi = cfg["initial_heater_range"]
    if not (HEATER_RANGE[0] <= h_lo and h_hi <= HEATER_RANGE[1]):
        raise ValueError(f"initial_heater_range must lie in [0, 55] W (NCR22_a), got "
                         f"{cfg['initial_heater_range']}")  # fmt: skip
    if cfg["load_hold"][0] <= 0 or cfg["setpoint_hold"][0] <= 0:
        raise ValueError("holds must be > 0 s")
    if not cfg["episode_length"] > 0 or not cfg["dt"] > 0:
        raise ValueError("episode_length and dt must be > 0 s")
    return cfg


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
    from cryo_gym.controllers.hierarchy.controller import HIER_CV155_MIN

    sub = shared_plant().subsystems[config["subsystem"]]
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


def load_profile(rng: np.random.Generator, cfg: dict[str, Any], T: float) -> list:
    """The episode's heat-load profile [(t s, NCR22_w W)] in the design ``load_signal``."""
    signal = cfg["load_signal"]
    lo, hi = (float(v) for v in cfg["load_range"])
    if signal == "prbs":
        return _prbs(rng, "load", lo, hi, cfg["load_hold"], T)
    if signal == "mixed":
        signal = "pulses" if rng.random() < float(cfg["load_pulse_share"]) else "levels"
    out: list = []
    t = 0.0
    base = float(rng.uniform(*cfg["load_baseline_range"]))
    pulse = False
    while t < T:
        if signal == "levels":
            level = float(rng.uniform(lo, hi))
        else:  # pulses: the baseline, then a pulse of a drawn depth, alternately
            level = float(rng.uniform(lo, base)) if pulse else base
            pulse = not pulse
        if not out and cfg.get("initial_load_max") is not None:
            level = min(level, float(cfg["initial_load_max"]))
        out.append((t, level))
        t += float(rng.uniform(*cfg["load_hold"]))
    return out


def initial_state(rng: np.random.Generator, load: float, level: float, cfg: dict) -> dict:
    """A steady state at ``load`` [W] near ``level`` [%] (``cfg["initial_state"]``):

    "heater": NCR22_a drawn in ``initial_heater_range``, CV155 solving for the level; where
    no steady state exists (near the plant's capacity a high heater power is too much), the
    draw's upper end is lowered to halfway to the failed value and drawn again;
    "cv155": CV155 drawn in ``cv155_range``, the heater solving for the level, redrawn until
    the heater lies in [0, 55] W.
    A solve that fails or lands off the property domain (an ArithmeticError in its
    finishing) counts as a failed draw. Up to 200 draws; RuntimeError if none gives a state.
    """
    from cryo_gym.steady_state import SteadyStateError, solve_steady_state

    plant = shared_plant()
    h_lo, h_hi = (float(v) for v in cfg["initial_heater_range"])
    for _ in range(200):
        if cfg["initial_state"] == "heater":
            heater = float(rng.uniform(h_lo, h_hi))
            inputs = {"NCR22_a": heater, "DeltaP156": REFERENCE_DP156}
            solve_for = "cv155"
        else:
            # Up to 200 draws: near 300 W the heater is in range only for CV155 in about
            # [58, 61] % (20 draws, the first limit, missed it for 1 of 64 episodes).
            cv = float(rng.uniform(*cfg["cv155_range"]))
            inputs = {"CV155": cv, "DeltaP156": REFERENCE_DP156}
            solve_for = "heater"
        lev = float(np.clip(level + rng.uniform(-1, 1) * cfg["level_offset"], 5.0, 95.0))
        try:
            ss = solve_steady_state(plant, inputs, load=load, level=lev, solve_for=solve_for)
        except (SteadyStateError, ArithmeticError):  # no state, or one off the domain
            if solve_for == "cv155":  # too much heat for this load: draw lower
                h_hi = h_lo + 0.5 * (heater - h_lo)
            continue
        cv = float(ss.u[plant.input_names.index("CV155")])
        heater = float(ss.u[plant.input_names.index("NCR22_a")])
        heater_ok = HEATER_RANGE[0] <= heater <= HEATER_RANGE[1]
        if heater_ok and CV155_RANGE[0] <= cv <= CV155_RANGE[1] and np.all(np.isfinite(ss.x)):
            action = plant_to_action(ss.u)
            return {"x": ss.x.copy(), "action": action, "CV155": cv, "level": lev,
                    "NCR22_a": heater}  # fmt: skip
    raise RuntimeError(f"no steady state with the heater in range near {load:.0f} W")


def hierarchy_episode(
    episode: int, seq: np.random.SeedSequence, config: dict[str, Any]
) -> dict[str, np.ndarray]:
    """One closed-loop episode's S1 samples (see the module docstring)."""
    import gymnasium as gym

    import cryo_gym  # noqa: F401  (registers the env)
    from cryo_gym.controllers.hierarchy import HierarchicalController
    from cryo_gym.scenarios.base import Scenario

    # A config written before the load designs (no ``load_signal``) is the "prbs" design.
    legacy = {} if "load_signal" in config else dict(DATA_DESIGNS["prbs"])
    keys = (*DEFAULT_CONFIG, *OPTIONAL_KEYS)
    cfg = make_config(**(legacy | {k: v for k, v in config.items() if k in keys}))
    rng = np.random.default_rng(seq)
    T = float(cfg["episode_length"])
    load = load_profile(rng, cfg, T)
    ltb = _prbs(rng, "LTB131", *cfg["LTB131_range"], cfg["setpoint_hold"], T)
    ttb = _prbs(rng, "TTb108", *cfg["TTb108_range"], cfg["setpoint_hold"], T)
    init = initial_state(rng, load[0][1], ltb[0][1], cfg)
    scenario = Scenario(f"dnn-data-{episode}", T, load, {"LTB131": ltb, "TTb108": ttb})
    spec = FeatureSpec.for_subsystem(shared_plant().subsystems[cfg["subsystem"]], cfg["N"])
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

    kw = dict(period=cfg["dt"], N=cfg["N"], step=cfg["step"], recorder=record,
              **hierarchy_kwargs(cfg))  # fmt: skip
    if cfg.get("policy") is not None:  # DAgger: the network's loop, the NMPC's labels
        from cryo_gym.controllers.dnn.controller import HierarchicalDNN
        from cryo_gym.controllers.dnn.model import DNNModel

        model = DNNModel.from_dict(cfg["policy"])
        ctrl: HierarchicalController = HierarchicalDNN(model=model, label="fg", **kw)
    else:
        ctrl = HierarchicalController(solver="fast_gradient", **kw)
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
