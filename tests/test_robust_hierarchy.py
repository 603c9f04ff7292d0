"""The hierarchy that holds everywhere: S3's constraint in the local problems, the plant's
quasi-steady map and the tail cost, r^d at every update, the new scenarios, determinism,
and the robustness suite's record."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import cryo_gym
from cryo_gym import costs
from cryo_gym.controllers import make_controller
from cryo_gym.controllers.hierarchy import (
    Context,
    Coordinator,
    CoordinatorSettings,
    NMPCAgent,
    OpenLoopAgent,
)
from cryo_gym.controllers.nmpc.local import local_nmpc
from cryo_gym.controllers.nmpc.problem import LocalProblem, ProblemData, m_out_columns
from cryo_gym.controllers.nmpc.steady_map import MapGrid, QuasiSteadyMap, level_rate
from cryo_gym.controllers.nmpc.tail import TailSettings, tail_cost
from cryo_gym.evaluation import run_episode
from cryo_gym.parameters import BAR, PlantParams
from cryo_gym.plant import shared_plant
from cryo_gym.scenarios import builtin, get_scenario
from cryo_gym.steady_state import initial_steady_state, solve_steady_state

LOAD = 407.39
DOCS = Path(__file__).resolve().parents[1] / "docs"
NEW = ("setpoint-programme", "capacity-ramp", "capacity-pulses")


@pytest.fixture(scope="module")
def plant():
    return shared_plant(PlantParams())


@pytest.fixture(scope="module")
def steady(plant):
    x, u, _ = initial_steady_state(plant, LOAD, 60.5)
    return x, u, plant.outputs(x, u, [LOAD])


def _s1_data(plant, steady, m_other):
    x, u, out = steady
    sub = plant.subsystems["S1"]
    v = np.tile([out.v[str(s)] for s in sub.v_in_signals], (6, 1))
    return ProblemData(plant.subsystem_states(x)["S1"], np.array([60.5, 5.2]), v,
                       np.array([LOAD]), np.full(6, m_other))  # fmt: skip


# -- scenarios ------------------------------------------------------------------------------
def test_new_scenarios_are_registered_documented_and_seed_deterministic() -> None:
    names = cryo_gym.scenarios.list()
    env_doc = (DOCS / "environment.md").read_text()
    for n in NEW:
        assert n in names and f"``{n}``" in builtin.__doc__ and f"`{n}`" in env_doc
    ramp = get_scenario("capacity-ramp").instantiate()
    assert ramp.load_at(0.0) == 380.0 and ramp.load_at(1000.0) == pytest.approx(450.0)
    assert ramp.load_at(650.0) == pytest.approx(415.0)  # 0.1 W/s from 300 s
    assert ramp.load_at(2399.0) == pytest.approx(380.0)
    prog = get_scenario("setpoint-programme").instantiate()
    assert {w for _, w in prog.load} == {380.0}
    moves = sorted((t, k) for k in ("LTB131", "TTb108") for t, _ in prog.setpoints[k][1:])
    assert [k for _, k in moves] == ["LTB131", "TTb108"] * 3  # in turn, never together
    assert np.all(np.diff([t for t, _ in moves]) >= 300.0)
    pulses = get_scenario("capacity-pulses")
    assert pulses.random
    a, b, c = (pulses.instantiate(np.random.default_rng(s)).load for s in (1, 1, 2))
    assert a == b and a != c
    assert {w for _, w in a} == {350.0, 425.0}


# -- S3's constraint in S1's local problem -----------------------------------------------------
def test_S1_m_out_term_is_zero_under_the_cap_and_grows_over_it(plant, steady) -> None:
    plain = local_nmpc(plant, "S1", 6, 10.0).problem
    pb = LocalProblem(plant, "S1", m_out=True)
    sub = plant.subsystems["S1"]
    assert [str(sub.v_out_signals[i]) for i in m_out_columns(sub)] == ["M_C[1->2]"]
    u = np.tile([0.0, 55.0], (6, 1))
    z = pb.to_scaled(u)
    costs_of = {}
    for m_other in (0.02, 0.04, 0.05):
        data = _s1_data(plant, steady, m_other)
        p = pb.parameters(data, z)
        J = float(pb.cost_grad_symbolic(z, p)[0])
        J0 = float(plain.cost_grad_symbolic(z, plain.parameters(data, z))[0])
        own = pb.predict(p, u).v_out[:, m_out_columns(sub)].sum(axis=1)
        expected = float(np.sum(costs.J_S3(own + m_other)))
        assert J - J0 == pytest.approx(expected, rel=1e-6, abs=1e-6)
        costs_of[m_other] = J - J0
    assert costs_of[0.02] == pytest.approx(0.0, abs=1e-9)  # 39 + 20 g/s: under the cap
    assert 0.0 < costs_of[0.04] < costs_of[0.05]


# -- the tail --------------------------------------------------------------------------------
def test_tail_cost_is_zero_at_rest_and_grows_with_drift_and_violation() -> None:
    step = TailSettings(tau=0.0, length=300.0)
    r = {"LTB131": 60.5, "TTb108": 5.2, "TTb130": 9.9}
    end = {"LTB131": 60.5, "rate": 0.0, "TTb108": 5.2, "TTb130": 9.9, "M_out": 0.069}
    rest = {"rate": 0.0, "TTb108": 5.2, "TTb130": 9.9, "M_out": 0.069}
    terms = ("LTB131", "TTb108", "TTb130", "M_out")
    assert tail_cost(end, rest, r, step, 10.0, terms) == pytest.approx(0.0, abs=1e-12)
    # a level drifting at -0.01 %/s: Q1 int_0^300 (0.01 t)^2 dt / 10 s per row
    drift = {**rest, "rate": -0.01}
    assert tail_cost(end, drift, r, step, 10.0, terms) == pytest.approx(
        1e3 * 1e-4 * 300**3 / 3 / 10
    )
    # M_out 2 g/s over its cap in the long run: J_S3 over 30 rows; under it nothing
    over = {**rest, "M_out": 0.072}
    assert tail_cost(end, over, r, step, 10.0, terms) == pytest.approx(1e10 * 0.002**2 * 30)
    assert tail_cost(end, over, r, step, 10.0, ("LTB131", "TTb108")) == 0.0
    # relaxing with a time constant weighs a steady offset less than a step does
    warm = {**rest, "TTb108": 5.5}
    slow = TailSettings(tau=100.0, length=300.0)
    J_step = tail_cost(end, warm, r, step, 10.0, terms)
    J_slow = tail_cost(end, warm, r, slow, 10.0, terms)
    assert J_step == pytest.approx(1e3 * 0.09 * 30) and 0.0 < J_slow < J_step
    with pytest.raises(ValueError, match="unknown"):
        tail_cost(end, rest, r, step, 10.0, ("level",))


def test_quasi_steady_map_holds_the_level_where_the_steady_state_does(plant) -> None:
    grid = MapGrid(cv155=(50.0, 52.5, 55.0, 57.5, 60.0), dp156=(0.25, 0.5, 0.75, 1.0),
                   q=(370.0, 390.0, 410.0, 430.0))  # fmt: skip
    m = QuasiSteadyMap.build(plant, grid)
    assert m.valid.all()
    ss = solve_steady_state(plant, {"CV155": 55.0, "NCR22_a": 0.0, "DeltaP156": 0.75 * BAR},
                            level=60.5)  # fmt: skip
    q_held = float(ss.d[0])
    v = m(55.0, 0.75, q_held)
    assert abs(v["M_dot_bath"]) < 2e-5  # kg/s: the held heat holds the level
    assert v["TTb108"] == pytest.approx(ss.outputs.tags["TTb108"], abs=0.02)
    assert v["M_out"] == pytest.approx(ss.outputs.tags["M_out"], abs=2e-4)
    assert (
        m(55.0, 0.75, q_held + 15.0)["M_dot_bath"]
        < 0.0
        < m(55.0, 0.75, q_held - 15.0)["M_dot_bath"]
    )
    # past the peak the long-run answer to opening the JT valve is to lose liquid
    assert m(60.0, 0.75, 390.0)["M_dot_bath"] < m(55.0, 0.75, 390.0)["M_dot_bath"]
    # the level rate of the bath model: a mass gain raises the level
    P, M = ss.outputs.tags["P_bath"], ss.outputs.tags["M_bath"]
    assert float(level_rate(plant.params.V_bath, P, M, 1e-3)) > 0.0


# -- the coordinator ---------------------------------------------------------------------------
def test_the_desired_setpoints_are_a_candidate_at_every_update(plant, steady) -> None:
    x, u, out = steady
    agents = {}
    for name, sub in plant.subsystems.items():
        agents[name] = (NMPCAgent(local_nmpc(plant, name, 6, 10.0)) if sub.input_names
                        else OpenLoopAgent(sub, 6, 10.0))  # fmt: skip
    r_d = np.array([60.5, 5.2, 9.9])
    seen = {}
    for desired in (False, True):
        coord = Coordinator(agents, CoordinatorSettings(budget=3, desired_each_update=desired))
        warm = {n: np.tile([u[plant.input_names.index(i)] for i in a.sub.input_names], (6, 1))
                for n, a in agents.items() if a.controlled}  # fmt: skip
        ctx = Context(plant.subsystem_states(x), {"NCR22_w": LOAD}, r_d,
                      coord.routing.stack_from_values(out.v, 6), warm)  # fmt: skip
        evaluated: list[np.ndarray] = []
        plain = coord.evaluate

        def recording(r, c, plain=plain, evaluated=evaluated):
            evaluated.append(np.array(r))
            return plain(r, c)

        coord.evaluate = recording
        coord.update(ctx, r_d + np.array([4.0, 0.2, -1.0]))  # warm r far from r^d
        seen[desired] = any(np.allclose(r, r_d) for r in evaluated)
    assert seen == {False: False, True: True}


def test_hierarchy_is_deterministic_over_two_identical_runs() -> None:
    runs = [
        run_episode(
            make_controller("hier-fg"), "capacity-pulses", dt=2.0, seed=1, episode_length=20.0
        )  # fmt: skip
        for _ in range(2)
    ]
    assert np.array_equal(runs[0].actions, runs[1].actions)
    assert runs[0].summary()["J_c_cl"] == runs[1].summary()["J_c_cl"]


# -- the robustness suite ----------------------------------------------------------------------
SUITE_KEYS = {"suite", "scenarios", "seeds", "load_offsets_W", "baselines", "labels",
              "observation_noise", "runs", "summary"}  # fmt: skip
RUN_KEYS = {"label", "controller", "period", "options", "scenario", "seed", "offset_W",
            "J_c_cl", "terminated", "termination_reason", "update_max_s",
            "simulated_s", "oracles", "failed_updates", "observer_update_s"}  # fmt: skip
CELL_KEYS = {"median", "min", "max", "spread", "n", "n_terminated",
             "n_terminated_where_baselines_complete", "update_max_s",
             "ratio_to_better_baseline", "better_baseline"}  # fmt: skip


def test_robustness_suite_record_keys(tmp_path) -> None:
    from cryo_gym.evaluation import robustness as rob

    shifted = rob.shifted(get_scenario("capacity-pulses"), 1.0)
    assert (shifted.prbs[0].low, shifted.prbs[0].high) == (351.0, 426.0)
    argv = ["--suite", "--runs", "pi@2:pairing=classic", "--scenarios",
            "nominal,capacity-pulses", "--seeds", "0,1", "--load-offsets=-1,0",
            "--episode-length", "4", "--out", str(tmp_path)]  # fmt: skip
    assert rob.main(argv) == 0
    rec = json.loads((tmp_path / "robustness.json").read_text())
    assert set(rec) == SUITE_KEYS
    assert rec["labels"] == ["pi@2:pairing=classic", "pi@2", "pi-classic@2"]
    assert all(set(r) == RUN_KEYS for r in rec["runs"])
    assert len(rec["runs"]) == 3 * (2 + 2 * 2)  # nominal once per shift, PRBS per seed too
    for lab in rec["labels"]:
        for n in rec["scenarios"]:
            assert set(rec["summary"][lab][n]) == CELL_KEYS
    summ = rec["summary"]
    cell = summ["pi@2:pairing=classic"]["capacity-pulses"]
    assert cell["n"] == 4 and cell["n_terminated"] == 0
    assert cell["median"] == summ["pi-classic@2"]["capacity-pulses"]["median"]  # the same PI
    best = min(summ[b]["capacity-pulses"]["median"] for b in ("pi@2", "pi-classic@2"))
    assert cell["ratio_to_better_baseline"] == pytest.approx(cell["median"] / best)
    assert (tmp_path / "robustness.md").exists() and (tmp_path / "robustness.png").exists()
    with pytest.raises(SystemExit):
        rob.main(["--suite", "--scenarios", "nope", "--out", str(tmp_path)])


def test_cryo_gym_robustness_forwards_to_the_suite_and_runs_the_built_ins(tmp_path, capsys) -> None:
    """``cryo-gym robustness`` is ``python -m cryo_gym.evaluation.robustness`` (same options,
    exit 2 on a bad one); the suite's default scenarios are the built-ins, not those registered at
    run time (importing the RL package registers its training scenarios)."""
    import cryo_gym.controllers.rl  # noqa: F401  (registers rl-training-load, rl-validation-*)
    from cryo_gym.evaluation.cli import main
    from cryo_gym.scenarios import builtin_scenarios, list_scenarios

    assert "rl-validation-pulses" in list_scenarios()
    assert "rl-validation-pulses" not in builtin_scenarios()
    assert {"paper-pulses", "capacity-ramp", "setpoint-programme"} <= set(builtin_scenarios())
    with pytest.raises(SystemExit) as err:
        main(["robustness", "--suite", "--scenarios", "nope", "--out", str(tmp_path)])
    assert err.value.code == 2 and "cryo-gym robustness" in capsys.readouterr().err
    argv = ["robustness", "--runs", "pi@2", "--scenario", "nominal", "--load-offsets=0,1",
            "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    rec = json.loads((tmp_path / "robustness.json").read_text())
    assert [r["offset_W"] for r in rec["runs"]] == [0.0, 1.0]


@pytest.mark.slow
def test_robustness_suite_runs_the_hierarchy_on_one_scenario() -> None:
    from cryo_gym.evaluation import robustness as rob

    rec = rob.suite(("hier-fg@2",), ("load-step-down",), (0,), (0.0,))
    cell = rec["summary"]["hier-fg@2"]["load-step-down"]
    assert cell["n"] == 1 and cell["n_terminated"] == 0
    assert cell["ratio_to_better_baseline"] < 0.7 and cell["update_max_s"] < 2.0


def test_run_specs_take_options_after_a_colon_or_a_space_and_names_with_a_colon() -> None:
    from cryo_gym.evaluation.robustness import label, parse_spec

    assert parse_spec("rl:ppo@2") == ("rl:ppo", 2.0, {})
    assert parse_spec("hier-fg@2:tail=0,budget=8") == ("hier-fg", 2.0, {"tail": 0, "budget": 8})
    assert parse_spec("hier-fg+ekf@2 mismatch=0.03") == ("hier-fg+ekf", 2.0, {"mismatch": 0.03})
    assert label("hier-fg@0.7:tail=0") == "hier-fg 0.7 s tail=0"
    for bad in ("pi", "pi@x", "@2", "pi@-1", "pi@2:tail"):
        with pytest.raises(ValueError, match="--runs"):
            parse_spec(bad)


def test_robustness_keeps_each_episode_and_resumes(tmp_path, capsys) -> None:
    """A sweep run again reuses the episodes kept in OUT/episodes (a killed sweep resumes);
    --fresh reruns them; a changed shift is a new episode; --address needs --backend ray."""
    from cryo_gym.evaluation import robustness as rob

    argv = ["--suite", "--runs", "pi@2", "--baselines", "pi-classic@2", "--scenarios",
            "nominal", "--load-offsets=0", "--episode-length", "4",
            "--out", str(tmp_path)]  # fmt: skip
    assert rob.main(argv) == 0
    kept = sorted((tmp_path / "episodes").glob("*.json"))
    assert len(kept) == 2
    record = json.loads(kept[0].read_text())
    record["J_c_cl"] = 12345.0  # marks the kept file: a rerun must read it, not simulate
    kept[0].write_text(json.dumps(record))
    capsys.readouterr()
    assert rob.main(argv) == 0
    assert "2 of 2 episodes reused" in capsys.readouterr().err
    rec = json.loads((tmp_path / "robustness.json").read_text())
    assert 12345.0 in [r["J_c_cl"] for r in rec["runs"]]
    assert rob.main([*argv, "--fresh"]) == 0
    rec = json.loads((tmp_path / "robustness.json").read_text())
    assert 12345.0 not in [r["J_c_cl"] for r in rec["runs"]]
    assert rob.main([*argv[:-2], "--load-offsets=1", "--out", str(tmp_path)]) == 0
    assert len(list((tmp_path / "episodes").glob("*.json"))) == 4
    with pytest.raises(SystemExit):
        rob.main([*argv, "--address", "localhost:6379"])


def test_hierarchy_benchmark_keeps_each_episode_and_resumes(tmp_path) -> None:
    """The hierarchy benchmark's episodes are kept in OUT/episodes and reused when run
    again (a marked kept file shows up in the table); --fresh reruns them."""
    from cryo_gym.evaluation import hierarchy_benchmark as hb

    argv = ["--controllers", "pi", "--scenarios", "load-step-down", "--jobs", "1",
            "--out", str(tmp_path), "--figure", str(tmp_path / "overlay.png")]  # fmt: skip
    assert hb.main(argv) == 0
    (kept,) = (tmp_path / "episodes").glob("*.json")
    record = json.loads(kept.read_text())
    record["J_c_cl"] = 12345.0
    kept.write_text(json.dumps(record))
    assert hb.main(argv) == 0
    assert json.loads((tmp_path / "results.json").read_text())[0]["J_c_cl"] == 12345.0
    assert hb.main([*argv, "--fresh"]) == 0
    assert json.loads((tmp_path / "results.json").read_text())[0]["J_c_cl"] != 12345.0
    with pytest.raises(SystemExit):
        hb.main([*argv, "--address", "localhost:6379"])


@pytest.mark.parametrize(
    ("options", "named"),
    [({"fp_tol": "abc"}, "fp_tol"), ({"relaxation": "x"}, "relaxation"),
     ({"bound_LTB131": float("nan")}, "bound_LTB131"), ({"bound_TTb108": -1}, "bound_TTb108"),
     ({"rhobeg": "x"}, "rhobeg")],
)  # fmt: skip
def test_a_bad_hierarchy_option_is_refused_naming_it(options, named) -> None:
    """The probe set found these refused with a numpy message or an internal name."""
    from cryo_gym.controllers import make_controller

    with pytest.raises(ValueError, match=named):
        make_controller("hier-fg", period=2.0, **options)


def test_a_horizon_too_short_for_the_tail_is_refused_naming_steps() -> None:
    """steps='nan' was taken, and one move with the tail failed deep in the problem's build
    without naming steps (probe set); tail=0 runs a single move."""
    from cryo_gym.controllers import make_controller

    for options in ({"steps": "nan"}, {"steps": "2.5"}, {"N": 1}):
        with pytest.raises(ValueError, match="steps"):
            make_controller("hier-fg", period=2.0, **options)
    assert make_controller("hier-fg", period=2.0, steps="2.5", tail=0).N == 1


def test_robustness_and_hierarchy_benchmark_take_import(tmp_path, capsys, monkeypatch) -> None:
    """--import MODULE: its registered controller and scenario can be named in the suite's
    run specs and --scenarios (here and in the workers); a module that does not import is
    refused naming it."""
    import textwrap

    from cryo_gym.controllers.registry import CONTROLLERS
    from cryo_gym.evaluation import hierarchy_benchmark as hb
    from cryo_gym.evaluation import robustness as rob
    from cryo_gym.scenarios.registry import unregister_scenario

    (tmp_path / "rob_plugins.py").write_text(textwrap.dedent("""
        from cryo_gym.controllers import DecentralizedPI, register_controller
        from cryo_gym.scenarios import Scenario, register_scenario

        register_controller("rob-pi", lambda **kw: DecentralizedPI(**kw))
        register_scenario("rob-quiet", Scenario("rob-quiet", 8.0, 350.0))
    """))  # fmt: skip
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    try:
        argv = ["--suite", "--import", "rob_plugins", "--runs", "rob-pi@2", "--baselines",
                "pi@2", "--scenarios", "rob-quiet", "--load-offsets=0", "--jobs", "2",
                "--out", str(tmp_path / "rob"), "--json"]  # fmt: skip
        assert rob.main(argv) == 0
        rec = json.loads(capsys.readouterr().out)
        # the same PI under two names: the same episode
        assert rec["summary"]["rob-pi@2"]["rob-quiet"]["median"] == pytest.approx(
            rec["summary"]["pi@2"]["rob-quiet"]["median"], rel=1e-12)  # fmt: skip
        assert hb.main(["--import", "rob_plugins", "--controllers", "rob-pi", "--scenarios",
                        "rob-quiet", "--jobs", "1", "--out", str(tmp_path / "hb"),
                        "--figure", str(tmp_path / "hb.png")]) == 0  # fmt: skip
        for main in (rob.main, hb.main):
            with pytest.raises(SystemExit):
                main(["--import", "no_such_module_xyz", "--out", str(tmp_path / "x")])
            assert "--import no_such_module_xyz" in capsys.readouterr().err
    finally:
        CONTROLLERS.pop("rob-pi", None)
        unregister_scenario("rob-quiet")
