"""The plotting helpers: they return a Figure, draw inputs held over each control step, put
one unit on each axis, and leave matplotlib's backend alone (on import and when drawing)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from cryo_gym.controllers.rl.curves import plot_learning_curves
from cryo_gym.envs.render import HISTORY_KEYS, figure, input_steps
from cryo_gym.evaluation import EpisodeResult, plot_episode
from cryo_gym.evaluation.bench.dnn_compare import overlay_figure, timing_figure
from cryo_gym.evaluation.hierarchy_benchmark import overlay
from cryo_gym.evaluation.leaderboard import plot_leaderboard

INPUTS = ("CV155", "NCR22_a", "DeltaP156")
UNIT = re.compile(r"\[([^\]]+)\]")


def _result(dt: float = 2.0, n: int = 30) -> EpisodeResult:
    """A made-up episode (no plant): ramps and steps of the right shapes and units."""
    t = dt * np.arange(1, n + 1)
    ramp = np.linspace(0.0, 1.0, n)
    tags = {"LTB131": 60.5 + ramp, "TTb108": 5.2 + 0.1 * ramp, "TTb130": 9.9 - ramp,
            "M_out": 0.069 + 0.002 * ramp}  # fmt: skip
    actions = np.column_stack([55.0 - 5 * ramp, np.where(t > 20, 55.0, 0.0), 0.72 + 2 * ramp])
    grid = np.column_stack([np.arange(1, int(t[-1]) + 1), np.ones((int(t[-1]), 4))])
    return EpisodeResult(
        controller="made-up", scenario="steps", dt=dt, seed=0, t=t, tags=tags,
        actions=actions, setpoints={"LTB131": np.full(n, 60.5), "TTb108": np.full(n, 5.2),
                                    "TTb130": np.full(n, 9.9)},
        load=np.where(t >= 30, 180.0, 407.39), cost_grid=grid, compute_time=np.full(n, 1e-4),
        terminated=False, termination_reason=None, wall_time=1.0,
    )  # fmt: skip


def _one_unit_per_axis(fig: Figure) -> None:
    """Every axis that holds data names exactly one unit, in brackets, in its y label."""
    for ax in fig.axes:
        if ax.get_lines() or ax.patches or ax.collections:
            units = UNIT.findall(ax.get_ylabel())
            assert len(units) == 1, f"y label {ax.get_ylabel()!r}: one [unit] expected"


def _lines_by_label(fig: Figure) -> dict[str, list]:
    out: dict[str, list] = {}
    for ax in fig.axes:
        for line in ax.get_lines():
            out.setdefault(line.get_label(), []).append((ax, line))
    return out


def test_input_steps_places_each_value_at_its_step_start() -> None:
    x, y = input_steps([2.0, 4.0, 6.0], [1.0, 2.0, 3.0])
    assert x.tolist() == [0.0, 2.0, 4.0, 6.0] and y.tolist() == [1.0, 2.0, 3.0, 3.0]
    x, y = input_steps([0.7, 1.4], [5.0, 6.0])
    assert np.allclose(x, [0.0, 0.7, 1.4]) and y.tolist() == [5.0, 6.0, 6.0]
    assert input_steps([3.0], [1.0])[0].tolist() == [3.0, 3.0]
    assert input_steps([], [])[0].size == 0


def test_plot_episode_returns_the_figure_with_held_inputs_and_one_unit_per_axis(
    tmp_path: Path,
) -> None:
    res = _result()
    fig = plot_episode(res)  # no path: nothing written
    assert isinstance(fig, Figure) and not list(tmp_path.iterdir())
    _one_unit_per_axis(fig)
    lines = _lines_by_label(fig)
    for i, k in enumerate(INPUTS):
        ((ax, line),) = lines[k]
        assert line.get_drawstyle() == "steps-post"
        assert k in ax.get_ylabel()
        x, y = line.get_data()
        # the action of the step ending at t[k] is held from t[k-1] (0 for the first)
        assert np.allclose(x, np.concatenate([[0.0], res.t]))
        assert np.allclose(y[:-1], res.actions[:, i]) and y[-1] == y[-2]
    ((_, load),) = lines["NCR22_w"]
    assert load.get_drawstyle() == "steps-post"
    for k in ("LTB131", "TTb108", "TTb130", "M_out"):  # measured outputs: plain lines
        ((_, line),) = lines[k]
        assert line.get_drawstyle() == "default"
    assert all(line.get_drawstyle() == "steps-post" for _, line in lines["set-point"])
    assert plot_episode(res, tmp_path / "e.png") is not None
    assert (tmp_path / "e.png").stat().st_size > 10_000
    fig.savefig(tmp_path / "e.svg")  # the returned figure saves in any format
    assert (tmp_path / "e.svg").stat().st_size > 10_000


def test_render_figure_reuses_a_given_figure_and_windows() -> None:
    res = _result()
    h = {k: v for k, v in _history(res).items() if k in HISTORY_KEYS}
    fig = figure(h)
    axes = list(fig.axes)
    assert figure(h, window=20.0, fig=fig) is fig and fig.axes == axes
    ((_, line),) = _lines_by_label(fig)["CV155"]
    assert line.get_xdata()[0] >= res.t[-1] - 20.0 - res.dt


def _history(res: EpisodeResult) -> dict[str, np.ndarray]:
    from cryo_gym.evaluation.plots import episode_history

    return episode_history(res)


def _traces(res: EpisodeResult) -> dict[str, list[float]]:
    return {
        "t": res.t.tolist(),
        **{k: v.tolist() for k, v in res.tags.items()},
        "actions": res.actions.tolist(),
        **{k: res.actions[:, i].tolist() for i, k in enumerate(INPUTS)},
        **{f"r_{k}": v.tolist() for k, v in res.setpoints.items()},
    }


def test_benchmark_figures_return_figures_with_held_inputs(tmp_path: Path) -> None:
    recs = [{"label": f"run {dt:g}", "scenario": "paper-pulses", "period": dt,
             "traces": _traces(_result(dt, int(60 / dt))),
             "series": {"t": [0.0, dt], "s1_time_s": [1e-3, 2e-3], "update_time_s": [2e-3, 3e-3]}}
            for dt in (2.0, 0.7)]  # fmt: skip
    figs = {
        "hierarchy": overlay(recs, tmp_path / "h.png"),
        "dnn overlay": overlay_figure(recs, tmp_path / "d.png", "title"),
        "dnn timing": timing_figure(recs, tmp_path / "s.png", "title"),
    }
    for name, fig in figs.items():
        assert isinstance(fig, Figure), name
        _one_unit_per_axis(fig)
    assert {p.name for p in tmp_path.iterdir()} == {"h.png", "d.png", "s.png"}
    assert overlay(recs, scenario="prbs") is None
    for name in ("hierarchy", "dnn overlay"):
        held = [ax for ax in figs[name].axes if any(k in ax.get_ylabel() for k in INPUTS)]
        assert len(held) == 3, name
        for ax in held:
            assert {line.get_drawstyle() for line in ax.get_lines()} == {"steps-post"}, name


def test_leaderboard_and_learning_curves_return_figures(tmp_path: Path) -> None:
    rows = [{"controller": c, "scenario": s, "J_c_cl_mean": 2e4 + i, "J_c_cl_std": 10.0,
             "terminated": c == "b"} for i, (c, s) in enumerate(
                 [(c, s) for c in ("a", "b") for s in ("x", "y")])]  # fmt: skip
    record = {"controllers": ["a", "b"], "scenarios": ["x", "y"], "rows": rows, "seeds": [0],
              "dt": 2.0}  # fmt: skip
    fig = plot_leaderboard(record)
    assert isinstance(fig, Figure)
    _one_unit_per_axis(fig)
    plot_leaderboard(record, tmp_path / "board.png")
    assert (tmp_path / "board.png").stat().st_size > 5_000

    run = tmp_path / "run"
    (run / "monitor").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({
        "scenarios": ["prbs"], "eval_scenario": "paper-pulses", "eval_pi_J_c_cl": 22404.0,
        "algo": "ppo", "timesteps_done": 200, "wall_time_s": 60.0}))  # fmt: skip
    (run / "monitor" / "0.monitor.csv").write_text(
        '#{"t_start": 0}\nr,l,t,J_c_cl,survived_s,terminated_early,scenario\n'
        "-1,100,1.0,5e4,200,False,prbs\n-1,100,2.0,4e4,150,True,prbs\n"
    )
    (run / "eval.csv").write_text("timesteps,J_c_cl,terminated\n100,6e4,False\n200,5e4,True\n")
    fig = plot_learning_curves(run)
    assert isinstance(fig, Figure) and (run / "learning_curves.png").stat().st_size > 5_000
    _one_unit_per_axis(fig)


_HEADLESS = """
import sys, matplotlib
import cryo_gym, cryo_gym.controllers, cryo_gym.evaluation, cryo_gym.evaluation.plots
import cryo_gym.evaluation.leaderboard, cryo_gym.evaluation.hierarchy_benchmark
import cryo_gym.evaluation.bench.dnn_compare, cryo_gym.envs.render
import cryo_gym.controllers.rl.curves
sys.path.insert(0, {tests!r})
from test_plots import _result
from cryo_gym.evaluation import plot_episode
plot_episode(_result(), {png!r})
assert "matplotlib.pyplot" not in sys.modules, "pyplot imported"
print(matplotlib.get_backend())
"""


@pytest.mark.parametrize("backend", [None, "svg"])
def test_headless_drawing_keeps_the_backend(tmp_path: Path, backend: str | None) -> None:
    """Without a display and without MPLBACKEND the helpers write files; with a chosen
    backend (a notebook's), importing the packages and drawing leave it as it was."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MPLBACKEND")}
    if backend is not None:
        env["MPLBACKEND"] = backend
    png = tmp_path / "e.png"
    code = _HEADLESS.format(tests=str(Path(__file__).parent), png=str(png))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300, check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert png.stat().st_size > 10_000
    if backend is not None:
        assert out.stdout.strip() == backend


@pytest.fixture(scope="module")
def flowsheet():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "draw_flowsheet.py"
    spec = importlib.util.spec_from_file_location("draw_flowsheet", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_flowsheet_places_every_observation_and_action_tag(flowsheet, monkeypatch) -> None:
    from cryo_gym.envs.cold_box import MEASURED_TAGS
    from cryo_gym.signals import ACTION_ORDER, SETPOINT_ORDER

    assert set(flowsheet.env_tags()) == {*MEASURED_TAGS, *ACTION_ORDER, "NCR22_w"}
    for tag in (*MEASURED_TAGS, *ACTION_ORDER, *SETPOINT_ORDER, "NCR22_w"):
        assert tag in flowsheet.TAG_POS, tag
    assert flowsheet.missing_positions() == []
    assert len(flowsheet.coupling_signals()) == 18  # the paper's Table 1
    assert isinstance(flowsheet.draw(), Figure)
    monkeypatch.setattr(flowsheet, "env_tags", lambda: {"LTB131": "measured", "TTb999": "measured"})
    with pytest.raises(ValueError, match="TTb999"):
        flowsheet.draw()


def test_learning_curves_of_a_run_without_evaluations(tmp_path: Path) -> None:
    """A run trained without evaluation episodes (``train(..., scorer=None)``, as
    scripts/bench_rl_vec_env.py does) gets its figure: the evaluation axis says there are
    none, instead of failing to log-scale an empty axis; the training axis stays log."""
    run = tmp_path / "run"
    (run / "monitor").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({
        "scenarios": ["prbs"], "eval_scenarios": ["rl-val"], "algo": "ppo",
        "timesteps_done": 200, "wall_time_s": 60.0}))  # fmt: skip
    (run / "monitor" / "0.monitor.csv").write_text(
        '#{"t_start": 0}\nr,l,t,J_c_cl,survived_s,terminated_early,scenario\n'
        "-1,100,1.0,5e4,200,False,prbs\n"
    )
    fig = plot_learning_curves(run)
    assert (run / "learning_curves.png").stat().st_size > 5_000
    train_ax, eval_ax = fig.axes[:2]
    assert train_ax.get_yscale() == "log" and eval_ax.get_yscale() == "linear"
    assert any("no evaluation episodes" in t.get_text() for t in eval_ax.texts)
