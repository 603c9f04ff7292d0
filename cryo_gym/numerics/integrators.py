"""Time integration of the plant ODE: a fixed-step ROS2 scheme and a CVODES reference.

The plant is stiff (exchanger cells of about 1 s against a bath that integrates for hours)
and is stepped thousands of times per simulated hour, so the default integrator is the
two-stage Rosenbrock method ROS2 (Verwer et al. 1999): L-stable, second order, one Jacobian
(CasADi AD) and one linear system matrix per step, no Newton iterations to fail:

    W  = I - gamma h J(x_n),  gamma = 1 + 1/sqrt(2)
    W k1 = f(x_n)
    W k2 = f(x_n + h k1) - 2 k1
    x_{n+1} = x_n + h (3/2 k1 + 1/2 k2)

W is never inverted: it is factorised once (CasADi's sparse Householder QR, on the
structure of J) and both stages are solves with the factors, which are also what a step
that reuses W (a W-method) is given.

CasADi's own integrators are either variable-step with per-call overhead (CVODES, IDAS) or
Newton-based collocation, both 10-100x slower per simulated second here; ROS2 is written in
CasADi so that the whole step is one generated-C function. CVODES (BDF, tight tolerances) is
kept as the accuracy reference, and the tests compare the two.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import casadi as ca

GAMMA = 1.0 + 1.0 / 2.0**0.5


def ros2_step(
    ode: ca.Function,
    dt: float,
    n_sub: int = 1,
    name: str = "ros2",
    jacobian: ca.Function | None = None,
) -> ca.Function:
    """Function (x0, p) -> xf advancing ``ode`` (x, p) -> xdot by dt [s] in n_sub steps.

    p is held constant over the step. ``jacobian`` (x, p) -> d xdot/dx defaults to CasADi
    AD of ``ode``. The Jacobian is evaluated once at x0 and the factorisation of W reused
    by all sub-steps: ROS2 keeps its second order with any matrix W (it is a W-method),
    and the tests check the step against CVODES.
    """
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got dt={dt}")
    wqr, step_w = ros2_parts(ode, n_sub, name, jacobian)
    nx, npar = ode.size1_in(0), ode.size1_in(1)
    x0, p = ca.SX.sym("x", nx), ca.SX.sym("p", npar)
    h = dt / n_sub
    return ca.Function(name, [x0, p], [step_w(x0, p, wqr(x0, p, h), h)], ["x0", "p"], ["xf"])


def ros2_parts(
    ode: ca.Function,
    n_sub: int = 1,
    name: str = "ros2",
    jacobian: ca.Function | None = None,
) -> tuple[ca.Function, ca.Function]:
    """The two halves of a ROS2 step, with the sub-step h [s] an input, so that one build
    serves every step size and W can be reused over several steps (a W-method):

    - ``{name}_winv``: (x, p, h) -> W_qr, the sparse QR factors of W = I - gamma h J(x, p)
      packed in one vector (``w_qr_layout``);
    - ``{name}_w``: (x0, p, W_qr, h) -> xf after n_sub ROS2 sub-steps of h with that W.
    """
    if n_sub < 1:
        raise ValueError(f"n_sub must be >= 1, got {n_sub}")
    h, x0, p = _step_symbols(ode)
    J = jacobian(x0, p) if jacobian is not None else ca.jacobian(ode(x0, p), x0)
    layout = w_qr_layout(J.sparsity())
    wqr = ca.Function(f"{name}_winv", [x0, p, h], [_w_qr(J, h, layout)], ["x", "p", "h"], ["W_qr"])
    return wqr, ros2_w(ode, n_sub, name, J.sparsity())


def _step_symbols(ode: ca.Function) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Symbols (h, x, p) of a step of ``ode`` (x, p) -> xdot: the sub-step h [s], the
    state and the held parameters."""
    return ca.SX.sym("h"), ca.SX.sym("x", ode.size1_in(0)), ca.SX.sym("p", ode.size1_in(1))


def ros2_fresh(
    ode: ca.Function,
    n_sub: int = 1,
    name: str = "ros2",
    jacobian_and_rhs: ca.Function | None = None,
) -> ca.Function:
    """``{name}_fresh``: (x0, p, h) -> (W_qr, xf), a step with W factorised at x0, in one
    function, so that f(x0) shares its property calls with the Jacobian (one right-hand
    side fewer than ``{name}_winv`` then ``{name}_w``, the same numbers: the same
    operations). ``jacobian_and_rhs`` (x, p) -> (d xdot/dx, xdot) defaults to CasADi AD
    of ``ode``. W_qr is returned for reuse by ``{name}_w`` (``ros2_parts``)."""
    if n_sub < 1:
        raise ValueError(f"n_sub must be >= 1, got {n_sub}")
    h, x0, p = _step_symbols(ode)
    if jacobian_and_rhs is not None:
        J, f0 = jacobian_and_rhs(x0, p)
    else:
        f0 = ode(x0, p)
        J = ca.jacobian(f0, x0)
    W_qr = _w_qr(J, h, w_qr_layout(J.sparsity()))
    xf = ros2_w(ode, n_sub, name, J.sparsity())(x0, p, W_qr, h)
    # the step's f(x0) is the f0 next to the Jacobian: merged
    W_qr, xf, _ = ca.cse([W_qr, xf, f0])
    return ca.Function(f"{name}_fresh", [x0, p, h], [W_qr, xf], ["x0", "p", "h"], ["W_qr", "xf"])


def ros2_stage(rhs: Callable[[Any], Any], x: Any, h: Any, solve: Callable[[Any], Any]) -> Any:
    """One ROS2 sub-step of h [s] from x, the scheme of the module docstring written once
    for every user (the plant's steps, the NMPC's horizon prediction and its move):
    ``rhs(x)`` the right-hand side f, ``solve(b)`` W^-1 b for the caller's W (its QR
    factors, or an explicit W^-1 product). Works on CasADi expressions."""
    k1 = solve(rhs(x))
    k2 = solve(rhs(x + h * k1) - 2.0 * k1)
    return x + h * (1.5 * k1 + 0.5 * k2)


class WQrLayout(NamedTuple):
    """Where the sparse QR factors of W (``ca.qr_sparse``: Householder vectors V, R,
    beta, row and column permutations) sit in the packed vector W_qr = [V; R; beta]
    (nonzeros), for a given sparsity of W."""

    w: ca.Sparsity
    v: ca.Sparsity
    r: ca.Sparsity
    n_beta: int
    prinv: list[int]
    pc: list[int]

    @property
    def size(self) -> int:
        return self.v.nnz() + self.r.nnz() + self.n_beta


def w_qr_layout(jacobian_sparsity: ca.Sparsity) -> WQrLayout:
    """The layout of W_qr for W = I - gamma h J with J of that sparsity (a structural
    property: the factors' patterns and permutations follow from the pattern of W)."""
    nx = jacobian_sparsity.size1()
    sp = ca.Sparsity.diag(nx) + jacobian_sparsity
    V, R, beta, prinv, pc = ca.qr_sparse(ca.SX.sym("W", sp))
    return WQrLayout(sp, V.sparsity(), R.sparsity(), beta.numel(), list(prinv), list(pc))


def _w_qr(J: ca.SX, h: ca.SX, layout: WQrLayout) -> ca.SX:
    """W_qr: the sparse QR factors of W = I - gamma h J, packed (``WQrLayout``)."""
    W = ca.project(ca.SX.eye(J.size1()) - GAMMA * h * J, layout.w)
    V, R, beta, prinv, pc = ca.qr_sparse(W)
    if V.sparsity() != layout.v or R.sparsity() != layout.r or list(pc) != layout.pc:
        raise RuntimeError("the QR factors of W do not have the layout of its sparsity")
    return ca.vertcat(V.nz[:], R.nz[:], beta)


def ros2_w(
    ode: ca.Function,
    n_sub: int = 1,
    name: str = "ros2",
    jacobian_sparsity: ca.Sparsity | None = None,
) -> ca.Function:
    """(x0, p, W_qr, h) -> xf after n_sub ROS2 sub-steps of h with that W, given by its
    packed QR factors (``w_qr_layout`` of ``jacobian_sparsity``, default that of CasADi's
    Jacobian of ``ode``): each stage is a solve with the factors (Householder reflections,
    a triangular solve), no inverse of W is formed."""
    h, x0, p = _step_symbols(ode)
    if jacobian_sparsity is None:
        jacobian_sparsity = ca.jacobian(ode(x0, p), x0).sparsity()
    lay = w_qr_layout(jacobian_sparsity)
    Wq = ca.SX.sym("W_qr", lay.size)
    nv, nr = lay.v.nnz(), lay.r.nnz()
    V = ca.SX(lay.v, Wq[:nv])
    R = ca.SX(lay.r, Wq[nv : nv + nr])
    beta = Wq[nv + nr :]

    def solve(b: ca.SX) -> ca.SX:
        return ca.qr_solve(b, V, R, beta, lay.prinv, lay.pc)

    xk = x0
    for _ in range(n_sub):
        xk = ros2_stage(lambda xi: ode(xi, p), xk, h, solve)
    return ca.Function(f"{name}_w", [x0, p, Wq, h], [xk], ["x0", "p", "W_qr", "h"], ["xf"])


def cvodes_step(
    ode: ca.Function, dt: float, reltol: float = 1e-9, abstol: float = 1e-9, name: str = "cvodes"
) -> ca.Function:
    """Reference integrator: CVODES (variable-order BDF) over dt [s], same signature."""
    nx, npar = ode.size1_in(0), ode.size1_in(1)
    x = ca.SX.sym("x", nx)
    p = ca.SX.sym("p", npar)
    integ = ca.integrator(
        name,
        "cvodes",
        {"x": x, "p": p, "ode": ode(x, p)},
        0.0,
        dt,
        {"reltol": reltol, "abstol": abstol, "max_num_steps": 100000},
    )
    x0 = ca.MX.sym("x0", nx)
    pm = ca.MX.sym("p", npar)
    return ca.Function(name, [x0, pm], [integ(x0=x0, p=pm)["xf"]], ["x0", "p"], ["xf"])
