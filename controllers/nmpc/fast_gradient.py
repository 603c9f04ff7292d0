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
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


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
) -> FastGradientResult:
    """Minimise ``cost_grad`` (u -> (J, grad J)) over [lo, hi] from ``u0``.

    ``tol`` > 0 stops early when the projected-gradient step moves u by less than tol
    (inf-norm); the paper's truncated setting is tol = 0 (always N_max iterations).
    """
    if not 0.0 < c < 1.0:
        raise ValueError(f"momentum c must be in (0, 1), got {c}")
    if N_max < 1 or n_rstr < 1:
        raise ValueError("N_max and n_rstr must be >= 1")
    u = project(np.asarray(u0, dtype=float), lo, hi)
    J, g = cost_grad(u)
    if not (np.isfinite(J) and np.all(np.isfinite(g))):
        return FastGradientResult(u, float("nan"), 0, "nan")
    best_u, best_J = u.copy(), float(J)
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
        if tol > 0 and moved < tol:
            status = "ok"
            break
    if rejected == N_max:
        status = "nan"
    return FastGradientResult(best_u, best_J, i, status, rejected)
