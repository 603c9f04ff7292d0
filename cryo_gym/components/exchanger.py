"""Counter-flow heat exchanger chain (NEF1, NEF2, NEF34), SimCryogenics cell model.

Each stream is a chain of N cells (volume V/N, pressure-drop coefficient K/N, metal mass
M/(2N) lumped with the fluid of the cell). The state of a cell is its outlet enthalpy:

    dh_out/dt = [m (h_in - h_out) + Q] / (rho V_cell + M_cell cp_Al(Tbar) / cp_He)

with rho, cp_He at the cell's mean state (mean pressure, mean enthalpy) and Tbar the mean
of the cell's inlet and outlet temperatures. Hot cell i faces cold cell j = N - 1 - i
(counter-current, 0-based), Q_hot_i = (UA/N) (Tbar_cold_j - Tbar_hot_i) = -Q_cold_j.
Pressure: P_out = P_in - (K/N) m per cell; no mass storage in the cells.

Options: constant UA (default, reference model) or flow-dependent UA, each side's
conductance 2 UA (m / m_nom)^0.8, the two sides in series (equal to UA at nominal flows).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from cryo_gym.components.stream import DomainChecks, Stream
from cryo_gym.parameters import ExchangerParams
from cryo_gym.properties import cp_aluminium

_FLOW_EPS = 1e-4  # kg/s, regularises (m/m_nom)^0.8 at zero flow


@dataclass
class ExchangerResult:
    """Outputs of one exchanger: outlet streams, state derivatives and diagnostics.

    hdot_hot, hdot_cold: lists of N state derivatives [J/kg/s] in flow order.
    Q_hot: heat received by each hot cell [W] (negative: the hot stream is cooled).
    E_rate_hot/E_rate_cold: energy-storage rate of each cell, m (h_in - h_out) + Q [W].
    T_hot/T_cold: outlet temperature of each cell [K].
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
) -> tuple[list[Stream], list[dict[str, Any]]]:
    """Outlet stream of each cell and the properties of its storage term (at the cell's
    mean state, or at its outlet state)."""
    outs: list[Stream] = []
    means: list[dict[str, Any]] = []
    up = inlet
    for i, h_out in enumerate(h_states):
        P_out = up.P - K / N * inlet.m
        props_out = table.props(P_out, h_out)
        checks.add(f"{label}[{i}] outlet", table.margin(P_out, h_out))
        if storage_state == "mean":
            means.append(table.props(0.5 * (up.P + P_out), 0.5 * (up.h + h_out)))
        else:
            means.append(dict(props_out))
        out = Stream(P_out, h_out, props_out["T"], inlet.m)
        means[-1]["T_bar"] = 0.5 * (up.T + out.T)
        means[-1]["h_in"] = up.h
        outs.append(out)
        up = out
    return outs, means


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
) -> ExchangerResult:
    """Evaluate exchanger ``p`` at cell states ``h_hot``, ``h_cold`` (N each, J/kg).

    ``hot_in``/``cold_in`` are the inlet streams (P Pa, h J/kg, T K, m kg/s >= 0);
    ``hot_table``/``cold_table`` the property tables of each side (HP/LP).
    ``storage_state``: where rho and cp_He of the storage term are taken, "mean" (the
    reference) or "outlet" (the cell's own state: one property evaluation per cell instead
    of two; steady states are identical, since the storage term is then zero).
    """
    N = p.N
    if len(h_hot) != N or len(h_cold) != N:
        raise ValueError(f"{p.name}: expected {N} cell states per side")
    if storage_state not in STORAGE_STATES:
        raise ValueError(f"storage_state must be one of {STORAGE_STATES}, got {storage_state!r}")
    hot, hot_mean = _side(
        hot_table, h_hot, hot_in, p.K_hot, N, checks, f"{p.name} hot", storage_state
    )
    cold, cold_mean = _side(
        cold_table, h_cold, cold_in, p.K_cold, N, checks, f"{p.name} cold", storage_state
    )
    ua = _ua_cell(p, hot_in.m, cold_in.m, flow_dependent_UA)
    Q_hot = [ua * (cold_mean[N - 1 - i]["T_bar"] - hot_mean[i]["T_bar"]) for i in range(N)]
    Q_cold = [-Q_hot[N - 1 - j] for j in range(N)]

    def rates(
        cells: list[Stream], means: list[dict[str, Any]], Q: list[Any], V: float, m: Any
    ) -> tuple[list[Any], list[Any]]:
        hdot, erate = [], []
        m_metal_cell = p.M_metal / (2 * N)
        for cell, mean, q in zip(cells, means, Q):
            e = m * (mean["h_in"] - cell.h) + q
            cap = mean["rho"] * V / N + m_metal_cell * cp_aluminium(mean["T_bar"]) / mean["cp"]
            hdot.append(e / cap)
            erate.append(e)
        return hdot, erate

    hdot_hot, e_hot = rates(hot, hot_mean, Q_hot, p.V_hot, hot_in.m)
    hdot_cold, e_cold = rates(cold, cold_mean, Q_cold, p.V_cold, cold_in.m)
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
    )
