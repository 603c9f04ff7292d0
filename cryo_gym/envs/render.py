"""The cold box's episode figure: the outputs against their set-points (left column) and
the inputs and the heat load (right column), one quantity and one unit per axis. The env's
``render()`` and ``cryo_gym.evaluation.plot_episode`` both draw it with ``figure``.

Inputs are drawn as the plant receives them, held over each control step (zero-order hold,
``drawstyle="steps-post"``); the load and the set-points are piecewise-constant profiles
and are drawn held as well. Figures are made with ``matplotlib.figure.Figure`` and no
pyplot state, so nothing here selects a backend; only ``render_mode="human"`` opens a
pyplot window.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

HISTORY_KEYS = ("t", "LTB131", "TTb108", "TTb130", "M_out", "CV155", "NCR22_a", "DeltaP156",
                "NCR22_w", "r_LTB131", "r_TTb108", "r_TTb130")  # fmt: skip
# (key, axis label, scale from the history's unit to the axis unit, smallest y span drawn
# in the axis unit: a flat line shows as flat, not as rounding noise)
OUTPUT_PANELS = (("LTB131", "LTB131 [%]", 1.0, 0.5), ("TTb108", "TTb108 [K]", 1.0, 0.1),
                 ("TTb130", "TTb130 [K]", 1.0, 0.1),
                 ("M_out", "M_out [g/s]", 1e3, 1.0))  # fmt: skip
INPUT_PANELS = (("CV155", "CV155 [%]", 1.0, 2.0), ("NCR22_a", "NCR22_a [W]", 1.0, 2.0),
                ("DeltaP156", "DeltaP156 [bar]", 1.0, 0.2))  # fmt: skip
LOAD_PANEL = ("NCR22_w", "load NCR22_w [W]", 1.0, 10.0)
M_OUT_CAP_G_S = 70.0
HELD = {"drawstyle": "steps-post"}  # zero-order hold: each value from its time to the next


def input_steps(
    t: Sequence[float] | np.ndarray, values: Sequence[float] | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates of a ``steps-post`` line for inputs recorded at the end ``t[k]`` of the
    control step they were applied over: each value is placed at its step's start
    (``t[k-1]``; for the first, ``t[0]`` minus the first spacing) and the last one is held
    to ``t[-1]``. Returns (x, y) with one point more than ``t``."""
    t = np.asarray(t, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.size == 0:
        return t, v
    first = t[0] - (t[1] - t[0]) if t.size > 1 else t[0]
    return np.concatenate([[first], t]), np.concatenate([v, v[-1:]])


def new_figure(figsize: tuple[float, float]) -> Figure:
    """A ``matplotlib.figure.Figure`` with constrained layout, not registered with pyplot
    (nothing to close; ``fig.savefig(path)`` writes it, a notebook shows it)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def figure(
    history: Mapping[str, Sequence[float] | np.ndarray],
    window: float | None = None,
    fig: Figure | None = None,
    title: str | None = None,
    figsize: tuple[float, float] = (12.0, 8.0),
) -> Figure:
    """Draw ``history`` on a 4 x 2 grid and return the ``matplotlib.figure.Figure``.

    ``history`` (``HISTORY_KEYS``): t [s]; LTB131 %, TTb108 K, TTb130 K, M_out kg/s (drawn
    in g/s) at t; CV155 %, NCR22_a W, DeltaP156 bar, the inputs applied over the control
    step ending at t[k] (drawn held from that step's start); NCR22_w W and the set-points
    r_* at t (profile values, drawn held from t). ``window``: only the last ``window`` s.
    ``fig``: a figure to draw on (its axes are cleared and reused; a new ``Figure`` of
    ``figsize`` inches if None). Left column: the outputs with their set-points and the
    M_out cap; right column: CV155, NCR22_a, DeltaP156 and the load.
    """
    if fig is None:
        fig = new_figure(figsize)
    if len(fig.axes) != 8:
        fig.clear()
        fig.subplots(4, 2, sharex=True)
    axes = np.array(fig.axes).reshape(4, 2)
    for ax in axes.flat:
        ax.clear()
    h = {k: np.asarray(history[k], dtype=float) for k in HISTORY_KEYS}
    keep = np.ones(h["t"].shape, bool)
    if window is not None and h["t"].size:
        keep = h["t"] >= h["t"][-1] - window
    t = h["t"][keep]
    for ax, (key, ylabel, scale, span) in zip(axes[:, 0], OUTPUT_PANELS):
        ax.plot(t, h[key][keep] * scale, color="C0", label=key)
        if f"r_{key}" in h:
            ax.plot(t, h[f"r_{key}"][keep], color="k", ls="--", lw=0.9, label="set-point", **HELD)
        if key == "M_out":
            ax.axhline(M_OUT_CAP_G_S, color="r", ls="--", lw=0.9, label="cap 70 g/s")
        ax.set_ylabel(ylabel)
        _at_least(ax, span)
    for ax, (key, ylabel, scale, span) in zip(axes[:3, 1], INPUT_PANELS):
        x, y = input_steps(t, h[key][keep] * scale)
        ax.plot(x, y, color="C2", label=key, **HELD)
        ax.set_ylabel(ylabel)
        _at_least(ax, span)
    key, ylabel, scale, span = LOAD_PANEL
    axes[3, 1].plot(t, h[key][keep] * scale, color="C3", label=key, **HELD)
    axes[3, 1].set_ylabel(ylabel)
    _at_least(axes[3, 1], span)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    for ax in axes[:, 0]:  # the right column's axes each name their one line
        ax.legend(loc="best", fontsize=7)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def _at_least(ax: Any, span: float) -> None:
    """Widen ``ax``'s y range to ``span`` (around its data) if the data span less, and
    write tick labels without an offset."""
    ax.ticklabel_format(axis="y", useOffset=False)
    lines = [ln.get_ydata() for ln in ax.get_lines()]
    y = np.concatenate([np.asarray(v, dtype=float) for v in lines]) if lines else np.array([])
    y = y[np.isfinite(y)]
    if y.size and y.max() - y.min() < span:
        mid = 0.5 * (y.max() + y.min())
        ax.set_ylim(mid - 0.6 * span, mid + 0.6 * span)


def draw(
    history: Mapping[str, Sequence[float]], window: float, fig: Figure | None, mode: str
) -> tuple[Figure, np.ndarray | None]:
    """The env's render: the last ``window`` s on ``fig`` (made on the first call: a pyplot
    window for ``mode="human"``, an off-screen Agg canvas for ``"rgb_array"``); returns
    (figure, RGB array or None)."""
    figsize = (10.0, 7.0)
    if fig is None:
        if mode == "human":
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=figsize, layout="constrained")
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            fig = new_figure(figsize)
            FigureCanvasAgg(fig)  # this figure's canvas only: the backend is left alone
    fig = figure(history, window, fig)
    fig.canvas.draw()
    if mode == "human":
        import matplotlib.pyplot as plt

        plt.pause(0.001)
        return fig, None
    return fig, np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def close_figure(fig: Figure | None) -> None:
    """Close ``fig``'s pyplot window if it has one (``render_mode="human"``); a plain
    ``Figure`` needs no closing."""
    plt = sys.modules.get("matplotlib.pyplot")
    if fig is not None and plt is not None:
        plt.close(fig)
