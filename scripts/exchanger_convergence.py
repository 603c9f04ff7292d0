"""Convergence of the exchanger cell laws over the operating envelope (docs/plant.md).

    python scripts/exchanger_convergence.py [--out results/exchanger]
        [--figure docs/img/exchanger-convergence.png] [--runs 31] [--seconds 600]
        [--no-timing]

Steady states holding the bath level at 60.5 % (CV156 by its opening, ``solve_for="load"``)
over CV155 25-65 % (steps of 5 %) x CV156 30, 50, 70 %, for each law of ``LAWS`` (a cell
law of ``components/exchanger.py`` and a cell count for every exchanger), against the
reference ``REFERENCE``: the previous law (``"eps_ntu"``) with 20 cells per stream. Each
CV156 column is chained from CV155 55 % (started from the reference operating point)
downwards, and upwards from 55 %; a point that does not solve directly is reached through
2 % steps. Reported per law and point: the load held Q_bath, TTb108, TTb130, M_out and TTb106;
their errors against the reference; the worst over the grid against the targets
(``TOLERANCES``: Q 2 % or 3 W whichever is larger, TTb108 and TTb130 0.05 K, M_out 0.5 %).

Step time (not with ``--no-timing``): each law with at most 6 cells compiled
(``PlantSimulator``, CV156 by its PI loop, 1 s ROS2 steps, W^-1 every step), ``--runs``
rounds, each running every law in turn for ``--seconds`` simulated s of the reference load
profile from the law's own reference steady state (CV155 55 %, DeltaP156 0.72 bar), so that
a busy machine slows all alike; the median real-time factor (and the best), the step time,
and the median over the rounds of the step time's ratio to the previous default's
(``LAWS[1]``) in the same round. Compiling a new cell count takes minutes, once (cached).

Writes ``convergence.json`` (every number, the machine and the date), ``convergence.md``
(the tables of docs/plant.md) and the figure. Also the operating envelope of the default
law at CV156 50 % (``ENVELOPE_CV155``, chained from 55 % downwards and from 55 % upwards):
the load held, TTb108, TTb130, the NEF1 cold-inlet quality and the smallest approach of any
cell pair (hot outlet against the facing cold inlet, cold outlet against the facing hot
inlet, signed by the direction of the pair's inlet difference: negative is a cross).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path
from statistics import median
from typing import Any

import numpy as np

from cryo_gym.signals import NOMINAL_INPUTS
from cryo_gym.signals import REFERENCE_LEVEL as LEVEL

ROOT = Path(__file__).resolve().parents[1]
CV155 = (25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0, 65.0)
CV156 = (30.0, 50.0, 70.0)
QUANTITIES = ("Q_bath", "TTb108", "TTb130", "M_out", "TTb106")
# (cell law, cells per stream in every exchanger, label); the first is the default plant
LAWS: list[tuple[str, int, str]] = [
    ("eps_ntu_profile", 3, "default"),
    ("eps_ntu", 3, "previous default"),
    ("eps_ntu", 4, ""),
    ("eps_ntu", 6, ""),
    ("eps_ntu_profile", 2, ""),
    ("eps_ntu_profile", 20, ""),
    ("eps_ntu", 40, "the reference refined"),
]
# the operating envelope of the default law (docs/plant.md): CV156 50 %, chained downwards
ENVELOPE_CV155 = (70.0, 65.0, 60.0, 55.0, 50.0, 45.0, 40.0, 35.0, 32.5, 30.0, 25.0, 20.0)
REFERENCE = ("eps_ntu", 20)
REFINED = ("eps_ntu", 40)  # the reference refined: each law is also compared with it
MAX_TIMED_CELLS = 6
INTERPOLATION_STEP = 0.05  # % of CV155, see _interpolated
EXCHANGERS = ("NEF1", "NEF2", "NEF34")


def _within(q: str, err: float, ref: float) -> float:
    """|err| as a fraction of the target on quantity ``q`` (<= 1: met)."""
    if q == "Q_bath":
        return abs(err) / max(0.02 * abs(ref), 3.0)
    if q in ("TTb108", "TTb130"):
        return abs(err) / 0.05
    if q == "M_out":
        return abs(err / ref) / 0.005
    return float("nan")  # TTb106: reported, no target


TOLERANCES = {"Q_bath": "2 % or 3 W", "TTb108": "0.05 K", "TTb130": "0.05 K", "M_out": "0.5 %"}


def _params(law: str, cells: int) -> Any:
    from cryo_gym.parameters import PlantParams

    base = PlantParams(cell_law=law)
    return base.with_(**{k: replace(getattr(base, k), N=int(cells)) for k in EXCHANGERS})


def _solve(plant: Any, cv155: float, cv156: float, x0: Any, from_cv155: float | None) -> Any:
    """The steady state at (cv155, cv156), from x0; through 2 % and then 0.5 % steps from
    ``from_cv155`` if the direct solve fails."""
    from cryo_gym.steady_state import SteadyStateError, solve_steady_state

    inputs = {"CV155": cv155, "CV156": cv156}
    try:
        return solve_steady_state(plant, inputs, level=LEVEL, x0=x0)
    except SteadyStateError:
        if from_cv155 is None:
            raise
    for step in (2.0, 0.5):
        n = max(1, int(np.ceil(abs(cv155 - from_cv155) / step)))
        x = x0
        try:
            for c in np.linspace(from_cv155, cv155, n + 1)[1:-1]:
                x = solve_steady_state(plant, {"CV155": float(c), "CV156": cv156},
                                       level=LEVEL, x0=x).x  # fmt: skip
            return solve_steady_state(plant, inputs, level=LEVEL, x0=x)
        except SteadyStateError:
            continue
    raise SteadyStateError(f"no steady state at CV155 {cv155:g} %, CV156 {cv156:g} %")


def grid(law: str, cells: int) -> dict[str, Any]:
    """Steady states of one law over the grid: {"CV155/CV156": {quantity: value} or None}."""
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.steady_state import SteadyStateError

    plant = ColdBoxPlant(_params(law, cells), cv156_mode="direct", jit=False)
    points: dict[str, Any] = {}
    for c6 in CV156:
        order = sorted(CV155, reverse=True)
        start = max(c for c in CV155 if c <= 55.0)
        order = [c for c in order if c <= start] + [c for c in CV155 if c > start]
        x_prev, c_prev, x_start = None, None, None
        for c5 in order:
            if c5 > start:  # above the start, chained from it
                x_prev, c_prev = x_start, start
            try:
                ss = _solve(plant, c5, c6, x_prev, c_prev)
            except SteadyStateError:
                points[_key(c5, c6)] = _interpolated(plant, c5, c6, x_prev)
                continue
            x_prev, c_prev = ss.x, c5
            if c5 == start:
                x_start = ss.x
            t = ss.outputs.tags
            points[_key(c5, c6)] = {q: float(t[q]) for q in QUANTITIES}
    ordered = {_key(c5, c6): points[_key(c5, c6)] for c6 in CV156 for c5 in CV155}
    return {"law": law, "cells": cells, "n_states": len(plant.state_names), "points": ordered}


def _interpolated(plant: Any, cv155: float, cv156: float, x0: Any) -> dict[str, Any] | None:
    """Where Newton does not converge at the point itself (a kink of the law at the
    solution), the mean of the steady states at CV155 -/+ INTERPOLATION_STEP, flagged
    ``interpolated``; None if those fail."""
    from cryo_gym.steady_state import SteadyStateError, solve_steady_state

    sides = []
    for c in (cv155 - INTERPOLATION_STEP, cv155 + INTERPOLATION_STEP):
        try:
            ss = solve_steady_state(plant, {"CV155": c, "CV156": cv156}, level=LEVEL, x0=x0)
        except SteadyStateError:
            return None
        sides.append(ss.outputs.tags)
    rec: dict[str, Any] = {q: 0.5 * (sides[0][q] + sides[1][q]) for q in QUANTITIES}
    rec["interpolated"] = True
    return rec


def _key(c5: float, c6: float) -> str:
    return f"{c5:g}/{c6:g}"


def compare(rec: dict[str, Any], ref: dict[str, Any]) -> dict[str, Any]:
    """Errors of ``rec`` against ``ref`` at every point and the worst per quantity."""
    errors: dict[str, Any] = {}
    worst: dict[str, Any] = {q: {"fraction": 0.0, "error": 0.0, "point": None} for q in QUANTITIES}
    missing = []
    for k, r in ref["points"].items():
        v = rec["points"].get(k)
        if v is None or r is None:
            missing.append(k)
            continue
        errors[k] = {}
        for q in QUANTITIES:
            e = v[q] - r[q]
            rel = e / r[q] if q in ("Q_bath", "M_out") else None
            errors[k][q] = {"error": e, "relative": rel, "fraction": _within(q, e, r[q])}
            w = worst[q]
            key = "fraction" if q != "TTb106" else "error"
            if abs(errors[k][q][key]) > abs(w[key]) or w["point"] is None:
                worst[q] = {"fraction": errors[k][q]["fraction"], "error": e, "point": k}
                if rel is not None:
                    worst[q]["relative"] = rel
    met = not missing and all(worst[q]["fraction"] <= 1.0 for q in TOLERANCES)
    interpolated = [k for k, v in rec["points"].items() if v and v.get("interpolated")]
    return {"errors": errors, "worst": worst, "missing": missing, "targets_met": met,
            "interpolated": interpolated}  # fmt: skip


def smallest_approach(tags: dict[str, float], params: Any) -> float:
    """Smallest signed approach [K] over every facing cell pair (see the module docstring)."""
    worst = np.inf
    for ex in EXCHANGERS:
        n = getattr(params, ex).N
        for i in range(n):
            j = n - 1 - i
            th_in = tags[f"T_{ex}_hot_{i - 1}" if i else f"T_{ex}_hot_in"]
            tc_in = tags[f"T_{ex}_cold_{j - 1}" if j else f"T_{ex}_cold_in"]
            sign = 1.0 if th_in >= tc_in else -1.0
            worst = min(worst, sign * (tags[f"T_{ex}_hot_{i}"] - tc_in),
                        sign * (th_in - tags[f"T_{ex}_cold_{j}"]))  # fmt: skip
    return float(worst)


def envelope(law: str, cells: int) -> list[dict[str, Any]]:
    """The default law's envelope at CV156 50 % (``ENVELOPE_CV155``)."""
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.steady_state import SteadyStateError

    plant = ColdBoxPlant(_params(law, cells), cv156_mode="direct", jit=False)
    rows: dict[float, Any] = {}
    for path in ([c for c in ENVELOPE_CV155 if c <= 55.0], [c for c in ENVELOPE_CV155[::-1]
                                                            if c >= 55.0]):  # fmt: skip
        x, c_prev = None, None
        for c5 in path:
            try:
                ss = _solve(plant, c5, 50.0, x, c_prev)
            except SteadyStateError:
                rows[c5] = None
                continue
            x, c_prev = ss.x, c5
            t = ss.outputs.tags
            rows[c5] = {
                "CV155": c5,
                "Q_bath": float(t["Q_bath"]),
                "TTb108": float(t["TTb108"]),
                "TTb130": float(t["TTb130"]),
                "x_NEF1_cold_in": float(t["x_NEF1_cold_in"]),
                "smallest_approach": smallest_approach(t, plant.params),
                "warnings": ss.info["warnings"],
            }
    return [rows[c] for c in ENVELOPE_CV155]


def _timed_run(sim: Any, ss: Any, loads: np.ndarray, dt: float) -> float:
    sim.reset_jacobian()
    x = ss.x.copy()
    t0 = time.perf_counter()
    for load in loads:
        x = sim.step(x, ss.u, load)
    if not np.all(np.isfinite(x)):
        raise RuntimeError("non-finite state in the timed run")
    return len(loads) * dt / (time.perf_counter() - t0)


def timing(laws: list[tuple[str, int]], runs: int, seconds: float) -> dict[str, Any]:
    """Median real-time factor and step time of each law, runs interleaved over the laws; the
    step time's ratio to the second law's (the previous default) in each round."""
    from cryo_gym.disturbance import paper_pulses_load
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.simulator import PlantSimulator
    from cryo_gym.steady_state import solve_steady_state

    dt = 1.0
    loads = paper_pulses_load(np.arange(int(round(seconds / dt))) * dt)
    setups = []
    for law, cells in laws:
        t0 = time.perf_counter()
        plant = ColdBoxPlant(_params(law, cells), cv156_mode="pi")
        ss = solve_steady_state(plant, NOMINAL_INPUTS, level=LEVEL)
        sim = PlantSimulator(plant, dt)
        sim.step(ss.x, ss.u, ss.d)
        setups.append((f"{law}/{cells}", sim, ss, time.perf_counter() - t0))
        print(f"  compiled {law} x {cells} in {setups[-1][3]:.0f} s", flush=True)
    rtf: dict[str, list[float]] = {name: [] for name, *_ in setups}
    for _ in range(runs):  # one round: every law in turn, back to back
        for name, sim, ss, _t in setups:
            rtf[name].append(_timed_run(sim, ss, loads, dt))
    base = setups[1][0]
    out = {}
    for name, *_rest, t_setup in setups:
        ratios = [a / b for a, b in zip(rtf[base], rtf[name])]  # step time / the base's
        out[name] = {
            "real_time_factor": median(rtf[name]),
            "real_time_factor_best": max(rtf[name]),
            "real_time_factor_runs": rtf[name],
            "step_ms": dt / median(rtf[name]) * 1e3,
            "step_ratio_to_previous": median(ratios),
            "step_ratio_to_previous_runs": ratios,
            "setup_s": t_setup,
        }
    return out


def markdown(data: dict[str, Any]) -> str:
    """The summary table and the per-point table of the default and the previous law."""
    ref_law, ref_cells = data["reference"]
    lines = [
        f"Reference: `{ref_law}` with {ref_cells} cells per stream. Worst error over the "
        f"{len(CV155)} x {len(CV156)} grid (CV155 {CV155[0]:g}-{CV155[-1]:g} %, CV156 "
        f"{CV156[0]:g}-{CV156[-1]:g} %, level {LEVEL} %), at the point CV155/CV156 in "
        "brackets; targets: Q held 2 % (or 3 W), TTb108 and TTb130 0.05 K, M_out 0.5 %. "
        "Interpolated: where Newton does not converge at the point itself (a kink of that "
        f"law at the solution), the mean of CV155 -/+ {INTERPOLATION_STEP:g} %"
        + (
            f"; the reference at {', '.join(data['reference_interpolated'])}."
            if data["reference_interpolated"]
            else "."
        ),
        "",
        "| cell law | cells | states | Q held | TTb108 | TTb130 | M_out | TTb106 | targets "
        f"| worst / target against {REFINED[1]} cells | step | real-time factor "
        "| step / previous default's |",
        "|---|---:|---:|---|---|---|---|---|---|---:|---:|---:|---:|",
    ]
    timing_rec = data.get("timing") or {}
    for row in data["laws"]:
        w = row["comparison"]["worst"]
        name = f"{row['law']}/{row['cells']}"
        label = f" ({row['label']})" if row["label"] else ""
        t = timing_rec.get(name)
        step = f"{t['step_ms'] * 1e3:.0f} us" if t else "-"
        rtf = f"{t['real_time_factor']:,.0f}x" if t else "-"
        ratio = f"{t['step_ratio_to_previous']:.2f}x" if t else "-"
        met = "met" if row["comparison"]["targets_met"] else "**not met**"
        if row["comparison"]["missing"]:
            met += f" ({len(row['comparison']['missing'])} points unsolved)"
        if row["comparison"]["interpolated"]:
            met += f" ({', '.join(row['comparison']['interpolated'])} interpolated)"
        lines.append(
            f"| `{row['law']}`{label} | {row['cells']} | {row['n_states']} "
            f"| {w['Q_bath']['error']:+.2f} W ({100 * w['Q_bath']['relative']:+.1f} %) "
            f"[{w['Q_bath']['point']}] "
            f"| {1e3 * w['TTb108']['error']:+.1f} mK [{w['TTb108']['point']}] "
            f"| {1e3 * w['TTb130']['error']:+.1f} mK [{w['TTb130']['point']}] "
            f"| {100 * w['M_out']['relative']:+.2f} % [{w['M_out']['point']}] "
            f"| {1e3 * w['TTb106']['error']:+.0f} mK [{w['TTb106']['point']}] "
            f"| {met} | {_refined(row)} | {step} | {rtf} | {ratio} |"
        )
    lines += [
        "",
        f"Operating envelope of the default (`{LAWS[0][0]}`, {LAWS[0][1]} cells), CV156 50 %, "
        f"level {LEVEL} %; smallest approach of any cell pair (negative: a cross):",
        "",
        "| CV155 | Q held | TTb108 | TTb130 | NEF1 cold inlet quality | smallest approach |",
        "|---|---|---|---|---|---|",
    ]
    for c5, r in zip(ENVELOPE_CV155, data["envelope"]):
        if r is None:
            lines.append(f"| {c5:g} % | unsolved | | | | |")
            continue
        lines.append(
            f"| {c5:g} % | {r['Q_bath']:.1f} W | {r['TTb108']:.2f} K | {r['TTb130']:.2f} K "
            f"| {r['x_NEF1_cold_in']:.4f} | {r['smallest_approach']:+.4f} K |"
        )
    default, previous = data["laws"][0], data["laws"][1]
    lines += [
        "",
        f"Per point, the default (`{default['law']}`, {default['cells']} cells) against the "
        f"previous default (`{previous['law']}`, {previous['cells']} cells): errors against "
        "the reference.",
        "",
        "| CV155 / CV156 | Q held, reference | Q error | TTb108 error | TTb130 error | M_out "
        "error |",
        "|---|---:|---|---|---|---|",
    ]
    ref_points = data["reference_points"]
    for k in ref_points:
        r = ref_points[k]
        e_d = default["comparison"]["errors"].get(k)
        e_p = previous["comparison"]["errors"].get(k)
        if r is None or e_d is None or e_p is None:
            lines.append(f"| {k} | unsolved | | | | |")
            continue

        mark = " (interpolated)" if r.get("interpolated") else ""
        lines.append(
            f"| {k} | {r['Q_bath']:.1f} W{mark} | {_pair(e_d, e_p, 'Q_bath', 1.0, '+.2f')} W "
            f"| {_pair(e_d, e_p, 'TTb108', 1e3, '+.1f')} mK "
            f"| {_pair(e_d, e_p, 'TTb130', 1e3, '+.1f')} mK "
            f"| {_pair(e_d, e_p, 'M_out', 100.0, '+.2f', 'relative')} % |"
        )
    return "\n".join(lines) + "\n"


def _refined(row: dict[str, Any]) -> str:
    """The worst error / target over the targeted quantities against the refined reference."""
    c = row.get("comparison_refined")
    if c is None:
        return "-"
    return f"{max(c['worst'][q]['fraction'] for q in TOLERANCES):.2f}"


def _pair(a: dict, b: dict, q: str, scale: float, fmt: str, key: str = "error") -> str:
    return f"{a[q][key] * scale:{fmt}} / {b[q][key] * scale:{fmt}}"


def figure(data: dict[str, Any], path: Path) -> None:
    """Worst |error| over CV156 against CV155 for each law (log scale, the target dashed),
    and the worst error over the grid (fraction of its target) against the step time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("Q_bath", "Q held: |error| / target", None),
        ("TTb108", "TTb108: |error| [K]", 0.05),
        ("TTb130", "TTb130: |error| [K]", 0.05),
        ("M_out", "M_out: |error| [%]", 0.5),
    ]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    axes = axes.ravel()
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (q, title, target) in zip(axes, panels):
        for i, row in enumerate(data["laws"]):
            ys = []
            for c5 in CV155:
                vals = []
                for c6 in CV156:
                    e = row["comparison"]["errors"].get(_key(c5, c6))
                    if e is None:
                        continue
                    if q == "Q_bath":
                        vals.append(e[q]["fraction"])
                    elif q == "M_out":
                        vals.append(abs(e[q]["relative"]) * 100.0)
                    else:
                        vals.append(abs(e[q]["error"]))
                ys.append(max(vals) if vals else np.nan)
            style = "-" if row["law"] == "eps_ntu_profile" else "--"
            label = f"{row['law']} x {row['cells']}"
            color = colors[i % len(colors)]
            ax.semilogy(CV155, np.maximum(ys, 1e-6), style, marker="o", ms=3, color=color,
                        label=label)  # fmt: skip
        ax.axhline(1.0 if target is None else target, color="k", lw=0.8, ls=":")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("CV155 [%] (worst over CV156 30-70 %)", fontsize=8)
    axes[0].legend(fontsize=7)
    ax = axes[4]
    timing_rec = data.get("timing") or {}
    for i, row in enumerate(data["laws"]):
        t = timing_rec.get(f"{row['law']}/{row['cells']}")
        if not t:
            continue
        w = max(row["comparison"]["worst"][q]["fraction"] for q in TOLERANCES)
        x = t["step_ratio_to_previous"]
        ax.semilogy(x, w, "o", color=colors[i % len(colors)])
        ax.annotate(f" {row['law']} x {row['cells']}", (x, w), fontsize=7)
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.axvline(1.3, color="k", lw=0.8, ls=":")
    ax.set_xlabel("plant step / the previous default's (median over rounds)", fontsize=8)
    ax.set_title("worst error / target over the grid", fontsize=10)
    axes[5].axis("off")
    m = data["machine"]
    axes[5].text(
        0.0, 0.5,
        f"reference: {data['reference'][0]} x {data['reference'][1]} cells\n"
        f"level held at {LEVEL} %\n{m['cpus']}-core {m['machine']}, {m['date']}\n"
        "python scripts/exchanger_convergence.py",
        fontsize=9,
    )  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/exchanger", help="directory of the outputs")
    ap.add_argument("--figure", default="docs/img/exchanger-convergence.png")
    ap.add_argument("--runs", type=int, default=31, help="timed rounds")
    ap.add_argument("--seconds", type=float, default=600.0, help="simulated s per law and round")
    ap.add_argument("--no-timing", action="store_true", help="steady states only")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    ref = grid(*REFERENCE)
    print(f"reference {REFERENCE} solved in {time.perf_counter() - t0:.0f} s", flush=True)
    rows = []
    for law, cells, label in LAWS:
        t0 = time.perf_counter()
        rec = grid(law, cells)
        rec["label"] = label
        rec["comparison"] = compare(rec, ref)
        w = rec["comparison"]["worst"]
        print(
            f"{law} x {cells}: worst / target Q {w['Q_bath']['fraction']:.2f}, TTb108 "
            f"{w['TTb108']['fraction']:.2f}, TTb130 {w['TTb130']['fraction']:.2f}, M_out "
            f"{w['M_out']['fraction']:.2f} ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
        rows.append(rec)
    refined = next((r for r in rows if (r["law"], r["cells"]) == REFINED), None)
    for rec in rows:
        if refined is not None and rec is not refined:
            rec["comparison_refined"] = compare(rec, refined)
    env = envelope(*LAWS[0][:2])
    timed = None
    if not args.no_timing:
        timed = timing([(law, c) for law, c, _ in LAWS if c <= MAX_TIMED_CELLS], args.runs,
                       args.seconds)  # fmt: skip
    data = {
        "reference": list(REFERENCE),
        "reference_points": ref["points"],
        "reference_n_states": ref["n_states"],
        "reference_interpolated": [
            k for k, v in ref["points"].items() if v and v.get("interpolated")
        ],
        "grid": {"CV155": list(CV155), "CV156": list(CV156), "level": LEVEL},
        "targets": TOLERANCES,
        "laws": rows,
        "envelope": env,
        "timing": timed,
        "timing_setup": {"runs": args.runs, "seconds": args.seconds, "dt": 1.0},
        "machine": {
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "date": datetime.date.today().isoformat(),
        },
    }
    (out / "convergence.json").write_text(json.dumps(data, indent=1) + "\n")
    (out / "convergence.md").write_text(markdown(data))
    figure(data, Path(args.figure))
    print(markdown(data))
    print(f"wrote {out / 'convergence.json'}, {out / 'convergence.md'}, {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
