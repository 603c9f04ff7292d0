"""The paper's stage costs J_s and the closed-loop index J_c_cl (paper, section 5).

    J_1 = 1e3 (LTB131 - r_LTB131)^2 + 1e3 (TTb108 - r_TTb108)^2   (LTB131 in %, T in K)
    J_2 = 0
    J_3 = 1e10 max(M_out - 0.07, 0)^2                               (M_out in kg/s)
    J_4 = 1e3 (TTb130 - r_TTb130)^2
    (R = 0: inputs are not penalised)

    J_c_cl = (1 / N_sim) sum_{i=1}^{N_sim} sum_s J_s(i)

Every user of a stage cost takes it from here: the env's cost grid (``J_S1``, ``J_S3``,
``J_S4``, ``stage_costs``), the local NMPCs' costs (``tracking_cost`` with
``TRACKING_WEIGHTS``, on CasADi expressions) and the coordinator's terms over a horizon
(``horizon_cost``).

cryo-gym evaluates J_c_cl on a fixed grid of simulated time (every ``COST_GRID_DT`` = 1 s
from t = 1 s to the end of the episode) whatever the control period, so that controllers
with different periods are compared at the same instants. Functions take floats or CasADi
expressions.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

Q1 = (1e3, 1e3)  # on (LTB131 %, TTb108 K)
Q3 = 1e10  # on max(M_out - M_OUT_MAX, 0) in kg/s
Q4 = 1e3  # on TTb130 K
M_OUT_MAX = 0.07  # kg/s
COST_GRID_DT = 1.0  # s
SUBSYSTEMS = ("S1", "S2", "S3", "S4")


def _sq(x: Any) -> Any:
    """x squared: x * x for numbers and numpy arrays (so that floats and arrays give the
    same bits: Python's x ** 2 calls pow, which can differ from x * x in the last bit),
    x ** 2 for CasADi expressions."""
    if isinstance(x, (ca.SX, ca.MX, ca.DM)):
        return x**2
    return x * x


def J_S1(LTB131: Any, TTb108: Any, r_LTB131: Any, r_TTb108: Any) -> Any:
    """Stage cost of S1 [-]: level in %, temperature in K."""
    return Q1[0] * _sq(LTB131 - r_LTB131) + Q1[1] * _sq(TTb108 - r_TTb108)


def J_S3(M_out: Any) -> Any:
    """Stage cost of S3 [-]: the M_out constraint violation, M_out in kg/s (numpy arrays
    element-wise)."""
    if isinstance(M_out, np.ndarray):
        return Q3 * _sq(np.maximum(M_out - M_OUT_MAX, 0.0))
    return Q3 * _sq(ca.fmax(M_out - M_OUT_MAX, 0.0))


def J_S4(TTb130: Any, r_TTb130: Any) -> Any:
    """Stage cost of S4 [-]: turbine outlet temperature in K."""
    return Q4 * _sq(TTb130 - r_TTb130)


TRACKING_WEIGHTS: dict[str, tuple[float, ...]] = {"S1": Q1, "S4": (Q4,)}
"""Weights Q of each controlled subsystem's regulated outputs (S1: LTB131 %, TTb108 K; S4:
TTb130 K), in its ``output_names`` order."""


def tracking_cost(E: Any, Q: Any) -> Any:
    """sum_i,j Q_i E_ij^2 of tracking errors E: a CasADi matrix (n_y, N), one column per
    move, or a numpy array (N, n_y), one row per move; Q (n_y,) (``TRACKING_WEIGHTS``)."""
    if isinstance(E, (ca.SX, ca.MX, ca.DM)):
        return ca.sum2(ca.sum1(ca.repmat(ca.DM(Q), 1, E.size2()) * E**2))
    return np.sum(np.asarray(Q) * E**2)


def horizon_cost(name: str, y: np.ndarray, r: np.ndarray | None) -> float:
    """J_s of subsystem ``name`` summed over the horizon rows of y (N, n_y) against the
    set-points r (n_y,) (paper eq. for J_1, J_3, J_4, R = 0); S2 has no cost."""
    y = np.atleast_2d(y)
    if name == "S1":
        return float(np.sum(J_S1(y[:, 0], y[:, 1], r[0], r[1])))
    if name == "S4":
        return float(np.sum(J_S4(y[:, 0], r[0])))
    if name == "S3":
        return float(np.sum(J_S3(y[:, 0])))
    return 0.0


def stage_costs(y: Mapping[str, float], r: Mapping[str, float]) -> dict[str, float]:
    """J_s for S1..S4 from the outputs ``y`` (LTB131, TTb108, M_out, TTb130) and the desired
    set-points ``r`` (LTB131, TTb108, TTb130)."""
    return {
        "S1": float(J_S1(y["LTB131"], y["TTb108"], r["LTB131"], r["TTb108"])),
        "S2": 0.0,
        "S3": float(J_S3(y["M_out"])),
        "S4": float(J_S4(y["TTb130"], r["TTb130"])),
    }


def J_c_cl(grid_costs: np.ndarray) -> dict[str, float]:
    """J_c_cl from the (N_sim, 4) array of J_s on the cost grid: per subsystem and total."""
    grid_costs = np.asarray(grid_costs, dtype=float).reshape(-1, len(SUBSYSTEMS))
    if grid_costs.shape[0] == 0:
        raise ValueError("J_c_cl needs at least one cost-grid instant")
    per = grid_costs.mean(axis=0)
    out = dict(zip(SUBSYSTEMS, per.tolist()))
    out["total"] = float(per.sum())
    return out
