"""The routing matrix G_in of the paper: v_in = G_in v_out, built from the signal lists.

Every subsystem declares the signals it receives (``v_in_signals``) and sends
(``v_out_signals``), as in the paper's Table 1. Stacking the outgoing signals of S1..S4 (in
subsystem order, each in its ``v_out_signals`` order) gives v_out; stacking the incoming ones
the same way gives v_in; G_in is the 0/1 matrix with G_in[i, j] = 1 when incoming signal i
is outgoing signal j. In the 4-subsystem topology every signal is sent once and received
once, so G_in is a permutation; ``Routing`` applies it as an index gather, row by row of a
profile. Nothing here is written by hand: a new signal in a subsystem moves the matrix.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cryo_gym.coupling import SIGNAL_SCALE
from cryo_gym.subsystems.base import Signal, Subsystem


class Routing:
    """G_in for ``subsystems`` (name -> Subsystem, in the stacking order)."""

    def __init__(self, subsystems: Mapping[str, Subsystem]) -> None:
        self.names = list(subsystems)
        self.v_out_signals: list[Signal] = [
            s for sub in subsystems.values() for s in sub.v_out_signals
        ]
        self.v_in_signals: list[Signal] = [
            s for sub in subsystems.values() for s in sub.v_in_signals
        ]
        sent = {s: j for j, s in enumerate(self.v_out_signals)}
        if len(sent) != len(self.v_out_signals):
            raise ValueError("a coupling signal is sent twice")
        missing = [str(s) for s in self.v_in_signals if s not in sent]
        if missing:
            raise ValueError(f"received but never sent: {missing}")
        self.index = np.array([sent[s] for s in self.v_in_signals], dtype=int)
        self.out_slices: dict[str, slice] = {}
        self.in_slices: dict[str, slice] = {}
        i = j = 0
        for name, sub in subsystems.items():
            self.out_slices[name] = slice(i, i + len(sub.v_out_signals))
            self.in_slices[name] = slice(j, j + len(sub.v_in_signals))
            i += len(sub.v_out_signals)
            j += len(sub.v_in_signals)
        # scale of each incoming signal for the convergence test: 1 K, 1 bar, 10 g/s
        self.scale = np.array([SIGNAL_SCALE[s.name[0]] for s in self.v_in_signals])

    @property
    def G_in(self) -> np.ndarray:
        """The (n_vin, n_vout) 0/1 matrix of v_in = G_in v_out."""
        G = np.zeros((len(self.v_in_signals), len(self.v_out_signals)))
        G[np.arange(len(self.index)), self.index] = 1.0
        return G

    def route(self, v_out: Mapping[str, np.ndarray]) -> np.ndarray:
        """Stacked incoming profile (N, n_vin) from each subsystem's outgoing (N, n_vout_s)."""
        stacked = np.hstack([np.atleast_2d(v_out[n]) for n in self.names])
        return stacked[:, self.index]

    def split(self, v_in: np.ndarray) -> dict[str, np.ndarray]:
        """Each subsystem's incoming profile (N, n_vin_s) from the stacked (N, n_vin)."""
        return {n: v_in[:, self.in_slices[n]] for n in self.names}

    def stack_from_values(self, values: Mapping[str, float], N: int) -> np.ndarray:
        """Stacked incoming profile holding coupling values (signal name -> value) N moves."""
        return np.tile([values[str(s)] for s in self.v_in_signals], (N, 1))
