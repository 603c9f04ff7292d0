"""Plot an episode to PNG with the env's 5-panel figure (``cryo_gym.envs.render``)."""

from __future__ import annotations

from pathlib import Path

from cryo_gym.envs.render import figure
from evaluation.runner import EpisodeResult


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


def plot_episode(result: EpisodeResult, path: str | Path, title: str | None = None) -> Path:
    """Write the figure of ``result`` to ``path`` (PNG; its directory must exist); returns
    the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.summary()
    title = title or (
        f"{result.controller} on {result.scenario}, dt = {result.dt:g} s: "
        f"J_c_cl = {s['J_c_cl']:.4g}"
    )
    fig = figure(episode_history(result), title=title)
    path = Path(path)
    try:
        fig.savefig(path, dpi=90)
    finally:
        plt.close(fig)
    return path


__all__ = ["episode_history", "plot_episode"]
