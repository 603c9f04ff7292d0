"""ExtendedKalmanFilter: the plant state and the heat load from the env's observation.

The model is a compiled ``ColdBoxPlant`` (the plant's own, or one with mismatched
parameters), the load NCR22_w an augmented random-walk state, so that z = (x, d):

    x_{k+1} = Phi(x_k, u_k, d_k) + w_x     n ROS2 sub-steps of at most h_max over the period
    d_{k+1} = d_k + w_d                   the load as a random walk (integrating disturbance)
    y_k     = h(x_k, u_k, d_k) + v        the 8 measured tags (``signals.MEASURED_TAGS``, SI)

with u_k the input the env applied over the step (``info["applied_action"]``). A model
that predicts the measured tags with a load offset is corrected through d: at a steady
state the innovations are zero on average, which makes a controller reading the estimate
offset-free (Pannocchia and Rawlings 2003).

Linearisation. The transition matrix F = dPhi/dz is that of the ROS2 sub-steps with W
frozen at the start of the step: with A the Jacobian of (xdot, 0) in z (``ode_and_jacobian``
and the load column from CasADi AD) and W = I - gamma h A, each sub-step has
R = I + h (3/2 K1 + 1/2 K2), K1 = W^-1 A, K2 = W^-1 (A (I + h K1) - 2 K1), and F = R^n.
The measurement Jacobian H is a forward difference of the compiled measured-tag function
on the columns its structural sparsity leaves (7 of 24 states here). Everything runs in
scaled coordinates: states by ``steady_state.state_scales`` (1e4 J/kg, 1 bar, 10 %, 1 kg),
the load by ``LOAD_SCALE``, the measurements by their noise standard deviation.

Noise (``EKFSettings``, tunable per run):

- process: Q = dt diag(q_state^2 (per state, scaled), (q_load / LOAD_SCALE)^2), q_state
  relative per sqrt(s), q_load the load's random walk [W/sqrt(s)];
- measurement: R = diag((r SENSOR_NOISE_STD)^2): the env's one-sigma sensor noise times r;
- prior: the steady state of the model that holds the measured level with the applied
  input (``solve_steady_state(solve_for="load")``: the env starts at rest), with standard
  deviations p0_state (relative) and p0_load [W].

Failures never reach the estimate: a prediction that is not finite (or an applied input that
is not) keeps the last estimate and adds ten periods of process noise
(``failed_predictions``); a correction with
a non-finite or singular innovation covariance, or one whose state leaves the helium
property domain even when halved three times, is skipped and the predicted covariance is
multiplied by ``inflation`` (``skipped_corrections``); a shortened correction counts in
``damped_corrections``; a non-finite measurement skips the correction
(``non_finite_measurements``); an estimate at which the model's outputs are not all finite
is replaced by the last good one, its covariance inflated (``reverted``). ``statistics()``
reports them, with ``updates`` and ``failed_updates`` (updates with any of these) and the
wall time of an update.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from statistics import median
from typing import Any

import casadi as ca
import numpy as np

from cryo_gym.controllers.estimation.snapshot import EstimatedSnapshot
from cryo_gym.disturbance import BASELINE_LOAD
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.codegen import compiled
from cryo_gym.numerics.integrators import GAMMA
from cryo_gym.plant import DOMAIN_TOLERANCE, ColdBoxPlant
from cryo_gym.signals import (
    LOAD_RANGE,
    MEASURED_TAGS,
    SENSOR_NOISE_STD,
    SETPOINT_NAMES,
    action_to_plant,
)
from cryo_gym.simulator import PlantSimulator
from cryo_gym.steady_state import (
    SteadyStateError,
    initial_steady_state,
    solve_steady_state,
    state_scales,
)
from cryo_gym.validation import real

LOAD_SCALE = 100.0
"""W: the load's coordinate scale in the filter (its covariance is kept in units of it)."""
FD_STEP = 1e-6
"""Forward-difference step of the measurement Jacobian, relative to the coordinate scale."""
DAMPING_HALVINGS = 3
"""Halvings of a correction that leaves the property domain before it is skipped."""
JACOBIAN_REUSE = 1000
"""Sub-steps of one prediction over which W is reused: W is evaluated at the start of each
prediction and kept for its sub-steps, as the env does within a control step."""
LEVEL_SOLVE_RANGE = (1.0, 99.0)
"""% : the measured level is clipped to this range for the starting steady state."""


@dataclass(frozen=True)
class EKFSettings:
    """The filter's tuning (module docstring). As controller options, each is
    ``ekf_<name>`` (e.g. ``--option ekf_q_load=5``).

    q_load [W/sqrt(s)]: the load's random-walk intensity; q_state [1/sqrt(s)]: the states'
    process noise relative to their scales; r: the sensors' assumed standard deviation as a
    multiple of ``SENSOR_NOISE_STD``; p0_load [W], p0_state (relative): the prior's standard
    deviations; h_max [s]: the longest prediction sub-step; inflation: the covariance factor
    after a skipped correction.
    """

    q_load: float = 2.0
    q_state: float = 1e-3
    r: float = 1.0
    p0_load: float = 20.0
    p0_state: float = 1e-2
    h_max: float = 1.0
    inflation: float = 1.5

    RANGES = {
        "q_load": (0.0, 1000.0, "W/sqrt(s)"), "q_state": (0.0, 1.0, "1/sqrt(s)"),
        "r": (1e-3, 100.0, ""), "p0_load": (0.0, 800.0, "W"), "p0_state": (0.0, 1.0, ""),
        "h_max": (0.01, 10.0, "s"), "inflation": (1.0, 10.0, ""),
    }  # fmt: skip

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi, unit = self.RANGES[f.name]
            real(f"ekf_{f.name}", getattr(self, f.name), lo, hi, unit)

    @classmethod
    def option_names(cls) -> tuple[str, ...]:
        """The controller options that set the tuning: ``ekf_q_load``, ..."""
        return tuple(f"ekf_{f.name}" for f in fields(cls))

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> EKFSettings:
        """Settings from ``ekf_<name>`` options; ValueError naming an unknown one."""
        known = cls.option_names()
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ValueError(f"unknown option(s) {unknown}; the estimator's are {list(known)}")
        return cls(**{k[len("ekf_") :]: v for k, v in options.items()})

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


def ros2_transition(A: np.ndarray, h: float, n: int) -> np.ndarray:
    """The Jacobian of n ROS2 sub-steps of h [s] of dz/dt = A z with W = I - gamma h A:
    R(hA)^n with R = I + h (3/2 K1 + 1/2 K2), K1 = W^-1 A, K2 = W^-1 (A (I + h K1) - 2 K1).
    W^-1 is formed explicitly (one LAPACK call; the triangular solves with many right-hand
    sides run threaded and stall on a busy machine) and applied by products."""
    eye = np.eye(A.shape[0])
    W_inv = np.linalg.inv(eye - GAMMA * h * A)
    K1 = W_inv @ A
    K2 = W_inv @ (A @ (eye + h * K1) - 2.0 * K1)
    R = eye + h * (1.5 * K1 + 0.5 * K2)
    return R if n == 1 else np.linalg.matrix_power(R, n)


class EKFModel:
    """The compiled functions the filter calls on one plant (``for_plant`` shares them per
    plant): the ROS2 step (``PlantSimulator``), xdot and d xdot/dx (``ode_and_jacobian``),
    d xdot/d NCR22_w, the measured tags and every output (for the snapshot)."""

    _shared: dict[int, EKFModel] = {}

    @classmethod
    def for_plant(cls, plant: ColdBoxPlant) -> EKFModel:
        if id(plant) not in cls._shared:
            cls._shared[id(plant)] = cls(plant)
        return cls._shared[id(plant)]

    def __init__(self, plant: ColdBoxPlant) -> None:
        self.plant = plant
        self.nx = nx = len(plant.state_names)
        self.sim = PlantSimulator(plant, jacobian_every=JACOBIAN_REUSE)
        self.lin = Buffered(compiled(plant.ode_and_jacobian, plant.jit))
        rows, cols = plant.ode_and_jacobian.sparsity_out(1).get_triplet()
        self.j_rows, self.j_cols = np.array(rows, int), np.array(cols, int)
        x, u, d = (ca.SX.sym(n, k) for n, k in (("x", nx), ("u", 3), ("d", 1)))
        column = ca.densify(ca.jacobian(plant.ode(x, u, d), d))
        jd = ca.Function("ekf_load_column", [x, u, d], [column])
        self.load_column = Buffered(compiled(jd, plant.jit))
        self.meas = Buffered(plant.fast_step_outputs(MEASURED_TAGS))
        f = plant.step_output_function(MEASURED_TAGS)
        used = np.zeros(nx + 1, bool)
        for k, i_in in ((0, 0), (1, 2)):  # columns of x, then of d
            sp = f.sparsity_jac(i_in, 0)
            _r, c = sp.get_triplet()
            if k == 0:
                used[np.unique(np.array(c, int))] = True
            elif len(c):
                used[nx] = True
        self.h_cols = np.flatnonzero(used)
        self.out = Buffered(plant.fast_outputs)
        self.signal_names = [str(s) for s in plant.signals]
        self.scale = np.concatenate([state_scales(plant), [LOAD_SCALE]])
        self.i_level = plant.tag_names.index("LTB131")

    def jacobian(self, x: np.ndarray, u: np.ndarray, d: float) -> np.ndarray:
        """(n_x + 1, n_x + 1) d(xdot, 0)/d(x, NCR22_w) at (x, u, d), plant units."""
        lin, lc = self.lin, self.load_column
        for b in (lin, lc):
            b.args[0][:] = x
            b.args[1][:] = u
            b.args[2][0] = d
            b.trigger()
        A = np.zeros((self.nx + 1, self.nx + 1))
        A[self.j_rows, self.j_cols] = lin.res[1]
        A[: self.nx, self.nx] = lc.res[0]
        return A

    def measured(self, x: np.ndarray, u: np.ndarray, d: float) -> np.ndarray:
        """The measured tags (``MEASURED_TAGS``, SI) at (x, u, d)."""
        m = self.meas
        m.args[0][:] = x
        m.args[1][:] = u
        m.args[2][0] = d
        m.trigger()
        return m.res[0].copy()

    def measurement_jacobian(
        self, x: np.ndarray, u: np.ndarray, d: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(y, H): the measured tags and d y / d(x, NCR22_w) (forward differences on the
        structurally nonzero columns), plant units."""
        y = self.measured(x, u, d)
        H = np.zeros((y.size, self.nx + 1))
        for j in self.h_cols:
            step = FD_STEP * self.scale[j]
            if j < self.nx:
                xp = x.copy()
                xp[j] += step
                H[:, j] = (self.measured(xp, u, d) - y) / step
            else:
                H[:, j] = (self.measured(x, u, d + step) - y) / step
        return y, H

    def outputs(
        self, x: np.ndarray, u: np.ndarray, d: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """(tags, coupling values, smallest property margin; -inf for a NaN) at (x, u, d)."""
        o = self.out
        o.args[0][:] = x
        o.args[1][:] = u
        o.args[2][0] = d
        o.trigger()
        margins = o.res[4]
        m = float(margins.min()) if margins.size else 0.0
        if math.isnan(m):
            m = -math.inf
        return o.res[0].copy(), o.res[2].copy(), m


class ExtendedKalmanFilter:
    """The EKF of the module docstring on ``plant`` (the estimator's model).

    ``reset(obs, info)`` at the start of an episode (``info["initial_action"]``: the input
    that holds the starting state), then ``update(obs, info)`` after every env step
    (``info["time"]`` and ``info["applied_action"]``; an observation at the time already
    used is not corrected twice). Both return the ``EstimatedSnapshot``. Reads nothing of
    ``info`` but those three keys.
    """

    name = "ekf"

    def __init__(self, plant: ColdBoxPlant, settings: EKFSettings | None = None) -> None:
        self.plant = plant
        self.settings = settings or EKFSettings()
        self.model = EKFModel.for_plant(plant)
        nx = self.model.nx
        self.n_meas = len(MEASURED_TAGS)
        s = self.settings
        self.sigma = s.r * np.array([SENSOR_NOISE_STD[n] for n in MEASURED_TAGS])
        self.q_diag = np.concatenate([np.full(nx, s.q_state**2), [(s.q_load / LOAD_SCALE) ** 2]])
        self._snap: EstimatedSnapshot | None = None
        self._checked: tuple | None = None
        self._reset_counters()

    def _reset_counters(self) -> None:
        self.counts = {
            "updates": 0, "failed_updates": 0, "failed_predictions": 0,
            "skipped_corrections": 0, "damped_corrections": 0, "non_finite_measurements": 0,
            "reverted": 0,
        }  # fmt: skip
        self.times: list[float] = []  # wall time of each update [s]
        self.cpu_times: list[float] = []  # CPU time of this thread in each update [s]
        self.nis: list[float] = []
        self.start_note = ""

    # -- episode ------------------------------------------------------------------------
    def reset(self, obs: Any, info: dict[str, Any]) -> EstimatedSnapshot:
        """The prior at the start of an episode (see the module docstring)."""
        self._reset_counters()
        plant, nx = self.plant, self.model.nx
        y = np.asarray(obs, dtype=float)[: self.n_meas]
        u = action_to_plant(np.asarray(info["initial_action"], dtype=float))
        level = float(y[0]) if math.isfinite(y[0]) else 50.0
        level = min(max(level, LEVEL_SOLVE_RANGE[0]), LEVEL_SOLVE_RANGE[1])
        try:
            ss = solve_steady_state(
                plant, dict(zip(plant.input_names, u)), level=level, solve_for="load"
            )
            x, d = ss.x, float(ss.d[0])
            self.start_note = "steady state at the measured level, the load solved for"
        except SteadyStateError:
            x, _u, _note = initial_steady_state(plant, BASELINE_LOAD, level)
            d = BASELINE_LOAD
            self.start_note = f"no steady state at the applied input: started at {d:g} W"
        self.z = np.concatenate([x, [min(max(d, LOAD_RANGE[0]), LOAD_RANGE[1])]])
        s = self.settings
        prior = [np.full(nx, s.p0_state**2), [(s.p0_load / LOAD_SCALE) ** 2]]
        self.P = np.diag(np.concatenate(prior))
        self.u = u
        self.t = float(info.get("time", 0.0))
        snap = self._snapshot(obs, {})
        if snap is None:
            raise RuntimeError(
                f"the estimator's prior is outside the model's domain ({self.start_note})"
            )
        self._snap = snap
        return snap

    def update(self, obs: Any, info: dict[str, Any]) -> EstimatedSnapshot:
        """Predict over the step just taken and correct with its observation."""
        if self._snap is None:
            raise RuntimeError("call reset() before update()")
        t = float(info["time"])
        dt = t - self.t
        if dt <= 1e-9:
            return self._snap
        t0, c0 = time.perf_counter(), time.thread_time()
        u = action_to_plant(np.asarray(info["applied_action"], dtype=float))
        if np.isfinite(u).all():
            failed = not self._predict(u, dt)
            self.u = u
        else:  # no prediction with an input that is not a number: held, as a failure
            failed = self._fail_prediction(dt)
        self.t = t
        innovation: dict[str, float] = {}
        y = np.asarray(obs, dtype=float)[: self.n_meas]
        if not np.isfinite(y).all():
            self.counts["non_finite_measurements"] += 1
            failed = True
        else:
            ok, innovation = self._correct(y)
            failed = failed or not ok
        snap = self._snapshot(obs, innovation)
        if snap is None:  # the model's outputs at the estimate are not all numbers
            self.counts["reverted"] += 1
            self.z, self.u = self._good[0].copy(), self._good[1].copy()
            self.P = self.P * self.settings.inflation
            failed = True
            snap = self._snapshot(obs, innovation)
        self.counts["updates"] += 1
        self.counts["failed_updates"] += int(failed)
        self._snap = snap
        self.times.append(time.perf_counter() - t0)
        self.cpu_times.append(time.thread_time() - c0)
        return self._snap

    @property
    def snapshot(self) -> EstimatedSnapshot:
        if self._snap is None:
            raise RuntimeError("call reset() first")
        return self._snap

    # -- the two halves -------------------------------------------------------------------
    def _predict(self, u: np.ndarray, dt: float) -> bool:
        m, nx = self.model, self.model.nx
        n = max(1, math.ceil(dt / self.settings.h_max - 1e-9))
        h = dt / n
        x, d = self.z[:nx], float(self.z[nx])
        sc = m.scale
        A = m.jacobian(x, u, d) * (sc[None, :] / sc[:, None])  # scaled coordinates
        x_new = x
        m.sim.reset_jacobian()
        for _ in range(n):
            x_new = m.sim.step(x_new, u, d, h)
        F = ros2_transition(A, h, n) if np.isfinite(A).all() else None
        if F is None or not (np.isfinite(F).all() and np.isfinite(x_new).all()):
            return not self._fail_prediction(dt)
        self.z = np.concatenate([x_new, [d]])
        P = F @ self.P @ F.T
        P[np.diag_indices_from(P)] += dt * self.q_diag
        self.P = 0.5 * (P + P.T)
        return True

    def _correct(self, y: np.ndarray) -> tuple[bool, dict[str, float]]:
        m, nx = self.model, self.model.nx
        x, d = self.z[:nx], float(self.z[nx])
        y_pred, H = m.measurement_jacobian(x, self.u, d)
        innovation = dict(zip(MEASURED_TAGS, (y - y_pred).tolist()))
        Hs = H * m.scale[None, :] / self.sigma[:, None]  # scaled state, whitened measurement
        nu = (y - y_pred) / self.sigma
        S = Hs @ self.P @ Hs.T + np.eye(self.n_meas)  # R whitened: the identity
        try:
            if not (np.isfinite(S).all() and np.isfinite(nu).all()):
                raise np.linalg.LinAlgError("non-finite innovation")
            np.linalg.cholesky(S)  # positive definite, else LinAlgError
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            return self._skip(), innovation
        K = self.P @ Hs.T @ S_inv
        dz = K @ nu
        if not np.isfinite(dz).all():
            return self._skip(), innovation
        self.nis.append(float(nu @ S_inv @ nu))
        for k in range(DAMPING_HALVINGS + 1):
            z_new = self.z + (0.5**k) * dz * m.scale
            z_new[nx] = min(max(z_new[nx], LOAD_RANGE[0]), LOAD_RANGE[1])
            tags, v, margin = m.outputs(z_new[:nx], self.u, float(z_new[nx]))
            if margin >= -DOMAIN_TOLERANCE and np.isfinite(tags).all():
                self._checked = (z_new, self.u, tags, v)  # the snapshot's outputs
                break
        else:
            return self._skip(), innovation
        self.counts["damped_corrections"] += int(k > 0)
        self.z = z_new
        IKH = np.eye(nx + 1) - (0.5**k) * K @ Hs
        P = IKH @ self.P @ IKH.T + (0.25**k) * (K @ K.T)
        self.P = 0.5 * (P + P.T)
        return True, innovation

    def _fail_prediction(self, dt: float) -> bool:
        """The estimate held over a step that could not be predicted, with ten periods of
        process noise added; returns True (a failure)."""
        self.counts["failed_predictions"] += 1
        self.P = self.P + 10.0 * dt * np.diag(self.q_diag)
        return True

    def _skip(self) -> bool:
        self.counts["skipped_corrections"] += 1
        self.P = self.P * self.settings.inflation
        return False

    def _snapshot(self, obs: Any, innovation: dict[str, float]) -> EstimatedSnapshot | None:
        """The snapshot at the estimate, or None when the model's outputs there are not all
        finite (the caller reverts to the last good estimate, ``_good``)."""
        m, plant, nx = self.model, self.plant, self.model.nx
        x, d = self.z[:nx].copy(), float(self.z[nx])
        c = self._checked
        if c is not None and c[0] is self.z and c[1] is self.u:
            tags, v = c[2], c[3]  # evaluated by the correction's domain check
        else:
            tags, v, _margin = m.outputs(x, self.u, d)
        self._checked = None
        if not (np.isfinite(tags).all() and np.isfinite(v).all() and np.isfinite(self.P).all()):
            return None
        self._good = (self.z.copy(), self.u.copy())
        ob = np.asarray(obs, dtype=float)
        sp = ob[self.n_meas : self.n_meas + len(SETPOINT_NAMES)]
        cov = self.P * np.outer(m.scale, m.scale)
        return EstimatedSnapshot(
            t=self.t, x=x, x_sub={k: a.copy() for k, a in plant.subsystem_states(x).items()},
            state_names=tuple(plant.state_names), u=self.u.copy(), load=d,
            coupling=dict(zip(m.signal_names, v.tolist())),
            tags=dict(zip(plant.tag_names, tags.tolist())),
            setpoints=dict(zip(SETPOINT_NAMES, sp.tolist())), covariance=cov,
            load_std=float(math.sqrt(max(cov[nx, nx], 0.0))),
            measured=dict(zip(MEASURED_TAGS, ob[: self.n_meas].tolist())),
            innovation=innovation, estimator=self.name,
        )  # fmt: skip

    # -- accounting ---------------------------------------------------------------------
    def statistics(self) -> dict[str, Any]:
        """Counts (``updates``, ``failed_updates``, ``failed_predictions``,
        ``skipped_corrections``, ``damped_corrections``, ``non_finite_measurements``,
        ``reverted``), the
        wall time of an update ``update_time_s`` {median, max, mean} and its CPU time
        ``update_cpu_time_s`` (the thread's: without the waits of a busy machine), the normalised
        innovation squared ``nis`` {median, mean} (8 on average for a consistent filter),
        the prior's ``start`` note and the ``settings``."""
        stats: dict[str, Any] = {"estimator": self.name, **self.counts, "start": self.start_note}
        for key, values in (("update_time_s", self.times), ("update_cpu_time_s", self.cpu_times)):
            if values:
                stats[key] = {"median": float(median(values)), "max": float(max(values)),
                              "mean": float(np.mean(values))}  # fmt: skip
        if self.nis:
            stats["nis"] = {"median": float(median(self.nis)), "mean": float(np.mean(self.nis))}
        stats["settings"] = self.settings.as_dict()
        return stats
