"""Truncated fast gradient with Barzilai-Borwein steps and restarts (paper, Algorithm 1).

    z^{i+1} = u^i - gamma^i grad J(u^i)
    u^{i+1} = Pr(z^{i+1} + c (z^{i+1} - z^i))     (momentum, c in (0, 1))
    u^{i+1} = Pr(z^{i+1})                          every n_rstr-th iteration (restart)
    gamma^{i+1} = |(u^{i+1} - u^i) . (g^{i+1} - g^i)| / ||g^{i+1} - g^i||^2   (BB)

for i = 1..N_max, Pr the projection on the box [lo, hi]. Departures from the paper's
listing, and why: the iteration starts from a warm start (not from 0); the first step is
gamma^0 = step0 / ||grad J(u^0)||_inf, so that the first move is at most ``step0`` in the
scaled variables whatever the cost's magnitude; a BB step that is not finite and positive
keeps the previous one; an iterate whose cost or gradient is not finite (the prediction
left the property tables) is rejected: the step is halved and the momentum restarted from
the last finite iterate (counted in ``rejected``); the best iterate seen is returned (the
iterates are feasible by projection, the cost is not monotone).

Additions (both off by default here, so ``fast_gradient`` alone is the paper's
truncated setting): a stopping rule on the projected gradient (``pg_tol``, ``pg_abs``), and
``CompiledFastGradient``, the same iteration compiled to C with the cost and gradient (one C
call per solve), which also takes a diagonal scaling of the decisions (``scale``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from cryo_gym.controllers.nmpc.compile import FLAGS
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.codegen import compiled


@dataclass
class FastGradientResult:
    """u: best feasible iterate; J: its cost; iterations done; status "ok", "max_iter"
    (ran all N_max: the truncated algorithm's normal end) or "nan" (a non-finite cost or
    gradient stopped it; u is then the best finite iterate)."""

    u: np.ndarray
    J: float
    iterations: int
    status: str
    rejected: int = 0


def project(u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Euclidean projection on the box [lo, hi]."""
    return np.minimum(np.maximum(u, lo), hi)


def bb_step(s: np.ndarray, y: np.ndarray, previous: float) -> float:
    """Barzilai-Borwein step |s.y| / (y.y); ``previous`` when it is not finite and > 0."""
    yy = float(y @ y)
    if yy <= 0.0 or not np.isfinite(yy):
        return previous
    g = abs(float(s @ y)) / yy
    return g if np.isfinite(g) and g > 0.0 else previous


def projected_gradient(u: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The projected gradient of a box problem: g_j where lo_j < u_j < hi_j, min(g_j, 0) at
    the lower bound, max(g_j, 0) at the upper one (the part of -g that the box lets one
    follow); zero exactly at a stationary point (KKT)."""
    return np.where(u <= lo, np.minimum(g, 0.0), np.where(u >= hi, np.maximum(g, 0.0), g))


def _check_options(N_max: int, n_rstr: int, c: float) -> None:
    """The options Algorithm 1 needs: momentum c in (0, 1), N_max and n_rstr >= 1."""
    if not 0.0 < c < 1.0:
        raise ValueError(f"momentum c must be in (0, 1), got {c}")
    if N_max < 1 or n_rstr < 1:
        raise ValueError("N_max and n_rstr must be >= 1")


def fast_gradient(
    cost_grad: Callable[[np.ndarray], tuple[float, np.ndarray]],
    u0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    N_max: int = 50,
    n_rstr: int = 5,
    c: float = 0.5,
    step0: float = 0.1,
    tol: float = 0.0,
    pg_tol: float = 0.0,
    pg_abs: float = 0.0,
) -> FastGradientResult:
    """Minimise ``cost_grad`` (u -> (J, grad J)) over [lo, hi] from ``u0``.

    ``tol`` > 0 stops early when the projected-gradient step moves u by less than tol
    (inf-norm); ``pg_tol`` > 0 stops after an accepted iterate u with
    ||pg(u)||_inf <= pg_tol ||pg(u^0)||_inf (``projected_gradient``), ``pg_abs`` > 0 after one
    with ||pg(u)||_inf <= pg_abs (for warm starts already near the optimum, whose pg_0 is
    small). The paper's truncated setting is tol = pg_tol = pg_abs = 0 (always N_max
    iterations).
    """
    _check_options(N_max, n_rstr, c)
    u = project(np.asarray(u0, dtype=float), lo, hi)
    J, g = cost_grad(u)
    if not (np.isfinite(J) and np.all(np.isfinite(g))):
        return FastGradientResult(u, float("nan"), 0, "nan")
    best_u, best_J = u.copy(), float(J)
    pg0 = float(np.max(np.abs(projected_gradient(u, g, lo, hi)), initial=0.0))
    gnorm = float(np.max(np.abs(g)))
    gamma = step0 / gnorm if gnorm > 0 else 1.0
    z_prev = u.copy()
    status = "max_iter"
    i, rejected = 0, 0
    for i in range(1, N_max + 1):
        z = u - gamma * g
        u_new = project(z, lo, hi) if i % n_rstr == 0 else project(z + c * (z - z_prev), lo, hi)
        z_prev = z
        J_new, g_new = cost_grad(u_new)
        if not (np.isfinite(J_new) and np.all(np.isfinite(g_new))):
            rejected += 1
            gamma *= 0.5
            z_prev = u.copy()
            continue
        if J_new < best_J:
            best_u, best_J = u_new.copy(), float(J_new)
        gamma = bb_step(u_new - u, g_new - g, gamma)
        moved = float(np.max(np.abs(u_new - u)))
        u, g = u_new, g_new
        pg = np.max(np.abs(projected_gradient(u, g, lo, hi)), initial=0.0)
        if (
            (tol > 0 and moved < tol)
            or (pg_tol > 0 and pg <= pg_tol * pg0)
            or (pg_abs > 0 and pg <= pg_abs)
        ):
            status = "ok"
            break
    if rejected == N_max:
        status = "nan"
    return FastGradientResult(best_u, best_J, i, status, rejected)


# -- the same iteration as one compiled function ------------------------------------------
#
# State vector of the compiled iteration (n decisions):
#   [u (n), z_prev (n), g (n), best_u (n), J, best_J, gamma, rejected, iterations, stop,
#    ||pg(u^0)||_inf]
# ``stop`` is 1 once a stopping rule fired (the remaining iterations are skipped by a
# short-circuit switch, so they cost a copy of the state, not a gradient).
_TAIL = 7


class CompiledFastGradient:
    """Algorithm 1, the iteration of ``fast_gradient`` (same steps, same rejections, same
    best-iterate rule), built as CasADi functions around ``cost_grad`` (z, p) -> (J, dJ/dz)
    and compiled to C with it: one call does ``chunk`` iterations, so a solve is one or a
    few C calls instead of N_max Python round trips.

    Box [lo, hi] fixed at build time; ``solve(u0, p, N_max, n_rstr, c, step0, tol, pg_tol,
    scale, pg_abs)``. ``scale`` (n,) > 0, default ones, is a diagonal change of variables: the
    iteration runs on w = u / scale over the box [lo, hi] / scale (the paper's algorithm in
    the variables w; with scale_j ~ 1 / sqrt(d2J/du_j2), a Jacobi preconditioning, one BB
    step fits decisions of very different curvature).
    ``pg_tol`` > 0 adds the projected-gradient stopping rule: stop after an accepted
    iterate u with ||pg(u)||_inf <= pg_tol ||pg(u^0)||_inf (``projected_gradient``; relative
    to the warm start's, as the cost's scale spans orders of magnitude between instances);
    ``pg_abs`` > 0 also stops at ||pg(u)||_inf <= pg_abs (in the variables w); ``tol`` is
    ``fast_gradient``'s step rule. All 0: the paper's truncated setting (always N_max
    iterations).
    """

    def __init__(
        self,
        cost_grad: ca.Function,
        lo: np.ndarray,
        hi: np.ndarray,
        chunk: int = 50,
        jit: bool | None = None,
    ) -> None:
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        n = cost_grad.nnz_in(0)
        lo, hi = np.asarray(lo, float).ravel(), np.asarray(hi, float).ravel()
        if lo.shape != (n,) or hi.shape != (n,) or np.any(lo > hi):
            raise ValueError(f"lo, hi must be ({n},) with lo <= hi")
        self.n, self.n_p, self.chunk = n, cost_grad.nnz_in(1), chunk
        self.lo, self.hi = lo, hi
        init, step = _iteration_functions(cost_grad, lo, hi)
        tag = cost_grad.name()
        col = ca.MX.sym("col", 2, chunk)  # per iteration: index i (1-based), restart flag
        s, p, st = ca.MX.sym("s", 4 * n + _TAIL), ca.MX.sym("p", self.n_p), ca.MX.sym("set", 5)
        sc, u0, step0 = ca.MX.sym("scale", n), ca.MX.sym("u0", n), ca.MX.sym("step0")
        acc = step.mapaccum(f"{tag}_fg_acc", chunk, [0], [0])
        rep = lambda v: ca.repmat(v, 1, chunk)  # noqa: E731
        # the first chunk starts from init (one library: the cost and gradient compiled
        # once); further chunks (N_max > chunk) continue from a state, built when needed
        X = acc(init(u0, p, step0, sc), rep(p), col, rep(st), rep(sc))
        self.first_function = compiled(
            ca.Function(f"{tag}_fg{chunk}", [u0, p, step0, sc, col, st], [X[:, -1]]), jit,
            flags=FLAGS,
        )  # fmt: skip
        X = acc(s, rep(p), col, rep(st), rep(sc))
        self._next = ca.Function(f"{tag}_fg{chunk}_next", [s, p, col, st, sc], [X[:, -1]])
        self._jit = jit
        self._first = Buffered(self.first_function)
        self._chunk: Buffered | None = None
        self._cols: dict[tuple[int, int], np.ndarray] = {}

    def prepare(self, N_max: int) -> None:
        """Build (and compile) the continuation chunk now if ``N_max`` needs one, so that
        no solve compiles it (and no timed update pays for it)."""
        if N_max > self.chunk and self._chunk is None:
            self._chunk = Buffered(compiled(self._next, self._jit, flags=FLAGS))

    @property
    def parameter_buffer(self) -> np.ndarray:
        """The compiled function's parameter input array: ``solve(u0, p)`` with ``p`` this
        very array copies nothing (``problem.SolveBuffers`` writes the parameters here)."""
        return self._first.args[1]

    def _columns(self, i0: int, n_rstr: int) -> np.ndarray:
        """Per-iteration columns (index i, restart flag) of the chunk from iteration i0."""
        key = (i0, n_rstr)
        if key not in self._cols:
            idx = np.arange(i0 + 1, i0 + self.chunk + 1)
            col = np.zeros((self.chunk, 2))
            col[:, 0], col[:, 1] = idx, idx % n_rstr == 0
            self._cols[key] = col.ravel()
        return self._cols[key]

    def solve(
        self,
        u0: np.ndarray,
        p: np.ndarray,
        N_max: int = 50,
        n_rstr: int = 5,
        c: float = 0.5,
        step0: float = 0.1,
        tol: float = 0.0,
        pg_tol: float = 0.0,
        scale: np.ndarray | None = None,
        pg_abs: float = 0.0,
    ) -> FastGradientResult:
        """Minimise J(., p) over the box from ``u0``; see ``fast_gradient``."""
        _check_options(N_max, n_rstr, c)
        n = self.n
        sc = np.ones(n) if scale is None else np.asarray(scale, float).ravel()
        if sc.shape != (n,) or not np.all(sc > 0):
            raise ValueError(f"scale must be ({n},) and > 0")
        st = np.array([N_max, c, tol, pg_tol, pg_abs], dtype=float)
        for i0 in range(0, N_max, self.chunk):
            col = self._columns(i0, n_rstr)
            if i0 == 0:
                s = self._first(u0, p, step0, sc, col, st)[0]
                if not np.isfinite(s[4 * n]):  # J at the warm start not finite
                    return FastGradientResult(sc * s[:n], float("nan"), 0, "nan")
            else:
                self.prepare(N_max)
                s = self._chunk(s, p, col, st, sc)[0]
            if s[-2] > 0:
                break
        rejected, iterations = int(s[4 * n + 3]), int(s[4 * n + 4])
        status = "ok" if s[-2] > 0 else "max_iter"
        if rejected == iterations:
            status = "nan"
        return FastGradientResult(
            sc * s[3 * n : 4 * n], float(s[4 * n + 1]), iterations, status, rejected
        )


def _iteration_functions(
    cost_grad: ca.Function, lo: np.ndarray, hi: np.ndarray
) -> tuple[ca.Function, ca.Function]:
    """(init, step) of the compiled iteration, see ``CompiledFastGradient``.

    init: (u0, p, step0, scale) -> state; step: (state, p, (i, restart), (N_max, c, tol,
    pg_tol, pg_abs), scale) -> state, a short-circuit switch between one iteration and the identity
    (iteration limit reached or a stopping rule fired). The state holds w = u / scale and
    the gradient in w."""
    n, n_p = cost_grad.nnz_in(0), cost_grad.nnz_in(1)
    sc = ca.MX.sym("scale", n)
    LO, HI = ca.DM(lo) / sc, ca.DM(hi) / sc
    pr = lambda v: ca.fmin(ca.fmax(v, LO), HI)  # noqa: E731

    def pgn(v: ca.MX, g: ca.MX) -> ca.MX:  # ||projected_gradient(v, g)||_inf
        at_hi = ca.if_else(v >= HI, ca.fmax(g, 0), g)
        return ca.mmax(ca.fabs(ca.if_else(v <= LO, ca.fmin(g, 0), at_hi)))

    def cgw(w: ca.MX, p: ca.MX) -> tuple[ca.MX, ca.MX]:  # J and its gradient in w
        J, g = cost_grad(sc * w, p)
        return J, sc * g

    finite = lambda J, g: ca.fabs(J) + ca.sum1(ca.fabs(g)) < ca.inf  # noqa: E731  (NaN: 0)
    tag = cost_grad.name()

    u0, p, step0 = ca.MX.sym("u0", n), ca.MX.sym("p", n_p), ca.MX.sym("step0")
    u = pr(u0 / sc)
    J, g = cgw(u, p)
    gnorm = ca.mmax(ca.fabs(g))
    gamma = ca.if_else(gnorm > 0, step0 / gnorm, 1.0)
    ok = finite(J, g)
    # not finite at the warm start: J is NaN in the state and ``stop`` set (nothing runs)
    s0 = ca.vertcat(u, u, g, u, ca.if_else(ok, J, np.nan), J, gamma, 0, 0, 1 - ok, pgn(u, g))
    init = ca.Function(f"{tag}_fg_init", [u0, p, step0, sc], [s0])

    s, col, st = ca.MX.sym("s", 4 * n + _TAIL), ca.MX.sym("col", 2), ca.MX.sym("set", 5)
    u, zp, g, bu = (s[k * n : (k + 1) * n] for k in range(4))
    bJ, gamma, rej, it = (s[4 * n + k] for k in (1, 2, 3, 4))
    restart, N_lim, c, tol, pg_tol, pg_abs = col[1], st[0], st[1], st[2], st[3], st[4]
    z = u - gamma * g
    u_new = ca.if_else(restart, pr(z), pr(z + c * (z - zp)))
    J_new, g_new = cgw(u_new, p)
    ok = finite(J_new, g_new)
    better = ok * (J_new < bJ)
    dS, dY = u_new - u, g_new - g
    yy = ca.dot(dY, dY)
    bb = ca.fabs(ca.dot(dS, dY)) / ca.if_else(yy > 0, yy, 1.0)
    bb_ok = (yy > 0) * (yy < ca.inf) * (bb > 0) * (bb < ca.inf)
    moved = ca.mmax(ca.fabs(dS))
    pg = pgn(u_new, g_new)
    rules = (tol > 0) * (moved < tol) + (pg_tol > 0) * (pg <= pg_tol * s[-1])
    stop = ok * (rules + (pg_abs > 0) * (pg <= pg_abs) > 0)
    s_new = ca.vertcat(
        ca.if_else(ok, u_new, u),
        ca.if_else(ok, z, u),
        ca.if_else(ok, g_new, g),
        ca.if_else(better, u_new, bu),
        ca.if_else(ok, J_new, s[4 * n]),
        ca.if_else(better, J_new, bJ),
        ca.if_else(ok, ca.if_else(bb_ok, bb, gamma), 0.5 * gamma),
        rej + 1 - ok,
        it + 1,
        stop,
        s[-1],
    )
    args = [s, p, col, st, sc]
    one = ca.Function(f"{tag}_fg_it", args, [s_new])
    same = ca.Function(f"{tag}_fg_skip", args, [s])
    sw = ca.Function.conditional(f"{tag}_fg_sw", [one], same)
    active = (s[-2] == 0) * (col[0] <= N_lim)
    step = ca.Function(f"{tag}_fg_step", args, [sw(1 - active, *args)])
    return init, step
