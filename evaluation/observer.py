"""The heat-load observer beside any controller: run, score the estimate, draw it.

``observe`` runs a controller on a scenario with the extended Kalman filter
(``cryo_gym.controllers.estimation.WithObserver``) reading the same observations, and compares the
estimate with the truth the env records: the load NCR22_w and the bath level LTB131 at
every observation after the start. ``observer_record`` is the JSON record of
``cryo-gym observe`` (keys in docs/observer.md), ``plot_observer`` its figure.

Load steps: every change of the true load by more than ``STEP_MIN_W`` starts a step;
``settle_s`` is the time from the change until the estimate stays within ``band_W`` of the
true load up to the next change (None if it never does). Steady bias: for every hold of
the true load at least ``HOLD_MIN_S`` long, the mean error over its last ``BIAS_WINDOW_S``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cryo_gym.controllers.base import Controller
from cryo_gym.controllers.estimation import WithObserver
from cryo_gym.controllers.estimation.feedback import describe_mismatch
from cryo_gym.evaluation.runner import EpisodeResult, run_episode

if TYPE_CHECKING:
    from matplotlib.figure import Figure

STEP_MIN_W = 1.0
"""W: a change of the true load larger than this starts a load step."""
HOLD_MIN_S = 180.0
"""s: a hold of the true load at least this long has its steady bias measured."""
BIAS_WINDOW_S = 60.0
"""s: the steady bias is the mean error over the last this many seconds of a hold."""
SETTLE_BAND_W = 5.0
"""W: the default band of the settling time after a load step."""


@dataclass
class ObserverTrace:
    """The estimate against the truth at the observations t [s] (after the start): load
    and load_est, load_std [W]; level, level_measured (the observation) and level_est [%]."""

    t: np.ndarray
    load: np.ndarray
    load_est: np.ndarray
    load_std: np.ndarray
    level: np.ndarray
    level_measured: np.ndarray
    level_est: np.ndarray


def observer_trace(result: EpisodeResult, history: dict[str, list[float]]) -> ObserverTrace:
    """The estimate (``WithObserver.history``) aligned with the episode's truth at the
    times both have (the episode's last observation asks for no action and has no
    estimate)."""
    h = {k: np.asarray(v, dtype=float) for k, v in history.items()}
    pos = {round(float(t), 6): i for i, t in enumerate(h["t"])}
    pairs = [
        (k, pos[round(float(t), 6)]) for k, t in enumerate(result.t) if round(float(t), 6) in pos
    ]
    k = np.array([p[0] for p in pairs], dtype=int)
    i = np.array([p[1] for p in pairs], dtype=int)
    return ObserverTrace(
        t=result.t[k], load=result.load[k], load_est=h["load"][i], load_std=h["load_std"][i],
        level=result.tags["LTB131"][k], level_measured=h["LTB131_measured"][i],
        level_est=h["LTB131"][i],
    )  # fmt: skip


def _errors(e: np.ndarray) -> dict[str, float]:
    if e.size == 0:
        return {"rms": float("nan"), "mean": float("nan"), "max_abs": float("nan")}
    return {"rms": float(np.sqrt(np.mean(e**2))), "mean": float(np.mean(e)),
            "max_abs": float(np.max(np.abs(e)))}  # fmt: skip


def _quantiles(seconds: np.ndarray) -> dict[str, float | None]:
    """{median, mean, p90, p99, max} of times [s] in microseconds (None without any)."""
    us = seconds * 1e6
    if us.size == 0:
        return dict.fromkeys(("median", "mean", "p90", "p99", "max"))
    return {"median": float(np.median(us)), "mean": float(np.mean(us)),
            "p90": float(np.percentile(us, 90)), "p99": float(np.percentile(us, 99)),
            "max": float(np.max(us))}  # fmt: skip


def load_steps(tr: ObserverTrace, band: float = SETTLE_BAND_W) -> list[dict[str, Any]]:
    """Every load step: ``t`` [s] (first observation after the change), ``from_W``,
    ``to_W``, ``settle_s`` (module docstring; None if the estimate never stays inside the
    band before the next change) and ``max_error_after_60s_W`` (the largest |error| from 60 s
    after the change to the next; None if that stretch is empty)."""
    changes = np.flatnonzero(np.abs(np.diff(tr.load)) > STEP_MIN_W) + 1
    out = []
    for n, c in enumerate(changes):
        end = changes[n + 1] if n + 1 < len(changes) else tr.t.size
        err = np.abs(tr.load_est[c:end] - tr.load[c:end])
        t = tr.t[c:end]
        start = tr.t[c - 1]  # the change happened after the previous observation
        outside = np.flatnonzero(err > band)
        if outside.size == 0:
            settle: float | None = float(t[0] - start)
        elif outside[-1] + 1 < err.size:
            settle = float(t[outside[-1] + 1] - start)
        else:
            settle = None
        late = err[t - start >= 60.0]
        out.append({
            "t": float(t[0]), "from_W": float(tr.load[c - 1]), "to_W": float(tr.load[c]),
            "settle_s": settle,
            "max_error_after_60s_W": float(late.max()) if late.size else None,
        })  # fmt: skip
    return out


def steady_biases(tr: ObserverTrace) -> list[dict[str, float]]:
    """The steady bias of every hold of the true load at least ``HOLD_MIN_S`` long:
    ``t_start``, ``t_end`` [s], ``load_W`` and ``bias_W`` (the mean error over its last
    ``BIAS_WINDOW_S``)."""
    edges = [0, *(np.flatnonzero(np.abs(np.diff(tr.load)) > STEP_MIN_W) + 1), tr.t.size]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        if b - a < 2 or tr.t[b - 1] - tr.t[a] < HOLD_MIN_S:
            continue
        window = tr.t[a:b] > tr.t[b - 1] - BIAS_WINDOW_S
        e = (tr.load_est[a:b] - tr.load[a:b])[window]
        out.append({"t_start": float(tr.t[a]), "t_end": float(tr.t[b - 1]),
                    "load_W": float(tr.load[a]), "bias_W": float(np.mean(e))})  # fmt: skip
    return out


def observer_record(
    result: EpisodeResult, wrapped: WithObserver, band: float = SETTLE_BAND_W
) -> dict[str, Any]:
    """The JSON record of ``cryo-gym observe`` (docs/observer.md)."""
    tr = observer_trace(result, wrapped.history)
    stats = wrapped.observer_statistics()
    summary = result.summary()
    est = wrapped.feedback.estimator
    times = np.asarray(est.times if est else [])
    cpu = np.asarray(est.cpu_times if est else [])
    biases = steady_biases(tr)
    return {
        "controller": result.controller,
        "scenario": result.scenario,
        "dt": result.dt,
        "seed": result.seed,
        "mismatch": stats.get("mismatch", {}),
        "settings": stats.get("settings", {}),
        "J_c_cl": summary["J_c_cl"],
        "terminated": summary["terminated"],
        "termination_reason": summary["termination_reason"],
        "observations": int(tr.t.size),
        "load_error_W": _errors(tr.load_est - tr.load),
        "level_error_pct": _errors(tr.level_est - tr.level),
        "measured_level_error_pct": _errors(tr.level_measured - tr.level),
        "settle_band_W": float(band),
        "load_steps": load_steps(tr, band),
        "steady_bias_W": biases,
        "steady_bias_max_abs_W": max((abs(b["bias_W"]) for b in biases), default=None),
        "update_time_us": _quantiles(times),
        "update_cpu_time_us": _quantiles(cpu),
        "estimator": {k: v for k, v in stats.items() if k not in ("settings", "mismatch")},
    }


def observe(
    controller: Controller,
    scenario: Any = "paper-pulses",
    dt: float | None = None,
    seed: int | None = 0,
    mismatch: Any = 0.0,
    band: float = SETTLE_BAND_W,
    progress: bool = False,
    estimator_options: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> tuple[dict[str, Any], ObserverTrace, EpisodeResult]:
    """One episode of ``controller`` with the EKF beside it (``mismatch`` and
    ``estimator_options``, the ``ekf_*`` tuning, as ``cryo_gym.controllers.estimation.Feedback``'s);
    returns (record, trace, episode)."""
    wrapped = WithObserver(controller, mismatch, **(estimator_options or {}))
    result = run_episode(wrapped, scenario, dt=dt, seed=seed, progress=progress, **env_kwargs)
    rec = observer_record(result, wrapped, band)
    rec["observation_noise"] = float(env_kwargs.get("observation_noise", 0.0))
    return rec, observer_trace(result, wrapped.history), result


def plot_observer(
    trace: ObserverTrace, record: dict[str, Any], path: str | Path | None = None
) -> Figure:
    """The estimate against the truth: the load (true, held; estimated with its 2-sigma
    band), the load error against the settling band, the level (true, measured, estimated)
    and its errors, one unit per axis. Returns the ``matplotlib.figure.Figure`` (no pyplot,
    no backend set); with ``path`` also written there (PNG, 90 dpi)."""
    from cryo_gym.envs.render import HELD, new_figure

    fig = new_figure((11.0, 10.0))
    ax_load, ax_err, ax_level, ax_level_err = fig.subplots(4, 1, sharex=True)
    t = trace.t
    ax_load.plot(t, trace.load, color="black", lw=1.2, label="true", **HELD)
    ax_load.plot(t, trace.load_est, color="tab:blue", lw=1.0, label="estimated")
    ax_load.fill_between(t, trace.load_est - 2 * trace.load_std,
                         trace.load_est + 2 * trace.load_std, color="tab:blue", alpha=0.2,
                         lw=0, label="estimate ± 2 sigma")  # fmt: skip
    ax_load.set_ylabel("load NCR22_w [W]")
    ax_load.legend(loc="best", fontsize=8)
    band = record.get("settle_band_W", SETTLE_BAND_W)
    ax_err.plot(t, trace.load_est - trace.load, color="tab:blue", lw=0.8, label="estimated - true")
    for s in (-band, band):
        ax_err.axhline(s, color="gray", ls="--", lw=0.8)
    ax_err.set_ylabel("load error [W]")
    ax_err.set_ylim(-max(4 * band, 1.0), max(4 * band, 1.0))
    ax_err.legend(loc="best", fontsize=8)
    ax_level.plot(t, trace.level_measured, color="tab:gray", lw=0.6, alpha=0.7, label="measured")
    ax_level.plot(t, trace.level, color="black", lw=1.2, label="true")
    ax_level.plot(t, trace.level_est, color="tab:orange", lw=1.0, ls="--", label="estimated")
    ax_level.set_ylabel("LTB131 [%]")
    ax_level.legend(loc="best", fontsize=8)
    ax_level_err.plot(t, trace.level_measured - trace.level, color="tab:gray", lw=0.6, alpha=0.7,
                      label="measured - true")  # fmt: skip
    ax_level_err.plot(t, trace.level_est - trace.level, color="tab:orange", lw=1.0,
                      label="estimated - true")  # fmt: skip
    ax_level_err.set_ylabel("LTB131 error [%]")
    ax_level_err.set_xlabel("t [s]")
    ax_level_err.legend(loc="best", fontsize=8)
    le, ve = record["load_error_W"], record["level_error_pct"]
    mm = describe_mismatch(record.get("mismatch", {}))
    fig.suptitle(
        f"EKF beside {record['controller']} on {record['scenario']} (sensor noise "
        f"{record.get('observation_noise', 0.0):g} x, model mismatch {mm}): load RMS error "
        f"{le['rms']:.2f} W, level RMS error {ve['rms']:.3f} %",
        fontsize=10,
    )
    if path is not None:
        fig.savefig(Path(path), dpi=90)
    return fig


__all__ = [
    "ObserverTrace", "load_steps", "observe", "observer_record", "observer_trace",
    "plot_observer", "steady_biases",
]  # fmt: skip
