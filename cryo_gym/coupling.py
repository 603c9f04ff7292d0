"""Closing the coupling of the four subsystems: v_{s->s'} = v_out(x, u, d, z) solved for z.

Every coupling signal is first a free symbol z. The signals are grouped into the strongly
connected components of their dependency graph (``strongly_connected``, Tarjan) and
closed in topological order (``close_coupling``): a signal that does not depend on itself
(a temperature read off an exchanger state, say) is substituted; a loop (the pressures and
flows of the HP and LP lines, which have no volume of their own, and what depends on them)
is solved by a fixed number of Newton steps on z = v_out(x, u, d, z) from the nominal
values in ``NEWTON_START``, written into the expression graph. The loop residual left by
the Newton steps is returned, scaled by ``SIGNAL_SCALE`` (1 bar, 10 g/s, 1 K).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import casadi as ca

from cryo_gym.parameters import BAR
from cryo_gym.subsystems import Signal

# Starting point of the Newton iterations on the algebraic loop (not a result: any point
# near normal operation converges; the residual is reported).
NEWTON_START: dict[str, float] = {
    "M_H[1->2]": 0.040, "M_C[1->2]": 0.040, "T_C[1->2]": 8.0,
    "T_H[2->1]": 9.5, "P_H[2->1]": 15.93 * BAR, "P_C[2->1]": 1.10 * BAR,
    "M_H[2->3]": 0.040, "M_C[2->3]": 0.070, "T_C[2->3]": 16.5, "P_C[2->4]": 1.10 * BAR,
    "T_H[3->2]": 20.6, "P_H[3->2]": 15.96 * BAR, "P_C[3->2]": 1.075 * BAR,
    "T_H[3->4]": 20.6, "P_H[3->4]": 15.96 * BAR,
    "M_C[4->2]": 0.030, "T_C[4->2]": 10.0, "M_H[4->3]": 0.030,
}  # fmt: skip
SIGNAL_SCALE = {"P": BAR, "M": 0.01, "T": 1.0}
"""Scale of a coupling signal by its kind (first letter: pressure Pa, flow kg/s,
temperature K): 1 bar, 10 g/s, 1 K."""


class Closure(NamedTuple):
    """The coupling closed: ``values`` signal -> its expression in (x, u, d); ``loop_blocks``
    the signals solved by Newton steps, one list per loop; ``loop_residuals`` the scaled
    |residual| of each loop after its Newton steps (NaN propagates)."""

    values: dict[Signal, Any]
    loop_blocks: list[list[Signal]]
    loop_residuals: list[Any]


def close_coupling(
    signals: list[Signal],
    out: dict[Signal, Any],
    z: dict[Signal, ca.SX],
    x: ca.SX,
    u: ca.SX,
    d: ca.SX,
    newton_iterations: int,
) -> Closure:
    """Close the coupling block by block (module docstring): ``out`` maps each signal to
    its sender's expression in (x, u, d, z), ``z`` each signal to its free symbol."""
    zval: dict[Signal, Any] = {}
    loop_blocks: list[list[Signal]] = []
    loop_residuals = []
    deps = {s: [o for o in signals if ca.depends_on(out[s], z[o])] for s in signals}
    for block in strongly_connected(signals, deps):
        known = list(zval)
        exprs = ca.substitute(
            [out[s] for s in block], [z[k] for k in known], [zval[k] for k in known]
        )
        if len(block) == 1 and block[0] not in deps[block[0]]:
            zval[block[0]] = exprs[0]
            continue
        loop_blocks.append(block)
        zb = ca.vertcat(*[z[s] for s in block])
        resid = zb - ca.vertcat(*exprs)
        G = ca.Function("loop", [zb, x, u, d], [resid, ca.jacobian(resid, zb)])
        zk = ca.DM([NEWTON_START[str(s)] for s in block])
        for _ in range(newton_iterations):
            r, Jr = G(zk, x, u, d)
            zk = zk - ca.solve(Jr, r)
        scales = ca.DM([SIGNAL_SCALE[s.name[0]] for s in block])
        r_scaled = ca.fabs(G(zk, x, u, d)[0] / scales)
        loop_residuals.append(r_scaled + 0.0 * ca.sum1(r_scaled))  # NaN propagates
        zval |= dict(zip(block, ca.vertsplit(zk)))
    return Closure(zval, loop_blocks, loop_residuals)


def strongly_connected(nodes: list[Signal], deps: dict[Signal, list[Signal]]) -> list[list[Signal]]:
    """Tarjan's algorithm: strongly connected components of ``deps`` (node -> the nodes it
    depends on), each listed after the components it depends on."""
    index: dict[Signal, int] = {}
    low: dict[Signal, int] = {}
    stack: list[Signal] = []
    on_stack: set[Signal] = set()
    result: list[list[Signal]] = []

    def visit(v: Signal) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in deps[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            result.append(sorted(comp, key=nodes.index))

    for v in nodes:
        if v not in index:
            visit(v)
    return result


__all__ = ["NEWTON_START", "SIGNAL_SCALE", "Closure", "close_coupling", "strongly_connected"]
