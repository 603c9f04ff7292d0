"""Plot an episode to PNG: outputs against set-points, inputs, load, M_out against its cap."""

from __future__ import annotations

from pathlib import Path

from evaluation.runner import EpisodeResult


def plot_episode(result: EpisodeResult, path: str | Path, title: str | None = None) -> Path:
    """Write the figure of ``result`` to ``path`` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.t
    fig, ax = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    s = result.summary()
    fig.suptitle(title or f"{result.controller} on {result.scenario}, dt = {result.dt:g} s: "
                 f"J_c_cl = {s['J_c_cl']:.4g}")  # fmt: skip
    ax[0].plot(t, result.tags["LTB131"], label="LTB131")
    ax[0].plot(t, result.setpoints["LTB131"], "k--", label="set-point")
    ax[0].set_ylabel("level [%]")
    for k, c in (("TTb108", "C0"), ("TTb130", "C1")):
        ax[1].plot(t, result.tags[k], color=c, label=k)
        ax[1].plot(t, result.setpoints[k], "--", color=c, label=f"{k} set-point")
    ax[1].set_ylabel("T [K]")
    a = result.actions
    ax[2].plot(t, a[:, 0], label="CV155 [%]")
    ax[2].plot(t, a[:, 1], label="NCR22_a [W]")
    ax[2].plot(t, a[:, 2] * 10, label="DeltaP156 [bar] x10")
    ax[2].set_ylabel("inputs")
    ax[3].plot(t, result.load, color="C3", label="NCR22_w")
    ax[3].set_ylabel("load [W]")
    ax[4].plot(t, result.tags["M_out"] * 1e3, label="M_out")
    ax[4].axhline(70.0, color="r", ls="--", label="cap 70 g/s")
    ax[4].set_ylabel("M_out [g/s]")
    ax[4].set_xlabel("time [s]")
    for x in ax:
        x.grid(alpha=0.3)
        x.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


__all__ = ["plot_episode"]
