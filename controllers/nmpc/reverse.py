"""Reverse-mode gradient of an SX cost whose graph calls external functions, each call's
derivative taken from its Jacobian at the forward sweep's own outputs.

CasADi's SX reverse mode differentiates a call of an external function (the compiled helium
property kernel, ``cryo_gym.properties.kernel_c``) through the external's reverse wrapper,
which calls the external again for its nominal outputs before its Jacobian: every property
value the reverse sweep needs is computed twice (S1's local cost: about 440 kernel calls in
the forward sweep and 416 value calls again in the reverse one, besides the Jacobians).
``gradient_function`` builds the same gradient with one reverse sweep over the instructions
of the cost's SX function, written out here: each call contributes J^T adj(y) with
J = ``jacobian()`` of the called function evaluated at the call's inputs and at the outputs
the forward sweep already holds; every other operation contributes its partial derivatives
(CasADi's own: ``ca.gradient`` of the operation on fresh symbols). The result is an SX
function (x, p) -> (J, dJ/dx), common subexpressions merged, equal to ``ca.gradient`` to
rounding (the adjoint sums are formed in another order).
"""

from __future__ import annotations

import casadi as ca

REVERSE_VERSION = 2
"""Bumped when the sweep changes (part of the cache key of the gradients built with it)."""
_CALL_OUTPUT = -1  # kind of a node holding nonzero i of a call's outputs
_NO_DERIVATIVE = {ca.OP_CONST, ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_PARAMETER}


class _Partials:
    """Partial derivatives of one SX operation on its arguments, per operation code."""

    def __init__(self) -> None:
        self._fn: dict[tuple[int, int], ca.Function] = {}

    def __call__(self, op: int, args: list[ca.SX]) -> list[ca.SX]:
        key = (op, len(args))
        if key not in self._fn:
            s = [ca.SX.sym(f"a{i}") for i in range(len(args))]
            self._fn[key] = ca.Function(f"d_op{op}", s, [ca.gradient(_apply(op, s), v) for v in s])
        out = self._fn[key](*args)
        return list(out) if len(args) > 1 else [out]


def _apply(op: int, args: list[ca.SX]) -> ca.SX:
    return ca.SX.binary(op, args[0], args[1]) if len(args) == 2 else ca.SX.unary(op, args[0])


def _is_zero(e: ca.SX) -> bool:
    return e.nnz() == 0 or bool(e.is_zero())


def gradient_function(
    f: ca.Function,
    name: str | None = None,
    names_in: tuple[str, str] = ("z", "p"),
    names_out: tuple[str, ...] = ("J", "grad"),
    wrt_p: bool = False,
) -> ca.Function:
    """(x, p) -> (J, dJ/dx) for the scalar SX function ``f`` (x, p) -> J: the forward sweep
    of ``f`` rebuilt instruction by instruction, then the reverse sweep of the module
    docstring (calls differentiated through their Jacobians, not evaluated again).
    ``wrt_p``: a third output dJ/dp (the same sweep; for a Jacobian with respect to every
    input, as ``casadi.external`` expects of a ``jac_`` function)."""
    if not f.is_a("SXFunction") or f.n_in() != 2 or f.n_out() != 1 or f.nnz_out(0) != 1:
        raise ValueError("f must be an SX Function (x, p) -> scalar J")
    x_in = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(2)]
    nz_in = [ca.vertsplit(x.nz[:]) if x.nnz() else [] for x in x_in]
    isx = f.instructions_sx()
    work: dict[int, int] = {}  # work-vector slot -> node holding it now
    nodes: list[ca.SX] = []  # node -> SX scalar (for a call node: None)
    deps: list[tuple[int, ...]] = []  # node -> its argument nodes
    kinds: list[tuple] = []  # node -> (op, ...)
    out_node = -1

    def new(expr: ca.SX | None, dep: tuple[int, ...], kind: tuple) -> int:
        nodes.append(expr)
        deps.append(dep)
        kinds.append(kind)
        return len(nodes) - 1

    for k in range(f.n_instructions()):
        op, ins, outs = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_CONST:
            work[outs[0]] = new(ca.SX(f.instruction_constant(k)), (), (op,))
        elif op == ca.OP_INPUT:
            work[outs[0]] = new(nz_in[ins[0]][ins[1]], (), (op, ins[0], ins[1]))
        elif op == ca.OP_OUTPUT:
            out_node = work[ins[0]]
        elif op == ca.OP_CALL:
            fn = isx[k].which_function()
            dep = tuple(work[i] for i in ins)
            args, pos = [], 0
            for j in range(fn.n_in()):  # the call's inputs: their nonzeros, input by input
                sp = fn.sparsity_in(j)
                nz = [nodes[d] for d in dep[pos : pos + sp.nnz()]]
                args.append(ca.SX(sp, ca.vertcat(*nz)) if nz else ca.SX(sp))
                pos += sp.nnz()
            res = fn.call(args)
            flat = [e for r in res for e in ca.vertsplit(r.nz[:]) if r.nnz()]
            outputs: list[tuple[int, int]] = []
            call = new(None, dep, (op, fn, args, res, outputs))
            for i, w in enumerate(outs):
                if w >= 0:
                    work[w] = new(flat[i], (call,), (_CALL_OUTPUT, i))
                    outputs.append((work[w], i))
        else:
            dep = tuple(work[i] for i in ins)
            work[outs[0]] = new(_apply(op, [nodes[d] for d in dep]), dep, (op,))
    if out_node < 0:
        raise ValueError("f has no output instruction")
    partials = _Partials()
    adj: dict[int, list[ca.SX]] = {out_node: [ca.SX(1.0)]}
    grad: list[list[list[ca.SX]]] = [[[] for _ in v] for v in nz_in]
    for n in range(len(nodes) - 1, -1, -1):
        kind = kinds[n]
        op = kind[0]
        if op == ca.OP_CALL:
            _call_adjoint(kind[1], kind[2], kind[3], kind[4], deps[n], adj)
            continue
        if op == _CALL_OUTPUT or n not in adj:
            continue  # a call's outputs are gathered at the call
        a = ca.sum1(ca.vertcat(*adj.pop(n)))
        if op == ca.OP_INPUT:
            grad[kind[1]][kind[2]].append(a)
            continue
        if op in _NO_DERIVATIVE:
            continue
        for d, pd in zip(deps[n], partials(op, [nodes[d] for d in deps[n]])):
            if not _is_zero(pd):
                adj.setdefault(d, []).append(pd * a)
    g = [
        ca.densify(ca.SX(f.sparsity_in(i), ca.vertcat(*[ca.sum1(ca.vertcat(*c)) if c
                                                        else ca.SX(0.0) for c in grad[i]])))
        for i in range(1 + wrt_p)
    ]  # fmt: skip
    names_out = tuple(names_out) + (("grad_p",) if wrt_p and len(names_out) == 2 else ())
    return ca.Function(
        name or f"{f.name()}_grad", x_in, ca.cse([nodes[out_node], *g]), list(names_in),
        list(names_out),
    )  # fmt: skip


def _call_adjoint(
    fn: ca.Function,
    args: list[ca.SX],
    res: list[ca.SX],
    outputs: list[tuple[int, int]],
    dep: tuple[int, ...],
    adj: dict[int, list[ca.SX]],
) -> None:
    """Adds J^T adj(y) of the call y = fn(args) to the adjoints of its argument nodes ``dep``
    (the nonzeros of ``args``, input by input), J from ``fn.jacobian()`` at ``args`` and the
    call's own outputs ``res`` (no re-evaluation)."""
    n_out = [fn.sparsity_out(i).nnz() for i in range(fn.n_out())]
    starts = [sum(n_out[:i]) for i in range(fn.n_out())]
    seed: dict[int, ca.SX] = {}
    for m, i in outputs:
        if m in adj:
            seed[i] = ca.sum1(ca.vertcat(*adj.pop(m)))
    if not seed:
        return
    if not fn.is_a("External"):  # e.g. a forward-derivative wrapper: its own reverse mode
        seeds, pos = [], 0
        for i in range(fn.n_out()):
            sp = fn.sparsity_out(i)
            nz = [seed.get(starts[i] + r, ca.SX(0.0)) for r in range(sp.nnz())]
            seeds.append(ca.SX(sp, ca.vertcat(*nz)) if nz else ca.SX(sp))
        rev = fn.reverse(1).call(list(args) + list(res) + seeds)
        for j in range(fn.n_in()):
            r = ca.project(rev[j], fn.sparsity_in(j))  # the adjoint on the input's nonzeros
            for e in ca.vertsplit(r.nz[:]) if r.nnz() else []:
                if not _is_zero(e):
                    adj.setdefault(dep[pos], []).append(e)
                pos += 1
        return
    blocks = fn.jacobian().call(list(args) + list(res))
    pos = 0
    for j in range(fn.n_in()):
        sp_in = fn.sparsity_in(j)
        cols = sp_in.find()
        for c, col in enumerate(cols):
            terms = []
            for i in range(fn.n_out()):
                rows = fn.sparsity_out(i).find()
                B = blocks[i * fn.n_in() + j]
                for r, row in enumerate(rows):
                    s = seed.get(starts[i] + r)
                    if s is None:
                        continue
                    e = B[row, col]
                    if not _is_zero(e):
                        terms.append(e * s)
            if terms:
                adj.setdefault(dep[pos + c], []).append(ca.sum1(ca.vertcat(*terms)))
        pos += len(cols)
