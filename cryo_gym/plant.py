"""The coupled cold-box plant: S1..S4 with their coupling closed, built once.

The build has four named pieces: the assembly (``ColdBoxPlant._assemble``: the four
subsystems' equations on shared symbols, every coupling signal v_{s->s'} a free symbol
z), the coupling closure (``cryo_gym.coupling.close_coupling``: substitution in
topological order, ``newton_iterations`` Newton steps on each algebraic loop), the closed
dynamics (``_closed_dynamics``: xdot and its Jacobian by the implicit function theorem,
repeated property calls merged and cached) and the output functions (``_output_functions``).
The compiled builders (``fast_outputs``, ``ros2_fresh``, ``ros2_step_w``,
``fast_batch_steps``, ...) compile those on first use. So the coupled plant is an explicit
ODE

    dx/dt = F(x, u, d),   x = (x_S1, x_S2, x_S3, x_S4),   u = (CV155 %, NCR22_a W,
    DeltaP156 Pa) or (CV155 %, NCR22_a W, CV156 %) in ``cv156_mode="direct"``, d = NCR22_w W

that the ROS2 integrator steps and CasADi differentiates. The loop residual left by the
Newton steps is reported (``coupling_residual``, scaled by 1 bar, 10 g/s and 1 K) at every
output evaluation.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from cryo_gym.components.bath import liquid_level
from cryo_gym.components.stream import DomainChecks
from cryo_gym.coupling import close_coupling
from cryo_gym.numerics.codegen import cached_transform, compiled
from cryo_gym.numerics.integrators import cvodes_step, ros2_fresh, ros2_parts, ros2_w
from cryo_gym.numerics.site_jacobian import forward_calls_to_jacobians, site_jacobian
from cryo_gym.parameters import DEFAULT_PARAMS, PlantParams
from cryo_gym.properties import saturation
from cryo_gym.subsystems import (
    S1JouleThomson,
    S2Nef2Mixer,
    S3Nef34,
    S4BraytonBranch,
    Signal,
    Subsystem,
)

# Property margins down to -DOMAIN_TOLERANCE count as inside the tables (a seam tolerance:
# the splines continue linearly past their edges). The slightly wet LP returns the plant
# visits (the NEF1 cold inlet, quality > 0.998) are inside the LP table's wet continuation.
DOMAIN_TOLERANCE = 1e-4


DERIVATIVES = ("sites", "ad")
"""How ``ColdBoxPlant`` differentiates its property calls: "sites" (default) builds d xdot/dx
by the chain rule through the property call sites, each differentiated once with the
kernel's Jacobian (``site_jacobian.site_jacobian``), and evaluates the derivatives that the
model itself takes (d rho/dh of the exchanger cells, ...) by the kernel's Jacobian calls
(``site_jacobian.forward_calls_to_jacobians``); "ad" is the previous build: CasADi SX AD of
the whole graph, one forward call of each property per seed direction. Both give the same
numbers to rounding (tested)."""


def _open_jacobian(f: ca.Function) -> ca.Function:
    """(x, u, d, z) -> d xdot/dx of the open-loop graph ``f`` = (x, u, d, z) -> (xdot, R)
    with the coupling closed by the implicit function theorem, by ``site_jacobian``."""
    x, u, d, z = f.sx_in()
    # merge repeated property calls of one state first, so that each site is one call
    g = forward_calls_to_jacobians(f)
    g = ca.Function("coldbox_open", [x, u, d, z], list(_cse_split(g(x, u, d, z))))
    (f_x, f_z), (r_x, r_z) = site_jacobian(g, [0, 3])
    J = f_x - ca.mtimes(f_z, ca.solve(r_z, r_x))
    return ca.Function("coldbox_open_jac", [x, u, d, z], [J])


def _cse_split(exprs: list[ca.SX]) -> list[ca.SX]:
    """``ca.cse`` over several expressions at once (shared subexpressions merged)."""
    sizes = [e.numel() for e in exprs]
    merged = ca.cse(ca.vertcat(*exprs))
    out, k = [], 0
    for n in sizes:
        out.append(merged[k : k + n])
        k += n
    return out


def in_domain(margin: float) -> bool:
    """Whether a (min) property margin is inside the tables, within DOMAIN_TOLERANCE."""
    return bool(margin >= -DOMAIN_TOLERANCE)


@dataclass
class PlantOutputs:
    """Numeric outputs at one point: ``tags`` (name -> value, SI), ``v`` (signal -> value),
    ``xdot`` (n_x,), ``margin`` (min property-domain margin, < 0 outside, -inf for NaN),
    ``coupling_residual`` (scaled, dimensionless), ``energy`` (balance terms, W)."""

    tags: dict[str, float]
    v: dict[str, float]
    xdot: np.ndarray
    margin: float
    coupling_residual: float
    energy: dict[str, float]


class ColdBoxPlant:
    """The coupled plant. Build once (a few seconds), then step many times.

    Parameters: ``params`` (PlantParams), ``cv156_mode`` "pi" (DeltaP156 through the CV156
    PI loop) or "direct" (CV156 opening), ``newton_iterations`` on the algebraic loop,
    ``jit`` whether to compile the step/output functions to C (None: automatic),
    ``derivatives`` how the property calls are differentiated (``DERIVATIVES``).
    """

    def __init__(
        self,
        params: PlantParams = DEFAULT_PARAMS,
        cv156_mode: str = "pi",
        newton_iterations: int = 2,
        jit: bool | None = None,
        derivatives: str = "sites",
    ) -> None:
        if newton_iterations < 1:
            raise ValueError(f"newton_iterations must be >= 1, got {newton_iterations}")
        if derivatives not in DERIVATIVES:
            raise ValueError(f"derivatives must be one of {DERIVATIVES}, got {derivatives!r}")
        self.derivatives = derivatives
        self.params = params
        self.cv156_mode = cv156_mode
        self._jac_sp: ca.Sparsity | None = None
        self.newton_iterations = newton_iterations
        self.jit = jit
        self.subsystems: dict[str, Subsystem] = {
            "S1": S1JouleThomson(params),
            "S2": S2Nef2Mixer(params),
            "S3": S3Nef34(params),
            "S4": S4BraytonBranch(params, cv156_mode),
        }
        self.input_names = ["CV155", "NCR22_a", "DeltaP156" if cv156_mode == "pi" else "CV156"]
        self.disturbance_names = ["NCR22_w"]
        self.state_names = [n for s in self.subsystems.values() for n in s.state_names]
        self.signals: list[Signal] = [
            sig for s in self.subsystems.values() for sig in s.v_out_signals
        ]
        self._steps: dict[tuple[float, int, str], ca.Function] = {}
        self._step_outputs: dict[tuple[tuple[str, ...], bool], ca.Function] = {}
        self._batch_steps: dict[tuple[int, bool], tuple[ca.Function, ...]] = {}
        self._symbolic: dict[tuple[float, int, str], ca.Function] = {}  # SX, before compiling
        self._build()

    # -- construction: assembly, coupling closure, closed dynamics, output functions -------
    def _build(self) -> None:
        x = ca.SX.sym("x", len(self.state_names))
        u = ca.SX.sym("u", len(self.input_names))
        d = ca.SX.sym("d", len(self.disturbance_names))
        checks = DomainChecks()
        eqs, out, z = self._assemble(x, u, d, checks)
        closure = close_coupling(self.signals, out, z, x, u, d, self.newton_iterations)
        self.loop_blocks = closure.loop_blocks
        zsyms = [z[s] for s in self.signals]
        zexprs = [closure.values[s] for s in self.signals]

        def close(e: Any) -> Any:
            return ca.substitute(e, ca.vertcat(*zsyms), ca.vertcat(*zexprs))

        xdot, J = self._closed_dynamics(x, u, d, eqs, out, zsyms, close)
        residual = (
            ca.mmax(ca.vertcat(*closure.loop_residuals)) if closure.loop_residuals else ca.SX(0.0)
        )
        self._output_functions(x, u, d, eqs, checks, xdot, J, zexprs, residual, close)

    def _assemble(
        self, x: ca.SX, u: ca.SX, d: ca.SX, checks: DomainChecks
    ) -> tuple[dict[str, Any], dict[Signal, Any], dict[Signal, ca.SX]]:
        """The four subsystems' equations on the shared symbols x, u, d, each coupling
        signal a free symbol z: (equations by subsystem, each signal's sender expression,
        the symbols z)."""
        xd = dict(zip(self.state_names, ca.vertsplit(x)))
        ud = dict(zip(self.input_names, ca.vertsplit(u)))
        dd = dict(zip(self.disturbance_names, ca.vertsplit(d)))
        z = {sig: ca.SX.sym(str(sig)) for sig in self.signals}
        eqs = {}
        for name, sub in self.subsystems.items():
            eqs[name] = sub.equations(
                {n: xd[n] for n in sub.state_names},
                {n: ud[n] for n in sub.input_names},
                {sig: z[sig] for sig in sub.v_in_signals},
                {n: dd[n] for n in sub.disturbance_names},
                checks,
            )
        out = {sig: eqs[sig.src].v_out[sig] for sig in self.signals}
        return eqs, out, z

    def _closed_dynamics(
        self,
        x: ca.SX,
        u: ca.SX,
        d: ca.SX,
        eqs: dict[str, Any],
        out: dict[Signal, Any],
        zsyms: list[ca.SX],
        close: Any,
    ) -> tuple[ca.SX, ca.SX]:
        """xdot and its Jacobian d xdot/dx with the coupling closed. The Jacobian is that
        of the implicit function theorem on R(z) = z - v_out(z): dz/dx = -R_z^-1 R_x at the
        solution, so no derivative runs through the Newton steps. Both have their repeated
        property calls merged (``ca.cse``, cached per machine)."""
        xdot = ca.vertcat(
            *[eqs[s.name].xdot[n] for s in self.subsystems.values() for n in s.state_names]
        )
        zs = ca.vertcat(*zsyms)
        R = zs - ca.vertcat(*[out[s] for s in self.signals])
        if self.derivatives == "sites":
            # the partial derivatives by the chain rule through the property call sites,
            # each differentiated once with the kernel's own Jacobian (site_jacobian.py)
            J_open = cached_transform(
                ca.Function("coldbox_open_raw", [x, u, d, zs], [xdot, R]),
                _open_jacobian,
                "sites2",
            )(x, u, d, zs)
        else:
            J_open = ca.jacobian(xdot, x) - ca.mtimes(
                ca.jacobian(xdot, zs), ca.solve(ca.jacobian(R, zs), ca.jacobian(R, x))
            )
        xdot, J = close(xdot), close(J_open)
        # the same merge for the right-hand side: property calls of one state that several
        # components make (the Newton steps re-evaluate the loop's states) are made once;
        # the values are bitwise the same (the same operations on the same numbers)
        xdot = cached_transform(
            ca.Function("coldbox_ode_raw", [x, u, d], [xdot]), self._merged, self._merge_tag
        )(x, u, d)
        # Merging common subexpressions (repeated property calls at the same state) halves
        # the Jacobian's cost but takes a while: done once per machine and cached.
        J = cached_transform(
            ca.Function("coldbox_ode_jac_raw", [x, u, d], [J]), self._merged, self._merge_tag
        )(x, u, d)
        return xdot, J

    def _output_functions(
        self,
        x: ca.SX,
        u: ca.SX,
        d: ca.SX,
        eqs: dict[str, Any],
        checks: DomainChecks,
        xdot: ca.SX,
        J: ca.SX,
        zexprs: list[Any],
        residual: Any,
        close: Any,
    ) -> None:
        """The plant's Functions: ``ode``, ``ode_jacobian``, ``ode_and_jacobian``,
        ``y_function`` (the regulated outputs) and ``output_function`` (every tag, y, the
        coupling values, xdot, the property margins, the coupling residual, the energy
        terms), and the names ``tag_names``, ``y_names``, ``check_labels``,
        ``energy_names``."""
        self.tag_names: list[str] = []
        tag_exprs = []
        for eq in eqs.values():
            for k, v in eq.tags.items():
                if k not in self.tag_names:
                    self.tag_names.append(k)
                    tag_exprs.append(v)
        self.y_names = [n for s in self.subsystems.values() for n in s.output_names]
        y = ca.vertcat(
            *[eqs[s.name].y[n] for s in self.subsystems.values() for n in s.output_names]
        )
        self.check_labels = checks.labels
        margins = ca.vertcat(*checks.margins())
        self.energy_names = [f"{n}.{k}" for n, eq in eqs.items() for k in eq.energy]
        energy = ca.vertcat(*[ca.SX(v) for eq in eqs.values() for v in eq.energy.values()])

        self.ode = ca.Function("coldbox_ode", [x, u, d], [xdot], ["x", "u", "d"], ["xdot"])
        self.ode_jacobian = ca.Function(
            "coldbox_ode_jac", [x, u, d], [J], ["x", "u", "d"], ["dxdot_dx"]
        )
        # the two together, their common property calls merged (the Jacobian's graph
        # holds every call of the right-hand side)
        self.ode_and_jacobian = ca.Function(
            "coldbox_ode_and_jac", [x, u, d], ca.cse([xdot, J]), ["x", "u", "d"],
            ["xdot", "dxdot_dx"],
        )  # fmt: skip
        closed = close(ca.vertcat(ca.vertcat(*tag_exprs), y, margins, energy))
        self.y_function = ca.Function(
            "coldbox_y", [x, u, d], [close(y)], ["x", "u", "d"], ["y"]
        )  # the regulated outputs alone (LTB131, TTb108, M_out, TTb130), for cost grids
        self.output_function = ca.Function(
            "coldbox_outputs",
            [x, u, d],
            [
                closed[: len(tag_exprs)],
                closed[len(tag_exprs) : len(tag_exprs) + y.numel()],
                ca.vertcat(*zexprs),
                xdot,
                closed[len(tag_exprs) + y.numel() : len(tag_exprs) + y.numel() + margins.numel()],
                residual,
                closed[len(tag_exprs) + y.numel() + margins.numel() :],
            ],
            ["x", "u", "d"],
            ["tags", "y", "v", "xdot", "margins", "coupling_residual", "energy"],
        )
        if self.derivatives == "sites":  # each property call once (467 -> 180, 119 -> 66)
            self.y_function = cached_transform(self.y_function, self._merged, self._merge_tag)
            self.output_function = cached_transform(
                self.output_function, self._merged, self._merge_tag
            )

    @property
    def _merge_tag(self) -> str:
        return "cse" if self.derivatives == "ad" else "cse_sites"

    def _merged(self, f: ca.Function) -> ca.Function:
        """``f`` with its repeated subexpressions merged (``ca.cse``), and with "sites"
        its forward-derivative property calls made Jacobian calls first."""
        if self.derivatives == "sites":
            f = forward_calls_to_jacobians(f)
        xs = f.sx_in()
        return ca.Function(f.name(), xs, ca.cse(f.call(xs)), f.name_in(), f.name_out())

    # -- numeric API ----------------------------------------------------------------------
    @cached_property
    def fast_outputs(self) -> ca.Function:
        """``output_function``, compiled when JIT is available."""
        return compiled(self.output_function, self.jit)

    STEP_OUTPUT_NAMES = ("tags", "y", "xdot", "margins")
    """Outputs of ``step_output_function`` (those of ``output_function`` a step reads)."""

    def step_output_function(self, tags: Sequence[str]) -> ca.Function:
        """``output_function`` reduced to what the end of a control step reads: (x, u, d)
        -> (tags: the named ``tags`` in the given order, SI; y; xdot; margins), the same SX
        graph with the other outputs (coupling signals v, coupling residual, energy terms,
        the other tags) left out, and with them every operation and property call that
        only they need (CasADi keeps what the outputs depend on). Each value is bitwise
        the full function's (the same instructions on the same numbers; tested)."""
        key = self._step_output_key(tags)
        if (key, False) not in self._step_outputs:
            f = self.output_function
            xs = f.sx_in()
            full = dict(zip(f.name_out(), f.call(xs)))
            rows = [self.tag_names.index(k) for k in key]
            outs = [full["tags"][rows], full["y"], full["xdot"], full["margins"]]
            self._step_outputs[(key, False)] = ca.Function(
                "coldbox_step_outputs", xs, outs, f.name_in(), list(self.STEP_OUTPUT_NAMES)
            )
        return self._step_outputs[(key, False)]

    def fast_step_outputs(self, tags: Sequence[str]) -> ca.Function:
        """``step_output_function(tags)``, compiled when JIT is available."""
        key = self._step_output_key(tags)
        if (key, True) not in self._step_outputs:
            self._step_outputs[(key, True)] = compiled(self.step_output_function(key), self.jit)
        return self._step_outputs[(key, True)]

    def _step_output_key(self, tags: Sequence[str]) -> tuple[str, ...]:
        key = tuple(tags)
        unknown = [k for k in key if k not in self.tag_names]
        if not key or unknown:
            raise ValueError(
                "tags must be a non-empty list of plant tag names (tag_names), got "
                f"{unknown or key!r}"
            )
        return key

    @cached_property
    def fast_y(self) -> ca.Function:
        """``y_function``, compiled when JIT is available."""
        return compiled(self.y_function, self.jit)

    def outputs(self, x: Any, u: Any, d: Any) -> PlantOutputs:
        """All tags, coupling signals and diagnostics at state x, inputs u, disturbance d."""
        res = self.fast_outputs(
            np.asarray(x, float), np.asarray(u, float), np.atleast_1d(np.asarray(d, float))
        )
        tags, y, v, xdot, margins, resid, energy = (np.asarray(r).ravel() for r in res)
        return PlantOutputs(
            tags=dict(zip(self.tag_names, tags.tolist())),
            v=dict(zip((str(s) for s in self.signals), v.tolist())),
            xdot=xdot,
            margin=min_margin(margins),
            coupling_residual=float(resid[0]),
            energy=dict(zip(self.energy_names, energy.tolist())),
        )

    def margins(self, x: Any, u: Any, d: Any) -> dict[str, float]:
        """Property-domain margin of every query, by label (< 0 or NaN: outside the tables;
        a NaN is what a query downstream of an out-of-domain state sees)."""
        m = np.asarray(self.fast_outputs(x, u, np.atleast_1d(d))[4]).ravel()
        return dict(zip(self.check_labels, m.tolist()))

    def step_function(self, dt: float, n_sub: int = 1, method: str = "ros2") -> ca.Function:
        """Function (x0, p = [u; d]) -> xf over dt [s]. method "ros2" (fixed step, compiled)
        or "cvodes" (reference)."""
        key = (float(dt), int(n_sub), method)
        if key not in self._steps:
            if method == "ros2":
                winv, step_w = self.ros2_functions(n_sub)
                x0 = ca.MX.sym("x0", len(self.state_names))
                p = ca.MX.sym("p", len(self.input_names) + len(self.disturbance_names))
                h = dt / n_sub
                xf = step_w(x0, p, winv(x0, p, h), h)
                f = ca.Function(f"coldbox_ros2_{n_sub}", [x0, p], [xf], ["x0", "p"], ["xf"])
            elif method == "cvodes":
                f = cvodes_step(self._ode_p(), dt)
            else:
                raise ValueError(f"method must be 'ros2' or 'cvodes', got {method!r}")
            self._steps[key] = f
        return self._steps[key]

    def ros2_functions(self, n_sub: int = 1) -> tuple[ca.Function, ca.Function]:
        """Compiled ROS2 halves (x, p, h) -> W_qr and (x0, p, W_qr, h) -> xf (see
        ``integrators.ros2_parts``), p = [u; d], h the sub-step [s]."""
        key = (0.0, int(n_sub), "ros2_winv")
        if key not in self._steps:
            nx, nu = len(self.state_names), len(self.input_names)
            xs, p = ca.SX.sym("x", nx), ca.SX.sym("p", nu + len(self.disturbance_names))
            jac = ca.Function("coldbox_jac_p", [xs, p], [self.ode_jacobian(xs, p[:nu], p[nu:])])
            winv, _ = ros2_parts(self._ode_p(), n_sub, self._ros2_tag(n_sub), jac)
            self._steps[key] = compiled(winv, self.jit)
        return self._steps[key], self.ros2_step_w(n_sub)

    def ros2_step_w(self, n_sub: int = 1) -> ca.Function:
        """The compiled step half (x0, p, W_qr, h) -> xf of ``ros2_functions`` alone."""
        key = (0.0, int(n_sub), "ros2_w")
        if key not in self._steps:
            step_w = ros2_w(self._ode_p(), n_sub, self._ros2_tag(n_sub), self._jacobian_sparsity())
            self._symbolic[key] = step_w
            self._steps[key] = compiled(step_w, self.jit)
        return self._steps[key]

    def _jacobian_sparsity(self) -> ca.Sparsity:
        """Sparsity of the site Jacobian d xdot/dx (that of ``ode_jacobian`` and
        ``ode_and_jacobian``): it fixes the layout of the QR factors of W that the ROS2
        halves pass between them (``integrators.w_qr_layout``)."""
        if self._jac_sp is None:
            nx, nu = len(self.state_names), len(self.input_names)
            xs, p = ca.SX.sym("x", nx), ca.SX.sym("p", nu + len(self.disturbance_names))
            self._jac_sp = self.ode_and_jacobian(xs, p[:nu], p[nu:])[1].sparsity()
        return self._jac_sp

    def _ros2_tag(self, n_sub: int) -> str:
        return f"coldbox_ros2_{self.cv156_mode}_{n_sub}"

    def ros2_fresh(self, n_sub: int = 1) -> ca.Function:
        """Compiled ROS2 step with a fresh W: (x0, p, h) -> (W_qr, xf) (see
        ``integrators.ros2_fresh``), the same numbers as ``ros2_functions``' halves in
        turn, one right-hand side cheaper."""
        key = (0.0, int(n_sub), "ros2_fresh")
        if key not in self._steps:
            nx, nu = len(self.state_names), len(self.input_names)
            xs, p = ca.SX.sym("x", nx), ca.SX.sym("p", nu + len(self.disturbance_names))
            f0, J = self.ode_and_jacobian(xs, p[:nu], p[nu:])
            both = ca.Function("coldbox_jac_rhs_p", [xs, p], [J, f0])
            fresh = ros2_fresh(self._ode_p(), n_sub, self._ros2_tag(n_sub), both)
            self._symbolic[key] = fresh
            self._steps[key] = compiled(fresh, self.jit)
        return self._steps[key]

    def symbolic_steps(self, n_sub: int = 1) -> tuple[ca.Function, ca.Function]:
        """The SX Functions that ``ros2_fresh`` and ``ros2_step_w`` compile (the same
        inputs and outputs), for translators of the instruction list (``simd_map``)."""
        self.ros2_fresh(n_sub)
        self.ros2_step_w(n_sub)
        return (
            self._symbolic[(0.0, int(n_sub), "ros2_fresh")],
            self._symbolic[(0.0, int(n_sub), "ros2_w")],
        )

    def symbolic_batch_steps(self, n_sub: int = 1) -> tuple[ca.Function, ca.Function]:
        """``symbolic_steps`` with two more outputs, for the batched env's array step: y0,
        the regulated outputs (``y_function``) at the start state x0 with u = p[:n_u] and
        NCR22_w = p[n_u:], and LTB131_f [%], the bath level at the end state xf (the
        arithmetic of ``PlantSimulator.level``: ``components.bath.liquid_level`` of the
        saturation densities at its P_bath), i.e. (x0, p, h) -> (W_qr, xf, y0, LTB131_f)
        and (x0, p, W_qr, h) -> (xf, y0, LTB131_f). Their common subexpressions are merged
        (``ca.cse``): y's property calls are those of the step's first right-hand side at
        x0, so y0 costs no instruction more. W_qr, xf, y0 and LTB131_f are bitwise those of
        the separate functions and of the level's own lookup (the same operations;
        tested)."""
        key = (int(n_sub), False)
        if key not in self._batch_steps:
            nu = len(self.input_names)
            i_P, i_M = self.state_names.index("P_bath"), self.state_names.index("M_bath")
            pair = []
            for f in self.symbolic_steps(n_sub):
                xs = f.sx_in()
                outs = f.call(xs)
                xf = outs[-1]
                y0 = self.y_function(xs[0], xs[1][:nu], xs[1][nu:])
                sat = saturation(xf[i_P])
                level = liquid_level(xf[i_M], sat["rho_L"], sat["rho_V"], self.params.V_bath)
                pair.append(
                    ca.Function(
                        f"{f.name()}_batch", xs, ca.cse([*outs, y0, level]), f.name_in(),
                        [*f.name_out(), "y0", "LTB131_f"],
                    )
                )  # fmt: skip
            self._batch_steps[key] = tuple(pair)
        fresh, step = self._batch_steps[key]
        return fresh, step

    def fast_batch_steps(self, n_sub: int = 1) -> tuple[ca.Function, ca.Function]:
        """``symbolic_batch_steps``, compiled when JIT is available."""
        key = (int(n_sub), True)
        if key not in self._batch_steps:
            sx = self.symbolic_batch_steps(n_sub)
            self._batch_steps[key] = tuple(compiled(f, self.jit) for f in sx)
        fresh, step = self._batch_steps[key]
        return fresh, step

    def _ode_p(self) -> ca.Function:
        nx, nu = len(self.state_names), len(self.input_names)
        xs, p = ca.SX.sym("x", nx), ca.SX.sym("p", nu + len(self.disturbance_names))
        return ca.Function("coldbox_ode_p", [xs, p], [self.ode(xs, p[:nu], p[nu:])])

    def state_vector(self, values: dict[str, float]) -> np.ndarray:
        """State vector in ``state_names`` order from a name -> value mapping."""
        missing = [n for n in self.state_names if n not in values]
        if missing:
            raise KeyError(f"missing states: {missing}")
        return np.array([values[n] for n in self.state_names], dtype=float)

    def subsystem_states(self, x: Any) -> dict[str, np.ndarray]:
        """Split a plant state vector into the subsystems' own state vectors."""
        x = np.asarray(x, float).ravel()
        out, i = {}, 0
        for name, s in self.subsystems.items():
            out[name] = x[i : i + len(s.state_names)]
            i += len(s.state_names)
        return out


def shared_plant(params: PlantParams | None = None) -> ColdBoxPlant:
    """The process's one ``ColdBoxPlant(params, cv156_mode="pi")`` (None: the default
    parameters): built on first use and shared by every env, controller and benchmark of
    the process that uses ``params``."""
    return _shared_plant(DEFAULT_PARAMS if params is None else params)


@functools.cache
def _shared_plant(params: PlantParams) -> ColdBoxPlant:
    return ColdBoxPlant(params, cv156_mode="pi")


def min_margin(margins: np.ndarray) -> float:
    """Smallest margin, a NaN counting as -inf (it comes from an out-of-domain query)."""
    return float(np.min(np.where(np.isnan(margins), -np.inf, margins)))
