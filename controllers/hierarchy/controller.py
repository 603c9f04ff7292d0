"""HierarchicalController: the coordinator over the S1-S4 local agents as a cryo-gym controller.

``--controller hier-fg`` (S1 and S4 NMPCs with the truncated fast gradient) and
``--controller hier-ipopt`` (IPOPT truncated at 5 iterations); S2 and S3 are open-loop
agents. At each control period:

1. read the plant through ``env.snapshot()`` (full-state feedback, the current load, the
   coupling values of the coupled plant: the oracles listed in ``oracles``);
2. build the incoming guess: the previous update's fixed-point profile shifted by one
   control period and anchored at the plant's current coupling (``guess="shifted"``), or
   the current coupling held over the horizon (``guess="held"``, also the first update);
3. correct the plant's quasi-steady map at the inputs applied now (``anchor``:
   ``cryo_gym.controllers.nmpc.steady_map.MapAnchor``);
4. ``Coordinator.update``: J_c at the warm r and at r^d, then Py-BOBYQA on r within its
   budget, each J_c(r) at the fixed point, the tail included;
5. apply the first move of the best evaluation's S1 and S4 input profiles.

Every local problem holds S3's constraint and a tail cost from the plant's quasi-steady map
(``cryo_gym.controllers.nmpc.tail``; docs/hierarchy.md, "Beyond the horizon").

Options (``--option KEY=VALUE``): solver, N, step, budget, cyclic, fp_max, fp_tol,
relaxation, anderson (0/1), anderson_memory, fg_iters (FG iterations per local solve; 0:
each NMPC's own), guess, steps (move lengths, e.g. "5,10,20,40,80,160": moves growing along
the horizon), bound_LTB131, bound_TTb108, bound_TTb130 (half-widths around r^d), rhobeg,
cv155_min (S1's lower CV155 bound, % ; default 25, the plain local NMPC's is 45), R4 (S4's
weight on ((DeltaP156 - 0.7212 bar) / 12 bar)^2 per move; default 1e4, the paper's R = 0
is R4=0), sweep ("seidel", default, or "jacobi": the order of the answers in a fixed-point
iteration), m_out_local (0, 1: S3's constraint in S1's local problem, 2: in S1's and S4's,
the default), tail (0/1), tail_tau (the tail's relaxation time constant, s; 0, the
default: the quasi-steady values from the end of each move on), tail_length (s; default the
plant's slowest time constant), tail_terms ("all", default: every local tail holds all
four terms; "own": each its own outputs, S1 with M_out), tail_moves ("every", default, or
"last"), anchor (0/1), desired (0/1: J_c(r^d) at every update), observer ("none", or
"ekf": step 1 reads the estimate of an extended Kalman filter on the observation instead,
no oracle), mismatch (the model's parameter errors) and the ``ekf_*`` tuning
(``cryo_gym.controllers.estimation.Feedback``).
``statistics()`` summarises the real-time accounting of the episode (docs/hierarchy.md).
"""

from __future__ import annotations

import dataclasses
from statistics import median
from typing import Any

import numpy as np

from cryo_gym.controllers.base import Controller
from cryo_gym.controllers.estimation import attach_feedback
from cryo_gym.controllers.hierarchy.agents import NMPCAgent, OpenLoopAgent
from cryo_gym.controllers.hierarchy.coordinator import (
    DEFAULT_BOUNDS,
    Context,
    Coordinator,
    CoordinatorSettings,
    Recorder,
    UpdateStats,
)
from cryo_gym.controllers.hierarchy.fixed_point import FixedPointSettings
from cryo_gym.controllers.nmpc.local import MAX_MOVES, MAX_STEP, SOLVERS, LocalNMPC, local_nmpc
from cryo_gym.controllers.nmpc.steady_map import (
    MapAnchor,
    QuasiSteadyMap,
    map_key,
    slow_time_constant,
)
from cryo_gym.controllers.nmpc.tail import TERMS, Tail, TailSettings
from cryo_gym.signals import (
    CONTROL_PERIOD_RANGE,
    NMPC_INPUT_RANGES,
    REFERENCE_DP156,
    SETPOINT_ORDER,
    plant_from_subsystems,
    plant_to_action,
)
from cryo_gym.validation import integer, real

GUESSES = ("shifted", "held")
MAX_FG_ITERS = 10_000  # the largest fg_iters an option may ask for
TAIL_TERMS = ("own", "all")  # each local tail: its own outputs (S1 with M_out), or all four
_OPEN_LOOP: dict[tuple, OpenLoopAgent] = {}
_RANGED: dict[tuple, LocalNMPC] = {}
_TAILS: dict[tuple, Tail] = {}
_ANCHORS: dict[tuple, MapAnchor] = {}
CV155_MIN_DEFAULT = NMPC_INPUT_RANGES["CV155"][0]  # 45 %: the local problems' default bound
# The hierarchy's defaults for its local problems (docs/hierarchy.md, "What made it work"):
# S1's CV155 down to 25 % (the second-pass plant holds steady states from 20 %,
# docs/plant.md), and S4's input term R4 ((DeltaP156 - 0.7212 bar) / 12 bar)^2.
HIER_CV155_MIN = 25.0
HIER_R4 = 1e4


def _open_loop_agent(plant: Any, name: str, N: int, step: float, steps: Any) -> OpenLoopAgent:
    key = (id(plant), name, N, step, steps)
    if key not in _OPEN_LOOP:
        _OPEN_LOOP[key] = OpenLoopAgent(plant.subsystems[name], N, step, steps=steps)
    return _OPEN_LOOP[key]


def hierarchy_nmpc(
    plant: Any,
    name: str,
    N: int,
    step: float,
    steps: Any,
    cv155_min: float,
    R4: float,
    m_out: bool = False,
    tail: Any = None,
) -> LocalNMPC:
    """The local NMPC of ``name``: the shared one (``local_nmpc``) at the default problem
    (CV155 >= 45 %, R = 0), else one built once per process with S1's CV155 in
    [cv155_min, 100] %, S4's input weight R4 on ((DeltaP156 - 0.7212 bar) / 12 bar)^2,
    centred on the reference operating point's DeltaP156, and with ``m_out`` S3's
    constraint in the local problem (``LocalProblem(m_out=True)``), with ``tail`` the tail
    cost from the quasi-steady map (``LocalProblem(tail=...)``)."""
    s1 = name == "S1" and cv155_min != CV155_MIN_DEFAULT
    s4 = name == "S4" and R4 > 0
    if not (s1 or s4 or m_out or tail is not None):
        return local_nmpc(plant, name, N, step, steps)
    key = (id(plant), name, N, step, steps, cv155_min if s1 else None, R4 if s4 else None,
           bool(m_out) and (name == "S1" or m_out == 2),
           None if tail is None else (tail.key, tail.settings, tail.terms))  # fmt: skip
    if key not in _RANGED:
        kw: dict[str, Any] = {"m_out": bool(m_out) and (name == "S1" or m_out == 2),
                              "tail": tail}  # fmt: skip
        if s1:
            kw["input_ranges"] = {"CV155": (cv155_min, NMPC_INPUT_RANGES["CV155"][1])}
        if s4:
            kw["input_weights"] = (float(R4),)
            kw["input_reference"] = (REFERENCE_DP156,)
        _RANGED[key] = LocalNMPC(plant, name, N=N, step=step, steps=steps, **kw)
    return _RANGED[key]


def parse_steps(steps: Any) -> tuple[float, ...] | None:
    """Move lengths [s] from a tuple or a "5,10,20" string; None keeps uniform moves."""
    if steps is None or steps == "":
        return None
    items = steps.split(",") if isinstance(steps, str) else list(np.atleast_1d(steps))
    try:
        out = tuple(float(s) for s in items)
    except ValueError as err:
        raise ValueError(f"steps must be move lengths in s, e.g. 5,10,20; got {steps!r}") from err
    if not out or not all(np.isfinite(out)) or min(out) <= 0:
        raise ValueError(f"steps must be finite move lengths > 0 s, got {steps!r}")
    return out


def shift_rows(
    P: np.ndarray, dt: float, row_times: np.ndarray, anchor: np.ndarray | None = None
) -> np.ndarray:
    """Profile P (N, n) whose row i stands for the end of move i (``row_times`` [s] after
    now), advanced by dt [s]: linear interpolation in time, the last row held, ``anchor``
    the value now; without an anchor, the piecewise-constant shift of an input profile
    (row i holds over the move ending at row_times[i])."""
    N = P.shape[0]
    starts = np.concatenate([[0.0], row_times[:-1]])
    if anchor is None:
        idx = np.searchsorted(row_times, starts + dt + 1e-9, side="right")
        return P[np.minimum(idx, N - 1)].copy()
    t = np.concatenate([[0.0], row_times])
    data = np.vstack([anchor, P])
    tq = np.minimum(row_times + dt, row_times[-1])
    return np.column_stack([np.interp(tq, t, data[:, j]) for j in range(P.shape[1])])


class HierarchicalController(Controller):
    """The paper's fixed-point hierarchical controller (see the module docstring)."""

    oracles = {"state": "true", "load": "measured", "coupling": "true"}
    statistics_key = "hierarchy"

    def __init__(
        self,
        period: float = 2.0,
        solver: str = "fast_gradient",
        N: int = 6,
        step: float = 10.0,
        budget: int = 8,
        cyclic: int = 0,
        fp_max: int = 2,
        fp_tol: float = 0.05,
        relaxation: float = 1.0,
        anderson: int | bool = False,
        anderson_memory: int = 3,
        fg_iters: int | None = 100,
        guess: str = "shifted",
        steps: Any = None,
        bound_LTB131: float = DEFAULT_BOUNDS["LTB131"],
        bound_TTb108: float = DEFAULT_BOUNDS["TTb108"],
        bound_TTb130: float = DEFAULT_BOUNDS["TTb130"],
        rhobeg: float = 0.25,
        cv155_min: float = HIER_CV155_MIN,
        R4: float = HIER_R4,
        sweep: str = "seidel",
        m_out_local: int | bool = 2,
        tail: int | bool = True,
        tail_tau: float | None = 0.0,
        tail_length: float | None = None,
        tail_terms: str = "all",
        tail_moves: str = "every",
        anchor: int | bool = True,
        desired: int | bool = True,
        recorder: Recorder | None = None,
        observer: str = "none",
        mismatch: Any = 0.0,
        **observer_options: Any,
    ) -> None:
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        period = real("period", period, *CONTROL_PERIOD_RANGE, "s", example=2.0)
        N = integer("N (moves per horizon)", N, 1, MAX_MOVES)
        step = real("step (prediction move)", step, 0.0, MAX_STEP, "s", lo_open=True,
                    example=10.0)  # fmt: skip
        if fg_iters is not None:  # 0: each local NMPC's own budget (``local.N_MAX``)
            fg_iters = integer("fg_iters (FG iterations per local solve)", fg_iters, 0,
                               MAX_FG_ITERS) or None  # fmt: skip
        if recorder is not None and not callable(recorder):
            raise ValueError(f"recorder must be callable or None, got {recorder!r}")
        if guess not in GUESSES:
            raise ValueError(f"guess must be one of {GUESSES}, got {guess!r}")
        if not (isinstance(cv155_min, (int, float)) and 0.0 <= cv155_min < 100.0):
            raise ValueError(f"cv155_min (S1's lower CV155 bound) must be in [0, 100) %, got "
                             f"{cv155_min!r}")  # fmt: skip
        if not (isinstance(R4, (int, float)) and np.isfinite(R4) and R4 >= 0):
            raise ValueError(f"R4 (S4's weight on DeltaP156) must be >= 0, got {R4!r}")
        if anderson not in (0, 1, True, False):
            raise ValueError(f"anderson must be 0 or 1, got {anderson!r}")
        if m_out_local not in (0, 1, 2, True, False):
            raise ValueError(f"m_out_local must be 0, 1 or 2, got {m_out_local!r}")
        self.m_out_local = int(m_out_local)
        for k, v in (("tail", tail), ("desired", desired)):
            if v not in (0, 1, True, False):
                raise ValueError(f"{k} must be 0 or 1, got {v!r}")
        for k, v in (("tail_tau", tail_tau), ("tail_length", tail_length)):
            if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a time >= 0 s, got {v!r}")
        self.use_tail, self.tail_tau, self.tail_length = bool(tail), tail_tau, tail_length
        if tail_terms not in TAIL_TERMS:
            raise ValueError(f"tail_terms must be one of {TAIL_TERMS}, got {tail_terms!r}")
        self.tail_terms = tail_terms
        self.tail_moves = tail_moves
        if anchor not in (0, 1, True, False):
            raise ValueError(f"anchor must be 0 or 1, got {anchor!r}")
        self.use_anchor = bool(anchor)
        TailSettings(tau=0.0, length=0.0, moves=tail_moves)  # checks the option
        self.desired = bool(desired)
        self.period = float(period)
        self.solver, self.N, self.step = solver, N, float(step)
        self.fg_iters, self.guess = fg_iters, guess
        self.cv155_min, self.R4 = float(cv155_min), float(R4)
        self.steps = parse_steps(steps)
        if self.steps is not None:
            if len(self.steps) > MAX_MOVES or max(self.steps) > MAX_STEP:
                raise ValueError(f"steps: at most {MAX_MOVES} moves of at most {MAX_STEP:g} s "
                                 f"each, got {steps!r}")  # fmt: skip
            self.N = len(self.steps)
        if self.use_tail and self.N < 2:
            raise ValueError(f"N / steps: the tail cost needs at least 2 moves, got N = {self.N} "
                             "(tail=0 runs a single move)")  # fmt: skip
        self.name = "hier-fg" if solver == "fast_gradient" else f"hier-{solver}"
        attach_feedback(self, observer, mismatch, observer_options)
        self.settings = CoordinatorSettings(
            fp=FixedPointSettings(n_max=fp_max, tol=fp_tol, relaxation=relaxation,
                                  anderson=bool(anderson), memory=anderson_memory),
            budget=budget, cyclic=cyclic, rhobeg=rhobeg, sweep=sweep,
            desired_each_update=bool(desired),
            bounds={"LTB131": bound_LTB131, "TTb108": bound_TTb108, "TTb130": bound_TTb130},
        )  # fmt: skip
        self.recorder = recorder
        self.updates: list[UpdateStats] = []

    def make_agent(self, plant: Any, name: str) -> Any:
        """The local agent of subsystem ``name``: its NMPC if it has inputs, else its
        open-loop prediction. Subclasses replace agents here (e.g. a DNN for S1)."""
        sub = plant.subsystems[name]
        if sub.input_names:
            tail = self.tail_model(plant, name)
            nmpc = hierarchy_nmpc(plant, name, self.N, self.step, self.steps, self.cv155_min,
                                  self.R4, self.m_out_local, tail)  # fmt: skip
            return NMPCAgent(nmpc, self.solver, self.fg_iters)
        return _open_loop_agent(plant, name, self.N, self.step, self.steps)

    def tail_model(self, plant: Any, name: str | None = None) -> Tail | None:
        """The tail (``cryo_gym.controllers.nmpc.tail``) of this controller on ``plant``: the
        plant's quasi-steady map, tau and length defaulting to its slowest time constant; for
        subsystem ``name``'s local problem its terms (S4's with M_out when ``m_out_local``
        is 2); None without the ``tail`` option."""
        if not self.use_tail:
            return None
        terms = None
        if name is not None and self.tail_terms == "all":
            terms = TERMS
        elif name == "S4" and self.m_out_local == 2:
            terms = ("TTb130", "M_out")
        key = (id(plant), self.tail_tau, self.tail_length, terms, self.tail_moves)
        if key not in _TAILS:
            qmap = QuasiSteadyMap.for_plant(plant)
            slow = slow_time_constant(plant)
            settings = TailSettings(
                tau=slow if self.tail_tau is None else float(self.tail_tau),
                length=slow if self.tail_length is None else float(self.tail_length),
                moves=self.tail_moves,
            )
            _TAILS[key] = Tail(qmap.function(), settings, plant.params.V_bath,
                               map_key(plant, qmap.grid)[:8], terms)  # fmt: skip
        return _TAILS[key]

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        if env is None or not hasattr(env, "snapshot"):
            raise ValueError("HierarchicalController needs the env (its snapshot())")
        self.env = env
        plant = self.feedback.model(env)
        agents = {name: self.make_agent(plant, name) for name in plant.subsystems}
        settings = dataclasses.replace(self.settings, tail=self.tail_model(plant))
        self.coordinator = Coordinator(agents, settings, self.recorder)
        self.anchor = None
        if settings.tail is not None and self.use_anchor:
            key = ("anchor", id(plant))
            if key not in _ANCHORS:
                _ANCHORS[key] = MapAnchor(plant, QuasiSteadyMap.for_plant(plant))
            self.anchor = _ANCHORS[key]
            self.anchor.reset()
        self.row_times = next(iter(agents.values())).prediction.row_times
        snap = self.feedback.reset(obs, info, env)
        self.r = np.array([snap.setpoints[k] for k in SETPOINT_ORDER])
        self.warm = {
            n: np.tile([snap.u[plant.input_names.index(i)] for i in a.sub.input_names],
                       (self.N, 1))
            for n, a in agents.items() if a.controlled
        }  # fmt: skip
        self.v_prev: np.ndarray | None = None
        self.updates = []
        self.failures = 0
        self.r_history: list[np.ndarray] = []

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        snap = self.feedback.snapshot(obs, info)
        routing = self.coordinator.routing
        v_now = np.array([snap.coupling[str(s)] for s in routing.v_in_signals])
        times = self.row_times
        if self.guess == "shifted" and self.v_prev is not None:
            v_guess = shift_rows(self.v_prev, self.period, times, v_now)
        else:
            v_guess = np.tile(v_now, (self.N, 1))
        r_d = np.array([snap.setpoints[k] for k in SETPOINT_ORDER])
        ctx = Context(
            x=snap.x_sub, d={"NCR22_w": snap.load}, r_desired=r_d, v_guess=v_guess,
            warm={n: w for n, w in self.warm.items()},
            hold={n: np.tile(snap.u[[self.env.plant.input_names.index(i)
                                     for i in self.coordinator.agents[n].sub.input_names]],
                             (self.N, 1)) for n in self.warm},
        )  # fmt: skip
        if self.anchor is not None:  # the map corrected at the inputs applied now
            ctx.tail_bias = self.anchor.bias(snap.u, snap.load + snap.u[1], snap.x)
        best, stats = self.coordinator.update(ctx, self.r)
        self.updates.append(stats)
        if not best.success:
            self.failures += 1
            parts = {}
            for n, w in self.warm.items():  # hold the last plan (documented fallback)
                sub = self.coordinator.agents[n].sub
                parts |= dict(zip(sub.input_names, w[0]))
            self.v_prev = None
        else:
            parts = {}
            for n in self.warm:
                ans = best.answers[n]
                parts |= dict(zip(self.coordinator.agents[n].sub.input_names, ans.u[0]))
                self.warm[n] = shift_rows(ans.u, self.period, times)
            self.r = best.r.copy()
            self.v_prev = best.v_in
        self.r_history.append(self.r.copy())
        return plant_to_action(plant_from_subsystems(parts)).astype(np.float32)

    def statistics(self) -> dict[str, Any]:
        """The episode's real-time accounting (keys in docs/hierarchy.md)."""
        u = self.updates
        if not u:
            return {}

        def mm(values: list[float]) -> dict[str, float]:
            return {"median": float(median(values)), "max": float(max(values))}

        names = list(u[0].solves)
        per_solve = {n: [s.solve_time_s[n] / s.solves[n] for s in u if s.solves[n]] for n in names}
        wall = [s.wall_s for s in u]
        return {
            "updates": len(u),
            "update_time_s": mm(wall) | {"label": "sequential, one core"},
            "critical_path_s": mm([s.critical_path_s for s in u])
            | {"label": "parallel lower layer: slowest agent per fixed-point iteration"},
            "real_time_margin": mm([w / self.period for w in wall])
            | {"label": "update time / control period (< 1: real time)"},
            "fp_iterations": mm([s.fp_iterations for s in u]),
            "fp_iterations_per_evaluation": mm([s.fp_iterations / max(s.evaluations, 1)
                                                for s in u]),  # fmt: skip
            "evaluations": mm([s.evaluations for s in u]),
            "eps": mm([s.eps for s in u]),
            "not_converged_updates": int(sum(not s.converged for s in u)),
            "not_converged_evaluations": int(sum(s.not_converged for s in u)),
            "failed_updates": int(self.failures),
            "local_solves": {n: mm([s.solves[n] for s in u]) for n in names},
            "local_solve_time_s": {n: mm(v) for n, v in per_solve.items() if v},
            # per update, the summed wall time of each subsystem's local solves
            "local_time_per_update_s": {n: mm([s.solve_time_s[n] for s in u]) for n in names},
            "J_c_improvement": mm(
                [s.J_c_at_warm - s.J_c for s in u if np.isfinite(s.J_c_at_warm - s.J_c)]
                or [0.0]
            ),
            "settings": {
                "solver": self.solver, "N": self.N, "step": self.step,
                "steps": list(self.steps) if self.steps else None,
                "budget": self.settings.budget, "cyclic": self.settings.cyclic,
                "fp_max": self.settings.fp.n_max, "fp_tol": self.settings.fp.tol,
                "relaxation": self.settings.fp.relaxation,
                "anderson": self.settings.fp.anderson, "fg_iters": self.fg_iters,
                "guess": self.guess, "bounds": dict(self.settings.bounds),
                "cv155_min": self.cv155_min, "R4": self.R4, "sweep": self.settings.sweep,
                "m_out_local": self.m_out_local, "tail": self.use_tail,
                "tail_tau": self.coordinator.settings.tail.settings.tau
                if self.coordinator.settings.tail else None,
                "tail_length": self.coordinator.settings.tail.settings.length
                if self.coordinator.settings.tail else None,
                "desired": self.desired, "tail_terms": self.tail_terms,
                "tail_moves": self.tail_moves, "anchor": self.use_anchor,
            },
        }  # fmt: skip
