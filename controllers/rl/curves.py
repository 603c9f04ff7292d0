"""Learning curves of a training run (``learning_curves.png`` in its folder)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def plot_learning_curves(folder: str | Path, path: str | Path | None = None) -> Figure:
    """Training episodes' J_c_cl per scenario (x: the plant left its domain) and the
    evaluation J_c_cl on each validation scenario against the PI baseline, with the step of
    the best policy, over env steps; log scale.

    Writes the figure to ``path`` (default ``learning_curves.png`` in ``folder``; PNG,
    90 dpi) and returns the ``matplotlib.figure.Figure`` (no pyplot state)."""
    from matplotlib.figure import Figure

    folder = Path(folder)
    record = json.loads((folder / "config.json").read_text())
    episodes = monitor_rows(folder / "monitor")
    episodes.sort(key=lambda e: float(e["t"]))
    steps = 0
    fig = Figure(figsize=(9, 8), layout="constrained")
    ax = fig.subplots(2, 1, sharex=True)
    colours = {name: f"C{i}" for i, name in enumerate(record["scenarios"])}
    for e in episodes:
        steps += int(e["l"])
        c = colours.get(e["scenario"], "k")
        marker = "x" if e["terminated_early"] else "o"
        label = e["scenario"] if marker == "o" else f"{e['scenario']} (left the domain)"
        ax[0].scatter(steps, float(e["J_c_cl"]), color=c, marker=marker, s=14, label=label)
    handles, labels = ax[0].get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    ax[0].legend(unique.values(), unique.keys(), fontsize=7)
    ax[0].set_ylabel("J_c_cl of training episodes [-]")
    _log_scale(ax[0], [float(e["J_c_cl"]) for e in episodes])
    rows = []
    if (folder / "eval.csv").exists():  # no evaluations without a scorer
        with (folder / "eval.csv").open() as f:
            rows = list(csv.DictReader(f))
    pi = record.get("eval_pi") or {}
    plotted: list[float] = []
    for i, name in enumerate(record.get("eval_scenarios", [])):
        mine = [r for r in rows if r["scenario"] == name]
        x = [int(r["timesteps"]) for r in mine]
        y = [float(r["J_c_cl"]) for r in mine]
        term = [r["terminated"] == "True" for r in mine]
        plotted += y
        c = f"C{i}"
        ax[1].plot(x, y, "-", color=c, lw=0.8, label=f"policy on {name} (deterministic)")
        ax[1].scatter([a for a, t in zip(x, term) if t], [b for b, t in zip(y, term) if t],
                      color="r", marker="x")  # fmt: skip
        if name in pi.get("J_c_cl", {}):
            ax[1].axhline(pi["J_c_cl"][name], color=c, ls="--", label=f"pi on {name}")
            plotted.append(float(pi["J_c_cl"][name]))
    best = record.get("best_eval")
    if best:
        ax[1].axvline(best["timesteps"], color="k", ls=":", label="best policy (validation)")
    if not rows:
        ax[1].text(0.5, 0.5, "no evaluation episodes in this run", transform=ax[1].transAxes,
                   ha="center", va="center")  # fmt: skip
    _log_scale(ax[1], plotted)
    ax[1].set_ylabel("J_c_cl on the validation scenarios [-] (x: left the domain)")
    ax[1].set_xlabel("env steps [-]")
    if ax[1].get_legend_handles_labels()[0]:
        ax[1].legend(fontsize=7)
    wall = record.get("wall_time_s", float("nan"))
    fig.suptitle(
        f"{record['algo'].upper()} on {', '.join(record['scenarios'])}: "
        f"{record.get('timesteps_done', 0)} steps, {wall / 60:.1f} min wall"
    )
    for a in ax:
        a.grid(alpha=0.3)
    out = Path(path) if path is not None else folder / "learning_curves.png"
    fig.savefig(out, dpi=90)
    return fig


def _log_scale(ax: Any, values: list[float]) -> None:
    """A log y axis where every value drawn on ``ax`` is > 0 (J_c_cl), else linear: a log
    axis with nothing positive on it cannot be drawn (a run without evaluations)."""
    if values and min(values) > 0:
        ax.set_yscale("log")


def monitor_rows(folder: Path) -> list[dict[str, Any]]:
    """Training episodes from the Monitor CSVs (columns r, l, t and MONITOR_KEYS)."""
    rows = []
    for path in sorted(folder.glob("*.monitor.csv")):
        with path.open() as f:
            f.readline()  # the Monitor's JSON header line
            for row in csv.DictReader(f):
                row["terminated_early"] = row["terminated_early"] == "True"
                rows.append(row)
    return rows


__all__ = ["monitor_rows", "plot_learning_curves"]
