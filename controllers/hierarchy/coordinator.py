"""The coordinator: central cost J_c(r) at the fixed point, and the set-point optimiser.

For a set-point vector r = (LTB131, TTb108, TTb130) sent to the controlled agents (S1 gets
(LTB131, TTb108), S4 gets TTb130: each its ``output_names``), ``evaluate(r)`` runs the
fixed-point iteration (``fixed_point.py``) on the stacked incoming profiles: ask every agent
(``sweep`` "jacobi": all with the same v_in, as a parallel lower layer would; "seidel": the
controlled agents so, then the open-loop ones in turn with the profiles just computed, so
that S3's M_out sees this iteration's S1 and S4 through S2), route their outgoing profiles
with G_in (``routing.py``), filter, repeat. The central cost at the (approximate)
fixed point is

    J_c(r) = J_S1(r | r^d) + J_S3 + J_S4(r | r^d)        (paper, section 5; J_S2 = 0)

summed over the horizon's N moves, each J_s against the *desired* set-point r^d.

``update`` chooses r by Py-BOBYQA (bound-constrained, derivative-free), warm-started at the
last update's r, within ``bounds`` (half-widths around r^d) and at most ``budget``
evaluations of J_c. ``cyclic`` = k > 0 optimises only k components of r per update, cycling
through them (Pham 2021), the others kept at their last value; k = 0 optimises all three.
Every evaluation in one update starts from the same incoming guess and warm starts, so J_c
is a deterministic function of r for the optimiser. The answers of the best evaluation are
returned (their first moves are the control).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import pybobyqa

from cryo_gym.controllers.hierarchy.agents import AgentAnswer, AgentQuery, LocalAgent
from cryo_gym.controllers.hierarchy.fixed_point import FixedPointSettings, fixed_point
from cryo_gym.controllers.hierarchy.routing import Routing
from cryo_gym.signals import SETPOINT_ORDER
from cryo_gym.validation import is_real

# Order of the agents' answers within one fixed-point iteration: "jacobi", all with the
# same incoming profile (a parallel lower layer); "seidel", the controlled agents first
# (in parallel), then the open-loop agents one after the other, each with the profiles
# just computed (S2 sees this iteration's S1 and S4, S3 this iteration's S2 and S4).
SWEEPS = ("jacobi", "seidel")

# Default half-widths of the set-point box around r^d [%, K, K].
DEFAULT_BOUNDS = {"LTB131": 5.0, "TTb108": 0.3, "TTb130": 1.5}


@dataclass(frozen=True)
class CoordinatorSettings:
    """fp: fixed-point settings; budget: J_c evaluations per update, the first at the warm
    r (0: no optimisation, r = r^d, one evaluation); cyclic: components of r optimised per
    update (0: all); bounds: half-widths of the box around r^d (SETPOINT_ORDER names; 0
    pins a component at r^d); rhobeg: initial trust radius as a fraction of each box width;
    sweep: "jacobi" or "seidel" (``SWEEPS``); tail: a ``cryo_gym.controllers.nmpc.tail.Tail`` (None:
    none), whose central tail cost (all four terms, against r^d) J_c adds at the end of the
    horizon; desired_each_update: J_c(r^d) is evaluated at every update besides the warm
    r (within the budget), and the optimiser starts from the better of the two."""

    fp: FixedPointSettings = field(default_factory=FixedPointSettings)
    budget: int = 4
    cyclic: int = 1
    bounds: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_BOUNDS))
    rhobeg: float = 0.25
    sweep: str = "jacobi"
    tail: Any = None
    desired_each_update: bool = False

    def __post_init__(self) -> None:
        if self.sweep not in SWEEPS:
            raise ValueError(f"sweep must be one of {SWEEPS}, got {self.sweep!r}")
        if not (isinstance(self.budget, int) and self.budget >= 0):
            raise ValueError(f"budget (J_c evaluations per update) must be an integer >= 0, "
                             f"got {self.budget!r}")  # fmt: skip
        if not (isinstance(self.cyclic, int) and 0 <= self.cyclic <= len(SETPOINT_ORDER)):
            raise ValueError(f"cyclic must be an integer in [0, {len(SETPOINT_ORDER)}], got "
                             f"{self.cyclic!r}")  # fmt: skip
        bad = set(self.bounds) - set(SETPOINT_ORDER)
        if bad:
            raise ValueError(f"bounds: unknown set-points {sorted(bad)}; use {SETPOINT_ORDER}")
        for k, w in self.bounds.items():
            if not (is_real(w) and np.isfinite(w) and w >= 0):
                raise ValueError(f"bound_{k} (the half-width of r's box around r^d) must be a "
                                 f"number >= 0, got {w!r}")  # fmt: skip
        if not (is_real(self.rhobeg) and 0 < self.rhobeg <= 0.5):
            raise ValueError(f"rhobeg must be in (0, 0.5], got {self.rhobeg!r}")


@dataclass
class Context:
    """What one update is about: subsystem states, disturbances, the desired set-points,
    the incoming guess (N, n_vin), the agents' warm starts and ``hold``: the inputs applied
    now, held over the horizon, the warm start of a second attempt when an agent's answer
    is not usable (its prediction left the property tables); ``tail_bias``: the quasi-steady
    map's corrections at the operating point (``steady_map.MapAnchor``; None: none)."""

    x: dict[str, np.ndarray]
    d: dict[str, float]
    r_desired: np.ndarray
    v_guess: np.ndarray
    warm: dict[str, np.ndarray | None]
    hold: dict[str, np.ndarray] = field(default_factory=dict)
    tail_bias: np.ndarray | None = None


@dataclass
class Evaluation:
    """J_c(r) at the fixed point: the answers, the stacked incoming profile behind them, the
    fixed-point iterations/eps/convergence, the local solves' times per subsystem and the
    critical-path time (per iteration the slowest agent, summed)."""

    r: np.ndarray
    J_c: float
    answers: dict[str, AgentAnswer]
    v_in: np.ndarray
    iterations: int
    eps: float
    converged: bool
    status: str
    solve_times: dict[str, list[float]]
    critical_path_s: float
    success: bool
    J_tail: float = 0.0


@dataclass
class UpdateStats:
    """One update: wall time [s] (sequential, one core), critical_path_s (a parallel lower
    layer: per fixed-point iteration the slowest agent, with "seidel" the slowest controlled
    agent plus the open-loop ones in turn, summed over evaluations), fixed-point
    iterations (all evaluations), optimiser evaluations, local solves and their summed time
    per subsystem, the chosen evaluation's eps/convergence, and the number of evaluations
    whose fixed point did not converge."""

    wall_s: float
    critical_path_s: float
    fp_iterations: int
    evaluations: int
    solves: dict[str, int]
    solve_time_s: dict[str, float]
    eps: float
    converged: bool
    not_converged: int
    J_c: float
    J_c_at_warm: float


Recorder = Callable[[dict[str, Any]], None]


class Coordinator:
    """Fixed-point coordinator over ``agents`` (name -> LocalAgent, S1..S4 in plant order).

    ``recorder``: called with a sample dict (subsystem, x, r, v_in, d, u, J_loc, status) for
    every local solve of a controlled agent; None (default) records nothing and costs
    nothing.
    """

    def __init__(
        self,
        agents: Mapping[str, LocalAgent],
        settings: CoordinatorSettings | None = None,
        recorder: Recorder | None = None,
    ) -> None:
        self.agents = dict(agents)
        self.settings = settings or CoordinatorSettings()
        self.recorder = recorder
        self.routing = Routing({n: a.sub for n, a in self.agents.items()})
        Ns = {a.N for a in self.agents.values()}
        if len(Ns) != 1:
            raise ValueError(f"all agents need the same horizon N, got {sorted(Ns)}")
        self.N = Ns.pop()
        self.steps = np.asarray(next(iter(self.agents.values())).prediction.steps, float)
        self.step_last, self.row_s = float(self.steps[-1]), float(np.mean(self.steps))
        self._cycle = 0
        self._latest: dict[str, AgentAnswer] = {}  # each agent's latest usable answer
        self._tail_fn: ca.Function | None = None
        self.r_index = {
            n: [SETPOINT_ORDER.index(o) for o in a.sub.output_names]
            for n, a in self.agents.items()
            if a.controlled
        }
        # columns of the stacked incoming profile holding the other branches' returns into
        # the mixer (M_C[s->2], s not the agent): M_out = their sum + the agent's own return
        sig = self.routing.v_in_signals
        self.m_other_cols = {
            n: [j for j, s in enumerate(sig) if s.name == "M_C" and s.dst == "S2" and s.src != n]
            for n in self.r_index
        }

    # -- one evaluation of J_c ---------------------------------------------------------------
    def _query(
        self, name: str, ctx: Context, r: np.ndarray, v_in: np.ndarray, warm, v_full: np.ndarray
    ) -> AgentQuery:
        a = self.agents[name]
        idx = self.r_index.get(name)
        d = np.tile([ctx.d[k] for k in a.sub.disturbance_names], (self.N, 1))
        return AgentQuery(
            x=ctx.x[name],
            r=None if idx is None else r[idx],
            r_desired=None if idx is None else ctx.r_desired[idx],
            v_in=v_in,
            d=d.reshape(self.N, len(a.sub.disturbance_names)),
            warm=warm.get(name),
            m_other=None if idx is None else v_full[:, self.m_other_cols[name]].sum(axis=1),
            presumed=None if idx is None else self._presumed(name, ctx, warm, r),
        )

    def _presumed(self, name: str, ctx: Context, warm: dict, r: np.ndarray) -> dict[str, float]:
        """What the agent ``name``'s tail presumes (``tail.Tail.presumed``): the other
        controlled agents' inputs at the last move of their current plans (the warm starts,
        updated as they answer), the disturbances now, the other agents' outputs at the end
        of their latest answers (``end:<output>``, the level's rate ``end:rate`` and the
        bath's end state ``end:P_bath``, ``end:M_bath``) and the set-points r
        (``ref:<output>``)."""
        out = {k: float(v) for k, v in ctx.d.items()}
        out |= {f"ref:{k}": float(v) for k, v in zip(SETPOINT_ORDER, r)}
        if ctx.tail_bias is not None:
            from cryo_gym.controllers.nmpc.tail import BIAS

            out |= dict(zip(BIAS, (float(b) for b in ctx.tail_bias)))
        for n, a in self.agents.items():
            if n == name:
                continue
            if a.controlled and warm.get(n) is not None:
                out |= dict(zip(a.sub.input_names, np.asarray(warm[n])[-1].tolist()))
            ans = self._latest.get(n)
            if ans is None:
                continue
            out |= {f"end:{k}": float(v) for k, v in zip(a.sub.output_names, ans.y[-1])}
            if "LTB131" in a.sub.output_names and self.N >= 2:
                i = a.sub.output_names.index("LTB131")
                out["end:rate"] = float(ans.y[-1, i] - ans.y[-2, i]) / self.step_last
            if ans.x_end is not None:
                st = a.sub.state_names
                out |= {f"end:{k}": float(ans.x_end[st.index(k)]) for k in ("P_bath", "M_bath")
                        if k in st}  # fmt: skip
        return out

    def central_tail(self, answers: Mapping[str, AgentAnswer], ctx: Context) -> float:
        """The tail cost of J_c (``tail.tail_cost``, all four terms against r^d) of every
        move of the answers, as in the local problems (``tail.move_weights``): the outputs
        at the end of the move, the level's rate over it, its inputs, the load and the
        bath's state (the end of the horizon's: the answers hold no other), the map
        corrected by ``ctx.tail_bias``."""
        bath = None
        for n, a in self.agents.items():
            if "P_bath" in a.sub.state_names and answers[n].x_end is not None:
                st = a.sub.state_names
                bath = [float(answers[n].x_end[st.index(k)]) for k in ("P_bath", "M_bath")]
        if bath is None or self.N < 2:
            return 0.0
        ends = {k: np.zeros(self.N) for k in ("LTB131", "rate", "TTb108", "TTb130", "M_out")}
        val = {k: np.full(self.N, float(v)) for k, v in ctx.d.items()}
        for n, a in self.agents.items():
            ans = answers[n]
            for k, name in enumerate(a.sub.output_names):
                ends[name] = ans.y[:, k]
                if name == "LTB131":
                    L = ans.y[:, k]
                    rate = np.diff(L) / self.steps[1:]
                    ends["rate"] = np.concatenate([rate[:1], rate])  # move 0: move 1's
            if a.controlled:
                val |= {name: ans.u[:, k] for k, name in enumerate(a.sub.input_names)}
        bias = np.zeros(4) if ctx.tail_bias is None else np.asarray(ctx.tail_bias, float)
        args = [val["CV155"], val["DeltaP156"], val["NCR22_w"] + val["NCR22_a"],
                np.vstack([ends[k] for k in ("LTB131", "rate", "TTb108", "TTb130", "M_out")]),
                np.array(bath), bias, ctx.r_desired]  # fmt: skip
        return float(self._tail_function()(*args))

    def _tail_function(self) -> ca.Function:
        """The central tail as one CasADi Function of the moves' inputs, end values, the
        bath, the map's correction and r^d (built once)."""
        if self._tail_fn is None:
            from cryo_gym.controllers.nmpc.tail import TERMS, move_weights, tail_cost

            t, N = self.settings.tail, self.N
            cv, dp, q = (ca.SX.sym(k, N) for k in ("cv", "dp", "q"))
            E, bath = ca.SX.sym("end", 5, N), ca.SX.sym("bath", 2)
            bias, r = ca.SX.sym("bias", 4), ca.SX.sym("r", len(SETPOINT_ORDER))
            ref = dict(zip(SETPOINT_ORDER, ca.vertsplit(r)))
            total = 0.0
            for i, w in enumerate(move_weights(self.steps, t.settings.moves)):
                if w == 0.0:
                    continue
                end = dict(zip(("LTB131", "rate", "TTb108", "TTb130", "M_out"),
                               ca.vertsplit(E[:, i])))  # fmt: skip
                steady = t.steady(cv[i], dp[i], q[i], bath[0], bath[1], ca.vertsplit(bias))
                total = total + w * tail_cost(end, steady, ref, t.settings, self.row_s, TERMS)
            self._tail_fn = ca.Function("central_tail", [cv, dp, q, E, bath, bias, r], [total])
        return self._tail_fn

    def evaluate(self, r: np.ndarray, ctx: Context) -> Evaluation:
        """J_c(r) at the fixed point from the context's guess and warm starts."""
        r = np.asarray(r, dtype=float)
        scale = self.routing.scale
        warm = dict(ctx.warm)
        times: dict[str, list[float]] = {n: [] for n in self.agents}
        critical = [0.0]
        last: dict[str, Any] = {}

        seidel = self.settings.sweep == "seidel"
        order = sorted(self.agents, key=lambda n: not self.agents[n].controlled) if seidel \
            else list(self.agents)  # fmt: skip
        index = self.routing.index

        def G(v_scaled: np.ndarray) -> np.ndarray:
            v = v_scaled * scale
            work = v.copy()  # seidel: the incoming profiles updated as the agents answer
            answers = {}
            slowest, chain = 0.0, 0.0
            for n in order:
                a = self.agents[n]
                full = work if seidel else v
                q = self._query(n, ctx, r, self.routing.split(full)[n], warm, full)
                ans = a.answer(q)
                spent = ans.time_s
                if not ans.success and n in ctx.hold:  # second attempt from the held input
                    times[n].append(ans.time_s)
                    q.warm = ctx.hold[n]
                    ans = a.answer(q)
                    spent += ans.time_s
                answers[n] = ans
                if ans.success:
                    self._latest[n] = ans
                times[n].append(ans.time_s)
                if seidel and not a.controlled:
                    chain += spent  # the open-loop agents answer one after the other
                else:
                    slowest = max(slowest, spent)
                if seidel and ans.success:
                    sl = self.routing.out_slices[n]
                    cols = np.flatnonzero((index >= sl.start) & (index < sl.stop))
                    work[:, cols] = ans.v_out[:, index[cols] - sl.start]
                if a.controlled:
                    warm[n] = ans.u
                    if self.recorder is not None:
                        self.recorder(recorded_sample(n, q, ans))
            critical[0] += slowest + chain
            last["answers"], last["v"] = answers, v
            if not all(ans.success for ans in answers.values()):
                return np.full_like(v_scaled, np.nan)
            last["ok"] = (answers, v)  # the last iteration whose answers are all usable
            return self.routing.route({n: ans.v_out for n, ans in answers.items()}) / scale

        res = fixed_point(G, ctx.v_guess / scale, self.settings.fp)
        # a failed iteration after usable ones: keep the last usable answers (unconverged)
        success = "ok" in last
        if success:
            last["answers"], last["v"] = last["ok"]
        answers = last["answers"]
        J_c = float(sum(ans.J_s for ans in answers.values())) if success else float("inf")
        J_tail = self.central_tail(answers, ctx) if success and self.settings.tail else 0.0
        J_c += J_tail
        return Evaluation(
            r=r, J_c=J_c, answers=answers, v_in=last["v"], iterations=max(res.iterations, 1),
            eps=res.eps, converged=res.converged, status=res.status, solve_times=times,
            critical_path_s=critical[0], success=success, J_tail=J_tail,
        )  # fmt: skip

    # -- one update -----------------------------------------------------------------------
    def bounds(self, r_desired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The optimiser's box around r^d (``settings.bounds`` half-widths)."""
        w = np.array([self.settings.bounds.get(k, 0.0) for k in SETPOINT_ORDER])
        return r_desired - w, r_desired + w

    def update(self, ctx: Context, r_warm: np.ndarray) -> tuple[Evaluation, UpdateStats]:
        """Choose r (see the module docstring); returns the best evaluation and the stats."""
        t0 = time.perf_counter()
        s = self.settings
        lo, hi = self.bounds(ctx.r_desired)
        r0 = np.clip(np.asarray(r_warm, dtype=float), lo, hi) if s.budget else ctx.r_desired
        evals: list[Evaluation] = []
        seen: dict[tuple, float] = {}

        def J(r: np.ndarray) -> float:
            key = tuple(np.round(r, 12))
            if key not in seen:
                e = self.evaluate(r, ctx)
                evals.append(e)
                seen[key] = e.J_c if np.isfinite(e.J_c) else 1e30
            return seen[key]

        free = [i for i in range(len(SETPOINT_ORDER)) if hi[i] > lo[i]]
        if s.cyclic and free:
            k = min(s.cyclic, len(free))
            start = self._cycle % len(free)
            free = [free[(start + j) % len(free)] for j in range(k)]
            self._cycle += k
        J(r0)
        if s.budget > 1 and s.desired_each_update:
            J(ctx.r_desired)  # r^d is always a candidate: the search may return to it
            r0 = min(evals, key=lambda e: e.J_c if e.success else float("inf")).r.copy()
        if s.budget > 1 and free:

            def J_free(z: np.ndarray) -> float:
                r = r0.copy()
                r[free] = z
                return J(r)

            n = len(free)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                pybobyqa.solve(
                    J_free, r0[free], bounds=(lo[free], hi[free]), maxfun=s.budget,
                    npt=n + 2 if n > 1 else 3, rhobeg=s.rhobeg, rhoend=1e-3 * s.rhobeg,
                    scaling_within_bounds=True, objfun_has_noise=False,
                )  # fmt: skip
        best = min(evals, key=lambda e: e.J_c if e.success else float("inf"))
        solves = {n: sum(len(e.solve_times[n]) for e in evals) for n in self.agents}
        stimes = {n: float(sum(sum(e.solve_times[n]) for e in evals)) for n in self.agents}
        stats = UpdateStats(
            wall_s=time.perf_counter() - t0,
            critical_path_s=float(sum(e.critical_path_s for e in evals)),
            fp_iterations=int(sum(e.iterations for e in evals)),
            evaluations=len(evals) if s.budget else 0,
            solves=solves, solve_time_s=stimes, eps=best.eps, converged=best.converged,
            not_converged=sum(not e.converged for e in evals), J_c=best.J_c,
            J_c_at_warm=evals[0].J_c,
        )  # fmt: skip
        return best, stats


def recorded_sample(name: str, q: AgentQuery, ans: AgentAnswer) -> dict[str, Any]:
    """The recorder's sample of one local answer: the query, and the answer's u, J_loc and
    status, or its ``label``'s where it carries one (DAgger: the teacher's)."""
    rec = ans if ans.label is None else ans.label
    return {
        "subsystem": name, "x": q.x.copy(), "r": q.r.copy(), "v_in": q.v_in.copy(),
        "d": q.d.copy(), "u": rec.u.copy(), "J_loc": rec.J_loc, "status": rec.status,
    }  # fmt: skip
