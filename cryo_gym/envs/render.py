"""The environment's figure: outputs against set-points, inputs, load, M_out against its cap."""

from __future__ import annotations

from typing import Any

import numpy as np


def draw(history: dict[str, list[float]], window: float, fig: Any, mode: str) -> tuple[Any, Any]:
    """Draw the last ``window`` seconds of ``history``; returns (figure, RGB array or None)."""
    import matplotlib

    if mode == "rgb_array":
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if fig is None:
        fig, _ = plt.subplots(5, 1, figsize=(8, 9), sharex=True)
    axes = fig.axes
    for ax in axes:
        ax.clear()
    h = {k: np.asarray(v) for k, v in history.items()}
    t = h["t"]
    keep = t >= (t[-1] - window if t.size else 0.0)
    t = t[keep]

    def line(ax: Any, key: str, label: str, **kw: Any) -> None:
        ax.plot(t, h[key][keep], label=label, **kw)

    line(axes[0], "LTB131", "LTB131")
    line(axes[0], "r_LTB131", "set-point", ls="--", color="k")
    axes[0].set_ylabel("level [%]")
    line(axes[1], "TTb108", "TTb108")
    line(axes[1], "r_TTb108", "TTb108 sp", ls="--", color="C0")
    line(axes[1], "TTb130", "TTb130")
    line(axes[1], "r_TTb130", "TTb130 sp", ls="--", color="C1")
    axes[1].set_ylabel("T [K]")
    line(axes[2], "CV155", "CV155 [%]")
    line(axes[2], "NCR22_a", "NCR22_a [W]")
    line(axes[2], "DeltaP156", "DeltaP156 [bar] x10", color="C2")
    axes[2].lines[-1].set_ydata(h["DeltaP156"][keep] * 10)
    axes[2].set_ylabel("inputs")
    line(axes[3], "NCR22_w", "NCR22_w")
    axes[3].set_ylabel("load [W]")
    axes[4].plot(t, h["M_out"][keep] * 1e3, label="M_out")
    axes[4].axhline(70.0, color="r", ls="--", label="cap 70 g/s")
    axes[4].set_ylabel("M_out [g/s]")
    axes[4].set_xlabel("time [s]")
    for ax in axes:
        ax.legend(loc="upper right", fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.canvas.draw()
    if mode == "human":
        plt.pause(0.001)
        return fig, None
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    return fig, image
