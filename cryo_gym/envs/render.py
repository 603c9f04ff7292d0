"""The cold box's 5-panel figure: outputs against set-points, inputs, load, M_out against
its cap. The env's ``render()`` and ``evaluation.plot_episode`` both draw it with
``figure``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

HISTORY_KEYS = ("t", "LTB131", "TTb108", "TTb130", "M_out", "CV155", "NCR22_a", "DeltaP156",
                "NCR22_w", "r_LTB131", "r_TTb108", "r_TTb130")  # fmt: skip


def figure(
    history: Mapping[str, Sequence[float] | np.ndarray],
    window: float | None = None,
    fig: Any = None,
    title: str | None = None,
    figsize: tuple[float, float] = (9.0, 11.0),
) -> Any:
    """Draw ``history`` (``HISTORY_KEYS``: t [s], LTB131 %, TTb108 K, TTb130 K, M_out kg/s,
    CV155 %, NCR22_a W, DeltaP156 bar, NCR22_w W and the set-points r_*), its last
    ``window`` s if given, on ``fig`` (a new one if None); returns the figure."""
    import matplotlib.pyplot as plt

    if fig is None:
        fig, _ = plt.subplots(5, 1, figsize=figsize, sharex=True)
    axes = fig.axes
    for ax in axes:
        ax.clear()
    h = {k: np.asarray(history[k], dtype=float) for k in HISTORY_KEYS}
    keep = np.ones(h["t"].shape, bool)
    if window is not None and h["t"].size:
        keep = h["t"] >= h["t"][-1] - window
    t = h["t"][keep]

    def line(ax: Any, key: str, label: str, scale: float = 1.0, **kw: Any) -> None:
        ax.plot(t, h[key][keep] * scale, label=label, **kw)

    line(axes[0], "LTB131", "LTB131")
    line(axes[0], "r_LTB131", "set-point", ls="--", color="k")
    axes[0].set_ylabel("level [%]")
    for k, c in (("TTb108", "C0"), ("TTb130", "C1")):
        line(axes[1], k, k, color=c)
        line(axes[1], f"r_{k}", f"{k} set-point", ls="--", color=c)
    axes[1].set_ylabel("T [K]")
    line(axes[2], "CV155", "CV155 [%]")
    line(axes[2], "NCR22_a", "NCR22_a [W]")
    line(axes[2], "DeltaP156", "DeltaP156 [bar] x10", scale=10.0)
    axes[2].set_ylabel("inputs")
    line(axes[3], "NCR22_w", "NCR22_w", color="C3")
    axes[3].set_ylabel("load [W]")
    line(axes[4], "M_out", "M_out", scale=1e3)
    axes[4].axhline(70.0, color="r", ls="--", label="cap 70 g/s")
    axes[4].set_ylabel("M_out [g/s]")
    axes[4].set_xlabel("time [s]")
    for ax in axes:
        ax.legend(loc="upper right", fontsize=7)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def draw(
    history: Mapping[str, Sequence[float]], window: float, fig: Any, mode: str
) -> tuple[Any, np.ndarray | None]:
    """The env's render: the last ``window`` s; returns (figure, RGB array or None)."""
    import matplotlib

    if mode == "rgb_array":
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = figure(history, window, fig, figsize=(8.0, 9.0))
    fig.canvas.draw()
    if mode == "human":
        plt.pause(0.001)
        return fig, None
    return fig, np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
