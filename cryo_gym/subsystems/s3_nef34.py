"""S3: the warm exchanger NEF34. No input; output y_3 = M_out (the constrained return flow).

The hot side is fed by the HP supply (P_hp_in, T_hp_in: boundary conditions); the cold side
returns to the compressors at P_lp_out. Receives from S2: M_H (JT branch flow), M_C and T_C
(NEF2 cold outlet); from S4: M_H (turbine branch flow). Sends to S2: T_H, P_H (NEF34 hot
outlet) and P_C (NEF34 cold inlet pressure); to S4: T_H, P_H (the turbine branch inlet).

States: the NEF34 cell outlet enthalpies (hot, cold; J/kg).
"""

from __future__ import annotations

from typing import Any

from cryo_gym.components.exchanger import counterflow_exchanger
from cryo_gym.components.line import inlet_pressure
from cryo_gym.components.split import inlet_flow
from cryo_gym.components.stream import DomainChecks, Stream
from cryo_gym.parameters import DEFAULT_PARAMS, PlantParams
from cryo_gym.properties import hp, lp
from cryo_gym.subsystems.base import Signal, Subsystem, SubsystemEquations, cell_states


class S3Nef34(Subsystem):
    name = "S3"
    description = "NEF34, warm exchanger between the HP supply and the LP return"
    input_names: list[str] = []
    output_names = ["M_out"]
    disturbance_names: list[str] = []
    v_in_spec = {"S2": ["M_H", "M_C", "T_C"], "S4": ["M_H"]}
    v_out_spec = {"S2": ["T_H", "P_H", "P_C"], "S4": ["T_H", "P_H"]}

    def __init__(self, params: PlantParams = DEFAULT_PARAMS) -> None:
        super().__init__(params)
        self.state_names = cell_states("NEF34", params.NEF34.N) + []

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
        M_H2 = v_in[Signal("S2", "S3", "M_H")]
        M_C2 = v_in[Signal("S2", "S3", "M_C")]
        T_C2 = v_in[Signal("S2", "S3", "T_C")]
        M_H4 = v_in[Signal("S4", "S3", "M_H")]

        m_total = inlet_flow([M_H2, M_H4])  # the split after NEF34 hot feeds both branches
        h_hp_in = float(HP.h_PT(p.P_hp_in, p.T_hp_in))  # a boundary constant
        P_c_in = inlet_pressure(p.P_lp_out, p.NEF34.K_cold, M_C2)
        h_c_in = LP.h_PT(P_c_in, T_C2)
        checks.add("NEF34 cold inlet", LP.margin(P_c_in, h_c_in))
        ex = counterflow_exchanger(
            p.NEF34,
            [x[f"h_NEF34_hot_{i}"] for i in range(p.NEF34.N)],
            [x[f"h_NEF34_cold_{i}"] for i in range(p.NEF34.N)],
            Stream(p.P_hp_in, h_hp_in, p.T_hp_in, m_total),
            Stream(P_c_in, h_c_in, T_C2, M_C2),
            HP,
            LP,
            checks,
            p.flow_dependent_UA,
            p.storage_state,
            p.cell_law,
            p.exchanger_inventory,
        )
        xdot = {f"h_NEF34_hot_{i}": ex.hdot_hot[i] for i in range(p.NEF34.N)}
        xdot |= {f"h_NEF34_cold_{i}": ex.hdot_cold[i] for i in range(p.NEF34.N)}
        tags = {
            "Feb150": ex.m_hot_in,  # m_total unless the cells store helium
            "M_out": ex.m_cold_out,
            "TTb104": p.T_hp_in,
            "TTb106": ex.hot_out.T,
            "TTb113": T_C2,
            "TTb114": ex.cold_out.T,
            "P_split": ex.hot_out.P,
            "P_hp_in": p.P_hp_in,
            "T_hp_in": p.T_hp_in,
            "h_hp_in": h_hp_in,
            "P_lp_out": ex.cold_out.P,
            "T_lp_out": ex.cold_out.T,
            "h_lp_out": ex.cold_out.h,
            "Q_NEF34": -sum(ex.Q_hot),
        }
        tags |= ex.cell_tags("NEF34")
        tags["M_NEF34"] = ex.M_hot + ex.M_cold
        energy = {
            "stored": sum(ex.E_rate_hot) + sum(ex.E_rate_cold),
            "boundary_in": ex.m_hot_in * h_hp_in,
            "boundary_out": ex.m_cold_out * ex.cold_out.h,
            "mass_stored": ex.Mdot,
            "cold_inlet_energy": M_C2 * h_c_in,
        }
        v_out = {
            Signal("S3", "S2", "T_H"): ex.hot_out.T,
            Signal("S3", "S2", "P_H"): ex.hot_out.P,
            Signal("S3", "S2", "P_C"): P_c_in,
            Signal("S3", "S4", "T_H"): ex.hot_out.T,
            Signal("S3", "S4", "P_H"): ex.hot_out.P,
        }
        return SubsystemEquations(
            xdot=xdot, y={"M_out": ex.m_cold_out}, v_out=v_out, tags=tags, energy=energy
        )
