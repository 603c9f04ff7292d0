"""S2: the exchanger NEF2 and the mixer ahead of its cold side. No input, no output.

Receives from S1: M_H (JT flow through NEF2 hot), M_C and T_C (bath gas after NEF1 cold);
from S3: T_H, P_H (NEF34 hot outlet = NEF2 hot inlet) and P_C (NEF2 cold outlet pressure);
from S4: M_C, T_C (turbine exhaust). Sends to S1: T_H, P_H (NEF2 hot outlet) and P_C (mixer
pressure); to S3: M_H, M_C, T_C (NEF2 cold outlet); to S4: P_C (turbine back-pressure).

States: the NEF2 cell outlet enthalpies (hot, cold; J/kg). The mixer has no volume; its
pressure is the NEF2 cold inlet pressure, P_C[3->2] + K_cold M_C.
"""

from __future__ import annotations

from typing import Any

from cryo_gym.components.exchanger import counterflow_exchanger
from cryo_gym.components.line import inlet_pressure
from cryo_gym.components.mixer import mix
from cryo_gym.components.stream import DomainChecks, Stream
from cryo_gym.parameters import DEFAULT_PARAMS, PlantParams
from cryo_gym.properties import hp, lp
from cryo_gym.subsystems.base import Signal, Subsystem, SubsystemEquations, cell_states


class S2Nef2Mixer(Subsystem):
    name = "S2"
    description = "NEF2 and the mixer of the JT return with the turbine exhaust"
    input_names: list[str] = []
    output_names: list[str] = []
    disturbance_names: list[str] = []
    v_in_spec = {"S1": ["M_H", "M_C", "T_C"], "S3": ["T_H", "P_H", "P_C"], "S4": ["M_C", "T_C"]}
    v_out_spec = {"S1": ["T_H", "P_H", "P_C"], "S3": ["M_H", "M_C", "T_C"], "S4": ["P_C"]}

    def __init__(self, params: PlantParams = DEFAULT_PARAMS) -> None:
        super().__init__(params)
        self.state_names = cell_states("NEF2", params.NEF2.N) + []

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

        def sig(src: str, n: str) -> Any:
            return v_in[Signal(src, "S2", n)]

        M_H, M_C1, T_C1 = sig("S1", "M_H"), sig("S1", "M_C"), sig("S1", "T_C")
        T_H3, P_H3, P_C3 = sig("S3", "T_H"), sig("S3", "P_H"), sig("S3", "P_C")
        M_C4, T_C4 = sig("S4", "M_C"), sig("S4", "T_C")

        P_mix = inlet_pressure(P_C3, p.NEF2.K_cold, M_C1 + M_C4)
        h_C1, h_C4 = LP.h_PT(P_mix, T_C1), LP.h_PT(P_mix, T_C4)
        checks.add("mixer JT inlet", LP.margin(P_mix, h_C1))
        checks.add("mixer turbine inlet", LP.margin(P_mix, h_C4))
        m_c, h_c = mix(M_C1, h_C1, M_C4, h_C4)
        T_mix = LP.props(P_mix, h_c)["T"]
        checks.add("mixer outlet", LP.margin(P_mix, h_c))
        h_H = HP.h_PT(P_H3, T_H3)
        checks.add("NEF2 hot inlet", HP.margin(P_H3, h_H))
        ex = counterflow_exchanger(
            p.NEF2,
            [x[f"h_NEF2_hot_{i}"] for i in range(p.NEF2.N)],
            [x[f"h_NEF2_cold_{i}"] for i in range(p.NEF2.N)],
            Stream(P_H3, h_H, T_H3, M_H),
            Stream(P_mix, h_c, T_mix, m_c),
            HP,
            LP,
            checks,
            p.flow_dependent_UA,
            p.storage_state,
            p.cell_law,
            p.exchanger_inventory,
        )
        xdot = {f"h_NEF2_hot_{i}": ex.hdot_hot[i] for i in range(p.NEF2.N)}
        xdot |= {f"h_NEF2_cold_{i}": ex.hdot_cold[i] for i in range(p.NEF2.N)}
        tags = {
            "TTb231": T_mix,
            "T_NEF2_hot_out": ex.hot_out.T,
            "P_NEF2_hot_out": ex.hot_out.P,
            "P_mixer": P_mix,
            "Q_NEF2": -sum(ex.Q_hot),
            "mixer_energy_in": M_C1 * h_C1 + M_C4 * h_C4,
        }
        tags |= ex.cell_tags("NEF2")
        tags["M_NEF2"] = ex.M_hot + ex.M_cold
        energy = {"stored": sum(ex.E_rate_hot) + sum(ex.E_rate_cold), "mass_stored": ex.Mdot}
        v_out = {
            Signal("S2", "S1", "T_H"): ex.hot_out.T,
            Signal("S2", "S1", "P_H"): ex.hot_out.P,
            Signal("S2", "S1", "P_C"): P_mix,
            Signal("S2", "S3", "M_H"): ex.m_hot_in,  # M_H unless the cells store helium
            Signal("S2", "S3", "M_C"): ex.m_cold_out,
            Signal("S2", "S3", "T_C"): ex.cold_out.T,
            Signal("S2", "S4", "P_C"): P_mix,
        }
        return SubsystemEquations(xdot=xdot, y={}, v_out=v_out, tags=tags, energy=energy)
