"""Closed-loop evaluation: run any controller on any scenario, score it with J_c_cl, plot."""

from cryo_gym.evaluation.plots import plot_episode
from cryo_gym.evaluation.runner import EpisodeResult, run_episode

__all__ = ["EpisodeResult", "plot_episode", "run_episode"]
