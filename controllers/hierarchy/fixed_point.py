"""Fixed-point iteration v = G(v) with a stabilising filter and optional Anderson mixing.

The coordinator's map G sends a presumed incoming profile v^(sigma) to the agents and routes
their outgoing profiles back: G(v) = G_in g_out(r, v). Iteration, on vectors scaled so that
one unit is 1 K, 1 bar or 10 g/s (``Routing.scale``):

- filter (relaxation factor alpha in (0, 1]): v^(sigma+1) = v + alpha (G(v) - v);
- Anderson (type II, memory m, mixing alpha): with the residuals f = G(v) - v of the last m
  iterates, gamma = argmin || f_sigma - dF gamma ||_2 (least squares) and
  v^(sigma+1) = v + alpha f - (dV + alpha dF) gamma;

stop when the paper's eps = max |v^(sigma+1) - v^(sigma)| (scaled) is at most ``tol``, or
after ``n_max`` evaluations of G. A non-finite G(v) stops the iteration (status "nan") and
keeps the last finite iterate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cryo_gym.validation import is_real


@dataclass(frozen=True)
class FixedPointSettings:
    """n_max: evaluations of G at most (>= 1); tol: on eps (> 0, scaled units); relaxation:
    alpha in (0, 1]; anderson: Anderson mixing on or off; memory: Anderson's m (>= 1)."""

    n_max: int = 4
    tol: float = 0.05
    relaxation: float = 1.0
    anderson: bool = False
    memory: int = 3

    def __post_init__(self) -> None:
        if not (isinstance(self.n_max, int) and self.n_max >= 1):
            raise ValueError(f"fp_max (fixed-point iterations) must be an integer >= 1, got "
                             f"{self.n_max!r}")  # fmt: skip
        if not (is_real(self.tol) and np.isfinite(self.tol) and self.tol > 0):
            raise ValueError(f"fp_tol (fixed-point tolerance) must be a number > 0, got "
                             f"{self.tol!r}")  # fmt: skip
        if not (is_real(self.relaxation) and 0.0 < self.relaxation <= 1.0):
            raise ValueError(f"relaxation must be a number in (0, 1], got {self.relaxation!r}")
        if not (isinstance(self.memory, int) and self.memory >= 1):
            raise ValueError(f"anderson_memory must be an integer >= 1, got {self.memory!r}")


@dataclass
class FixedPointResult:
    """v: last iterate whose G(v) was evaluated (the answers behind it are the caller's);
    g: G(v); iterations: evaluations of G; eps: the last max |v^(sigma+1) - v^(sigma)|;
    converged: eps <= tol; status "converged", "max_iter" or "nan"; eps_history."""

    v: np.ndarray
    g: np.ndarray
    iterations: int
    eps: float
    converged: bool
    status: str
    eps_history: list[float] = field(default_factory=list)


def fixed_point(
    G: Callable[[np.ndarray], np.ndarray], v0: np.ndarray, settings: FixedPointSettings
) -> FixedPointResult:
    """Iterate v = G(v) from v0 (any shape; scaled units) with ``settings``."""
    shape = np.shape(v0)
    v = np.asarray(v0, dtype=float).ravel().copy()
    a = settings.relaxation
    dV: list[np.ndarray] = []
    dF: list[np.ndarray] = []
    v_prev = f_prev = None
    hist: list[float] = []
    g = v.copy()
    status = "max_iter"
    eps = float("inf")
    for it in range(1, settings.n_max + 1):
        g_new = np.asarray(G(v.reshape(shape)), dtype=float).ravel()
        if not np.all(np.isfinite(g_new)):
            status = "nan"
            it -= 1
            break
        g = g_new
        f = g - v
        if settings.anderson and f_prev is not None:
            dV.append(v - v_prev)
            dF.append(f - f_prev)
            del dV[: -settings.memory], dF[: -settings.memory]
        v_prev, f_prev = v.copy(), f.copy()
        if dF:
            Fm, Vm = np.column_stack(dF), np.column_stack(dV)
            gamma = np.linalg.lstsq(Fm, f, rcond=None)[0]
            v_next = v + a * f - (Vm + a * Fm) @ gamma
        else:
            v_next = v + a * f
        eps = float(np.max(np.abs(v_next - v))) if v.size else 0.0
        hist.append(eps)
        if eps <= settings.tol:
            status = "converged"
            break
        if it < settings.n_max:
            v = v_next
    return FixedPointResult(
        v=v.reshape(shape), g=g.reshape(shape), iterations=it, eps=eps,
        converged=status == "converged", status=status, eps_history=hist,
    )  # fmt: skip
