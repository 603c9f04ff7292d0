"""Algorithm 1 on small problems with known optima, in Python and compiled."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cryo_gym.controllers.nmpc.fast_gradient import (
    CompiledFastGradient,
    bb_step,
    fast_gradient,
    project,
    projected_gradient,
)


def quadratic(A: np.ndarray, b: np.ndarray):
    def f(u: np.ndarray) -> tuple[float, np.ndarray]:
        return float(0.5 * u @ A @ u - b @ u), A @ u - b

    return f


def test_projection_on_the_box() -> None:
    lo, hi = np.zeros(3), np.ones(3)
    np.testing.assert_array_equal(project(np.array([-1.0, 0.5, 2.0]), lo, hi), [0.0, 0.5, 1.0])


def test_bb_step_is_the_inverse_curvature_on_a_scalar_quadratic() -> None:
    # J = 2 u^2: g = 4 u, s = 1, y = 4 -> |s y| / y^2 = 1/4 = 1/curvature
    assert bb_step(np.array([1.0]), np.array([4.0]), 0.7) == pytest.approx(0.25)
    assert bb_step(np.array([1.0]), np.array([0.0]), 0.7) == 0.7  # no curvature: keep


def test_unconstrained_convex_quadratic_reaches_the_optimum() -> None:
    rng = np.random.default_rng(0)
    M = rng.standard_normal((6, 6))
    A = M @ M.T + 6 * np.eye(6)
    b = rng.standard_normal(6)
    res = fast_gradient(quadratic(A, b), np.zeros(6), -1e3 * np.ones(6), 1e3 * np.ones(6),
                        N_max=200)  # fmt: skip
    np.testing.assert_allclose(res.u, np.linalg.solve(A, b), atol=1e-6)


def test_box_constrained_optimum_is_the_projection_for_a_separable_quadratic() -> None:
    A = np.diag([1.0, 10.0, 100.0])
    b = A @ np.array([2.0, -0.5, 0.3])  # unconstrained optimum (2, -0.5, 0.3)
    res = fast_gradient(quadratic(A, b), np.full(3, 0.5), np.zeros(3), np.ones(3), N_max=100)
    np.testing.assert_allclose(res.u, [1.0, 0.0, 0.3], atol=1e-6)


def test_momentum_is_applied_except_at_restarts() -> None:
    A = np.diag(np.logspace(0, 3, 8))
    b = A @ np.linspace(0.1, 0.9, 8)
    lo, hi, f = np.zeros(8), np.ones(8), quadratic(A, b)
    run = lambda c, n: fast_gradient(f, np.zeros(8), lo, hi, N_max=12, n_rstr=n, c=c).u  # noqa: E731
    assert not np.allclose(run(0.9, 5), run(0.1, 5))  # momentum changes the iterates ...
    np.testing.assert_array_equal(run(0.9, 1), run(0.1, 1))  # ... unless every step restarts
    # and with the paper's settings it gets close to the optimum in 50 iterations
    res = fast_gradient(f, np.zeros(8), lo, hi, N_max=50, n_rstr=5, c=0.5)
    J_opt = f(np.linspace(0.1, 0.9, 8))[0]
    assert res.J - J_opt < 1e-3 * abs(J_opt)


def test_truncation_runs_exactly_N_max_iterations_and_returns_the_best() -> None:
    calls = []

    def f(u: np.ndarray) -> tuple[float, np.ndarray]:
        calls.append(1)
        return float((u[0] - 0.3) ** 2), np.array([2 * (u[0] - 0.3)])

    res = fast_gradient(f, np.array([0.9]), np.zeros(1), np.ones(1), N_max=7)
    assert res.iterations == 7 and len(calls) == 8 and res.status == "max_iter"
    # 0.36 at the start; the BB step finds the 1-D optimum within the 7 iterations
    assert res.u[0] == pytest.approx(0.3, abs=1e-9) and res.J < 1e-12


def test_nan_is_reported_and_a_feasible_point_returned() -> None:
    def f(u: np.ndarray) -> tuple[float, np.ndarray]:
        return (float("nan"), u) if u[0] < 0.5 else (float(u[0]), np.ones(1))

    res = fast_gradient(f, np.array([0.9]), np.zeros(1), np.ones(1), N_max=10)
    # non-finite iterates are rejected with a halved step: it ends at the finite edge
    assert res.rejected > 0 and 0.5 <= res.u[0] <= 0.9 and np.isfinite(res.J)
    assert res.J == pytest.approx(res.u[0])

    def always_nan(u: np.ndarray) -> tuple[float, np.ndarray]:
        return (0.0, np.ones(1)) if u[0] == 0.9 else (float("nan"), u)

    res = fast_gradient(always_nan, np.array([0.9]), np.zeros(1), np.ones(1), N_max=5)
    assert res.status == "nan" and res.u[0] == 0.9
    with pytest.raises(ValueError, match="momentum"):
        fast_gradient(f, np.array([0.9]), np.zeros(1), np.ones(1), c=1.5)


# -- the compiled iteration ----------------------------------------------------------------
def _casadi_quadratic(A: np.ndarray, b: np.ndarray) -> ca.Function:
    z, p = ca.SX.sym("z", len(b)), ca.SX.sym("p", 1)
    J = 0.5 * ca.bilin(ca.DM(A), z, z) - p * ca.dot(ca.DM(b), z)
    return ca.Function("quad_test", [z, p], [J, ca.gradient(J, z)])


def test_compiled_iteration_makes_the_same_iterates_as_the_python_loop() -> None:
    A = np.diag(np.logspace(0, 3, 8))
    b = A @ np.linspace(0.1, 1.4, 8)  # optimum partly outside the box: active bounds
    lo, hi = np.zeros(8), np.ones(8)
    C = CompiledFastGradient(_casadi_quadratic(A, b), lo, hi, chunk=20)
    for N_max, n_rstr, c in ((7, 5, 0.5), (50, 5, 0.5), (45, 3, 0.8)):
        ref = fast_gradient(quadratic(A, b), np.full(8, 0.3), lo, hi, N_max, n_rstr, c)
        res = C.solve(np.full(8, 0.3), np.ones(1), N_max, n_rstr, c)
        assert res.iterations == ref.iterations == N_max and res.status == ref.status
        np.testing.assert_allclose(res.u, ref.u, rtol=0, atol=1e-12)
        assert res.J == pytest.approx(ref.J, rel=1e-12)


def test_stopping_rule_on_the_projected_gradient() -> None:
    A = np.diag([1.0, 10.0, 100.0])
    b = A @ np.array([2.0, -0.5, 0.3])  # box optimum (1, 0, 0.3): two bounds active
    lo, hi = np.zeros(3), np.ones(3)
    g_opt = A @ np.array([1.0, 0.0, 0.3]) - b
    # at the box optimum the projected gradient is zero although the gradient is not
    assert np.all(projected_gradient(np.array([1.0, 0.0, 0.3]), g_opt, lo, hi) == 0.0)
    assert np.max(np.abs(g_opt)) > 1.0
    C = CompiledFastGradient(_casadi_quadratic(A, b), lo, hi)
    full = C.solve(np.full(3, 0.5), np.ones(1), N_max=100)
    for solve in (
        lambda: C.solve(np.full(3, 0.5), np.ones(1), N_max=100, pg_tol=1e-6),
        lambda: fast_gradient(quadratic(A, b), np.full(3, 0.5), lo, hi, 100, pg_tol=1e-6),
    ):
        res = solve()
        assert res.status == "ok" and res.iterations < full.iterations == 100
        np.testing.assert_allclose(res.u, [1.0, 0.0, 0.3], atol=1e-5)


def test_scaled_iteration_reaches_the_box_optimum_in_the_original_variables() -> None:
    d = np.logspace(0, 4, 8)  # ill-conditioned; the scaling 1/sqrt(d) makes it round
    u_opt = np.linspace(0.1, 0.8, 8)
    C = CompiledFastGradient(_casadi_quadratic(np.diag(d), d * u_opt), np.zeros(8), np.ones(8))
    u0 = np.full(8, 0.95)
    scaled = C.solve(u0, np.ones(1), N_max=10, scale=1.0 / np.sqrt(d))
    plain = C.solve(u0, np.ones(1), N_max=10)
    np.testing.assert_allclose(scaled.u, u_opt, atol=1e-9)
    assert np.max(np.abs(plain.u - u_opt)) > 1e-3  # unscaled: not there in 10 steps
    with pytest.raises(ValueError, match="scale"):
        C.solve(u0, np.ones(1), scale=np.zeros(8))


def test_compiled_iteration_rejects_non_finite_iterates() -> None:
    z, p = ca.SX.sym("z"), ca.SX.sym("p")
    J = ca.if_else(z < 0.5, np.nan, z)
    f = ca.Function("nan_test", [z, p], [J, ca.gradient(J, z)])
    C = CompiledFastGradient(f, np.zeros(1), np.ones(1))
    res = C.solve(np.array([0.9]), np.zeros(1), N_max=10)
    assert res.rejected > 0 and 0.5 <= res.u[0] <= 0.9 and res.J == pytest.approx(res.u[0])
    res = C.solve(np.array([0.2]), np.zeros(1), N_max=10)  # non-finite from the start
    assert res.status == "nan" and res.iterations == 0
