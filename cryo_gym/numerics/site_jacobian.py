"""Jacobian of an SX graph that calls external Functions, by the chain rule through its
call sites: each call is differentiated once, with the called Function's own Jacobian.

CasADi's SX AD differentiates a call node once per seed direction (a forward call of the
external per direction, each evaluating the value and the Jacobian of the call again).
For the plant, whose right-hand side is a few hundred helium property calls, that made
~480 kernel calls per Jacobian. Here the graph is replayed instruction by instruction
(``Function.instruction_*``) into a *traced* copy in which the output of call site i is a
fresh symbol y_i and its arguments are expressions a_i(w, y_<i). Then

    dy_i/dw = K_i'(a_i) (da_i/dw + sum_j da_i/dy_j dy_j/dw)    (j < i, forward substitution)
    dG/dw   = dG/dw|_y + dG/dy dy/dw

with every partial derivative by CasADi AD of the traced graph (no call nodes left in it)
and K_i' the called Function's Jacobian (``Function.jacobian()``: the helium kernel's
analytic ``jac_`` entry), evaluated once per site at the site's real arguments. The real
values (a_i, y_i) come from the same replay with the calls kept. The result equals
``ca.jacobian(G, w)`` to rounding (the same derivatives, summed in another order; tested).

``forward_calls_to_jacobians`` does the same for the derivatives a graph takes itself:
CasADi's per-direction derivative wrappers of an external become its Jacobian call, one
per point. The plant uses both (``cryo_gym.plant``, ``derivatives="sites"``).
``site_gradient`` is CasADi's reverse mode of a scalar cost with the same rewrite of its
reverse wrappers (the local NMPC's cost gradient, ``cryo_gym.controllers.nmpc.problem``).
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca

__all__ = [
    "REWRITE_VERSION",
    "forward_calls_to_jacobians",
    "merge_value_jacobian_calls",
    "site_gradient",
    "site_jacobian",
]

REWRITE_VERSION = 3
"""Bumped when a rewrite here changes (part of the cache keys of functions built with it;
2: the nonzeros of call outputs with structural zeros, e.g. a reverse wrapper's of a
forward wrapper, ``adj1_fwd1_wrap_``; 3: ``merge_value_jacobian_calls``)."""


def _split_args(fn: ca.Function, flat: list[ca.SX]) -> list[ca.SX]:
    """The inputs of ``fn`` from the flat list of their nonzeros."""
    out, k = [], 0
    for i in range(fn.n_in()):
        sp = fn.sparsity_in(i)
        n = sp.nnz()
        nz = ca.vertcat(*flat[k : k + n]) if n else ca.SX(0, 1)
        out.append(ca.SX(sp, nz))
        k += n
    return out


def _nonzeros(res: list[ca.SX]) -> ca.SX:
    """The nonzeros of a call's outputs, output by output (the order of the call
    instruction's outputs; an output with structural zeros, e.g. the empty nominal-output
    slot of a reverse wrapper, has only its nonzeros there)."""
    nz = [r.nz[:] for r in res if r.nnz()]
    return ca.vertcat(*nz) if nz else ca.SX(0, 1)


def _replay(f: ca.Function, call: Callable[[ca.Function, list[ca.SX]], ca.SX]) -> list[list[ca.SX]]:
    """The output nonzeros of the SX Function ``f`` (per output), rebuilt instruction by
    instruction on ``f``'s own input symbols, each call instruction answered by
    ``call(fn, args)`` (args: the nonzeros of its inputs, input by input; returns the
    nonzeros of its outputs, ``_nonzeros`` order). Calls are visited in graph order."""
    nz_in = [ca.vertsplit(ca.vec(x)) for x in f.sx_in()]
    sx = f.instructions_sx()
    work: dict[int, ca.SX] = {}
    outs: list[list[ca.SX]] = [[ca.SX(0)] * f.nnz_out(i) for i in range(f.n_out())]
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i_in, i_out = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            work[i_out[0]] = nz_in[i_in[0]][i_in[1]]
        elif op == ca.OP_OUTPUT:
            outs[i_out[0]][i_out[1]] = work[i_in[0]]
        elif op == ca.OP_CONST:
            work[i_out[0]] = ca.SX(f.instruction_constant(k))
        elif op == ca.OP_CALL:
            res = call(sx[k].which_function(), [work[j] for j in i_in])
            for m, j in enumerate(i_out):
                if j >= 0:
                    work[j] = res[m]
        elif len(i_in) == 1:
            work[i_out[0]] = ca.SX.unary(op, work[i_in[0]])
        elif len(i_in) == 2:
            work[i_out[0]] = ca.SX.binary(op, work[i_in[0]], work[i_in[1]])
        else:
            raise NotImplementedError(f"{f.name()}, instruction {k}: operation {op}")
    return outs


def _site_jacobian(fn: ca.Function, args: list[ca.SX], outs: list[ca.SX]) -> ca.SX:
    """d (output nonzeros) / d (input nonzeros) of one call of ``fn`` (dense, SX), by one
    call of ``fn.jacobian()`` at the site's arguments and nominal outputs."""
    jf = fn.jacobian()
    try:  # inlined into the SX graph where it can be (externals stay call nodes)
        blocks = jf.call([*args, *outs])
    except RuntimeError:  # an MX Jacobian that has no SX evaluation (Function.bspline)
        mx = jf.mx_in()
        jf = ca.Function(jf.name(), mx, jf.call(mx), {"never_inline": True})
        blocks = jf.call([*args, *outs])
    rows = []
    for o in range(fn.n_out()):
        r_nz = fn.sparsity_out(o).find()
        row = []
        for i in range(fn.n_in()):
            c_nz = fn.sparsity_in(i).find()
            if c_nz:
                row.append(ca.densify(blocks[o * fn.n_in() + i])[r_nz, c_nz])
        rows.append(ca.horzcat(*row))
    return ca.vertcat(*rows)


def site_jacobian(f: ca.Function, wrt: list[int]) -> list[list[ca.SX]]:
    """Jacobians of the outputs of the SX Function ``f`` with respect to the inputs listed
    in ``wrt``: ``result[o][k]`` = d out_o / d in_{wrt[k]}, as SX expressions of ``f``'s
    own input symbols (``f.sx_in()``, dense inputs and outputs). Each call node is
    differentiated once (module docstring)."""
    if not f.is_a("SXFunction"):
        raise TypeError(f"site_jacobian needs an SX Function, got {f.class_name()}")
    ins = f.sx_in()
    for i, x in enumerate(ins):
        if x.nnz() != x.numel():
            raise ValueError(f"input {i} of {f.name()} is not dense")
    for i in range(f.n_out()):
        if f.sparsity_out(i).nnz() != f.sparsity_out(i).numel():
            raise ValueError(f"output {i} of {f.name()} is not dense")
    a_sites: list[ca.SX] = []  # per call site: its arguments in the traced graph
    y_sites: list[ca.SX] = []  # its outputs there, fresh symbols
    y_reals: list[ca.SX] = []  # its outputs in the real graph (the calls kept)
    kps: list[ca.SX] = []  # its Jacobian at its real arguments

    def real(fn: ca.Function, args: list[ca.SX]) -> ca.SX:
        args_r = _split_args(fn, args)
        res = fn.call(args_r)
        y_reals.append(_nonzeros(res))
        kps.append(_site_jacobian(fn, args_r, res))
        return y_reals[-1]

    def traced(fn: ca.Function, args: list[ca.SX]) -> ca.SX:
        a_sites.append(ca.vertcat(*args))
        y_sites.append(ca.SX.sym(f"y{len(y_sites)}", y_reals[len(y_sites)].numel()))
        return y_sites[-1]

    _replay(f, real)  # the call sites' real arguments, outputs and Jacobians
    outs = _replay(f, traced)  # the same graph with each call's outputs a symbol
    w = ca.vertcat(*[ins[i] for i in wrt])
    G = ca.vertcat(*[ca.vertcat(*o) for o in outs])
    if not y_sites:
        J = ca.jacobian(G, w)
    else:
        A, Y = ca.vertcat(*a_sites), ca.vertcat(*y_sites)
        dA_dw, dA_dy = ca.jacobian(A, w), ca.jacobian(A, Y)
        # forward substitution over the sites in graph order (a site reads earlier ones)
        d_rows: list[ca.SX] = []  # dy/dw, one row per site output
        a0 = 0
        for a_t, kp in zip(a_sites, kps, strict=True):
            rows = list(range(a0, a0 + a_t.numel()))
            a0 += a_t.numel()
            T = dA_dw[rows, :]
            block = dA_dy[rows, :]
            cols = sorted(set(block.sparsity().get_col()))
            if cols:
                T = T + ca.mtimes(block[:, cols], ca.vertcat(*[d_rows[c] for c in cols]))
            d_rows.extend(ca.vertsplit(ca.mtimes(kp, T)))
        J = ca.jacobian(G, w) + ca.mtimes(ca.jacobian(G, Y), ca.vertcat(*d_rows))
        J = ca.substitute(J, Y, ca.vertcat(*y_reals))
    result, r0 = [], 0
    for o in range(f.n_out()):
        n = f.nnz_out(o)
        row, c0 = [], 0
        for i in wrt:
            m = ins[i].numel()
            row.append(J[r0 : r0 + n, c0 : c0 + m])
            c0 += m
        result.append(row)
        r0 += n
    return result


_WRAPPERS = ("fwd1_wrap_", "adj1_wrap_")


def _derivative_of(fn: ca.Function) -> tuple[ca.Function, bool] | None:
    """(K, adjoint) when ``fn`` is CasADi's first-order forward (``fwd1_wrap_<name>``,
    J seed) or reverse (``adj1_wrap_<name>``, J^T seed) derivative wrapper of an external K
    with one input and output (the helium kernel's tables; inputs (x, nominal y, seed));
    else None."""
    name = fn.name()
    prefix = next((p for p in _WRAPPERS if name.startswith(p)), None)
    if prefix is None or fn.n_in() != 3 or fn.n_out() != 1:
        return None
    for g in fn.find_functions():
        external = g.name() == name[len(prefix) :] and g.is_a("External")
        if external and g.n_in() == 1 and g.n_out() == 1:
            return g, prefix == "adj1_wrap_"
    return None


def forward_calls_to_jacobians(f: ca.Function) -> ca.Function:
    """``f`` (SX) with each call of a first-order derivative wrapper of an external K
    (CasADi makes one per seed direction where an expression differentiates a K call, e.g.
    d rho/dh of a property table, forward; a gradient, reverse) replaced by K's value and
    Jacobian calls, J_K(x, K(x)) seed (forward) or J_K^T seed (reverse). The wrapper
    evaluates K and J_K at each call; here the value call K(x) is the one the graph
    already makes at x and J_K(x) is the same for every direction (merge them with
    ``ca.cse``), so the derivatives of one call cost one Jacobian call. Equal to ``f`` to
    rounding (the same products)."""
    if not f.is_a("SXFunction"):
        raise TypeError(f"forward_calls_to_jacobians needs an SX Function, got {f.class_name()}")

    def call(fn: ca.Function, args: list[ca.SX]) -> ca.SX:
        wrapped = _derivative_of(fn)
        if wrapped is None:
            return _nonzeros(fn.call(_split_args(fn, args)))
        K, adjoint = wrapped
        n = K.nnz_in(0)  # the wrapper's inputs: x, nominal y (no nonzeros), seed
        x = ca.SX(K.sparsity_in(0), ca.vertcat(*args[:n]))
        seed = ca.vertcat(*args[len(args) - fn.nnz_in(2) :])
        y = K.call([x])[0]
        J = K.jacobian().call([x, y])[0]
        return ca.vec(ca.mtimes(J.T if adjoint else J, seed))

    return _rebuilt(f, _replay(f, call))


def _rebuilt(f: ca.Function, outs: list[list[ca.SX]], merge: bool = False) -> ca.Function:
    """``f``'s signature (inputs, names, output sparsities) around the output nonzeros
    ``outs`` of a ``_replay``; ``merge``: common subexpressions merged (``ca.cse``)."""
    new_outs = [
        ca.SX(f.sparsity_out(i), ca.vertcat(*o)) if o else ca.SX(f.sparsity_out(i))
        for i, o in enumerate(outs)
    ]
    if merge:
        new_outs = ca.cse(new_outs)
    return ca.Function(f.name(), f.sx_in(), new_outs, f.name_in(), f.name_out())


def _call_points(f: ca.Function) -> list[tuple[ca.Function, tuple]]:
    """Per call instruction of ``f``, in graph order: (the called Function, the identities
    of the nonzeros of its first input), an identity being the instruction that wrote the
    value (its index and output slot) or the input nonzero it reads. Two calls with the
    same identities read the same point (work slots are reused; instructions are not)."""
    sx = f.instructions_sx()
    wrote: dict[int, tuple] = {}
    points = []
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i_in, i_out = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            wrote[i_out[0]] = ("in", i_in[0], i_in[1])
            continue
        if op == ca.OP_CALL:
            fn = sx[k].which_function()
            points.append((fn, tuple(wrote[j] for j in i_in[: fn.nnz_in(0)])))
        if op != ca.OP_OUTPUT:
            for m, j in enumerate(i_out):
                if j >= 0:
                    wrote[j] = (k, m)
    return points


def merge_value_jacobian_calls(
    f: ca.Function, combined: Callable[[str], ca.Function | None]
) -> ca.Function:
    """``f`` (SX) with each pair of calls K(x) and ``jac_K``(x, K(x)) at the same x made one
    call of ``combined(K's name)``: x -> (K(x), J_K(x)) (the helium kernel's
    ``kernel_c.value_and_jacobian``, which reads the cell once for both), common
    subexpressions merged. A value call without a Jacobian call at its point stays as it is
    (its Jacobian would cost time), as does every K for which ``combined`` gives None. The
    same numbers as ``f`` bitwise when ``combined``'s outputs are bitwise K's and J_K's.
    ``combined(name)`` must take K's input and give K's output and J_K's (ValueError
    otherwise). The result has no derivatives of its own through the combined calls (the
    kernel gives none for them): differentiate ``f``, not the merged function."""
    if not f.is_a("SXFunction"):
        raise TypeError(f"merge_value_jacobian_calls needs an SX Function, got {f.class_name()}")
    points = _call_points(f)
    paired = {(fn.name()[4:], x) for fn, x in points if fn.name().startswith("jac_")}
    order = iter(points)

    def call(fn: ca.Function, args: list[ca.SX]) -> ca.SX:
        seen, x_id = next(order)
        if seen.name() != fn.name():  # the replay visits the calls in _call_points' order
            raise RuntimeError(f"{f.name()}: call order changed ({seen.name()}, {fn.name()})")
        name = fn.name()
        jac = name.startswith("jac_")
        vj = combined(name[4:] if jac else name)
        if vj is None or not (jac or (name, x_id) in paired):
            return _nonzeros(fn.call(_split_args(fn, args)))
        K_in = fn.sparsity_in(0)
        K_out = fn.sparsity_in(1) if jac else fn.sparsity_out(0)
        if not (vj.n_in() == 1 and vj.n_out() == 2 and vj.sparsity_in(0) == K_in
                and vj.sparsity_out(0) == K_out
                and (not jac or vj.sparsity_out(1) == fn.sparsity_out(0))):  # fmt: skip
            raise ValueError(f"combined({name[4:] if jac else name!r}) = {vj.name()} does not "
                             "map its input to its value and Jacobian")  # fmt: skip
        x = ca.SX(K_in, ca.vertcat(*args[: K_in.nnz()]))
        y, J = vj.call([x])
        return _nonzeros([J] if jac else [y])

    return _rebuilt(f, _replay(f, call), merge=True)


def site_gradient(
    f: ca.Function,
    wrt: tuple[int, ...] = (0,),
    name: str | None = None,
    names_in: tuple[str, ...] | None = None,
    names_out: tuple[str, ...] | None = None,
    value_and_jacobian: Callable[[str], ca.Function | None] | None = None,
) -> ca.Function:
    """(inputs of ``f``) -> (J, dJ/d in_k for k in ``wrt``, dense columns) for the scalar SX
    Function ``f`` -> J: CasADi's reverse mode (``ca.gradient``), its derivative wrappers
    of the property kernel then made Jacobian calls (``forward_calls_to_jacobians``) and
    common subexpressions merged (``ca.cse``). CasADi's reverse sweep calls the kernel
    again for each wrapper's nominal outputs; after the rewrite and the merge those are the
    forward sweep's own value calls, so each property call of the cost costs one value and
    one Jacobian call. With ``value_and_jacobian`` (name of a called Function -> its
    combined value-and-Jacobian Function or None, e.g. ``kernel_c.value_and_jacobian``)
    each such pair is then one call (``merge_value_jacobian_calls``; the result then has no
    CasADi derivatives through those calls). Equal to ``ca.gradient`` to rounding (tested).
    ``names_in`` / ``names_out`` default to ``f``'s input names and ("J", "grad_<input
    name>", ...)."""
    if not f.is_a("SXFunction") or f.n_out() != 1 or f.nnz_out(0) != 1:
        raise ValueError(f"site_gradient needs an SX Function with one scalar output, got {f}")
    if not wrt or any(not 0 <= k < f.n_in() for k in wrt):
        raise ValueError(f"wrt: input indices in [0, {f.n_in() - 1}], got {wrt!r}")
    xs = f.sx_in()
    J = f.call(xs)[0]
    grads = [ca.densify(ca.gradient(J, xs[k])) for k in wrt]
    names_in = list(names_in or f.name_in())
    names_out = list(names_out or ["J", *(f"grad_{names_in[k]}" for k in wrt)])
    g = forward_calls_to_jacobians(ca.Function("g", xs, [J, *grads]))
    g = ca.Function(name or f"{f.name()}_grad", xs, ca.cse(g.call(xs)), names_in, names_out)
    return g if value_and_jacobian is None else merge_value_jacobian_calls(g, value_and_jacobian)
