"""Component laws of the cold end, each written once as CasADi-compatible expressions.

Every function accepts Python floats or CasADi SX/MX and returns expressions of the same
kind, so the same law serves the simulator, the steady-state solver, the NMPC and the tests.
"""
