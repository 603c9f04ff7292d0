"""Oracles against the estimator, side by side: one table from robustness records.

    python scripts/observer_table.py OUT_DIR [OUT_DIR ...] [--markdown FILE]

Reads ``robustness.json`` in each ``OUT_DIR`` (the single-scenario mode of
``python -m cryo_gym.evaluation.robustness``, e.g. the commands of docs/observer.md,
"Closed loop") and prints one markdown table: a row per model-based controller (its name
without ``+ekf``), a column per condition, where a condition is the estimator or the
oracles, the env's sensor noise (the record's ``observation_noise``) and the model
mismatch (the run's ``mismatch`` option). A cell is the median J_c_cl over the episodes of
that run (shifts and seeds), with the minimum-maximum and the number of episodes when
there are several, and the terminations. A controller with its oracles reads no
observation, so its episodes with sensor noise are those without; they are shown once, in
the columns without noise. The PI pairings get rows of their own, in the oracles columns
(they read the observation only, so theirs is the column with noise too). Records of
different scenarios are refused.

    python scripts/observer_table.py --suite OUT_DIR [OUT_DIR ...] [--markdown FILE]

reads ``--suite`` records instead and prints one row per scenario: per model-based
controller its median J_c_cl with its oracles and with the estimator (``oracles / ekf``,
over the scenario's seeds and shifts, terminations flagged), and the better PI's median.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

BASELINES = ("pi", "pi-classic")
CONTROLLERS = ("nmpc-fg", "nmpc-ipopt", "hier-fg", "hier-ipopt", "hier-dnn")


def condition(run: dict[str, Any], noise: float) -> tuple[str, str, str]:
    """(information, noise, mismatch) of one episode record."""
    ekf = run["controller"].endswith("+ekf") or run.get("options", {}).get("observer") == "ekf"
    mismatch = run.get("options", {}).get("mismatch")
    info = "ekf" if ekf else "oracles"  # a PI's "oracles": the observation only
    if info == "oracles" and run["controller"] not in BASELINES:
        noise = 0.0  # reads no observation: the same episode with or without noise
    return info, f"{noise:g}x" if noise else "none", "none" if mismatch is None else str(mismatch)


def cell(values: list[float], terminated: int) -> str:
    v = np.array(values)
    text = f"{np.median(v):,.0f}"
    if v.size > 1:
        text += f" ({v.min():,.0f}-{v.max():,.0f}, {v.size})"
    if terminated:
        text += f", **{terminated} terminated**"
    return text


def table(records: list[dict[str, Any]]) -> str:
    scenarios = {r["scenario"] for r in records}
    if len(scenarios) != 1:
        raise SystemExit(f"records of several scenarios: {sorted(scenarios)}")
    eps: dict[tuple[str, tuple[str, str, str]], dict[Any, tuple[float, bool]]] = defaultdict(dict)
    for rec in records:
        for run in rec["runs"]:
            name = run["controller"].removesuffix("+ekf")
            key = (name, condition(run, float(rec.get("observation_noise") or 0.0)))
            eps[key][(run["seed"], run["offset_W"])] = (run["J_c_cl"], bool(run["terminated"]))
    conds = sorted(
        {c for _, c in eps}, key=lambda c: (c[2] != "none", c[1] != "none", c[0] == "ekf")
    )
    names = [n for n in (*BASELINES, *CONTROLLERS) if any(k[0] == n for k in eps)]
    names += sorted({k[0] for k in eps} - set(names))
    head = [f"{i}, noise {n}, mismatch {m}" for i, n, m in conds]
    lines = [f"| controller | {' | '.join(head)} |", "|---|" + "---:|" * len(conds)]
    for name in names:
        row = []
        for c in conds:
            got = eps.get((name, c))
            row.append("" if not got else cell([j for j, _ in got.values()],
                                                sum(t for _, t in got.values())))  # fmt: skip
        lines.append(f"| `{name}` | {' | '.join(row)} |")
    return "\n".join(lines)


def suite_table(records: list[dict[str, Any]]) -> str:
    """Per scenario: each controller's median with its oracles / with the estimator, and
    the better PI pairing's median (of the records' baselines)."""
    eps: dict[tuple[str, str, str], dict[Any, tuple[float, bool]]] = defaultdict(dict)
    order: list[str] = []
    for rec in records:
        noise = float(rec.get("observation_noise") or 0.0)
        for run in rec["runs"]:
            info, n, mis = condition(run, noise)
            if n != "none" or mis != "none":
                continue  # the suite table: no sensor noise, no mismatch
            name = run["controller"].removesuffix("+ekf")
            if run["scenario"] not in order:
                order.append(run["scenario"])
            key = (run["scenario"], name, info)
            eps[key][(run["seed"], run["offset_W"])] = (run["J_c_cl"], bool(run["terminated"]))
    names = [n for n in CONTROLLERS if any(k[1] == n for k in eps)]

    def med(key: tuple[str, str, str]) -> str:
        got = eps.get(key)
        if not got:
            return "-"
        text = f"{np.median([j for j, _ in got.values()]):,.0f}"
        bad = sum(t for _, t in got.values())
        return text + (f" (**{bad} term.**)" if bad else "")

    head = ["scenario", *(f"`{n}` oracles / ekf" for n in names), "better PI"]
    lines = [f"| {' | '.join(head)} |", "|---|" + "---:|" * (len(head) - 1)]
    for sc in order:
        pis = [np.median([j for j, _ in eps[(sc, b, "oracles")].values()])
               for b in BASELINES if (sc, b, "oracles") in eps]  # fmt: skip
        best = f"{min(pis):,.0f}" if pis else "-"
        cells = [sc, *(f"{med((sc, n, 'oracles'))} / {med((sc, n, 'ekf'))}" for n in names), best]
        lines.append(f"| {' | '.join(cells)} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+", help="robustness --out folders")
    ap.add_argument("--markdown", help="also write the table to this file")
    ap.add_argument("--suite", action="store_true", help="--suite records: a row per scenario")
    args = ap.parse_args()
    records = []
    for d in args.dirs:
        path = Path(d) / "robustness.json"
        if not path.is_file():
            raise SystemExit(f"{d}: no robustness.json (run the robustness command first)")
        records.append(json.loads(path.read_text()))
    text = suite_table(records) if args.suite else table(records)
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text + "\n")


if __name__ == "__main__":
    main()
