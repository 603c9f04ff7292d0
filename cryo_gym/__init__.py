"""cryo-gym: a Gymnasium benchmark of the 4.5 K cold box of a 400 W helium refrigerator.

The plant (helium properties, components, subsystems S1..S4, coupled plant, steady state) is
written once as CasADi expressions; the simulator, the steady-state solver, the NMPCs and the
tests all consume that one model. Units are SI everywhere in code (Pa, K, J/kg, kg/s, W);
valve openings and the bath level are in %.
"""

__version__ = "0.1.0"
