"""The argument z and the target of S1's control law, as flat named vectors.

The paper (section 4) approximates the local NMPC's map (r_s, x_s, v_in_s) -> u_s. For S1
the argument also carries the presumed heat-load profile (the disturbance the NMPC sees):

    z = ( r_S1 (2: LTB131 %, TTb108 K),
          x_S1 (n_x: the subsystem's states in ``Subsystem.state_names`` order, SI),
          v_in_S1 (N x n_v, move-major: T_H[2->1] K, P_H[2->1] Pa, P_C[2->1] Pa per move),
          d_S1 (N x n_d, move-major: NCR22_w W per move) )

and the target is the input profile u_S1 (N x n_u, move-major: NCR22_a W, CV155 % per move),
12 values for N = 6 as in the paper. ``FeatureSpec`` holds the names (they are stored in a
model file and checked when it is loaded), builds z from a sample and splits u back into
an (N, n_u) profile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FeatureSpec:
    """Names of a local control law's argument and output.

    setpoint_names (n_r,), state_names (n_x,), v_in_names (n_v,), disturbance_names (n_d,),
    input_names (n_u,), N moves.
    """

    setpoint_names: tuple[str, ...]
    state_names: tuple[str, ...]
    v_in_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    input_names: tuple[str, ...]
    N: int

    @classmethod
    def for_subsystem(cls, subsystem: object, N: int = 6) -> FeatureSpec:
        """The spec of ``subsystem`` (a ``cryo_gym.subsystems`` object) over N moves."""
        if int(N) < 1:
            raise ValueError(f"N must be >= 1 moves, got {N}")
        return cls(
            tuple(subsystem.output_names),
            tuple(subsystem.state_names),
            tuple(str(s) for s in subsystem.v_in_signals),
            tuple(subsystem.disturbance_names),
            tuple(subsystem.input_names),
            int(N),
        )

    @property
    def input_feature_names(self) -> list[str]:
        """Names of the entries of z, in order."""
        names = [f"r:{n}" for n in self.setpoint_names]
        names += [f"x:{n}" for n in self.state_names]
        names += [f"v_in[{k}]:{n}" for k in range(self.N) for n in self.v_in_names]
        names += [f"d[{k}]:{n}" for k in range(self.N) for n in self.disturbance_names]
        return names

    @property
    def output_feature_names(self) -> list[str]:
        """Names of the entries of the target (the flat input profile), in order."""
        return [f"u[{k}]:{n}" for k in range(self.N) for n in self.input_names]

    @property
    def n_in(self) -> int:
        return len(self.input_feature_names)

    @property
    def n_out(self) -> int:
        return self.N * len(self.input_names)

    def build(self, r: np.ndarray, x: np.ndarray, v_in: np.ndarray, d: np.ndarray) -> np.ndarray:
        """z (n_in,) from r (n_r,), x (n_x,), v_in (N, n_v) and d (N, n_d) or (n_d,) held."""
        r = np.asarray(r, float).ravel()
        x = np.asarray(x, float).ravel()
        n_v, n_d = len(self.v_in_names), len(self.disturbance_names)
        v = np.asarray(v_in, float).reshape(self.N, n_v)
        dd = np.broadcast_to(np.asarray(d, float).reshape(-1, n_d), (self.N, n_d))
        for name, arr, n in (("r", r, len(self.setpoint_names)), ("x", x, len(self.state_names))):
            if arr.size != n:
                raise ValueError(f"{name} must have {n} entries, got {arr.size}")
        return np.concatenate([r, x, v.ravel(), dd.ravel()])

    def profile(self, u_flat: np.ndarray) -> np.ndarray:
        """(N, n_u) input profile from the flat target (n_out,)."""
        return np.asarray(u_flat, float).reshape(self.N, len(self.input_names))

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(r (n_r,), x (n_x,), v_in (N, n_v), d (N, n_d)) from z (n_in,): ``build``'s inverse."""
        z = np.asarray(z, float).ravel()
        if z.size != self.n_in:
            raise ValueError(f"z must have {self.n_in} entries, got {z.size}")
        n_r, n_x = len(self.setpoint_names), len(self.state_names)
        n_v, n_d = len(self.v_in_names), len(self.disturbance_names)
        a, b = n_r, n_r + n_x
        c = b + self.N * n_v
        return z[:a], z[a:b], z[b:c].reshape(self.N, n_v), z[c:].reshape(self.N, n_d)
