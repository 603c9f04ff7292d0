"""The figure of an episode: the env's episode figure (``cryo_gym.envs.render.figure``)
drawn from an ``EpisodeResult``."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from cryo_gym.envs.render import figure
from cryo_gym.evaluation.runner import EpisodeResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def episode_history(result: EpisodeResult) -> dict[str, list[float]]:
    """The figure's history (``cryo_gym.envs.render.HISTORY_KEYS``) from an episode."""
    h = {"t": result.t, "NCR22_w": result.load}
    for k in ("LTB131", "TTb108", "TTb130", "M_out"):
        h[k] = result.tags[k]
    for i, k in enumerate(("CV155", "NCR22_a", "DeltaP156")):
        h[k] = result.actions[:, i]
    for k, v in result.setpoints.items():
        h[f"r_{k}"] = v
    return h


def plot_episode(
    result: EpisodeResult, path: str | Path | None = None, title: str | None = None
) -> Figure:
    """The figure of ``result`` (outputs against set-points, inputs held over each control
    step, the load, M_out against its cap), titled with the controller, scenario, dt and
    J_c_cl unless ``title`` is given.

    Returns the ``matplotlib.figure.Figure`` (not registered with pyplot: nothing to close,
    and the notebook's backend is left alone). With ``path`` it is also written there
    (PNG at 90 dpi; the directory must exist: FileNotFoundError otherwise); later
    ``fig.savefig(other_path)`` writes it again in any format.
    """
    s = result.summary()
    title = title or (
        f"{result.controller} on {result.scenario}, dt = {result.dt:g} s: "
        f"J_c_cl = {s['J_c_cl']:,.0f}"
    )
    fig = figure(episode_history(result), title=title)
    if path is not None:
        fig.savefig(Path(path), dpi=90)
    return fig


__all__ = ["episode_history", "plot_episode"]
