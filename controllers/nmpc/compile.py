"""The local cost compiled to C with its Jacobian from ``site_jacobian.site_gradient``, for
solvers that differentiate a compiled function themselves (IPOPT through ``nlpsol``).

``codegen.compiled_with_jacobian`` puts CasADi's own Jacobian of a function in its library
(``jac_<name>``, which ``casadi.external`` picks up); for the local NMPC cost that Jacobian
evaluates every helium-kernel value again in its reverse sweep. Here the library holds the
cost (z, p) -> J and ``jac_<name>``: (z, p, J) -> (dJ/dz, dJ/dp), both rows of the
gradient whose reverse sweep calls only the kernel's Jacobians, so IPOPT and the fast
gradient pay the same price for a gradient. Cached in ``codegen.cache_dir()`` under a hash
of both functions (``codegen.function_key``) and the build.
"""

from __future__ import annotations

import hashlib

import casadi as ca

from cryo_gym.numerics.codegen import (
    build_library,
    cache_dir,
    function_key,
    jit_enabled,
    library_key,
    load_external,
)

FLAGS = ["-O1", "-fPIC", "-shared", "-ffp-contract=off"]
"""Compiler flags of the local problem's libraries (this one, the cost and gradient and the
compiled fast gradient): -O1 compiles S1's cost and Jacobian about 2-3x faster than -O2
(``codegen.OPT_FLAGS``) with bitwise the same results and the same or a shorter time per
call (S1 cost and gradient, baseline x86-64: 41.8 against 43.1 us at -O2, -O3 44.0; with
``codegen.machine_flags``, which are added: 33.1 against 34.0 us at -O2)."""


def compiled_cost_with_gradient(
    cost: ca.Function, gradient: ca.Function, enabled: bool | None = None
) -> ca.Function:
    """``cost`` (z, p) -> J compiled with ``jac_<name>`` from ``gradient`` (z, p) -> (J,
    dJ/dz, dJ/dp) (``site_gradient(..., wrt=(0, 1))``); the uncompiled ``cost``
    when compilation is disabled or fails (CasADi's AD then, same values to rounding)."""
    if enabled is None:
        enabled = jit_enabled()
    if not enabled:
        return cost
    name = cost.name()
    z, p = ca.SX.sym("z", cost.sparsity_in(0)), ca.SX.sym("p", cost.sparsity_in(1))
    J_nom = ca.SX.sym("out_J", cost.sparsity_out(0))
    _, gz, gp = gradient(z, p)
    jac = ca.Function(
        f"jac_{name}", [z, p, J_nom], [gz.T, gp.T], ["z", "p", "out_J"],
        ["jac_J_z", "jac_J_p"],
    )  # fmt: skip
    digest = hashlib.sha256(
        "\n".join([function_key(cost), function_key(jac), library_key(FLAGS)]).encode()
    ).hexdigest()[:20]
    lib = cache_dir() / f"{name}_revjac_{digest}.so"
    return load_external(name, lib, lambda: build_library(cost, lib, FLAGS, extra=[jac]), cost)
