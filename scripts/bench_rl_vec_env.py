"""PPO training throughput of ``cryo-gym rl train`` on each vector env, side by side in one run.

    python scripts/bench_rl_vec_env.py [--timesteps 16384] [--n-envs 8] [--rounds 2]
        [--vec-envs dummy batched] [--out DIR] [--figure PNG] [--json]

Each round trains PPO with the shipped hyperparameters (residual actions around the PI,
the shipped ``n_steps``) for ``--timesteps`` env steps on every ``--vec-env`` in turn
(``train(..., scorer=None)``: no evaluation episodes), one torch thread, and records the
run's ``steps_per_s`` (env steps per wall second of the learning loop: the env, the
wrappers and PPO's updates), split into the rollouts' time per env step (the envs, the
wrappers and the policy's forward passes: what the vector env changes) and the updates'
(PPO's gradient steps, the same work on every variant). Printed: each variant's medians
over the rounds, the ratio to ``dummy``, the largest ratio PPO's updates leave (``dummy``'s
time per step over ``batched``'s update time per step: the ratio of an env and a rollout
that cost nothing), and the machine's load average before and after (other jobs on the
cores slow every variant). ``--figure`` writes a bar chart of the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--timesteps", type=int, default=16384)
    ap.add_argument("--n-envs", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--vec-envs", nargs="+", default=["dummy", "batched"])
    ap.add_argument("--out", help="training folders (default: a temporary folder)")
    ap.add_argument("--figure", help="bar chart of the medians (PNG)")
    ap.add_argument("--json", action="store_true", help="print the record as JSON")
    args = ap.parse_args()

    from cryo_gym.controllers.rl.train import train

    root = Path(args.out or tempfile.mkdtemp(prefix="bench-rl-"))
    load_before = os.getloadavg()
    runs: dict[str, list[float]] = {v: [] for v in args.vec_envs}
    split: dict[str, dict[str, list[float]]] = {
        v: {"rollout": [], "update": []} for v in args.vec_envs
    }
    for r in range(args.rounds):
        for v in args.vec_envs:
            rec = train("ppo", timesteps=args.timesteps, n_envs=args.n_envs, seed=r,
                        out=root / f"{v}-{r}", progress=False, eval_freq=0, scorer=None,
                        vec_env=v)  # fmt: skip
            runs[v].append(rec["steps_per_s"])
            n = rec["timesteps_done"]
            split[v]["rollout"].append(1e6 * rec["rollout_time_s"] / n)
            split[v]["update"].append(1e6 * rec["update_time_s"] / n)
            print(f"round {r}: {v}: {rec['steps_per_s']:.0f} steps/s (rollout "
                  f"{split[v]['rollout'][-1]:.0f} us/step, updates {split[v]['update'][-1]:.0f} "
                  "us/step)", flush=True)  # fmt: skip
    medians = {v: float(np.median(s)) for v, s in runs.items()}
    us = {v: {k: float(np.median(x)) for k, x in d.items()} for v, d in split.items()}
    base = medians.get("dummy")
    bound = None
    if base and "batched" in us and us["batched"]["update"] > 0:
        bound = 1e6 / base / us["batched"]["update"]
    record = {
        "timesteps": args.timesteps, "n_envs": args.n_envs, "rounds": args.rounds,
        "steps_per_s": runs, "median_steps_per_s": medians,
        "ratio_to_dummy": {v: m / base for v, m in medians.items()} if base else None,
        "us_per_step": split, "median_us_per_step": us, "ratio_bound_by_updates": bound,
        "load_average_before": load_before, "load_average_after": os.getloadavg(),
    }  # fmt: skip
    for v, m in medians.items():
        ratio = f" ({m / base:.2f}x dummy)" if base else ""
        print(f"{v}: median {m:.0f} PPO steps/s{ratio}; rollout {us[v]['rollout']:.0f} us/step, "
              f"updates {us[v]['update']:.0f} us/step")  # fmt: skip
    if bound is not None:
        print(f"PPO's updates alone cap the ratio to dummy at {bound:.2f}x (a free env and "
              "rollout)")  # fmt: skip
    print(f"load average before {load_before[0]:.2f}, after {record['load_average_after'][0]:.2f}")
    if args.figure:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(5, 3.2), layout="constrained")
        ax = fig.subplots()
        names = list(medians)
        ax.bar(names, [medians[n] for n in names], color=[f"C{i}" for i in range(len(names))])
        for i, n in enumerate(names):
            ax.text(i, medians[n], f"{medians[n]:.0f}", ha="center", va="bottom")
        ax.set_ylabel("PPO env steps per second")
        ax.set_title(f"rl train --vec-env, PPO, {args.n_envs} envs, residual on PI", fontsize=9)
        fig.savefig(args.figure, dpi=90)
    if args.json:
        print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
