"""Counter-flow heat exchanger chain (NEF1, NEF2, NEF34) in N cells per stream.

Each stream is a chain of N cells (volume V/N, pressure-drop coefficient K/N, metal mass
M/(2N) lumped with the fluid of the cell). The state of a cell is its outlet enthalpy:

    dh_out/dt = [m (h_in - h_out) + Q] / (rho V_cell + M_cell cp_Al(Tbar) / cp_He)

with rho, cp_He at the cell's mean state (mean pressure, mean enthalpy) and Tbar the mean
of the cell's inlet and outlet temperatures. Hot cell i faces cold cell j = N - 1 - i
(counter-current, 0-based). Pressure: P_out = P_in - (K/N) m per cell; no mass storage.

Cell law (``cell_law``). Each facing pair is a counter-flow exchanger of conductance UA/N
whose heat follows from the pair's two *inlet* temperatures by the effectiveness law

    Q = G dT_in / (1 + G / C_max),   G = UA_cell phi(UA_cell (1/C_min - 1/C_max)),
    phi(x) = (1 - exp(-x)) / x,

the counter-flow effectiveness eps C_min dT_in written without its 0/0 at balanced flows
(eps <= 1 for any conductance). The laws differ in the capacity rates C and the conductance:

- ``"eps_ntu_profile"`` (default): each stream's capacity rate is its cell's own
  enthalpy-averaged cp, C = m (h_in - h_out) / (T_in - T_out) over the cell, and the
  conductance is scaled by the shape of the temperature difference along the pair,

      F = (dT_a + 4 dT_m + dT_b) / (3 (dT_a + dT_b)),

  the Simpson mean of the difference over its trapezoid mean, with dT_a, dT_b the
  differences at the pair's two ends and dT_m the difference between the two cells' mean
  states (the mean pressure and enthalpy of each cell, whose properties the storage term
  already evaluates; no property call more, one per cell with ``storage_state="outlet"``).
  At a steady state the constant-cp exchanger with those capacity rates then has the
  cell's own end temperatures, and F corrects its log-mean difference for the curvature
  that a varying cp gives the profile: Q = UA_cell LMTD F approximates the counter-flow
  integral UA_cell = int dQ / dT. For constant cp, F = 1 and the capacity rates are the
  secant law's: the two laws coincide. Where a pair's inlets are within a few tenths of a
  kelvin (a pinch, or the reversed heat flow of a pinched cold end; the heat there is
  nil), the capacity rates blend into the secant law's, weight dT_in^2 / (dT_in^2 +
  dT_p^2), dT_p = 0.3 K: a cell's own secant degenerates there (C = m dh / dT of a stream
  whose temperature barely changes, or changes with its pressure in the two-phase bath
  return), and with it the steady-state equations. F is bounded to (0.5, 1.5) and tends to
  1 as the pair's temperature differences vanish. 3 cells per stream are converged over
  the operating envelope (docs/plant.md, cell convergence).
- ``"eps_ntu"`` (the previous default): the capacity rates are secants over the pair's
  span, C_hot = m_hot (h_hot_in - h_hot(T_cold_in)) / dT_in and the same for the cold side,
  with h(T) from the tables linearised at the stream's own outlet state (its cp there), and
  F = 1. So Q never exceeds what either stream can exchange before reaching the other
  inlet's temperature (eps <= 1): at steady state a hot outlet never falls below the facing
  cold inlet, a cold outlet never rises above the facing hot inlet, and the heat always
  flows from the warmer inlet (no temperature cross, by construction; see ``_pair_heat``).
  For constant cp a chain of such cells is exactly the counter-flow exchanger for any N;
  with the helium cp, the linearisation and the profile leave 3 cells unconverged inside
  the chain (docs/plant.md). ``"eps_ntu_profile"`` keeps the no-cross property at steady
  state: with the cell's own secant, Q <= C_min dT_in is the same bound (and where the
  capacity rates blend, at a pinch, the cells cross by no more than a few mK; tested).
- ``"mean_temperature"``: the SimCryogenics reference law, Q_hot_i = (UA/N) (Tbar_cold_j -
  Tbar_hot_i), which needs many cells to converge and lets temperatures cross at small
  JT flows (kept for comparison).

Options: constant UA (default, reference model) or flow-dependent UA, each side's
conductance 2 UA (m / m_nom)^0.8, the two sides in series (equal to UA at nominal flows).

Helium inventory (``inventory=True``, default off as in the reference model): each cell
holds M = rho(P_out, h_out) V_cell of helium. With the cell's pressure taken as
quasi-steady (the pressure network has no volume; dP/dt is neglected in the mass balance),
the balances of a cell are

    dM/dt = V_cell (drho/dh)_P dh_out/dt = m_in - m_out
    (rho V_cell + M_cell cp_Al / cp_He) dh_out/dt = m_in (h_in - h_out) + Q

(the enthalpy form of the energy balance, exact with the mass balance above). The cold side
is solved forward from its inlet flow, the hot side backward from its outlet flow (the
downstream demand); the cell law's capacity rates use the side's boundary flow.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

from cryo_gym.components.stream import DomainChecks, Stream
from cryo_gym.parameters import ExchangerParams
from cryo_gym.properties import cp_aluminium

_FLOW_EPS = 1e-4  # kg/s, regularises (m/m_nom)^0.8 at zero flow
_C_FLOOR = 1e-6  # W/K, smallest capacity rate of the eps-NTU law (a stream at zero flow)
_DT_SECANT = 1e-4  # K, below this inlet difference the secant cp is the inlet's cp
_DT_SPAN = 1e-3  # K, regularises a cell's own secant cp (its 0/0 at zero span)
_DT_PINCH = 0.3  # K, inlet difference below which the profile law blends into the secant law
_DT_PROFILE = 0.01  # K, temperature difference below which the profile factor tends to 1
_PROFILE_MAX = 0.5  # bound of |F - 1|
CELL_LAWS = ("eps_ntu_profile", "eps_ntu", "mean_temperature")


@dataclass
class ExchangerResult:
    """Outputs of one exchanger: outlet streams, state derivatives and diagnostics.

    hdot_hot, hdot_cold: lists of N state derivatives [J/kg/s] in flow order.
    Q_hot: heat received by each hot cell [W] (negative: the hot stream is cooled).
    E_rate_hot/E_rate_cold: energy-storage rate of each cell, m (h_in - h_out) + Q [W].
    T_hot/T_cold: outlet temperature of each cell [K]; T_hot_in/T_cold_in the inlets'.
    m_hot_in/m_cold_out: flows [kg/s] at the hot inlet and the cold outlet (equal to the
    side's flow without inventory); M_hot/M_cold: helium held by each side [kg] (at the
    cell states); Mdot: rate of change of the held helium [kg/s] (0 without inventory).
    """

    hot_out: Stream
    cold_out: Stream
    hdot_hot: list[Any]
    hdot_cold: list[Any]
    Q_hot: list[Any]
    E_rate_hot: list[Any]
    E_rate_cold: list[Any]
    T_hot: list[Any]
    T_cold: list[Any]
    T_hot_in: Any = None
    T_cold_in: Any = None
    m_hot_in: Any = None
    m_cold_out: Any = None
    M_hot: Any = None
    M_cold: Any = None
    Mdot: Any = 0.0

    def cell_tags(self, name: str) -> dict[str, Any]:
        """Inlet and cell outlet temperatures [K] as tags T_<name>_<side>_in / _<i>."""
        tags = {f"T_{name}_hot_in": self.T_hot_in, f"T_{name}_cold_in": self.T_cold_in}
        tags |= {f"T_{name}_hot_{i}": T for i, T in enumerate(self.T_hot)}
        tags |= {f"T_{name}_cold_{i}": T for i, T in enumerate(self.T_cold)}
        return tags


def _ua_cell(p: ExchangerParams, m_hot: Any, m_cold: Any, flow_dependent: bool) -> Any:
    ua = p.UA / p.N
    if not flow_dependent:
        return ua

    def side(m: Any, m_nom: float) -> Any:
        return 2.0 * ua * ((m**2 + _FLOW_EPS**2) / m_nom**2) ** 0.4

    ua_h, ua_c = side(m_hot, p.m_hot_nom), side(m_cold, p.m_cold_nom)
    return ua_h * ua_c / (ua_h + ua_c)


STORAGE_STATES = ("mean", "outlet")


def _side(
    table: Any,
    h_states: list[Any],
    inlet: Stream,
    K: float,
    N: int,
    checks: DomainChecks,
    label: str,
    storage_state: str,
    mean_T: bool = False,
) -> tuple[list[Stream], list[dict[str, Any]]]:
    """Outlet stream of each cell and the properties of its storage term (at the cell's
    mean state, or at its outlet state); ``T_mean`` the temperature at the cell's mean state
    (mean pressure and enthalpy) if ``mean_T`` or the storage term is taken there."""
    outs: list[Stream] = []
    means: list[dict[str, Any]] = []
    up = inlet
    for i, h_out in enumerate(h_states):
        P_out = up.P - K / N * inlet.m
        props_out = table.props(P_out, h_out)
        checks.add(f"{label}[{i}] outlet", table.margin(P_out, h_out))
        if storage_state == "mean":
            means.append(table.props(0.5 * (up.P + P_out), 0.5 * (up.h + h_out)))
            means[-1]["T_mean"] = means[-1]["T"]
        else:
            means.append(dict(props_out))
            if mean_T:
                means[-1]["T_mean"] = table.props(0.5 * (up.P + P_out), 0.5 * (up.h + h_out))["T"]
        out = Stream(P_out, h_out, props_out["T"], inlet.m)
        means[-1]["T_bar"] = 0.5 * (up.T + out.T)
        means[-1]["h_in"] = up.h
        means[-1]["rho_cell"] = props_out["rho"]
        means[-1]["cp_cell"] = props_out["cp"]
        outs.append(out)
        up = out
    return outs, means


def _phi(x: Any) -> Any:
    """(1 - exp(-x)) / x for x >= 0, with its limit 1 - x/2 near 0."""
    small = x < 1e-8
    return ca.if_else(small, 1.0 - 0.5 * x, -ca.expm1(-x) / ca.if_else(small, 1.0, x))


def _profile_factor(dT_a: Any, dT_m: Any, dT_b: Any) -> Any:
    """F = (dT_a + 4 dT_m + dT_b) / (3 (dT_a + dT_b)), the Simpson over the trapezoid mean
    of a pair's temperature difference (ends a, b, middle m), written as 1 + r with r =
    (2/3) (dT_m - dT_avg) / dT_avg (dT_avg the ends' mean): r tends to 0 as dT_avg falls
    below _DT_PROFILE (a pinch: no profile to speak of, and no 0/0) and is bounded smoothly
    to |r| < _PROFILE_MAX (the identity to 1e-4 relative for |r| < 0.16)."""
    dT_avg = 0.5 * (dT_a + dT_b)
    r = (2.0 / 3.0) * (dT_m - dT_avg) * dT_avg / (dT_avg**2 + _DT_PROFILE**2)
    return 1.0 + r / (1.0 + (r / _PROFILE_MAX) ** 8) ** 0.125


def _own_secant(h_in: Any, h_out: Any, T_in: Any, T_out: Any, cp: Any) -> Any:
    """A cell's own secant cp, (h_in - h_out) / (T_in - T_out) [J/kg/K], tending to ``cp``
    as the cell's span vanishes (regularised over _DT_SPAN)."""
    dT = T_in - T_out
    return ((h_in - h_out) * dT + _DT_SPAN**2 * cp) / (dT**2 + _DT_SPAN**2)


def _pair_heat(
    ua: Any,
    hot: Stream,
    cold: Stream,
    hot_out: Stream,
    cold_out: Stream,
    hot_cell: dict[str, Any],
    cold_cell: dict[str, Any],
    own_secants: bool = False,
) -> Any:
    """Heat [W] from the hot to the cold stream of a counter-flow cell pair with inlets
    ``hot``/``cold`` and outlets (the cell states) ``hot_out``/``cold_out``, conductance
    ``ua`` [W/K]: eps-NTU with secant capacity rates. The enthalpy each stream would have at
    the other inlet's temperature is the table's, linearised at the stream's own outlet
    state (h_out + cp_out (T - T_out)): exact where it matters, as the outlet approaches
    that temperature, and no property call beyond the cell's own (an h(P, T) call per side
    and pair instead doubled the cost of a plant step). At a steady state the hot outlet
    then stays at or above the facing cold inlet, exactly: m (h_in - h_out) = Q <= m (h_in -
    h_out - cp_out (T_cold_in - T_out)) means T_out >= T_cold_in; the same holds for the
    cold outlet against the facing hot inlet.

    ``own_secants`` (the profile law): the capacity rates are each cell's own secant cp
    over its inlet -> outlet span instead, blended into the pair secants above where the
    inlets are within about _DT_PINCH (see the module docstring). With the cell's own
    secant, m (h_in - h_out) = Q <= C dT_in at a steady state is again T_out >= T_cold_in
    (C_min side; the C_max side follows, its change being the smaller)."""
    dT = hot.T - cold.T
    tiny = ca.fabs(dT) < _DT_SECANT
    dT_safe = ca.if_else(tiny, 1.0, dT)
    h_hot_at_cold = hot_out.h + hot_cell["cp_cell"] * (cold.T - hot_out.T)
    h_cold_at_hot = cold_out.h + cold_cell["cp_cell"] * (hot.T - cold_out.T)
    cp_h = ca.if_else(tiny, hot_cell["cp"], (hot.h - h_hot_at_cold) / dT_safe)
    cp_c = ca.if_else(tiny, cold_cell["cp"], (h_cold_at_hot - cold.h) / dT_safe)
    if own_secants:
        w = dT**2 / (dT**2 + _DT_PINCH**2)
        own_h = _own_secant(hot.h, hot_out.h, hot.T, hot_out.T, cp_h)
        own_c = _own_secant(cold_out.h, cold.h, cold_out.T, cold.T, cp_c)
        cp_h = w * own_h + (1.0 - w) * cp_h
        cp_c = w * own_c + (1.0 - w) * cp_c
    C_h = ca.fmax(hot.m * cp_h, _C_FLOOR)
    C_c = ca.fmax(cold.m * cp_c, _C_FLOOR)
    C_min, C_max = ca.fmin(C_h, C_c), ca.fmax(C_h, C_c)
    G = ua * _phi(ua * (1.0 / C_min - 1.0 / C_max))
    return G * dT / (1.0 + G / C_max)


def counterflow_exchanger(
    p: ExchangerParams,
    h_hot: list[Any],
    h_cold: list[Any],
    hot_in: Stream,
    cold_in: Stream,
    hot_table: Any,
    cold_table: Any,
    checks: DomainChecks,
    flow_dependent_UA: bool = False,
    storage_state: str = "mean",
    cell_law: str = "eps_ntu_profile",
    inventory: bool = False,
) -> ExchangerResult:
    """Evaluate exchanger ``p`` at cell states ``h_hot``, ``h_cold`` (N each, J/kg).

    ``hot_in``/``cold_in`` are the inlet streams (P Pa, h J/kg, T K, m kg/s >= 0);
    ``hot_table``/``cold_table`` the property tables of each side (HP/LP).
    ``storage_state``: where rho and cp_He of the storage term are taken, "mean" (the
    reference) or "outlet" (the cell's own state: one property evaluation per cell instead
    of two; steady states are identical, since the storage term is then zero).
    ``cell_law``: "eps_ntu_profile" (default), "eps_ntu" (the previous default) or
    "mean_temperature" (see the module docstring).
    ``inventory``: the cells store helium (see the module docstring); then ``hot_in.m`` is
    the hot side's *outlet* flow (the demand downstream) and ``cold_in.m`` the cold side's
    inlet flow, and the result's ``m_hot_in``/``m_cold_out`` are the flows at the other ends.
    """
    N = p.N
    if len(h_hot) != N or len(h_cold) != N:
        raise ValueError(f"{p.name}: expected {N} cell states per side")
    if storage_state not in STORAGE_STATES:
        raise ValueError(f"storage_state must be one of {STORAGE_STATES}, got {storage_state!r}")
    if cell_law not in CELL_LAWS:
        raise ValueError(f"cell_law must be one of {CELL_LAWS}, got {cell_law!r}")
    profile = cell_law == "eps_ntu_profile"
    hot, hot_mean = _side(
        hot_table, h_hot, hot_in, p.K_hot, N, checks, f"{p.name} hot", storage_state, profile
    )
    cold, cold_mean = _side(
        cold_table, h_cold, cold_in, p.K_cold, N, checks, f"{p.name} cold", storage_state,
        profile,
    )  # fmt: skip
    ua = _ua_cell(p, hot_in.m, cold_in.m, flow_dependent_UA)
    if cell_law == "mean_temperature":
        Q_hot = [ua * (cold_mean[N - 1 - i]["T_bar"] - hot_mean[i]["T_bar"]) for i in range(N)]
    else:
        hot_ins = [hot_in, *hot[:-1]]
        cold_ins = [cold_in, *cold[:-1]]
        Q_hot = []
        for i in range(N):
            j = N - 1 - i
            ua_pair = ua
            if profile:  # ends: hot inlet against cold outlet, hot outlet against cold inlet
                ua_pair = ua * _profile_factor(
                    hot_ins[i].T - cold[j].T,
                    hot_mean[i]["T_mean"] - cold_mean[j]["T_mean"],
                    hot[i].T - cold_ins[j].T,
                )
            Q_hot.append(
                -_pair_heat(ua_pair, hot_ins[i], cold_ins[j], hot[i], cold[j], hot_mean[i],
                            cold_mean[j], own_secants=profile)
            )  # fmt: skip
    Q_cold = [-Q_hot[N - 1 - j] for j in range(N)]

    m_metal_cell = p.M_metal / (2 * N)

    def cap(mean: dict[str, Any], V: float) -> Any:
        rho = mean["rho_cell"] if inventory else mean["rho"]
        return rho * V / N + m_metal_cell * cp_aluminium(mean["T_bar"]) / mean["cp"]

    def rates(
        cells: list[Stream], means: list[dict[str, Any]], Q: list[Any], V: float, m: Any
    ) -> tuple[list[Any], list[Any]]:
        hdot, erate = [], []
        for cell, mean, q in zip(cells, means, Q):
            e = m * (mean["h_in"] - cell.h) + q
            hdot.append(e / cap(mean, V))
            erate.append(e)
        return hdot, erate

    if not inventory:
        hdot_hot, e_hot = rates(hot, hot_mean, Q_hot, p.V_hot, hot_in.m)
        hdot_cold, e_cold = rates(cold, cold_mean, Q_cold, p.V_cold, cold_in.m)
        m_hot_in, m_cold_out, mdot_hot, mdot_cold = hot_in.m, cold_in.m, [], []
    else:
        # cold side, forward from its known inlet flow: m_out = m_in - V drho/dh|_P hdot
        hdot_cold, e_cold, mdot_cold = [], [], []
        m = cold_in.m
        for cell, mean, q in zip(cold, cold_mean, Q_cold):
            c = cap(mean, p.V_cold)
            hd = (m * (mean["h_in"] - cell.h) + q) / c
            md = p.V_cold / N * cold_table.drho_dh(cell.P, cell.h) * hd
            hdot_cold.append(hd)
            mdot_cold.append(md)
            e_cold.append(m * mean["h_in"] - (m - md) * cell.h + q)
            m = m - md
        m_cold_out = m
        # hot side, backward from its known outlet flow: each cell's inlet flow solves
        # m_in = m_out + a (m_in dh + Q) / cap (a = V_cell drho/dh|_P), linear in m_in
        hdot_hot, e_hot, mdot_hot = [None] * N, [None] * N, [None] * N
        m = hot_in.m
        for i in reversed(range(N)):
            cell, mean, q = hot[i], hot_mean[i], Q_hot[i]
            c = cap(mean, p.V_hot)
            a = p.V_hot / N * hot_table.drho_dh(cell.P, cell.h)
            dh = mean["h_in"] - cell.h
            m_in = (m + a * q / c) / (1.0 - a * dh / c)
            hdot_hot[i] = (m_in * dh + q) / c
            mdot_hot[i] = a * hdot_hot[i]
            e_hot[i] = m_in * mean["h_in"] - m * cell.h + q
            m = m_in
        m_hot_in = m
    return ExchangerResult(
        hot_out=hot[-1],
        cold_out=cold[-1],
        hdot_hot=hdot_hot,
        hdot_cold=hdot_cold,
        Q_hot=Q_hot,
        E_rate_hot=e_hot,
        E_rate_cold=e_cold,
        T_hot=[c.T for c in hot],
        T_cold=[c.T for c in cold],
        T_hot_in=hot_in.T,
        T_cold_in=cold_in.T,
        m_hot_in=m_hot_in,
        m_cold_out=m_cold_out,
        M_hot=sum(mn["rho_cell"] for mn in hot_mean) * p.V_hot / N,
        M_cold=sum(mn["rho_cell"] for mn in cold_mean) * p.V_cold / N,
        Mdot=sum(mdot_hot) + sum(mdot_cold),
    )
