"""The fixed-point hierarchical controller: routing, agents, fixed point, optimiser, runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cryo_gym.controllers import make_controller
from cryo_gym.controllers.hierarchy import (
    AgentQuery,
    Context,
    Coordinator,
    CoordinatorSettings,
    FixedPointSettings,
    NMPCAgent,
    OpenLoopAgent,
    Routing,
    fixed_point,
    stage_cost,
)
from cryo_gym.controllers.hierarchy.controller import parse_steps, shift_rows
from cryo_gym.controllers.nmpc.local import local_nmpc
from cryo_gym.coupling import SIGNAL_SCALE
from cryo_gym.evaluation.cli import main
from cryo_gym.parameters import PlantParams
from cryo_gym.plant import shared_plant
from cryo_gym.signals import SETPOINT_ORDER
from cryo_gym.steady_state import initial_steady_state

LOAD = 407.39


@pytest.fixture(scope="module")
def plant():
    return shared_plant(PlantParams())


@pytest.fixture(scope="module")
def steady(plant):
    x, u, _ = initial_steady_state(plant, LOAD, 60.5)
    return x, u, plant.outputs(x, u, [LOAD])


@pytest.fixture(scope="module")
def agents(plant):
    out = {}
    for name, sub in plant.subsystems.items():
        if sub.input_names:
            out[name] = NMPCAgent(local_nmpc(plant, name, 6, 10.0), "fast_gradient")
        else:
            out[name] = OpenLoopAgent(sub, 6, 10.0)
    return out


def _perturbed(plant, steady):
    """A state 30 s after a -150 W load step at the steady inputs: nothing is steady."""
    x, u, _ = steady
    step = plant.step_function(10.0)
    for _ in range(3):
        x = np.asarray(step(x, np.concatenate([u, [LOAD - 150.0]]))).ravel()
    return x, LOAD - 150.0


def _context(plant, x, u, load, routing, N=6):
    out = plant.outputs(x, u, [load])
    r_d = np.array([60.5, 5.15, 10.0])
    xs = plant.subsystem_states(x)
    warm = {
        n: np.tile([u[plant.input_names.index(i)] for i in s.input_names], (N, 1))
        for n, s in plant.subsystems.items()
        if s.input_names
    }
    return Context(xs, {"NCR22_w": load}, r_d, routing.stack_from_values(out.v, N), warm), out


def test_routing_reproduces_the_coupled_plants_incoming_signals(plant, steady) -> None:
    x, u, _ = steady
    x, load = _perturbed(plant, steady)
    out = plant.outputs(x, u, [load])
    routing = Routing(plant.subsystems)
    G = routing.G_in
    assert G.shape == (len(routing.v_in_signals), len(routing.v_out_signals))
    assert np.all(G.sum(axis=1) == 1) and np.all(G.sum(axis=0) == 1)  # a permutation
    # each subsystem alone, fed the plant's coupling, sends what the plant's others receive
    xs = plant.subsystem_states(x)
    v_in = routing.stack_from_values(out.v, 1)
    parts = routing.split(v_in)
    v_out = {}
    for name, sub in plant.subsystems.items():
        us = [u[plant.input_names.index(i)] for i in sub.input_names]
        d = [load] if sub.disturbance_names else []
        v_out[name] = sub.evaluate(xs[name], us, parts[name][0], d)["v_out"][None, :]
    routed = routing.route(v_out)
    stacked = np.hstack([v_out[n] for n in routing.names])[0]
    np.testing.assert_allclose(G @ stacked, routed[0])
    np.testing.assert_allclose(routed[0] / routing.scale, v_in[0] / routing.scale, atol=1e-6)


def test_agent_profiles_match_a_resimulation_of_its_own_inputs(plant, steady, agents) -> None:
    x, u, _ = steady
    x, load = _perturbed(plant, steady)
    routing = Routing(plant.subsystems)
    ctx, out = _context(plant, x, u, load, routing)
    sub = plant.subsystems["S1"]
    v1 = routing.split(ctx.v_guess)["S1"]
    r, r_d = np.array([61.0, 5.2]), np.array([60.5, 5.15])
    q = AgentQuery(ctx.x["S1"], r, r_d, v1, np.full((6, 1), load), ctx.warm["S1"])
    ans = agents["S1"].answer(q)
    assert ans.success and ans.u.shape == (6, 2) and ans.v_out.shape == (6, 3)
    # J_loc and J_s are the costs of the very y profile the agent returns
    assert ans.J_loc == pytest.approx(stage_cost("S1", ans.y, q.r), rel=1e-9)
    assert ans.J_s == pytest.approx(stage_cost("S1", ans.y, q.r_desired), rel=1e-12)
    # re-simulate u with the subsystem's own step (W re-evaluated at every move), reading
    # y and v_out at the end of each move: the same profiles up to the frozen-W error
    step = sub.step_function(10.0)
    scale_out = np.array([SIGNAL_SCALE[s.name[0]] for s in sub.v_out_signals])
    y_re, v_re = np.zeros_like(ans.y), np.zeros_like(ans.v_out)
    xk = q.x
    for i in range(6):
        p = np.concatenate([ans.u[i], q.v_in[i], q.d[i]])
        xk = np.asarray(step(xk, p)).ravel()
        ev = sub.evaluate(xk, ans.u[i], q.v_in[i], q.d[i])
        y_re[i], v_re[i] = ev["y"], ev["v_out"]
    # the rows line up (a one-move shift would differ by ~0.5 % level): what remains is the
    # error of freezing W over the horizon (measured 0.06 % level, 0.02 K, J within 7 %)
    np.testing.assert_allclose(y_re, ans.y, atol=0.1)
    assert np.max(np.abs(y_re[:, 1] - ans.y[:, 1])) < 0.03
    assert np.max(np.abs(v_re - ans.v_out) / scale_out) < 0.1
    assert stage_cost("S1", y_re, q.r) == pytest.approx(ans.J_loc, rel=0.1)


@pytest.mark.parametrize("sweep", ["jacobi", "seidel"])
def test_fixed_point_at_a_steady_state_converges_at_once(plant, steady, agents, sweep) -> None:
    x, u, out = steady
    fp = FixedPointSettings(n_max=5, tol=1e-3)
    coord = Coordinator(agents, CoordinatorSettings(fp=fp, sweep=sweep))
    ctx, _ = _context(plant, x, u, LOAD, coord.routing)
    t = out.tags
    ctx.r_desired = np.array([t[k] for k in SETPOINT_ORDER])
    ev = coord.evaluate(ctx.r_desired, ctx)
    assert ev.converged and ev.iterations == 1
    np.testing.assert_allclose(ev.v_in / coord.routing.scale,
                               ctx.v_guess / coord.routing.scale, atol=1e-6)  # fmt: skip
    assert ev.J_c < 1e-3


class _Spy:
    """An agent that records the incoming profile of every query it answers."""

    def __init__(self, agent):
        self.agent, self.seen = agent, []
        self.name, self.sub, self.N = agent.name, agent.sub, agent.N
        self.controlled, self.prediction = agent.controlled, agent.prediction

    def answer(self, q):
        self.seen.append(q.v_in.copy())
        ans = self.agent.answer(q)
        self.last = ans
        return ans


@pytest.mark.parametrize("sweep", ["jacobi", "seidel"])
def test_seidel_sweep_hands_this_iterations_profiles_to_S2_and_S3(
    plant, steady, agents, sweep
) -> None:
    spies = {n: _Spy(a) for n, a in agents.items()}
    fp = FixedPointSettings(n_max=1, tol=1e-9)
    coord = Coordinator(spies, CoordinatorSettings(budget=0, fp=fp, sweep=sweep))
    x, load = _perturbed(plant, steady)
    ctx, _ = _context(plant, x, steady[1], load, coord.routing)
    ev = coord.evaluate(ctx.r_desired, ctx)
    R = coord.routing
    fresh = R.split(R.route({n: spies[n].last.v_out for n in spies}))
    guess = R.split(ctx.v_guess)
    s3_from_s2 = [i for i, sig in enumerate(plant.subsystems["S3"].v_in_signals)
                  if sig.src == "S2"]  # fmt: skip
    got = spies["S3"].seen[0][:, s3_from_s2]
    if sweep == "seidel":  # S3 saw the S2 answer of the same iteration, not the guess
        np.testing.assert_allclose(got, fresh["S3"][:, s3_from_s2])
        assert np.max(np.abs(got - guess["S3"][:, s3_from_s2])) > 1e-6
    else:
        np.testing.assert_allclose(got, guess["S3"][:, s3_from_s2])
    np.testing.assert_allclose(spies["S1"].seen[0], guess["S1"])  # S1 answers first
    assert ev.iterations == 1


def test_filter_and_anderson_converge_on_a_contraction() -> None:
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    A = Q @ np.diag([0.9, -0.8, 0.5, 0.1]) @ Q.T
    b = rng.standard_normal(4)
    v_star = np.linalg.solve(np.eye(4) - A, b)

    def G(v):
        return A @ v + b

    plain = fixed_point(G, np.zeros(4), FixedPointSettings(n_max=500, tol=1e-10))
    aa = fixed_point(G, np.zeros(4), FixedPointSettings(n_max=500, tol=1e-10, anderson=True,
                                                        memory=4))  # fmt: skip
    assert plain.converged and aa.converged
    np.testing.assert_allclose(plain.v, v_star, atol=1e-8)
    np.testing.assert_allclose(aa.v, v_star, atol=1e-8)
    assert aa.iterations < plain.iterations / 5
    # an oscillating map (gain -1.5) diverges undamped and converges with the filter
    osc = fixed_point(lambda v: -1.5 * v + 1.0, np.zeros(1), FixedPointSettings(n_max=60))
    damped = fixed_point(lambda v: -1.5 * v + 1.0, np.zeros(1),
                         FixedPointSettings(n_max=60, tol=1e-9, relaxation=0.4))  # fmt: skip
    assert not osc.converged
    assert damped.converged and damped.v[0] == pytest.approx(0.4, abs=1e-8)


def test_optimiser_improves_J_c_over_the_desired_setpoints(plant, steady, agents) -> None:
    x, u, _ = steady
    x, load = _perturbed(plant, steady)
    settings = CoordinatorSettings(budget=10, cyclic=0, fp=FixedPointSettings(n_max=4))
    coord = Coordinator(agents, settings)
    ctx, _ = _context(plant, x, u, load, coord.routing)
    at_rd = coord.evaluate(ctx.r_desired, ctx)
    best, stats = coord.update(ctx, ctx.r_desired)
    assert stats.evaluations > 1
    assert best.J_c < 0.99 * at_rd.J_c
    lo, hi = coord.bounds(ctx.r_desired)
    assert np.all(best.r >= lo - 1e-9) and np.all(best.r <= hi + 1e-9)


@pytest.mark.parametrize(
    ("option", "value"),
    [("budget", -1), ("fp_tol", 0.0), ("fp_tol", -1e-3), ("relaxation", 0.0),
     ("relaxation", 1.5), ("solver", "newton"), ("fp_max", 0), ("cyclic", 4),
     ("cv155_min", -1.0), ("cv155_min", 100.0), ("R4", -1.0),
     ("sweep", "random"), ("fg_iters", -1), ("m_out_local", 3), ("tail", 2),
     ("tail_tau", -1.0), ("tail_length", -5.0), ("tail_terms", "none"),
     ("tail_moves", "first"), ("anchor", 2), ("desired", 2)],
)  # fmt: skip
def test_bad_options_name_the_option(option, value) -> None:
    with pytest.raises(ValueError, match=option):
        make_controller("hier-fg", **{option: value})


def test_bad_option_on_the_command_line_exits_2(capsys) -> None:
    assert main(["run", "--controller", "hier-fg", "--option", "relaxation=2"]) == 2
    assert "relaxation" in capsys.readouterr().err


def test_closed_loop_smoke_run_reports_statistics_and_oracles(capsys) -> None:
    argv = ["run", "--controller", "hier-fg", "--episode-length", "8", "--json",
            "--no-progress", "--option", "budget=3"]  # fmt: skip
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["oracles"] == {"state": "true", "load": "measured", "coupling": "true"}
    h = rec["hierarchy"]
    assert h["updates"] == 4
    for key in ("update_time_s", "critical_path_s", "real_time_margin", "fp_iterations",
                "evaluations", "eps", "local_solves", "local_solve_time_s"):  # fmt: skip
        assert {"median", "max"} <= set(h[key]) or key.startswith("local")
    assert set(h["local_solves"]) == {"S1", "S2", "S3", "S4"}
    assert h["critical_path_s"]["max"] <= h["update_time_s"]["max"]
    assert not rec["terminated"] and rec["J_c_cl"] < 1.0  # it holds the steady start
    assert main(["run", "--controller", "pi", "--episode-length", "4", "--json",
                 "--no-progress"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["oracles"] == {}


def test_cv155_min_lets_S1_close_the_JT_valve_below_45_percent(plant, steady) -> None:
    # 30 s after a -150 W load drop the bath fills: S1 closes CV155 as far as it may
    x, load = _perturbed(plant, steady)
    u = steady[1]
    first = {}
    for cv_min in (45.0, 25.0):  # the bound's effect alone: no tail, no M_out term
        ctrl = make_controller("hier-fg", cv155_min=cv_min, tail=0, m_out_local=0)
        agent = ctrl.make_agent(plant, "S1")
        assert agent.nmpc.problem.lo[agent.sub.input_names.index("CV155")] == cv_min
        coord = Coordinator(
            {n: (agent if n == "S1" else ctrl.make_agent(plant, n)) for n in plant.subsystems},
            CoordinatorSettings(budget=0),
        )
        ctx, _ = _context(plant, x, u, load, coord.routing)
        ctx.r_desired = np.array([55.0, 5.15, 10.0])  # level 5 % above: close the valve
        ev = coord.evaluate(ctx.r_desired, ctx)
        first[cv_min] = ev.answers["S1"].u[:, agent.sub.input_names.index("CV155")]
    assert np.min(first[45.0]) >= 45.0 - 1e-9
    assert np.min(first[25.0]) < 44.0  # the option reaches the local problem


def test_R4_penalises_DeltaP156_in_S4s_local_problem(plant, steady) -> None:
    x, u, _ = steady
    dp = {}
    for R4 in (0.0, 1e5):  # the input term's effect alone: no tail, no M_out term
        ctrl = make_controller("hier-fg", R4=R4, tail=0, m_out_local=0)
        agents = {n: ctrl.make_agent(plant, n) for n in plant.subsystems}
        assert list(agents["S4"].nmpc.problem.R) == [R4]
        coord = Coordinator(agents, CoordinatorSettings(budget=0))
        ctx, _ = _context(plant, x, u, LOAD, coord.routing)
        ctx.r_desired = np.array([60.5, 5.15, 9.0])  # TTb130 1 K below: S4 throttles
        ans = coord.evaluate(ctx.r_desired, ctx).answers["S4"]
        dp[R4] = float(np.mean(ans.u))
        assert ans.J_loc >= ans.J_s - 1e-6  # J_loc adds R4's term; J_s (central) does not
    assert dp[0.0] > 3e5  # > 3 bar without the input term
    assert dp[1e5] < 0.5 * dp[0.0]


def test_recorder_gets_every_controlled_local_solve(plant, steady, agents) -> None:
    x, u, _ = steady
    samples = []
    coord = Coordinator(agents, CoordinatorSettings(budget=0), recorder=samples.append)
    ctx, _ = _context(plant, x, u, LOAD, coord.routing)
    ev = coord.evaluate(ctx.r_desired, ctx)
    assert len(samples) == 2 * ev.iterations  # S1 and S4 at each fixed-point iteration
    s1 = [s for s in samples if s["subsystem"] == "S1"]
    assert s1[0]["u"].shape == (6, 2) and s1[0]["v_in"].shape == (6, 3)
    assert set(s1[0]) == {"subsystem", "x", "r", "v_in", "d", "u", "J_loc", "status"}


def test_shifting_profiles_by_one_control_period() -> None:
    times = np.array([10.0, 20.0, 30.0])
    P = np.array([[1.0], [2.0], [4.0]])  # values at the ends of the moves
    # an incoming profile: linear in time from the present value (0 now), last row held
    np.testing.assert_allclose(shift_rows(P, 2.0, times, np.array([0.0]))[:, 0],
                               [1.2, 2.4, 4.0])  # fmt: skip
    # an input profile: piecewise constant, a move is dropped only once it has passed
    np.testing.assert_allclose(shift_rows(P, 2.0, times)[:, 0], [1.0, 2.0, 4.0])
    np.testing.assert_allclose(shift_rows(P, 10.0, times)[:, 0], [2.0, 4.0, 4.0])
    grow = np.array([5.0, 15.0, 35.0])  # moves of 5, 10, 20 s
    # new moves start at 6, 11, 21 s of the old timeline: old moves 1, 1, 2
    np.testing.assert_allclose(shift_rows(P, 6.0, grow)[:, 0], [2.0, 2.0, 4.0])
    with pytest.raises(ValueError, match="steps"):
        parse_steps("5,-1")
    assert parse_steps("5,10,20") == (5.0, 10.0, 20.0)


def test_snapshot_is_the_plant_now_in_plant_units() -> None:
    import gymnasium as gym

    env = gym.make("CryoColdBox-v0", scenario="load-step-up", dt=2.0).unwrapped
    env.reset(seed=0)
    env.step([60.0, 20.0, 1.5])
    snap = env.snapshot()
    np.testing.assert_allclose(snap.u, [60.0, 20.0, 1.5e5])  # DeltaP156 in Pa
    np.testing.assert_allclose(np.concatenate(list(snap.x_sub.values())), snap.x)
    assert snap.t == 2.0 and snap.load == pytest.approx(LOAD)
    assert set(snap.coupling) == {str(s) for s in Routing(env.plant.subsystems).v_in_signals}
    assert snap.setpoints["LTB131"] == 60.5
    env.close()
