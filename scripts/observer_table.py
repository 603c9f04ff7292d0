"""Oracles against the estimator, side by side: one table from robustness records.

    python scripts/observer_table.py OUT_DIR [OUT_DIR ...] [--markdown FILE]

Reads ``robustness.json`` in each ``OUT_DIR`` (the single-scenario mode of
``python -m cryo_gym.evaluation.robustness``, e.g. the commands of docs/observer.md,
"Closed loop") and prints one markdown table: a row per run (``NAME@PERIOD`` with
``NAME`` the controller without ``+ekf``, and its options but ``observer`` and
``mismatch``), a column per condition, where a condition is the estimator or the oracles,
the env's sensor noise (the record's ``observation_noise``) and the model mismatch (the
run's ``mismatch`` option). A cell is the median J_c_cl over the episodes of that run
(shifts and seeds), with the minimum-maximum and the number of episodes when there are
several, and the terminations. A run that reads the true state (its ``oracles`` say
``"state": "true"``) reads no observation, so its episodes with sensor noise are those
without; they are shown once, in the columns without noise. The PI pairings get rows of
their own, in the oracles columns (they read the observation only, so theirs is the
column with noise too). Records of different scenarios are refused, and so are two
different episodes of one run at the same seed and shift.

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
COLUMN_OPTIONS = ("observer", "mismatch")  # told apart by the columns, not the rows

Cells = dict[Any, dict[Any, tuple[float, bool]]]


def condition(run: dict[str, Any], noise: float) -> tuple[str, str, str]:
    """(information, noise, mismatch) of one episode record."""
    opts = run.get("options") or {}
    ekf = run["controller"].endswith("+ekf") or opts.get("observer") == "ekf"
    info = "ekf" if ekf else "oracles"  # a PI's "oracles": the observation only
    if (run.get("oracles") or {}).get("state") == "true":
        noise = 0.0  # reads the true state, not the observation: the same episode either way
    mismatch = opts.get("mismatch")
    return info, f"{noise:g}x" if noise else "none", "none" if mismatch is None else str(mismatch)


def row_name(run: dict[str, Any]) -> str:
    """A run's row: its controller without ``+ekf``, its period [s], and its options but
    those the columns tell apart."""
    opts = {k: v for k, v in (run.get("options") or {}).items() if k not in COLUMN_OPTIONS}
    extra = "".join(f" {k}={v}" for k, v in sorted(opts.items()))
    return f"{run['controller'].removesuffix('+ekf')}@{run['period']:g}{extra}"


def put(cells: Cells, key: Any, run: dict[str, Any]) -> None:
    """One episode into its cell; SystemExit if the cell holds another episode of the same
    seed and shift already."""
    slot, value = (run["seed"], run["offset_W"]), (run["J_c_cl"], bool(run["terminated"]))
    held = cells[key].get(slot)
    if held is not None and held != value:
        raise SystemExit(
            f"two episodes of {row_name(run)} at seed {run['seed']}, shift {run['offset_W']:g} W "
            f"differ ({held[0]:g}, {value[0]:g})"
        )
    cells[key][slot] = value


def ordered(names: set[str]) -> list[str]:
    """The PI pairings, then the model-based controllers in the docs' order, then the rest."""
    rank = {n: i for i, n in enumerate((*BASELINES, *CONTROLLERS))}
    return sorted(names, key=lambda n: (rank.get(n.split("@")[0], len(rank)), n))


def is_baseline(name: str) -> bool:
    return name.split("@")[0] in BASELINES


def cell(values: list[float], terminated: int) -> str:
    v = np.array(values)
    text = f"{np.median(v):,.0f}"
    if v.size > 1:
        text += f" ({v.min():,.0f}-{v.max():,.0f}, {v.size})"
    if terminated:
        text += f", **{terminated} terminated**"
    return text


def table(records: list[dict[str, Any]]) -> str:
    """The single-scenario table: a row per run, a column per condition."""
    scenarios = {r["scenario"] for r in records}
    if len(scenarios) != 1:
        raise SystemExit(f"records of several scenarios: {sorted(scenarios)}")
    cells: Cells = defaultdict(dict)
    for rec in records:
        noise = float(rec.get("observation_noise") or 0.0)
        for run in rec["runs"]:
            put(cells, (row_name(run), condition(run, noise)), run)
    conds = sorted({c for _, c in cells}, key=lambda c: (c[2] != "none", c[1] != "none",
                                                         c[0] == "ekf"))  # fmt: skip
    head = [f"{i}, noise {n}, mismatch {m}" for i, n, m in conds]
    lines = [f"| controller | {' | '.join(head)} |", "|---|" + "---:|" * len(conds)]
    for name in ordered({k[0] for k in cells}):
        row = []
        for c in conds:
            got = cells.get((name, c))
            row.append("" if not got else cell([j for j, _ in got.values()],
                                                sum(t for _, t in got.values())))  # fmt: skip
        lines.append(f"| `{name}` | {' | '.join(row)} |")
    return "\n".join(lines)


def suite_table(records: list[dict[str, Any]]) -> str:
    """Per scenario: each run's median with its oracles / with the estimator, and the
    better PI pairing's median (no sensor noise, no mismatch)."""
    cells: Cells = defaultdict(dict)
    order: list[str] = []
    for rec in records:
        noise = float(rec.get("observation_noise") or 0.0)
        for run in rec["runs"]:
            info, n, mis = condition(run, noise)
            if n != "none" or mis != "none":
                continue
            if run["scenario"] not in order:
                order.append(run["scenario"])
            put(cells, (run["scenario"], row_name(run), info), run)
    names = [n for n in ordered({k[1] for k in cells}) if not is_baseline(n)]

    def med(key: tuple[str, str, str]) -> str:
        got = cells.get(key)
        if not got:
            return "-"
        bad = sum(t for _, t in got.values())
        text = f"{np.median([j for j, _ in got.values()]):,.0f}"
        return text + (f" (**{bad} term.**)" if bad else "")

    head = ["scenario", *(f"`{n}` oracles / ekf" for n in names), "better PI"]
    lines = [f"| {' | '.join(head)} |", "|---|" + "---:|" * (len(head) - 1)]
    for sc in order:
        pis = [np.median([j for j, _ in got.values()]) for (s, n, i), got in cells.items()
               if s == sc and i == "oracles" and is_baseline(n)]  # fmt: skip
        best = f"{min(pis):,.0f}" if pis else "-"
        pairs = [f"{med((sc, n, 'oracles'))} / {med((sc, n, 'ekf'))}" for n in names]
        lines.append(f"| {' | '.join([sc, *pairs, best])} |")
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
