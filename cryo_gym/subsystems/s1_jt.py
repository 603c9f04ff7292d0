"""S1, the Joule-Thomson cycle: NEF1, the JT valve CV155, the bath NS1 and its gas line.

Inputs u_1 = (NCR22_a [W], CV155 [%]); outputs y_1 = (LTB131 [%], TTb108 [K]);
disturbance NCR22_w [W]. Receives from S2: T_H, P_H (NEF2 hot outlet) and P_C (mixer
pressure). Sends to S2: M_H (JT flow drawn from NEF2 hot), M_C (bath gas returned to the
mixer) and T_C (its temperature, NEF1 cold outlet, TTb230).

States: the NEF1 cell outlet enthalpies (hot, cold; J/kg) and the bath (P [Pa], M [kg]).

Departures from the reference, and why:
- The bath gas line's 0.0486 m3 volume is not modelled; its two linear drops act in series.
  The line volume would carry a pressure mode of well under a second between two almost
  equal pressures (0.01 bar apart), adding stiffness and nothing visible at the tags.
- The CV155 inlet pressure depends on the NEF1 hot pressure drop, which depends on the
  CV155 flow: this small algebraic loop (loop gain < 1e-3) is closed by two fixed-point
  passes, leaving a relative flow error below 1e-9.
"""

from __future__ import annotations

from typing import Any

from cryo_gym.components.bath import bath
from cryo_gym.components.exchanger import counterflow_exchanger
from cryo_gym.components.line import flow, outlet_pressure
from cryo_gym.components.stream import DomainChecks, Stream
from cryo_gym.components.valve import valve_flow
from cryo_gym.parameters import DEFAULT_PARAMS, PlantParams
from cryo_gym.properties import hp, lp, saturation, saturation_margin
from cryo_gym.subsystems.base import Signal, Subsystem, SubsystemEquations, cell_states

_JT_FIXED_POINT_PASSES = 2


class S1JouleThomson(Subsystem):
    name = "S1"
    description = "Joule-Thomson cycle: NEF1, CV155, bath NS1 (LTB131, NCR22), gas line"
    input_names = ["NCR22_a", "CV155"]
    output_names = ["LTB131", "TTb108"]
    disturbance_names = ["NCR22_w"]
    v_in_spec = {"S2": ["T_H", "P_H", "P_C"]}
    v_out_spec = {"S2": ["M_H", "M_C", "T_C"]}

    def __init__(self, params: PlantParams = DEFAULT_PARAMS) -> None:
        super().__init__(params)
        self.state_names = cell_states("NEF1", params.NEF1.N) + ["P_bath", "M_bath"]

    def equations(
        self,
        x: dict[str, Any],
        u: dict[str, Any],
        v_in: dict[Signal, Any],
        d: dict[str, Any],
        checks: DomainChecks,
    ) -> SubsystemEquations:
        p = self.params
        HP, LP = hp(), lp()
        T_H, P_H, P_C = (v_in[Signal("S2", "S1", n)] for n in ("T_H", "P_H", "P_C"))
        P_b, M_b = x["P_bath"], x["M_bath"]
        h_hot = [x[f"h_NEF1_hot_{i}"] for i in range(p.NEF1.N)]
        h_cold = [x[f"h_NEF1_cold_{i}"] for i in range(p.NEF1.N)]

        # JT valve CV155 fed by the NEF1 hot outlet (isenthalpic expansion into the bath).
        h_jt = h_hot[-1]
        props_jt = HP.props(P_H, h_jt)
        m_jt = valve_flow(p.CV155, u["CV155"], P_H, P_b, props_jt["rho"], props_jt["gamma"])
        for _ in range(_JT_FIXED_POINT_PASSES):
            P_jt = outlet_pressure(P_H, p.NEF1.K_hot, m_jt)
            props_jt = HP.props(P_jt, h_jt)
            m_jt = valve_flow(p.CV155, u["CV155"], P_jt, P_b, props_jt["rho"], props_jt["gamma"])
        checks.add("CV155 inlet", HP.margin(P_jt, h_jt))

        # Saturated gas leaves the bath through the line drops and NEF1 cold to the mixer.
        sat = saturation(P_b)
        checks.add("bath saturation", saturation_margin(P_b))
        m_gas = flow(P_b, P_C, p.K_gas_line + p.NEF1.K_cold)
        h_H = HP.h_PT(P_H, T_H)
        checks.add("NEF1 hot inlet", HP.margin(P_H, h_H))
        # the saturated bath vapour reaches NEF1 cold after the line drop: its state there is
        # (P_line, h_V(P_bath)), slightly wet or superheated (T_sat(P_line) when wet)
        P_line = outlet_pressure(P_b, p.K_gas_line, m_gas)
        T_line = LP.props(P_line, sat["h_V"])["T"]
        sat_line = saturation(P_line)  # for the quality there (tag x_NEF1_cold_in, > 1: dry)
        checks.add("NEF1 cold inlet", LP.margin(P_line, sat["h_V"]))
        ex = counterflow_exchanger(
            p.NEF1,
            h_hot,
            h_cold,
            Stream(P_H, h_H, T_H, m_jt),
            Stream(P_line, sat["h_V"], T_line, m_gas),
            HP,
            LP,
            checks,
            p.flow_dependent_UA,
            p.storage_state,
            p.cell_law,
            p.exchanger_inventory,
        )
        Q_heat = d["NCR22_w"] + u["NCR22_a"]
        b = bath(p.V_bath, P_b, M_b, m_jt, h_jt, m_gas, Q_heat)
        x_jt = (h_jt - sat["h_L"]) / (sat["h_V"] - sat["h_L"])

        xdot = {f"h_NEF1_hot_{i}": ex.hdot_hot[i] for i in range(p.NEF1.N)}
        xdot |= {f"h_NEF1_cold_{i}": ex.hdot_cold[i] for i in range(p.NEF1.N)}
        xdot |= {"P_bath": b.Pdot, "M_bath": b.Mdot}
        y = {"LTB131": b.LTB131, "TTb108": props_jt["T"]}
        tags = {
            "LTB131": b.LTB131,
            "TTb108": props_jt["T"],
            "TTb230": ex.cold_out.T,
            "x_NEF1_cold_in": (sat["h_V"] - sat_line["h_L"]) / (sat_line["h_V"] - sat_line["h_L"]),
            "P_bath": P_b,
            "PTb218": P_b,  # estimate: the bath pressure (see docs/plant.md)
            "T_bath": sat["T"],
            "M_bath": M_b,
            "level_geometric": b.level_geometric,
            "m_jt": m_jt,
            "m_gas": m_gas,
            "P_jt_in": P_jt,
            "x_jt": x_jt,
            "Q_bath": Q_heat,
            "Q_NEF1": -sum(ex.Q_hot),
        }
        tags |= ex.cell_tags("NEF1")
        tags["M_NEF1"] = ex.M_hot + ex.M_cold
        energy = {
            "stored": sum(ex.E_rate_hot) + sum(ex.E_rate_cold) + b.E_rate,
            "mass_stored": b.Mdot + ex.Mdot,
        }
        v_out = {
            Signal("S1", "S2", "M_H"): ex.m_hot_in,  # m_jt unless the cells store helium
            Signal("S1", "S2", "M_C"): ex.m_cold_out,
            Signal("S1", "S2", "T_C"): ex.cold_out.T,
        }
        return SubsystemEquations(xdot=xdot, y=y, v_out=v_out, tags=tags, energy=energy)
