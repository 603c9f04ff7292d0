"""The plant's quasi-steady map: where the cold box goes if the inputs are held.

The bath level is an integrator; every other state of the cold box settles within minutes
(the linearised plant's slowest stable mode, NEF34's, takes about 6 minutes at the
reference point). With CV155, DeltaP156 and the total heat into the bath
q = NCR22_w + NCR22_a held, the plant reaches a **quasi-steady state**: all states at
rest except the bath mass, which changes at a constant rate M_dot (liquid made minus
liquid boiled). Its outputs are the long-term answer of the plant to those inputs:

    (CV155 %, DeltaP156 bar, q W) -> (M_dot_bath kg/s, TTb108 K, TTb130 K, M_out kg/s)

This map shows what a 60 s prediction cannot: opening the JT valve first fills the bath
(more flow in) and, once the exchangers have warmed, empties it (the flow is precooled
less, more of it flashes); past the map's peak of M_dot over CV155 every further opening
loses liquid in the long run, and M_out rises with it.

``QuasiSteadyMap.for_plant(plant)`` computes the map from the plant's own equations
(``ColdBoxPlant.ode``): on a grid of (CV155, DeltaP156), the level-holding steady state
(``cryo_gym.steady_state``) gives the held heat Q_held; from it a continuation in q solves
dx/dt = 0 for every state but the bath mass (the level pinned at ``LEVEL``), whose rate
is read off. Grid points whose quasi-steady state leaves the property tables (a pinched
cold end, the JT stream cooled to the bath temperature) are filled by extrapolation along
q from the nearest valid points. The map is cached on disk (``codegen.cache_dir()``),
keyed by a hash of the plant's equations and the grid, so a change of the model rebuilds
it (about a minute). ``function()`` is a CasADi B-spline of the map (cubic, inputs clamped
to the grid box), usable in symbolic local costs and numerically alike.

``level_rate(P_bath, M_bath, M_dot)`` converts a bath mass rate into the rate of the level
LTB131 [%/s] at a bath state, from the bath model (``components.bath``).
"""

from __future__ import annotations

import hashlib
import os
import time
import weakref
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from cryo_gym.components.bath import mass_from_level, vapour_fraction
from cryo_gym.numerics.codegen import cache_dir, compiled
from cryo_gym.parameters import BAR
from cryo_gym.properties import saturation
from cryo_gym.steady_state import SteadyStateError, solve_steady_state

MAP_VERSION = 2
OUTPUTS = ("M_dot_bath", "TTb108", "TTb130", "M_out")
LEVEL = 60.5  # %, the bath level of the map's states


@dataclass(frozen=True)
class MapGrid:
    """The map's grid: CV155 [%], DeltaP156 [bar], q [W] (each increasing)."""

    cv155: tuple[float, ...] = tuple(np.round(np.arange(25.0, 80.01, 2.5), 6))
    dp156: tuple[float, ...] = (0.0, 0.75, 1.5, 2.5, 4.0, 6.0, 8.5, 12.0)
    q: tuple[float, ...] = tuple(np.arange(100.0, 600.01, 50.0))

    def __post_init__(self) -> None:
        for name in ("cv155", "dp156", "q"):
            a = np.asarray(getattr(self, name), float)
            if a.ndim != 1 or len(a) < 2 or np.any(np.diff(a) <= 0):
                raise ValueError(f"MapGrid.{name}: at least two increasing values, got {a}")

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.cv155), len(self.dp156), len(self.q)


DEFAULT_GRID = MapGrid()


@dataclass
class QuasiSteadyMap:
    """values[i, j, k, :] = OUTPUTS at (cv155[i], dp156[j], q[k]) of ``grid``; ``valid``
    marks the points solved (the others are filled); ``info``: build statistics."""

    grid: MapGrid
    values: np.ndarray
    valid: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
    _fn: ca.Function | None = field(default=None, repr=False)

    # -- evaluation -----------------------------------------------------------------------
    def function(self) -> ca.Function:
        """x = (CV155 %, DeltaP156 bar, q W) -> (M_dot_bath, TTb108, TTb130, M_out): a
        cubic B-spline of the map, each input clamped to the grid box. An MX Function that
        SX graphs call (``never_inline``, as the helium tables) with its own Jacobian
        (``custom_jacobian``), so a local cost's gradient (``site_jacobian``) and its C code
        hold it as a call."""
        if self._fn is None:
            g = self.grid
            # CasADi's grid-major order: the first axis varies fastest
            data = np.transpose(self.values, (2, 1, 0, 3)).reshape(-1, len(OUTPUTS))
            spline = ca.interpolant(
                "qss_spline", "bspline", [list(g.cv155), list(g.dp156), list(g.q)],
                data.ravel().tolist(),
            )  # fmt: skip
            x = ca.MX.sym("x", 3)
            lo = ca.DM([g.cv155[0], g.dp156[0], g.q[0]])
            hi = ca.DM([g.cv155[-1], g.dp156[-1], g.q[-1]])
            digest = hashlib.sha256(self.values.tobytes()).hexdigest()[:12]
            y = spline(ca.fmin(ca.fmax(x, lo), hi))
            jac = ca.Function(f"jac_qss_map_{digest}", [x, ca.MX.sym("y", len(OUTPUTS))],
                              [ca.jacobian(y, x)], {"never_inline": True})  # fmt: skip
            self._fn = ca.Function(
                f"qss_map_{digest}", [x], [y], ["x"], ["y"],
                {"never_inline": True, "custom_jacobian": jac, "jac_penalty": 0},
            )  # fmt: skip
        return self._fn

    def __call__(self, cv155: float, dp156_bar: float, q: float) -> dict[str, float]:
        """The map's outputs at one point (clamped to the grid box), by name."""
        out = np.asarray(self.function()([cv155, dp156_bar, q])).ravel()
        return {k: float(v) for k, v in zip(OUTPUTS, out)}

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def build(cls, plant: Any, grid: MapGrid = DEFAULT_GRID, progress: bool = False
              ) -> QuasiSteadyMap:  # fmt: skip
        """Compute the map of ``plant`` (cv156_mode "pi") on ``grid`` (see the module)."""
        t0 = time.perf_counter()
        solver = _QuasiSteady(plant)
        cvs, dps, qs = (np.asarray(a, float) for a in (grid.cv155, grid.dp156, grid.q))
        V = np.full((*grid.shape, len(OUTPUTS)), np.nan)
        X = np.full((*grid.shape, solver.nx), np.nan)
        start = int(np.argmin(np.abs(cvs - 55.0)))  # chained from the reference opening
        order = list(range(start, len(cvs))) + list(range(start - 1, -1, -1))
        solves = 0
        for j, dp in enumerate(dps):
            x_prev = x_start = None
            for i in order:
                if i == start - 1:
                    x_prev = x_start
                try:
                    ss = solve_steady_state(plant, {"CV155": cvs[i], "NCR22_a": 0.0,
                                                    "DeltaP156": dp * BAR}, level=LEVEL,
                                            x0=x_prev)  # fmt: skip
                except SteadyStateError:
                    continue
                x_prev = ss.x
                if i == start:
                    x_start = ss.x
                u = np.array([cvs[i], 0.0, dp * BAR])
                for k, x in solver.continuation(ss.x, u, float(ss.d[0]), qs):
                    V[i, j, k], X[i, j, k] = solver.values(x, u, qs[k]), x
            # points the continuation in q missed: continued in CV155 from a solved
            # neighbour at the same q, until no point is added
            added = True
            while added:
                added = False
                for i in range(len(cvs)):
                    for k in range(len(qs)):
                        if np.isfinite(X[i, j, k, 0]):
                            continue
                        for n in (i - 1, i + 1):
                            if 0 <= n < len(cvs) and np.isfinite(X[n, j, k, 0]):
                                x = solver.walk_cv(X[n, j, k], cvs[n], cvs[i], dp, qs[k])
                                if x is not None:
                                    u = np.array([cvs[i], 0.0, dp * BAR])
                                    V[i, j, k], X[i, j, k] = solver.values(x, u, qs[k]), x
                                    added = True
                                    break
            solves += solver.solves
            solver.solves = 0
            if progress:
                print(f"quasi-steady map: DeltaP156 {dp:g} bar done, "
                      f"{time.perf_counter() - t0:.0f} s", flush=True)  # fmt: skip
        valid = np.all(np.isfinite(V), axis=-1)
        if valid.sum() < 0.25 * valid.size:
            raise RuntimeError(f"quasi-steady map: only {valid.sum()} of {valid.size} points "
                               "solved")  # fmt: skip
        h_fg = np.full(grid.shape, np.nan)  # latent heat at each solved point's bath
        for idx in zip(*np.nonzero(valid)):
            sat = saturation(X[idx][solver.iP])
            h_fg[idx] = float(sat["h_V"]) - float(sat["h_L"])
        filled = _fill(V, valid, qs, cvs, h_fg)
        info = {"seconds": time.perf_counter() - t0, "solved": int(valid.sum()),
                "points": int(valid.size), "newton_solves": solves}  # fmt: skip
        return cls(grid, filled, valid, info)

    @classmethod
    def for_plant(cls, plant: Any, grid: MapGrid = DEFAULT_GRID) -> QuasiSteadyMap:
        """The map of ``plant`` on ``grid``: from this process's memory, else from the disk
        cache, else built (and cached)."""
        per_plant = _MEMO.setdefault(plant, {})
        if grid in per_plant:
            return per_plant[grid]
        key = map_key(plant, grid)
        path = cache_dir() / f"qss_map_v{MAP_VERSION}_{key}.npz"
        m = None
        if path.exists():
            try:
                d = np.load(path)
                m = cls(grid, d["values"], d["valid"], {"cached": str(path.name)})
            except (OSError, KeyError, ValueError):
                m = None
        if m is None:
            m = cls.build(plant, grid)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez(tmp, values=m.values, valid=m.valid)
            os.replace(tmp, path)
        per_plant[grid] = m
        return m


_MEMO: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def map_key(plant: Any, grid: MapGrid) -> str:
    """Hash of the plant's equations (its ODE function), its CV156 mode and the grid."""
    h = hashlib.sha256()
    h.update(plant.ode.serialize().encode())
    h.update(f"{plant.cv156_mode}|{LEVEL}|{grid}".encode())
    return h.hexdigest()[:20]


def level_rate(V_bath: float, P_bath: Any, M_bath: Any, M_dot: Any) -> Any:
    """d LTB131 / dt [%/s] of a bath (volume V_bath, state P_bath [Pa], M_bath [kg]) whose
    mass changes at M_dot [kg/s] at constant pressure: -100 dX/dM M_dot, X the vapour
    fraction of the bath model (CasADi expressions or numbers)."""
    if V_bath not in _DX_DM:
        P, M = ca.SX.sym("P"), ca.SX.sym("M")
        _DX_DM[V_bath] = ca.Function(
            "dX_dM", [P, M], [ca.jacobian(vapour_fraction(V_bath, P, M), M)]
        )
    dX = _DX_DM[V_bath](P_bath, M_bath)
    if isinstance(dX, ca.DM):
        dX = float(dX)
    return -100.0 * dX * M_dot


_DX_DM: dict[float, ca.Function] = {}


def state_scales(plant: Any) -> np.ndarray:
    """The Newton unknowns' scales of every plant state: 1e4 J/kg for an enthalpy, 1 bar for
    a pressure, 10 % for the CV156 PI's integral, 1 kg for the bath mass (those of
    ``steady_state``)."""
    fixed = {"I156": 10.0, "M_bath": 1.0}
    return np.array([1e4 if n.startswith("h_") else BAR if n.startswith("P_") else fixed[n]
                     for n in plant.state_names])  # fmt: skip


class _QuasiSteady:
    """Newton on dx/dt = 0 for every state but the bath mass (pinned at ``LEVEL``), with
    the inputs and the bath heat q as parameters; compiled with its Jacobian."""

    STEP = 10.0  # W, continuation step in q (halved on failure down to 0.6 W)

    def __init__(self, plant: Any) -> None:
        names = plant.state_names
        self.plant = plant
        self.nx = len(names)
        self.iM, self.iP = names.index("M_bath"), names.index("P_bath")
        self.free = [i for i in range(self.nx) if i != self.iM]
        self.sc = state_scales(plant)[self.free]
        w = ca.SX.sym("w", self.nx - 1)
        p = ca.SX.sym("p", len(plant.input_names) + 1)
        x = [None] * self.nx
        for k, i in enumerate(self.free):
            x[i] = w[k] * self.sc[k]
        x[self.iM] = mass_from_level(plant.params.V_bath, x[self.iP], LEVEL)
        xdot = plant.ode(ca.vertcat(*x), p[:-1], p[-1])
        res = ca.vertcat(*[xdot[i] / self.sc[k] for k, i in enumerate(self.free)])
        g = compiled(ca.Function("qss_residual", [w, p], [res]), with_jacobian=True)
        # An iterate outside the property tables evaluates to NaN: the step is refused
        # below (non-finite iterate, a shorter step), so CasADi's warning is not shown.
        self.rf = ca.rootfinder("qss", "newton", g, {"abstol": 1e-9, "max_iter": 30,
                                                     "error_on_fail": True,
                                                     "show_eval_warnings": False})  # fmt: skip
        self.solves = 0

    def state(self, w: np.ndarray) -> np.ndarray | None:
        """The plant state of the scaled unknowns w (None if the bath pressure is not a
        saturation pressure: a Newton iterate gone astray)."""
        x = np.zeros(self.nx)
        x[self.free] = w * self.sc
        try:
            M = float(mass_from_level(self.plant.params.V_bath, x[self.iP], LEVEL))
        except (ZeroDivisionError, ValueError, RuntimeError):
            return None
        if not (np.isfinite(M) and M > 0):
            return None
        x[self.iM] = M
        return x

    def values(self, x: np.ndarray, u: np.ndarray, q: float) -> np.ndarray:
        out = self.plant.outputs(x, u, [q])
        if not out.margin > 0:
            return np.full(len(OUTPUTS), np.nan)
        t = out.tags
        return np.array([out.xdot[self.iM], t["TTb108"], t["TTb130"], t["M_out"]])

    def continuation(self, x_held: np.ndarray, u: np.ndarray, q_held: float, qs: np.ndarray
                     ) -> list[tuple[int, np.ndarray]]:  # fmt: skip
        """(k, state) for each grid value qs[k] reached from the held steady state (at
        q_held) by continuation in q, upwards and downwards until a step fails."""
        found = []
        for direction in (1.0, -1.0):
            targets = sorted((k for k in range(len(qs)) if (qs[k] - q_held) * direction >= 0),
                             key=lambda k: abs(qs[k] - q_held))  # fmt: skip
            w, q = x_held[self.free] / self.sc, q_held
            for k in targets:
                w_k = self._walk(w, u, q, qs[k])
                if w_k is None:
                    break
                w, q = w_k, qs[k]
                x = self.state(w)
                if x is None:
                    break
                found.append((k, x))
        return found

    def _walk(self, w: np.ndarray, u: np.ndarray, q: float, target: float) -> np.ndarray | None:
        h = self.STEP
        while abs(target - q) > 1e-9:
            dq = float(np.clip(target - q, -h, h))
            try:
                self.solves += 1
                w_new = np.asarray(self.rf(w, np.concatenate([u, [q + dq]]))).ravel()
                if not np.all(np.isfinite(w_new)):
                    raise RuntimeError("non-finite iterate")
                w, q = w_new, q + dq
            except RuntimeError:
                h /= 2
                if h < 0.6:
                    return None
        return w

    def walk_cv(self, x: np.ndarray, cv_from: float, cv_to: float, dp_bar: float, q: float
                ) -> np.ndarray | None:  # fmt: skip
        """The quasi-steady state at (cv_to, dp, q) by continuation in CV155 from the
        state x at cv_from (steps of at most 1 %, halved on failure down to 0.1 %)."""
        w, c, h = x[self.free] / self.sc, cv_from, 1.0
        while abs(cv_to - c) > 1e-9:
            dc = float(np.clip(cv_to - c, -h, h))
            try:
                self.solves += 1
                u = np.array([c + dc, 0.0, dp_bar * BAR, q])
                w_new = np.asarray(self.rf(w, u)).ravel()
                if not np.all(np.isfinite(w_new)):
                    raise RuntimeError("non-finite iterate")
                w, c = w_new, c + dc
            except RuntimeError:
                h /= 2
                if h < 0.1:
                    return None
        return self.state(w)


def _fill(
    V: np.ndarray, valid: np.ndarray, qs: np.ndarray, cvs: np.ndarray, h_fg: np.ndarray
) -> np.ndarray:
    """The unsolved points filled, row by row along q (each (CV155, DeltaP156)):

    - above a row's last solved point the cold end is pinched (the JT stream already leaves
      NEF1 at the bath temperature, past the tables' edge): every further watt boils
      liquid at the latent heat of the bath, M_dot_bath falls by dq / h_fg and M_out rises
      by as much, the temperatures stay at the last solved values;
    - below the first solved point, linear extrapolation of the two first solved points;
    - holes inside a row, linear interpolation;
    - rows with no solved point are copied from the nearest CV155 row with one."""
    out = V.copy()
    n_cv, n_dp, n_q, _ = V.shape
    rows_ok = valid.any(axis=2)
    for i in range(n_cv):
        for j in range(n_dp):
            ok = np.flatnonzero(valid[i, j])
            if not len(ok):
                continue
            for k in range(n_q):
                if valid[i, j, k]:
                    continue
                if k > ok[-1]:
                    a = ok[-1]
                    dM = (qs[k] - qs[a]) / h_fg[i, j, a]
                    out[i, j, k] = V[i, j, a] + np.array([-dM, 0.0, 0.0, dM])
                elif k < ok[0]:
                    if len(ok) < 2:
                        out[i, j, k] = V[i, j, ok[0]]
                        continue
                    a, b = ok[0], ok[1]
                    s = (qs[k] - qs[a]) / (qs[b] - qs[a])
                    out[i, j, k] = V[i, j, a] + s * (V[i, j, b] - V[i, j, a])
                    out[i, j, k, 1:3] = V[i, j, a, 1:3]
                else:
                    a, b = ok[ok < k][-1], ok[ok > k][0]
                    s = (qs[k] - qs[a]) / (qs[b] - qs[a])
                    out[i, j, k] = V[i, j, a] + s * (V[i, j, b] - V[i, j, a])
    for j in range(n_dp):
        good = np.flatnonzero(rows_ok[:, j])
        if not len(good):
            raise RuntimeError(f"quasi-steady map: no CV155 row solved at DeltaP156 index {j}")
        for i in range(n_cv):
            if not rows_ok[i, j]:
                out[i, j] = out[good[np.argmin(np.abs(cvs[good] - cvs[i]))], j]
    return out


_SLOW: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def slow_time_constant(plant: Any) -> float:
    """The slowest stable time constant [s] of the plant linearised at the reference
    operating point (CV155 55 %, DeltaP156 0.7212 bar, level held at 60.5 %, the heat it
    holds): 1 / |Re lambda| of the eigenvalue of dx/dt's Jacobian nearest zero once the
    bath's integrator (lambda = 0) is set aside; NEF34's mode, about 6 minutes."""
    if plant not in _SLOW:
        from cryo_gym.signals import REFERENCE_DP156

        ss = solve_steady_state(plant, {"CV155": 55.0, "NCR22_a": 0.0,
                                        "DeltaP156": REFERENCE_DP156}, level=LEVEL)  # fmt: skip
        x = ca.SX.sym("x", len(plant.state_names))
        A = ca.Function("A", [x], [ca.jacobian(plant.ode(x, ss.u, ss.d), x)])
        lam = np.linalg.eigvals(np.array(A(ss.x)))
        stable = lam.real[lam.real < -1e-7]
        _SLOW[plant] = float(1.0 / np.min(np.abs(stable)))
    return _SLOW[plant]


class MapAnchor:
    """The map corrected where the plant is: at each update, the quasi-steady state at the
    inputs applied now (Newton from the last one found, else from the plant's state),
    against the map there. ``bias(u, q, x)`` returns the four outputs' differences true -
    map at (CV155, DeltaP156, q) (zeros when no quasi-steady state is found there, e.g.
    where the cold end pinches); the tail adds them to every map value, so the map is exact
    at the operating point and keeps its slopes around it (an interpolation error of the
    spline no longer moves a plant at rest)."""

    def __init__(self, plant: Any, qmap: QuasiSteadyMap) -> None:
        self.plant, self.map = plant, qmap
        self.solver = _QuasiSteady(plant)
        self.w: np.ndarray | None = None

    def reset(self) -> None:
        self.w = None

    def bias(self, u: np.ndarray, q: float, x: np.ndarray) -> np.ndarray:
        """True - map at the applied inputs u (plant units: CV155 %, NCR22_a W, DeltaP156
        Pa; the heater only through q) and the bath heat q [W]; x the plant's state (the
        Newton start of the first update)."""
        s = self.solver
        uq = np.array([u[0], 0.0, u[2]])
        starts = [w for w in (self.w, x[s.free] / s.sc) if w is not None]
        for w0 in starts:
            try:
                w = np.asarray(s.rf(w0, np.concatenate([uq, [q]]))).ravel()
            except RuntimeError:
                continue
            xx = s.state(w) if np.all(np.isfinite(w)) else None
            if xx is None:
                continue
            true = s.values(xx, uq, q)
            if not np.all(np.isfinite(true)):
                continue
            self.w = w
            m = self.map(float(u[0]), float(u[2]) / BAR, float(q))
            return true - np.array([m[k] for k in OUTPUTS])
        return np.zeros(len(OUTPUTS))
