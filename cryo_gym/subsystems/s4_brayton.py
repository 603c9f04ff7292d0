"""S4, the Brayton branch: CV156 with its DeltaP156 PI loop, the buffer volume, turbine T1.

Input u_4 = DeltaP156 [Pa] (the PI set-point; ``cv156_mode="direct"`` takes the CV156
opening [%] instead, for validation); output y_4 = TTb130 [K] (turbine outlet).
Receives from S3: T_H, P_H (turbine branch inlet = NEF34 hot outlet); from S2: P_C (turbine
back-pressure = mixer pressure). Sends to S2: M_C, T_C (turbine exhaust); to S3: M_H
(turbine branch flow drawn through NEF34 hot).

States: the buffer volume (P [Pa], h [J/kg]) and the PI integral state I156 [%] (frozen
at its initial value in direct mode).
"""

from __future__ import annotations

from typing import Any

from cryo_gym.components.pi_loop import pi_opening
from cryo_gym.components.stream import DomainChecks
from cryo_gym.components.turbine import turbine
from cryo_gym.components.valve import valve_flow
from cryo_gym.components.volume import volume_ph
from cryo_gym.parameters import DEFAULT_PARAMS, PlantParams
from cryo_gym.properties import hp, lp
from cryo_gym.subsystems.base import Signal, Subsystem, SubsystemEquations

CV156_MODES = ("pi", "direct")


class S4BraytonBranch(Subsystem):
    name = "S4"
    description = "Brayton branch: CV156 and its DeltaP156 PI, buffer volume, turbine T1"
    state_names = ["P_buffer", "h_buffer", "I156"]
    output_names = ["TTb130"]
    disturbance_names: list[str] = []
    v_in_spec = {"S3": ["T_H", "P_H"], "S2": ["P_C"]}
    v_out_spec = {"S2": ["M_C", "T_C"], "S3": ["M_H"]}

    def __init__(self, params: PlantParams = DEFAULT_PARAMS, cv156_mode: str = "pi") -> None:
        if cv156_mode not in CV156_MODES:
            raise ValueError(f"cv156_mode must be one of {CV156_MODES}, got {cv156_mode!r}")
        super().__init__(params)
        self.cv156_mode = cv156_mode
        self.input_names = ["DeltaP156"] if cv156_mode == "pi" else ["CV156"]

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
        T_H = v_in[Signal("S3", "S4", "T_H")]
        P_H = v_in[Signal("S3", "S4", "P_H")]
        P_C = v_in[Signal("S2", "S4", "P_C")]
        P_buf, h_buf, I = x["P_buffer"], x["h_buffer"], x["I156"]

        h_in = HP.h_PT(P_H, T_H)
        props_in = HP.props(P_H, h_in)
        checks.add("CV156 inlet", HP.margin(P_H, h_in))
        props_buf = HP.props(P_buf, h_buf)
        checks.add("buffer", HP.margin(P_buf, h_buf))
        dp = P_H - P_buf
        if self.cv156_mode == "pi":
            opening, Idot = pi_opening(p.pi156, I, dp, u["DeltaP156"])
        else:
            opening, Idot = u["CV156"], 0.0
        m_in = valve_flow(p.CV156, opening, P_H, P_buf, props_in["rho"], props_in["gamma"])
        t1 = turbine(p.turbine, P_buf, h_buf, props_buf, P_C, LP)
        checks.add("turbine outlet", LP.margin(P_C, t1.h_out))
        checks.add("turbine isentropic outlet", LP.margin(P_C, t1.h_is))
        Pdot, hdot, M_buf = volume_ph(p.V_buffer, P_buf, h_buf, m_in, h_in, t1.m, HP)
        T_out = LP.props(P_C, t1.h_out)["T"]
        tags = {
            "TTb130": T_out,
            "TTb128": props_buf["T"],
            "PTb207": P_buf,
            "CV156": opening,
            "DeltaP156_measured": dp,
            "m_turbine": t1.m,
            "m_cv156": m_in,
            "W_T": t1.W,
            "M_buffer": M_buf,
            "turbine_ratio": P_C / P_buf,
            "h_turbine_out": t1.h_out,
        }
        energy = {
            # the buffer stores m_in h_in - m_out h_buf; the turbine removes W_T.
            "stored": m_in * h_in - t1.m * h_buf,
            "mass_stored": m_in - t1.m,
            "inlet_energy": m_in * h_in,
            "outlet_energy": t1.m * t1.h_out,
            "W_T": t1.W,
        }
        v_out = {
            Signal("S4", "S2", "M_C"): t1.m,
            Signal("S4", "S2", "T_C"): T_out,
            Signal("S4", "S3", "M_H"): m_in,
        }
        xdot = {"P_buffer": Pdot, "h_buffer": hdot, "I156": Idot}
        return SubsystemEquations(
            xdot=xdot, y={"TTb130": T_out}, v_out=v_out, tags=tags, energy=energy
        )
