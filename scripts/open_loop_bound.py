"""The best open-loop input sequence found on a scenario: how low J_c_cl goes when the whole
load profile is known in advance, as a reference for what a controller could reach.

    python scripts/open_loop_bound.py [--scenario load-step-up] [--seed 0] [--interval 30]
        [--start pi-classic hier-fg] [--maxfun 800] [--out results/open-loop] [--json]

The three inputs (CV155 %, NCR22_a W, DeltaP156 bar) are held piecewise constant over
``--interval`` s, one vector per interval. Each ``--start`` controller runs one closed-loop
episode. Its inputs, averaged per interval, are the start of a Py-BOBYQA search: bounded and
derivative-free, on inputs scaled to [0, 1] by the action bounds. The search minimises the
episode's J_c_cl as the runner scores it, in the same env (dt 2 s, the scenario's seed).

Where the plant leaves its domain, the runner scores J_c_cl over the time survived, so an
early end could look cheap. The objective adds 1e7 x (1 + the share of the episode lost)
to such an episode, and the search never takes it.

The result is an upper bound on the best open-loop cost (a local search over a coarse input
grid), not a lower bound on what any controller can do. If the search finds no cost below a
target, that shows the target is hard; it does not prove it impossible. The script prints
and writes (``--out``: ``open_loop.json`` and ``open_loop.png``) for each start: its
closed-loop J_c_cl, the J_c_cl of its averaged inputs replayed open loop, and the best
J_c_cl found with its number of evaluations. It also gives the ratio of each to the better
of ``pi`` and ``pi-classic``. The figure shows LTB131 and the inputs of the best sequence
against the starts' closed loops.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from cryo_gym.controllers import Controller, make_controller
from cryo_gym.envs.control_step import ACTION_HIGH, ACTION_LOW, ACTION_NAMES, ACTION_UNITS
from cryo_gym.evaluation import run_episode
from cryo_gym.scenarios import get_scenario

DT = 2.0
TERMINATION_PENALTY = 1e7


class OpenLoop(Controller):
    """Plays ``u`` ((K, 3) inputs, one row per interval of ``interval`` s), open loop."""

    oracles: dict[str, str] = {"load": "the whole profile, in advance"}

    def __init__(self, u: np.ndarray, interval: float, period: float = DT) -> None:
        self.u, self.interval, self.period = np.asarray(u, float), float(interval), period
        self.name = "open-loop"
        self._k = 0

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        self._k = 0

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        i = min(int(self._k * self.period / self.interval + 1e-9), len(self.u) - 1)
        self._k += 1
        return self.u[i]


def score(u: np.ndarray, scenario: str, seed: int, interval: float) -> tuple[float, Any]:
    """The objective (module docstring) of inputs ``u`` (K, 3) and the episode's result."""
    res = run_episode(OpenLoop(u, interval), scenario, dt=DT, seed=seed)
    s = res.summary()
    j = float(s["J_c_cl"])
    if s["terminated"]:
        duration = get_scenario(scenario).duration
        j += TERMINATION_PENALTY * (1.0 + (1.0 - float(s["simulated_s"]) / duration))
    return j, res


def averaged_inputs(actions: np.ndarray, interval: float, k: int) -> np.ndarray:
    """(k, 3): the closed loop's actions ((n, 3), one per DT) averaged per interval."""
    per = int(round(interval / DT))
    out = np.empty((k, 3))
    for i in range(k):
        block = actions[i * per : (i + 1) * per]
        out[i] = block.mean(axis=0) if len(block) else actions[-1]
    return out


def search(
    start: np.ndarray, scenario: str, seed: int, interval: float, maxfun: int
) -> dict[str, Any]:
    """Py-BOBYQA from ``start`` (K, 3); returns the best inputs, J and evaluations."""
    import pybobyqa

    lo, hi = np.asarray(ACTION_LOW, float), np.asarray(ACTION_HIGH, float)
    k = len(start)
    x0 = ((np.clip(start, lo, hi) - lo) / (hi - lo)).reshape(-1)
    best = {"J": np.inf, "u": start}
    n_eval = 0

    def f(x: np.ndarray) -> float:
        nonlocal n_eval
        n_eval += 1
        u = lo + np.clip(x.reshape(k, 3), 0.0, 1.0) * (hi - lo)
        j, _ = score(u, scenario, seed, interval)
        if j < best["J"]:
            best.update(J=j, u=u)
        return j

    sol = pybobyqa.solve(
        f, x0, bounds=(np.zeros_like(x0), np.ones_like(x0)), rhobeg=0.1, rhoend=1e-3,
        maxfun=maxfun, seek_global_minimum=False, objfun_has_noise=False,
        print_progress=False,
        user_params={"init.random_initial_directions": False},  # coordinate steps: repeatable
    )  # fmt: skip
    return {"J": float(best["J"]), "u": best["u"], "evaluations": n_eval,
            "exit": str(sol.msg)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="load-step-up")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--interval", type=float, default=30.0,
                    help="s per input vector, a multiple of 2 s (default 30)")  # fmt: skip
    ap.add_argument("--start", nargs="+", default=["pi-classic", "hier-fg"])
    ap.add_argument("--maxfun", type=int, default=800, help="evaluations per start")
    ap.add_argument("--out", default="results/open-loop")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    per = a.interval / DT
    if not (a.interval >= DT and abs(per - round(per)) < 1e-9):
        ap.error(f"--interval must be a multiple of {DT:g} s, got {a.interval:g}")
    if a.maxfun < 10:
        ap.error(f"--maxfun must be >= 10, got {a.maxfun}")
    scen = get_scenario(a.scenario)
    k = int(np.ceil(scen.duration / a.interval - 1e-9))
    base = {}
    for name in ("pi", "pi-classic"):
        base[name] = run_episode(make_controller(name, period=DT), a.scenario, dt=DT,
                                 seed=a.seed).summary()["J_c_cl"]  # fmt: skip
    better = min(base.values())
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, traces = [], {}
    for name in a.start:
        t0 = time.perf_counter()
        closed = run_episode(make_controller(name, period=DT), a.scenario, dt=DT, seed=a.seed)
        u0 = averaged_inputs(closed.actions, a.interval, k)
        j_replay, _ = score(u0, a.scenario, a.seed, a.interval)
        found = search(u0, a.scenario, a.seed, a.interval, a.maxfun)
        _, best_res = score(found["u"], a.scenario, a.seed, a.interval)
        row = {
            "start": name,
            "J_closed_loop": float(closed.summary()["J_c_cl"]),
            "J_replay": j_replay,
            "J_best": found["J"],
            "evaluations": found["evaluations"],
            "exit": found["exit"],
            "wall_s": time.perf_counter() - t0,
            "u_best": found["u"].tolist(),
        }
        for key in ("J_closed_loop", "J_replay", "J_best"):
            row[key.replace("J_", "ratio_")] = row[key] / better
        rows.append(row)
        traces[name] = (closed, best_res)
        print(f"{name}: closed loop {row['J_closed_loop']:,.0f}, replayed "
              f"{row['J_replay']:,.0f}, best found {row['J_best']:,.0f} "
              f"({row['ratio_best']:.2f}x the better PI) in {row['evaluations']} "
              f"evaluations, {row['wall_s']:.0f} s", file=sys.stderr, flush=True)  # fmt: skip
    rec = {"scenario": a.scenario, "seed": a.seed, "interval_s": a.interval, "dt": DT,
           "maxfun": a.maxfun, "baselines": base, "better_baseline": better, "runs": rows,
           "command": " ".join(["python scripts/open_loop_bound.py",
                                *(argv if argv is not None else sys.argv[1:])])}  # fmt: skip
    (out / "open_loop.json").write_text(json.dumps(rec, indent=1))
    _figure(traces, a.scenario, out / "open_loop.png")
    if a.json:
        print(json.dumps(rec, indent=1))
    else:
        print("| start | closed loop | replayed | best found | best / better PI | evaluations |")
        print("|---|---|---|---|---|---|")
        for r in rows:
            print(
                f"| {r['start']} | {r['J_closed_loop']:,.0f} | {r['J_replay']:,.0f} | "
                f"{r['J_best']:,.0f} | {r['ratio_best']:.2f} | {r['evaluations']} |"
            )
        print(f"\nbetter PI: {better:,.0f} ({min(base, key=base.get)})")
    return 0


def _figure(traces: dict[str, Any], scenario: str, path: Path) -> None:
    from cryo_gym.envs.render import new_figure

    fig = new_figure(figsize=(9, 8))
    axes = fig.subplots(4, 1, sharex=True)
    for name, (closed, best) in traces.items():
        for res, style, lab in ((closed, "-", f"{name} closed loop"),
                                (best, "--", f"best open loop from {name}")):  # fmt: skip
            axes[0].plot(res.t, res.tags["LTB131"], style, label=lab)
            for i in range(3):
                axes[i + 1].plot(res.t, res.actions[:, i], style)
    axes[0].set_ylabel("LTB131 [%]")
    for i in range(3):
        axes[i + 1].set_ylabel(f"{ACTION_NAMES[i]} [{ACTION_UNITS[i]}]")
    axes[-1].set_xlabel("t [s]")
    axes[0].legend(fontsize=7)
    axes[0].set_title(f"{scenario}: closed loops and the best open-loop inputs found")
    fig.savefig(path, dpi=90)


if __name__ == "__main__":
    raise SystemExit(main())
