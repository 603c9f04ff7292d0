"""Parameters of the 400 W cold end (plant-model.md, section 3). SI units throughout.

Pressure-drop coefficients are stored in Pa s/kg (the reference gives bar s/kg).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

BAR = 1.0e5  # Pa


@dataclass(frozen=True)
class ExchangerParams:
    """Counter-flow exchanger: N cells per stream, metal lumped with the fluid.

    V_hot, V_cold [m3] stream volumes; M_metal [kg] total aluminium mass (half per stream);
    K_hot, K_cold [Pa s/kg] linear pressure-drop coefficients of the whole stream;
    UA [W/K] overall conductance; m_hot_nom, m_cold_nom [kg/s] nominal flows used only by the
    flow-dependent UA option.
    """

    name: str
    V_hot: float
    V_cold: float
    M_metal: float
    K_hot: float
    K_cold: float
    UA: float
    m_hot_nom: float
    m_cold_nom: float
    N: int = 3


@dataclass(frozen=True)
class ValveParams:
    """Control valve: Cv_max [US gpm/psi^0.5 units of the sizing law], rangeability Rv [-],
    pressure-differential ratio factor Xt [-]."""

    name: str
    Cv_max: float
    Rv: float
    Xt: float


@dataclass(frozen=True)
class TurbineParams:
    """Turbine T1 as an equivalent nozzle: throat area A [m2], isentropic efficiency eta [-]."""

    A: float = 5.4278e-6
    eta: float = 0.75


@dataclass(frozen=True)
class PIParams:
    """CV156 PI loop tracking DeltaP156 (continuous time, inside the plant ODE). The gains
    are **estimates** (the reference does not give them): tuned for a ~5 s closed loop on the
    ~3 s buffer-pressure mode.

    Kp [%/bar] proportional gain on (DeltaP_measured - DeltaP_setpoint); Ti [s] integral time;
    T_aw [s] anti-windup back-calculation time; opening limits [%].
    """

    Kp: float = 10.0
    Ti: float = 4.0
    T_aw: float = 2.0
    opening_min: float = 0.0
    opening_max: float = 100.0


@dataclass(frozen=True)
class PlantParams:
    """All parameters of the cold end. Defaults are the 400 W reference model."""

    P_hp_in: float = 16.0 * BAR  # Pa, HP supply pressure
    T_hp_in: float = 78.0  # K, HP supply temperature (TTb104)
    P_lp_out: float = 1.05 * BAR  # Pa, LP return pressure at the NEF34 warm end
    NEF1: ExchangerParams = field(
        default_factory=lambda: ExchangerParams(
            "NEF1", 2.3e-3, 2.3e-3, 13.0, 0.6 * BAR, 0.35 * BAR, 553.8, 0.0395, 0.0395
        )
    )
    NEF2: ExchangerParams = field(
        default_factory=lambda: ExchangerParams(
            "NEF2", 0.02, 0.03, 100.0, 0.6 * BAR, 0.35 * BAR, 1580.5, 0.0395, 0.0695
        )
    )
    NEF34: ExchangerParams = field(
        default_factory=lambda: ExchangerParams(
            "NEF34", 0.1, 0.3, 400.0, 0.6 * BAR, 0.35 * BAR, 7333.9, 0.0695, 0.0695
        )
    )
    CV155: ValveParams = field(default_factory=lambda: ValveParams("CV155", 0.55, 10.0, 0.86))
    CV156: ValveParams = field(default_factory=lambda: ValveParams("CV156", 3.1703, 12.2188, 0.86))
    turbine: TurbineParams = field(default_factory=TurbineParams)
    V_buffer: float = 0.05  # m3, buffer volume between CV156 and the turbine
    V_bath: float = 0.8 * 0.1662  # m3, rigid phase separator NS1 (0.8 m x 0.1662 m2)
    bath_height: float = 0.8  # m, for the geometric level
    # Bath gas return line: two linear drops (0.0001/0.03 and 0.01/0.03 bar s/kg) around a
    # 0.0486 m3 volume. The volume is not modelled (see subsystems/s1_jt.py): drops in series.
    K_gas_line: float = (0.0001 / 0.03 + 0.01 / 0.03) * BAR  # Pa s/kg
    pi156: PIParams = field(default_factory=PIParams)
    flow_dependent_UA: bool = False  # default: constant UA as in the reference model
    # where rho and cp_He of an exchanger cell's storage term are evaluated: "mean" (the
    # reference model's mean state) or "outlet" (the cell state; see components/exchanger.py)
    storage_state: str = "mean"
    # exchanger cell law (components/exchanger.py): "eps_ntu_profile" (counter-flow
    # effectiveness per cell pair with each cell's own mean cp and the temperature-difference
    # profile: 3 cells converged over the envelope), "eps_ntu" (the previous default: pair
    # secants, 0.1-0.2 K off at 3 cells) or "mean_temperature" (the reference model's law)
    cell_law: str = "eps_ntu_profile"
    # helium held by the exchanger cells (mass and energy balance per cell); off by default,
    # as in the reference model (see components/exchanger.py)
    exchanger_inventory: bool = False

    def with_(self, **changes: object) -> PlantParams:
        """A copy with some fields replaced (dataclasses.replace)."""
        return replace(self, **changes)


DEFAULT_PARAMS = PlantParams()


MISMATCH_NAMES = ("UA", "eta", "Cv")
"""The parameters a model may be given with a relative error (``scaled_params``): UA of the
three exchangers, the turbine's isentropic efficiency, Cv_max of both valves."""
MISMATCH_RANGE = (-0.2, 0.2)
"""Relative error of each of ``MISMATCH_NAMES`` a model may be given (``scaled_params``)."""


def scaled_params(params: PlantParams, errors: dict[str, float]) -> PlantParams:
    """``params`` with relative errors ``errors`` (name in ``MISMATCH_NAMES`` -> e, the
    parameter multiplied by 1 + e, e in ``MISMATCH_RANGE``): "UA" scales NEF1's, NEF2's
    and NEF34's UA, "eta" the turbine's efficiency, "Cv" CV155's and CV156's Cv_max.
    ValueError naming the parameter for an unknown name or an error out of range."""
    lo, hi = MISMATCH_RANGE
    for name, e in errors.items():
        if name not in MISMATCH_NAMES:
            raise ValueError(f"mismatch: unknown parameter {name!r}; use {MISMATCH_NAMES}")
        if not (isinstance(e, (int, float)) and lo <= e <= hi):
            raise ValueError(
                f"mismatch: the relative error of {name} must be in [{lo:g}, {hi:g}] "
                f"(e.g. 0.03), got {e!r}"
            )
    f = {n: 1.0 + float(errors.get(n, 0.0)) for n in MISMATCH_NAMES}
    changes: dict[str, object] = {
        ex: replace(getattr(params, ex), UA=getattr(params, ex).UA * f["UA"])
        for ex in ("NEF1", "NEF2", "NEF34")
    }
    changes["turbine"] = replace(params.turbine, eta=params.turbine.eta * f["eta"])
    for valve in ("CV155", "CV156"):
        v = getattr(params, valve)
        changes[valve] = replace(v, Cv_max=v.Cv_max * f["Cv"])
    return replace(params, **changes)
