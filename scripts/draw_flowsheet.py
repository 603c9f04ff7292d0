"""Draw the process flow of the cold box (docs/img/cold-box-flowsheet.png).

    python scripts/draw_flowsheet.py [--out docs/img/cold-box-flowsheet.png]

The cold end of plant-model.md section 1: the HP supply and the LP return, NEF34, the split,
CV156, the buffer volume, the turbine T1, the mixer, NEF2, NEF1, the JT valve CV155 and the
bath NS1 with its heater NCR22. On it, at its place, every tag of the env's observation and
action and the heat load, and the boundaries of the paper's subsystems S1..S4 with the
coupling signals that cross them.

The tags are read from the code (``cryo_gym.envs.cold_box.MEASURED_TAGS``,
``cryo_gym.signals.ACTION_ORDER``, the load ``NCR22_w``), the set-points from
``cryo_gym.signals.SETPOINT_ORDER`` and the coupling signals from the subsystems'
``v_out_spec``; a tag or a signal without a place in the drawing raises ValueError, so the
picture cannot fall behind the env. The format follows the suffix of ``--out`` (.png, .svg).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "img" / "cold-box-flowsheet.png"

# Geometry (drawing units): the HP stream runs down the hot column, the LP return up the
# cold column; the exchangers span both; the Brayton branch runs down its own column.
HOT, COLD, BRAYTON = 30.0, 54.0, 93.0
EXCHANGERS = {"NEF34": (79.0, 89.0), "NEF2": (50.0, 61.0), "NEF1": (23.0, 32.0)}  # y bottom, top
EX_X = (23.0, 61.0)
SPLIT_Y, MIXER_Y, EXHAUST_Y = 72.0, 42.0, 42.0
CV155_Y, BATH = 13.0, (35.0, 49.0, -3.0, 7.0)  # bath x0, x1, y0, y1
CV156_Y, BUFFER, TURBINE_Y = 66.0, (88.5, 97.5, 54.0, 61.0), 48.0
# subsystem boxes: x0, x1, y0, y1
BOXES = {
    "S3": ((13.0, 71.0, 76.0, 92.0), "S3  NEF34"),
    "S2": ((13.0, 71.0, 38.5, 65.0), "S2  NEF2 + mixer"),
    "S1": ((13.0, 71.0, -8.0, 35.5), "S1  JT cycle"),
    "S4": ((80.0, 107.0, 39.5, 76.0), "S4  Brayton branch"),
}
BOX_COLOURS = {"S1": "#1f77b4", "S2": "#2ca02c", "S3": "#9467bd", "S4": "#d62728"}

# Tag -> (point on the process, label position, horizontal alignment, description).
TAG_POS: dict[str, tuple[tuple[float, float], tuple[float, float], str, str]] = {
    "Feb150": ((HOT, 95.5), (HOT - 3.0, 95.5), "right", "total HP flow"),
    "M_out": ((COLD, 95.5), (COLD + 3.0, 95.5), "left", "return flow, cap 70 g/s"),
    "TTb108": ((HOT, 19.0), (HOT - 3.0, 19.0), "right", "JT-valve inlet"),
    "CV155": ((HOT, CV155_Y), (HOT - 3.5, CV155_Y), "right", "JT valve opening"),
    "LTB131": ((37.5, 3.0), (HOT - 3.0, 2.0), "right", "bath level"),
    "PTb218": ((46.0, 7.0), (58.0, 12.5), "left", "bath pressure"),
    "NCR22_a": ((39.0, -1.2), (HOT - 3.0, -4.0), "right", "heater power"),
    "NCR22_w": ((45.0, -1.2), (58.0, -5.0), "left", "heat load (disturbance)"),
    "DeltaP156": ((BRAYTON, CV156_Y), (BRAYTON + 4.0, CV156_Y), "left", "CV156 drop\n(PI loop)"),
    "PTb207": ((BRAYTON, 52.5), (BRAYTON + 3.5, 52.5), "left", "turbine inlet"),
    "TTb128": ((BRAYTON, 51.5), (BRAYTON - 3.5, 51.5), "right", "turbine inlet"),
    "TTb130": ((86.0, EXHAUST_Y), (96.0, 36.0), "center", "turbine outlet"),
}
# Where the coupling signals cross a boundary: anchor -> (point, label position, alignment),
# and the anchor of every (source, destination, stream) of the paper's Table 1.
ANCHORS: dict[str, tuple[tuple[float, float], tuple[float, float], str]] = {
    "S1/S2 hot": ((HOT, 37.0), (HOT - 3.0, 37.0), "right"),
    "S1/S2 cold": ((COLD, 37.0), (COLD + 3.0, 37.0), "left"),
    "S2/S3 hot": ((HOT, 69.5), (HOT - 3.0, 68.0), "right"),
    "S2/S3 cold": ((COLD, 70.5), (COLD + 3.0, 68.0), "left"),
    "S3/S4 feed": ((75.5, SPLIT_Y), (75.5, 76.5), "center"),
    "S2/S4 exhaust": ((75.5, EXHAUST_Y), (75.5, 46.5), "center"),
}
SIGNAL_ANCHOR = {  # (src, dst) -> {signal name: anchor}
    ("S1", "S2"): {"M_H": "S1/S2 hot", "M_C": "S1/S2 cold", "T_C": "S1/S2 cold"},
    ("S2", "S1"): {"T_H": "S1/S2 hot", "P_H": "S1/S2 hot", "P_C": "S1/S2 cold"},
    ("S2", "S3"): {"M_H": "S2/S3 hot", "M_C": "S2/S3 cold", "T_C": "S2/S3 cold"},
    ("S3", "S2"): {"T_H": "S2/S3 hot", "P_H": "S2/S3 hot", "P_C": "S2/S3 cold"},
    ("S3", "S4"): {"T_H": "S3/S4 feed", "P_H": "S3/S4 feed"},
    ("S4", "S3"): {"M_H": "S3/S4 feed"},
    ("S2", "S4"): {"P_C": "S2/S4 exhaust"},
    ("S4", "S2"): {"M_C": "S2/S4 exhaust", "T_C": "S2/S4 exhaust"},
}
KIND_COLOURS = {"measured": "#1f4e9c", "input": "#c05000", "load": "#b0006a"}


def env_tags() -> dict[str, str]:
    """Every tag of the env's observation and action, and the load: tag -> kind
    ("measured", "input", "load"), read from the code."""
    from cryo_gym.signals import ACTION_ORDER, MEASURED_TAGS

    tags = dict.fromkeys(MEASURED_TAGS, "measured")
    tags |= dict.fromkeys(ACTION_ORDER, "input")
    tags["NCR22_w"] = "load"
    return tags


def tracked_tags() -> tuple[str, ...]:
    """The outputs with a set-point in the observation."""
    from cryo_gym.signals import SETPOINT_ORDER

    return tuple(SETPOINT_ORDER)


def coupling_signals() -> list[tuple[str, str, str]]:
    """Every coupling signal (src, dst, name), from the subsystems' declarations."""
    from cryo_gym.subsystems import S1JouleThomson, S2Nef2Mixer, S3Nef34, S4BraytonBranch

    return [
        (sub.name, dst, n)
        for sub in (S1JouleThomson, S2Nef2Mixer, S3Nef34, S4BraytonBranch)
        for dst, names in sub.v_out_spec.items()
        for n in names
    ]


def missing_positions() -> list[str]:
    """Tags, set-points and coupling signals of the code that have no place in the
    drawing (empty when the drawing is complete)."""
    missing = [t for t in env_tags() if t not in TAG_POS]
    missing += [f"{t} (set-point)" for t in tracked_tags() if t not in TAG_POS]
    missing += [
        f"{n}[{s[1:]}->{d[1:]}]"
        for s, d, n in coupling_signals()
        if n not in SIGNAL_ANCHOR.get((s, d), {})
    ]
    return missing


def check() -> None:
    """Raise ValueError naming whatever the code has and the drawing lacks."""
    missing = missing_positions()
    if missing:
        raise ValueError(
            "scripts/draw_flowsheet.py: no place in the drawing for " + ", ".join(missing)
        )


# -- drawing ---------------------------------------------------------------------------
def _flow(ax: Axes, points: list[tuple[float, float]], arrow_every: bool = True) -> None:
    """A process line through ``points`` with a flow arrow on each segment."""
    xs, ys = zip(*points)
    ax.plot(xs, ys, color="k", lw=1.6, solid_capstyle="round", zorder=2)
    if arrow_every:
        for (x0, y0), (x1, y1) in zip(points[:-1], points[1:]):
            if abs(x1 - x0) + abs(y1 - y0) < 3.0:
                continue
            xm, ym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            ax.annotate(
                "",
                xy=(xm + 0.01 * (x1 - x0), ym + 0.01 * (y1 - y0)),
                xytext=(xm, ym),
                arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.2, "mutation_scale": 14},
                zorder=3,
            )


def _valve(ax: Axes, x: float, y: float, name: str, side: float = 1.0, size: float = 1.8) -> None:
    """A control valve (bow tie) on a vertical line, its actuator on ``side`` (+1 right,
    -1 left) and its name beyond the actuator."""
    from matplotlib.patches import Polygon

    s = size
    pts = [(x - s, y + s), (x + s, y + s), (x - s, y - s), (x + s, y - s)]
    ax.add_patch(Polygon(pts, closed=True, fc="white", ec="k", lw=1.3, zorder=4))
    ax.plot([x, x + side * 2.6 * s], [y, y], color="k", lw=1.0, zorder=4)
    ax.add_patch(
        Polygon(
            [
                (x + side * 2.6 * s, y - 0.8 * s),
                (x + side * 2.6 * s, y + 0.8 * s),
                (x + side * 3.4 * s, y),
            ],
            closed=True,
            fc="k",
            ec="k",
            zorder=4,
        )
    )
    ax.text(
        x + side * 3.9 * s,
        y,
        name,
        ha="left" if side > 0 else "right",
        va="center",
        fontsize=8.5,
        weight="bold",
        zorder=5,
    )


def _exchanger(ax: Axes, name: str, y0: float, y1: float) -> None:
    from matplotlib.patches import FancyBboxPatch

    x0, x1 = EX_X
    ax.add_patch(
        FancyBboxPatch(
            (x0, y0),
            x1 - x0,
            y1 - y0,
            boxstyle="round,pad=0.2,rounding_size=1",
            fc="#eef3f8",
            ec="k",
            lw=1.3,
            zorder=1,
        )
    )
    ax.text(
        0.5 * (HOT + COLD),
        0.5 * (y0 + y1),
        name,
        ha="center",
        va="center",
        fontsize=11,
        weight="bold",
        zorder=5,
    )
    ax.text(HOT + 1.2, y1 - 1.5, "hot", fontsize=7, color="#a33", va="top", zorder=5)
    ax.text(COLD - 1.2, y0 + 1.5, "cold", fontsize=7, color="#33a", ha="right", zorder=5)


def _node(ax: Axes, x: float, y: float, name: str, side: str = "right") -> None:
    ax.plot([x], [y], "o", color="k", ms=6, zorder=5)
    dx = 1.5 if side == "right" else -1.5
    ax.text(
        x + dx,
        y + 1.0,
        name,
        fontsize=8,
        ha="left" if side == "right" else "right",
        va="bottom",
        style="italic",
        zorder=5,
    )


def _tag(ax: Axes, tag: str, kind: str, tracked: bool) -> None:
    (px, py), (lx, ly), ha, what = TAG_POS[tag]
    colour = KIND_COLOURS[kind]
    marker = {"measured": "o", "input": "D", "load": "s"}[kind]
    ax.plot([px], [py], marker, ms=7, mfc="white", mec=colour, mew=2.0, zorder=6)
    ax.plot([px, lx], [py, ly], color=colour, lw=0.8, zorder=5)
    text = f"{tag}{' + set-point' if tracked else ''}\n{what}"
    ax.text(
        lx,
        ly,
        text,
        ha=ha,
        va="center",
        fontsize=8.5,
        color=colour,
        zorder=7,
        weight="bold" if tracked else "normal",
        linespacing=1.1,
        bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": colour, "lw": 0.8},
    )


def _coupling(ax: Axes, anchor: str, lines: list[str], colour: str) -> None:
    (px, py), (lx, ly), ha = ANCHORS[anchor]
    ax.plot([px], [py], marker="o", ms=4, color="#555", zorder=6)
    ax.plot([px, lx], [py, ly], color="#777", lw=0.6, ls=":", zorder=5)
    ax.text(
        lx,
        ly,
        "\n".join(lines),
        ha=ha,
        va="center",
        fontsize=7.5,
        color="#333",
        family="monospace",
        zorder=7,
        linespacing=1.15,
        bbox={"boxstyle": "round,pad=0.25", "fc": "#fbfbf2", "ec": "#999", "lw": 0.6},
    )


def draw() -> Figure:
    """The flow sheet as a ``matplotlib.figure.Figure``; raises ValueError when a tag or a
    coupling signal of the code has no place in it."""
    from matplotlib.figure import Figure
    from matplotlib.patches import FancyBboxPatch, Polygon, Rectangle

    check()
    fig = Figure(figsize=(10.5, 11.5), layout="constrained")
    ax = fig.subplots()
    ax.set_xlim(9.0, 109.0)
    ax.set_ylim(-12.0, 103.0)
    ax.set_aspect("equal")
    ax.axis("off")

    # subsystem boundaries (below everything)
    for name, ((x0, x1, y0, y1), label) in BOXES.items():
        c = BOX_COLOURS[name]
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fc=c, alpha=0.06, ec="none", zorder=0))
        ax.add_patch(
            Rectangle((x0, y0), x1 - x0, y1 - y0, fc="none", ec=c, lw=1.4, ls="--", zorder=0.5)
        )
        ax.text(
            x0 + 0.8,
            y1 - 0.8,
            label,
            color=c,
            fontsize=10.5,
            weight="bold",
            ha="left",
            va="top",
            zorder=1,
        )

    # HP stream down the hot column, CV155, into the bath
    bx0, bx1, by0, by1 = BATH
    _flow(ax, [(HOT, 101.0), (HOT, 89.0)])
    _flow(ax, [(HOT, 79.0), (HOT, 61.0)])
    _flow(ax, [(HOT, 50.0), (HOT, 32.0)])
    _flow(ax, [(HOT, 23.0), (HOT, CV155_Y)], arrow_every=False)
    _flow(ax, [(HOT, CV155_Y), (HOT, 4.0), (bx0, 4.0)])
    ax.text(HOT + 1.0, 101.8, "HP supply 16 bar, 78 K", ha="right", va="bottom", fontsize=9.5)
    # LP return: bath gas up the cold column to the compressors
    _flow(ax, [(bx1 - 3.0, by1), (bx1 - 3.0, 10.0), (COLD, 10.0), (COLD, 23.0)])
    _flow(ax, [(COLD, 32.0), (COLD, 50.0)])
    _flow(ax, [(COLD, 61.0), (COLD, 79.0)])
    _flow(ax, [(COLD, 89.0), (COLD, 101.0)])
    ax.text(
        COLD - 1.0,
        101.8,
        "LP return 1.05 bar (to the compressors)",
        ha="left",
        va="bottom",
        fontsize=9.5,
    )
    for name, (y0, y1) in EXCHANGERS.items():
        _exchanger(ax, name, y0, y1)

    # Brayton branch: split, CV156, buffer, T1, exhaust into the mixer
    hop = 1.2  # the feed line hops over the cold column
    _flow(ax, [(HOT, SPLIT_Y), (COLD - hop, SPLIT_Y)], arrow_every=True)
    arc_x = [COLD - hop + 2 * hop * i / 12 for i in range(13)]
    arc_y = [SPLIT_Y + max(hop**2 - (x - COLD) ** 2, 0.0) ** 0.5 for x in arc_x]
    ax.plot(arc_x, arc_y, color="k", lw=1.6, zorder=2)
    _flow(ax, [(COLD + hop, SPLIT_Y), (BRAYTON, SPLIT_Y), (BRAYTON, BUFFER[3])])
    _node(ax, HOT, SPLIT_Y, "split", side="right")
    bu0, bu1, bv0, bv1 = BUFFER
    ax.add_patch(
        FancyBboxPatch(
            (bu0, bv0),
            bu1 - bu0,
            bv1 - bv0,
            boxstyle="round,pad=0.2,rounding_size=2.5",
            fc="#f4f4f4",
            ec="k",
            lw=1.3,
            zorder=4,
        )
    )
    ax.text(
        0.5 * (bu0 + bu1),
        0.5 * (bv0 + bv1),
        "buffer\n0.05 m³",
        ha="center",
        va="center",
        fontsize=8,
        zorder=5,
    )
    _flow(ax, [(BRAYTON, bv0), (BRAYTON, TURBINE_Y + 2.0)], arrow_every=False)
    t = TURBINE_Y
    ax.add_patch(
        Polygon(
            [
                (BRAYTON - 2.0, t + 2.0),
                (BRAYTON + 2.0, t + 2.0),
                (BRAYTON + 3.5, t - 2.0),
                (BRAYTON - 3.5, t - 2.0),
            ],
            closed=True,
            fc="white",
            ec="k",
            lw=1.3,
            zorder=4,
        )
    )
    ax.text(BRAYTON + 4.2, t, "turbine T1", fontsize=8.5, va="center", zorder=5)
    _flow(ax, [(BRAYTON, t - 2.0), (BRAYTON, EXHAUST_Y), (COLD, MIXER_Y)])
    _node(ax, COLD, MIXER_Y, "mixer", side="left")
    _valve(ax, BRAYTON, CV156_Y, "CV156", side=-1.0)

    # JT valve and bath
    _valve(ax, HOT, CV155_Y, "CV155 (JT)", side=1.0)
    ax.add_patch(
        FancyBboxPatch(
            (bx0, by0),
            bx1 - bx0,
            by1 - by0,
            boxstyle="round,pad=0.3,rounding_size=2",
            fc="white",
            ec="k",
            lw=1.4,
            zorder=3,
        )
    )
    ax.add_patch(
        Rectangle((bx0, by0), bx1 - bx0, 0.6 * (by1 - by0), fc="#cfe3f7", ec="none", zorder=3.5)
    )
    ax.text(
        0.5 * (bx0 + bx1),
        by1 - 1.6,
        "bath NS1",
        ha="center",
        va="center",
        fontsize=9,
        weight="bold",
        zorder=5,
    )
    zx = [39.0 + 0.5 * i for i in range(13)]
    zy = [-1.2 + (0.8 if i % 2 else -0.8) * (0 < i < 12) for i in range(13)]
    ax.plot(zx, zy, color="#b0006a", lw=1.4, zorder=5)
    ax.text(42.0, 0.6, "heater NCR22", fontsize=7, color="#b0006a", ha="center", zorder=5)

    # tags and coupling signals
    tracked = set(tracked_tags())
    for tag, kind in env_tags().items():
        _tag(ax, tag, kind, tag in tracked)
    grouped: dict[str, dict[tuple[str, str], list[str]]] = {}
    for s, d, n in coupling_signals():
        grouped.setdefault(SIGNAL_ANCHOR[(s, d)][n], {}).setdefault((s, d), []).append(n)
    for anchor, pairs in grouped.items():
        lines = [f"{s}→{d}: {', '.join(ns)}" for (s, d), ns in pairs.items()]
        _coupling(ax, anchor, lines, "#333")

    _legend(ax)
    fig.suptitle(
        "cryo-gym cold box: the 4.5 K cold end, its tags and the subsystems S1-S4", fontsize=12
    )
    return fig


def _legend(ax: Axes) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = [
        Line2D(
            [],
            [],
            marker="o",
            ls="",
            mfc="white",
            mec=KIND_COLOURS["measured"],
            mew=2,
            label="observation (bold: tracked,\nits set-point observed too)",
        ),
        Line2D(
            [], [], marker="D", ls="", mfc="white", mec=KIND_COLOURS["input"], mew=2, label="action"
        ),
        Line2D(
            [],
            [],
            marker="s",
            ls="",
            mfc="white",
            mec=KIND_COLOURS["load"],
            mew=2,
            label="heat load (scenario;\nobserved if observe_load)",
        ),
        Line2D(
            [],
            [],
            marker="o",
            ls=":",
            color="#777",
            ms=4,
            label="coupling signals\ncrossing a boundary",
        ),
        Patch(fc="none", ec="#555", ls="--", label="subsystem boundary"),
    ]
    ax.legend(
        handles=handles, loc="lower right", fontsize=8, frameon=True, bbox_to_anchor=(1.0, 0.0)
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output file (.png or .svg)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    draw().savefig(out, dpi=110)
    print(f"written: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
