"""Steady states of the cold box that hold the bath level.

The bath level is an integrator, so a steady state holds it constant: the bath mass is
eliminated through ``mass_from_level`` (level given) and one quantity becomes the unknown
that holds the level:

- ``solve_for="load"``: the heat load NCR22_w [W] (valve openings or DeltaP156 given);
- ``solve_for="heater"``: the heater power NCR22_a [W] (load given);
- ``solve_for="cv155"``: the JT valve opening CV155 [%] (load and heater given).

The remaining states solve dx/dt = 0 with CasADi's Newton rootfinder on scaled unknowns,
started from a state laid out from the reference operating point (``initial_guess``). If
Newton fails there, the inputs are moved from the reference inputs to the requested ones by
continuation (``n_homotopy`` stages, then 4 ``n_homotopy``), each stage warm-started from the
previous solution.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from cryo_gym.components.bath import mass_from_level
from cryo_gym.parameters import BAR
from cryo_gym.plant import ColdBoxPlant, PlantOutputs, in_domain
from cryo_gym.properties import hp, lp
from cryo_gym.properties.helium import KERNEL_ENV
from cryo_gym.signals import (
    CV155_RANGE,
    HEATER_RANGE,
    NOMINAL_INPUTS,
    REFERENCE_ACTION,
    REFERENCE_CV155,
    REFERENCE_CV156,
    REFERENCE_LEVEL,
    action_to_plant,
)

SOLVE_FOR = ("load", "heater", "cv155")

# Reference operating point (plant-model.md section 5): cell temperatures are laid out
# linearly between these inlet/outlet values to start Newton (K, Pa).
_REF_T = {
    "NEF34_hot": (78.0, 20.65), "NEF34_cold": (16.48, 75.6),
    "NEF2_hot": (20.65, 9.47), "NEF2_cold": (8.78, 16.48),
    "NEF1_hot": (9.47, 5.23), "NEF1_cold": (4.34, 7.80),
}  # fmt: skip
_REF_P = {"hot": 15.95 * BAR, "cold": 1.09 * BAR, "buffer": 15.24 * BAR, "bath": 1.126 * BAR}
_REF_INPUTS = {**NOMINAL_INPUTS, "NCR22_a": 0.0, "CV156": REFERENCE_CV156}
_REF_LOAD = 414.0


class SteadyStateError(RuntimeError):
    """Raised when no steady state is found; ``.details`` says what was tried."""

    def __init__(self, message: str, details: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.details = details or {}


@dataclass
class SteadyState:
    """A steady state: ``x`` (plant state vector), ``u`` (inputs in the plant's order),
    ``d`` ([NCR22_w]), ``outputs`` (PlantOutputs there), ``level`` [%], ``solve_for`` and
    solver diagnostics (``residual``: max |scaled dx/dt|, ``homotopy_stages``)."""

    x: np.ndarray
    u: np.ndarray
    d: np.ndarray
    outputs: PlantOutputs
    level: float
    solve_for: str
    residual: float
    homotopy_stages: int
    info: dict[str, Any] = field(default_factory=dict)


def initial_guess(plant: ColdBoxPlant, level: float = REFERENCE_LEVEL) -> np.ndarray:
    """A state near the reference operating point (a Newton start, not a steady state)."""
    HP, LP = hp(), lp()
    values: dict[str, float] = {}
    for key, (t_in, t_out) in _REF_T.items():
        ex, side = key.split("_")
        table, P = (HP, _REF_P["hot"]) if side == "hot" else (LP, _REF_P["cold"])
        n = getattr(plant.params, ex).N
        for i in range(n):
            T = t_in + (t_out - t_in) * (i + 1) / n
            values[f"h_{ex}_{side}_{i}"] = float(table.h_PT(P, T))
    values["P_buffer"] = _REF_P["buffer"]
    values["h_buffer"] = float(HP.h_PT(_REF_P["buffer"], _REF_T["NEF34_hot"][1]))
    values["I156"] = 50.0
    values["P_bath"] = _REF_P["bath"]
    values["M_bath"] = float(mass_from_level(plant.params.V_bath, _REF_P["bath"], level))
    return plant.state_vector(values)


def state_scales(plant: ColdBoxPlant) -> np.ndarray:
    """A typical magnitude of each state (``plant.state_names`` order): 1e4 J/kg for the
    enthalpies, 1 bar for the pressures, 10 % for I156, 1 kg for M_bath; the Newton
    unknowns here and the state estimator's coordinates are scaled by them."""
    s = []
    for n in plant.state_names:
        if n.startswith("h_"):
            s.append(1e4)
        elif n.startswith("P_"):
            s.append(BAR)
        else:
            s.append({"I156": 10.0, "M_bath": 1.0}[n])
    return np.array(s)


def solve_steady_state(
    plant: ColdBoxPlant,
    inputs: dict[str, float],
    load: float | None = None,
    level: float = REFERENCE_LEVEL,
    solve_for: str = "load",
    x0: np.ndarray | None = None,
    n_homotopy: int = 8,
    tol: float = 1e-9,
) -> SteadyState:
    """Steady state holding the bath level at ``level`` [%].

    inputs: the plant inputs by name (CV155 %, NCR22_a W, DeltaP156 Pa or CV156 %); the one
    named by ``solve_for`` is an unknown and its value in ``inputs`` (if any) is ignored.
    load: NCR22_w [W] (required unless solve_for == "load").
    """
    if solve_for not in SOLVE_FOR:
        raise ValueError(f"solve_for must be one of {SOLVE_FOR}, got {solve_for!r}")
    if solve_for != "load" and load is None:
        raise ValueError(f"solve_for={solve_for!r} needs the heat load (load=...)")
    if not 1.0 <= level <= 99.0:
        raise ValueError(f"level must be in [1, 99] %, got {level}")
    u_target = _input_vector(plant, inputs, solve_for)
    u_ref = np.array([_REF_INPUTS[n] for n in plant.input_names])
    if solve_for == "heater":
        u_ref[1] = u_target[1] = 0.0
    solver, names = _rootfinder(plant, solve_for, level, tol)
    guess = initial_guess(plant, level) if x0 is None else np.asarray(x0, float)
    free_idx = [i for i, n in enumerate(plant.state_names) if n != "M_bath"]
    sc = state_scales(plant)[free_idx]
    unknown_scale = {"load": 100.0, "heater": 10.0, "cv155": 10.0}[solve_for]
    unknown0 = {
        "load": _REF_LOAD if load is None else load,
        "heater": 10.0,
        "cv155": REFERENCE_CV155,
    }[solve_for]
    w = np.concatenate([guess[free_idx] / sc, [unknown0 / unknown_scale]])

    attempts: list[str] = []
    # first straight from the reference-point guess, then by continuation in the inputs
    # (n_homotopy stages, then four times finer: far inputs such as DeltaP156 of 8-12 bar
    # need the finer path)
    fine = 4 * n_homotopy
    paths = ([1.0], [k / n_homotopy for k in range(1, n_homotopy + 1)])
    for path in (*paths, [k / fine for k in range(1, fine + 1)]):
        w_try = w.copy()
        try:
            for lam in path:
                u = u_ref + lam * (u_target - u_ref)
                ld = 0.0 if load is None else _REF_LOAD + lam * (load - _REF_LOAD)
                w_try = np.asarray(solver(w_try, np.concatenate([u, [ld]]))).ravel()
                if not np.all(np.isfinite(w_try)):
                    raise SteadyStateError(f"non-finite iterate at lambda={lam:.3f}")
            return _finish(
                plant, w_try, sc, free_idx, unknown_scale, u_target, load, level, solve_for,
                len(path) if len(path) > 1 else 0, names,
            )  # fmt: skip
        except (RuntimeError, SteadyStateError) as err:
            attempts.append(f"{len(path)}-stage path: {err}")
    raise SteadyStateError(
        f"no steady state found for inputs={inputs}, load={load}, level={level}, "
        f"solve_for={solve_for}",
        {"attempts": attempts},
    )


def _input_vector(plant: ColdBoxPlant, inputs: dict[str, float], solve_for: str) -> np.ndarray:
    unknown_input = {"heater": "NCR22_a", "cv155": "CV155"}.get(solve_for)
    u = []
    for n in plant.input_names:
        if n == unknown_input:
            u.append(0.0)
        elif n in inputs:
            u.append(float(inputs[n]))
        elif n == "NCR22_a":
            u.append(0.0)
        else:
            raise ValueError(f"input {n!r} is required (plant inputs: {plant.input_names})")
    return np.array(u)


def _rootfinder(
    plant: ColdBoxPlant, solve_for: str, level: float, tol: float
) -> tuple[ca.Function, list[str]]:
    key = ("_ss_solver", solve_for, float(level), tol)
    cache = plant.__dict__.setdefault("_steady_cache", {})
    if key in cache:
        return cache[key]
    nx = len(plant.state_names)
    i_M = plant.state_names.index("M_bath")
    i_P = plant.state_names.index("P_bath")
    free_idx = [i for i in range(nx) if i != i_M]
    sc = state_scales(plant)
    unknown_scale = {"load": 100.0, "heater": 10.0, "cv155": 10.0}[solve_for]
    w = ca.SX.sym("w", nx)  # nx - 1 free states (scaled) + the unknown (scaled)
    p = ca.SX.sym("p", len(plant.input_names) + 1)  # u ; load
    x = [None] * nx
    for k, i in enumerate(free_idx):
        x[i] = w[k] * sc[i]
    x[i_M] = mass_from_level(plant.params.V_bath, x[i_P], level)
    x = ca.vertcat(*x)
    q = w[nx - 1] * unknown_scale
    u = [p[i] for i in range(len(plant.input_names))]
    load = p[-1]
    if solve_for == "load":
        load = q
    elif solve_for == "heater":
        u[plant.input_names.index("NCR22_a")] = q
    else:
        u[plant.input_names.index("CV155")] = q
    xdot = plant.ode(x, ca.vertcat(*u), load)
    if plant.cv156_mode == "direct":  # the PI state is frozen: pin it instead
        i_I = plant.state_names.index("I156")
        xdot[i_I] = x[i_I] - 50.0
    res = xdot / ca.DM(sc)
    g = ca.Function("ss_residual", [w, p], [res])
    try:
        solver = ca.rootfinder(
            "ss", "newton", g, {"abstol": tol, "max_iter": 60, "error_on_fail": True}
        )
    except RuntimeError as err:
        if "Derivatives cannot be calculated" not in str(err):
            raise
        # Newton's Jacobian of a right-hand side that already holds second derivatives of
        # the kernel (the inventory option's d rho/dh inside the coupling loop's Newton step)
        raise RuntimeError(
            "this plant's steady state needs third derivatives of the helium properties, "
            "which the compiled kernel does not provide (plant option exchanger_inventory="
            f"{plant.params.exchanger_inventory}); build the plant with the environment "
            f"variable {KERNEL_ENV}=bspline (docs/plant.md)"
        ) from err
    cache[key] = (solver, [plant.state_names[i] for i in free_idx] + [solve_for])
    return cache[key]


def _finish(
    plant: ColdBoxPlant,
    w: np.ndarray,
    sc: np.ndarray,
    free_idx: list[int],
    unknown_scale: float,
    u: np.ndarray,
    load: float | None,
    level: float,
    solve_for: str,
    stages: int,
    names: list[str],
) -> SteadyState:
    nx = len(plant.state_names)
    x = np.zeros(nx)
    x[free_idx] = w[:-1] * sc
    i_M = plant.state_names.index("M_bath")
    i_P = plant.state_names.index("P_bath")
    x[i_M] = float(mass_from_level(plant.params.V_bath, x[i_P], level))
    q = float(w[-1] * unknown_scale)
    u = u.copy()
    if solve_for == "load":
        load = q
    elif solve_for == "heater":
        u[plant.input_names.index("NCR22_a")] = q
    else:
        u[plant.input_names.index("CV155")] = q
    d = np.array([float(load)])
    out = plant.outputs(x, u, d)
    residual = float(np.max(np.abs(out.xdot / state_scales(plant))))
    if not np.isfinite(residual) or not in_domain(out.margin):
        bad = [k for k, m in plant.margins(x, u, d).items() if not in_domain(m)]
        raise SteadyStateError(
            f"the solution leaves the helium property domain at {bad}", {"out_of_domain": bad}
        )
    warnings = []
    heater = float(u[plant.input_names.index("NCR22_a")])
    if load < 0:
        warnings.append(f"the level needs a negative heat load ({load:.1f} W): not physical")
    (h_lo, h_hi), (c_lo, c_hi) = HEATER_RANGE, CV155_RANGE
    if not h_lo <= heater <= h_hi:
        warnings.append(f"the heater NCR22_a = {heater:.2f} W is outside [{h_lo:g}, {h_hi:g}] W")
    cv155 = float(u[plant.input_names.index("CV155")])
    if not c_lo <= cv155 <= c_hi:
        warnings.append(f"CV155 = {cv155:.2f} % is outside [{c_lo:g}, {c_hi:g}] %")
    return SteadyState(
        x=x,
        u=u,
        d=d,
        outputs=out,
        level=level,
        solve_for=solve_for,
        residual=residual,
        homotopy_stages=stages,
        info={"unknowns": names, "warnings": warnings},
    )


STEADY_STATE_TAGS = [
    "Feb150", "M_out", "TTb104", "TTb106", "TTb108", "TTb113", "TTb114", "TTb128", "TTb130",
    "TTb230", "TTb231", "LTB131", "PTb207", "PTb218",
]  # fmt: skip
STEADY_STATE_KEYS = STEADY_STATE_TAGS + [
    "m_jt", "m_turbine", "m_total", "W_T", "Q_bath",
    "CV155", "CV156", "DeltaP156", "NCR22_a", "NCR22_w",
    "P_hp_in", "T_hp_in", "h_hp_in", "P_lp_out", "T_lp_out", "h_lp_out",
]  # fmt: skip


def steady_state_record(ss: SteadyState) -> dict[str, Any]:
    """Flat SI dictionary of a SteadyState: the ``STEADY_STATE_KEYS`` (``cryo-gym
    steady-state --json``) and ``x_jt``, ``level_geometric``, ``P_bath``, ``T_bath``,
    ``energy_balance_error``, ``solve_for``, ``residual``, ``coupling_residual``,
    ``property_margin``."""
    t = dict(ss.outputs.tags)
    t["m_total"] = t["Feb150"]
    t["DeltaP156"] = t["DeltaP156_measured"]
    t["NCR22_w"] = float(ss.d[0])
    t["NCR22_a"] = t["Q_bath"] - t["NCR22_w"]
    t["CV155"] = float(ss.u[0])
    rec = {k: float(t[k]) for k in STEADY_STATE_KEYS}
    rec |= {
        "x_jt": t["x_jt"],
        "level_geometric": t["level_geometric"],
        "P_bath": t["P_bath"],
        "T_bath": t["T_bath"],
        "energy_balance_error": t["W_T"]
        - t["Q_bath"]
        - t["m_total"] * (t["h_hp_in"] - t["h_lp_out"]),
        "solve_for": ss.solve_for,
        "residual": ss.residual,
        "coupling_residual": ss.outputs.coupling_residual,
        "property_margin": ss.outputs.margin,
    }
    return rec


class InitialState(NamedTuple):
    """The starting steady state of an episode: x (n_x,) the state, u (3,) the input that
    holds it [%, W, Pa], note how it was found."""

    x: np.ndarray
    u: np.ndarray
    note: str


_INITIAL_CACHE: dict[tuple, InitialState] = {}


def initial_steady_state(plant: ColdBoxPlant, load: float, level: float) -> InitialState:
    """The steady state an episode starts from at heat load ``load`` [W] and bath level
    ``level`` [%]: CV155 and DeltaP156 at the reference action (``signals.REFERENCE_ACTION``)
    with the heater holding the level; if the heater would leave its range, the heater at
    its nearest bound and CV155 holding the level; if no input holds the load, the steady
    state of the largest load held (``note`` starts with "not steady"). Cached per (plant,
    load, level); the arrays are copies of the cached ones."""
    key = (id(plant), round(load, 9), round(level, 9))
    if key not in _INITIAL_CACHE:
        _INITIAL_CACHE[key] = _solve_initial(plant, load, level)
    x, u, note = _INITIAL_CACHE[key]
    return InitialState(x.copy(), u.copy(), note)


def _solve_initial(plant: ColdBoxPlant, load: float, level: float) -> InitialState:
    cv155, _heater, dp156 = action_to_plant(REFERENCE_ACTION)
    (heater_lo, heater_hi), (cv_lo, cv_hi) = HEATER_RANGE, CV155_RANGE
    inputs = {"CV155": cv155, "DeltaP156": dp156}
    try:
        ss = solve_steady_state(plant, inputs, load=load, level=level, solve_for="heater")
        heater = float(ss.u[1])
        note = "steady (heater holds the level)"
        if not heater_lo <= heater <= heater_hi:
            bound = min(max(heater, heater_lo), heater_hi)
            ss = solve_steady_state(
                plant, {**inputs, "NCR22_a": bound}, load=load, level=level, solve_for="cv155"
            )
            note = f"steady (CV155 holds the level, heater at {bound:g} W)"
            if not cv_lo <= ss.u[0] <= cv_hi:
                raise SteadyStateError("CV155 out of range")
    except SteadyStateError:
        ss = solve_steady_state(plant, inputs, level=level, solve_for="load")
        note = f"not steady: no input holds {load:.1f} W; started where {ss.d[0]:.1f} W is held"
    return InitialState(ss.x.copy(), ss.u.copy(), note)
