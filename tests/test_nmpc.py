"""Local NMPC of S1 and S4: gradient, solvers, failure reporting, closed loop."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cryo_gym.controllers.nmpc.fast_gradient import fast_gradient
from cryo_gym.controllers.nmpc.local import LocalNMPC
from cryo_gym.controllers.nmpc.problem import ProblemData
from cryo_gym.parameters import PlantParams
from cryo_gym.plant import shared_plant
from cryo_gym.steady_state import initial_steady_state


@pytest.fixture(scope="module")
def setting():
    plant = shared_plant(PlantParams())
    x, u, _ = initial_steady_state(plant, 407.39, 60.5)
    out = plant.outputs(x, u, [407.39])
    return plant, x, u, out


def _data(plant, x, out, name: str, r: np.ndarray, N: int = 6) -> ProblemData:
    sub = plant.subsystems[name]
    v = np.tile([out.v[str(s)] for s in sub.v_in_signals], (N, 1))
    d = np.array([407.39]) if name == "S1" else np.zeros(0)
    return ProblemData(plant.subsystem_states(x)[name], r, v, d)


@pytest.fixture(scope="module")
def s1(setting):
    return LocalNMPC(setting[0], "S1")


def test_gradient_matches_finite_differences(setting, s1) -> None:
    plant, x, u, out = setting
    pb = s1.problem
    data = _data(plant, x, out, "S1", np.array([61.0, 5.3]))
    z = pb.to_scaled([30.0, 60.0]) + 0.01 * np.arange(pb.n_dec) / pb.n_dec
    pb.set_parameters(pb.parameters(data, z))
    J, g = pb.cost_grad(z)
    for i in (0, 1, 5, 11):
        e = np.zeros(pb.n_dec)
        e[i] = 1e-6
        fd = (pb.cost_grad(z + e)[0] - pb.cost_grad(z - e)[0]) / 2e-6
        assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-6 * max(1.0, abs(J)))


def test_at_the_reference_point_the_steady_inputs_are_optimal(setting, s1) -> None:
    plant, x, u, out = setting
    t = out.tags
    data = _data(plant, x, out, "S1", np.array([t["LTB131"], t["TTb108"]]))
    steady = np.array([u[1], u[0]])  # (NCR22_a, CV155)
    sol = s1.solve(data, steady, "fast_gradient")
    assert sol.success and sol.J < 1e-3  # it stays at the steady inputs, which cost nothing
    np.testing.assert_allclose(sol.u[0], steady, atol=0.5)
    # from a disturbed warm start, it moves the JT valve back towards its steady opening
    sol2 = s1.solve(data, [u[1], 65.0], "fast_gradient")
    assert abs(sol2.u[0, 1] - u[0]) < 0.5 * abs(65.0 - u[0])


def test_fast_gradient_beats_or_matches_truncated_ipopt(setting, s1) -> None:
    plant, x, u, out = setting
    data = _data(plant, x, out, "S1", np.array([61.5, 5.3]))
    fg = s1.solve(data, [u[1], u[0]], "fast_gradient")
    ip = s1.solve(data, [u[1], u[0]], "ipopt")
    assert fg.success
    assert fg.J <= 1.05 * ip.J


def test_fast_gradient_reaches_ipopts_optimum_on_a_convex_qp() -> None:
    rng = np.random.default_rng(2)
    M = rng.standard_normal((5, 5))
    A = M @ M.T + np.eye(5)
    b = 3 * rng.standard_normal(5)
    z = ca.SX.sym("z", 5)
    S = ca.nlpsol(
        "qp",
        "ipopt",
        {"x": z, "f": 0.5 * ca.bilin(A, z, z) - ca.dot(b, z)},
        {"ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10}, "print_time": False},
    )
    z_ip = np.asarray(S(x0=np.zeros(5), lbx=0, ubx=1)["x"]).ravel()
    res = fast_gradient(lambda u: (0.5 * u @ A @ u - b @ u, A @ u - b), np.zeros(5),
                        np.zeros(5), np.ones(5), N_max=300)  # fmt: skip
    np.testing.assert_allclose(res.u, z_ip, atol=1e-5)


def test_failures_are_counted_and_the_answer_stays_feasible(setting, s1) -> None:
    plant, x, u, out = setting
    data = _data(plant, x, out, "S1", np.array([60.5, 5.15]))
    data.x = data.x.copy()
    data.x[0] = np.nan
    before = s1.failures["fast_gradient"]
    sol = s1.solve(data, [u[1], u[0]], "fast_gradient")
    assert sol.status == "nan" and not sol.success
    assert s1.failures["fast_gradient"] == before + 1
    assert np.all(np.isfinite(sol.u))
    assert np.all(sol.u >= s1.problem.lo) and np.all(sol.u <= s1.problem.hi)
    with pytest.raises(ValueError, match="solver"):
        s1.solve(data, None, "sqp")


def test_s4_tracks_a_turbine_outlet_set_point(setting) -> None:
    """Asked for a colder outlet, S4 raises DeltaP156 (more turbine flow); for a warmer one
    it ends its plan with less; both cost less than holding the input."""
    plant, x, u, out = setting
    s4 = LocalNMPC(plant, "S4")
    pb = s4.problem
    for dr, J_ratio in ((-0.5, 0.2), (0.5, 0.95)):
        data = _data(plant, x, out, "S4", np.array([out.tags["TTb130"] + dr]))
        sol = s4.solve(data, [u[2]], "fast_gradient")
        again = s4.solve(data, [u[2]], "fast_gradient")
        z_hold = pb.to_scaled([u[2]])
        pb.set_parameters(pb.parameters(data, z_hold))
        J_hold = pb.cost_grad(z_hold)[0]
        assert sol.success and sol.u.shape == (6, 1)
        assert sol.J < J_ratio * J_hold
        if dr < 0:
            assert np.mean(sol.u[:, 0]) > u[2] + 0.5e5  # Pa: at least 0.5 bar more on average
        else:
            assert sol.u[-1, 0] < u[2] - 0.5e5
        assert again.J == sol.J  # deterministic


def test_decentralized_nmpc_in_closed_loop(capsys) -> None:
    import json

    from cryo_gym.controllers import make_controller
    from cryo_gym.evaluation import run_episode
    from cryo_gym.evaluation.cli import main

    res = run_episode(make_controller("nmpc-fg"), "load-step-down", dt=2.0, episode_length=240.0)
    s = res.summary()
    assert not s["terminated"] and s["controller"] == "nmpc-fg"
    assert np.all(np.isfinite(res.actions))
    assert main(["run", "--controller", "nmpc-ipopt", "--scenario", "nominal",
                 "--episode-length", "6", "--json", "--no-progress"]) == 0  # fmt: skip
    rec = json.loads(capsys.readouterr().out)
    assert rec["controller"] == "nmpc-ipopt" and not rec["terminated"]


def test_compiled_fast_gradient_makes_the_python_loops_iterates_on_s1(setting, s1) -> None:
    plant, x, u, out = setting
    pb = s1.problem
    data = _data(plant, x, out, "S1", np.array([61.5, 5.3]))
    z0 = pb.to_scaled([u[1], u[0]])
    p = pb.parameters(data, z0)
    pb.set_parameters(p)
    ref = fast_gradient(pb.cost_grad, z0, np.zeros(pb.n_dec), np.ones(pb.n_dec), N_max=20)
    res = pb.fast_gradient.solve(z0, p, N_max=20)
    assert res.iterations == ref.iterations == 20
    assert res.J == pytest.approx(ref.J, rel=1e-9)
    np.testing.assert_allclose(res.u, ref.u, atol=1e-9)


@pytest.mark.parametrize("name, n_data", [("S1", 30), ("S4", 20)])
def test_fast_gradient_quality_kept_on_a_fixed_instance_set(setting, name, n_data) -> None:
    """The fast gradient as LocalNMPC runs it now (compiled iteration, scaling, stopping rule)
    against the one before (Python loop, unscaled, always N_max): on a fixed set of
    solver-benchmark instances its J_bar (eps 1e-3) is at most 0.5 % worse, and no instance
    more than 2 % worse."""
    from cryo_gym.evaluation.bench.solver import EPS, build_dataset, j_bar

    plant = setting[0]
    new = LocalNMPC(plant, name)
    old = LocalNMPC(plant, name, pg_tol=0.0, scaling="none", compiled_iteration=False)
    data = build_dataset(name, n_data, 6, seed=0)
    sol_new = [new.solve(d.data, d.warm) for d in data]
    sol_old = [old.solve(d.data, d.warm) for d in data]
    assert all(s.success for s in sol_new + sol_old)
    J_new, J_old = np.array([s.J for s in sol_new]), np.array([s.J for s in sol_old])
    assert j_bar(J_new, J_old, EPS) <= 100.5
    assert np.all((J_new + EPS) / (J_old + EPS) <= 1.02)
    assert np.mean([s.iterations for s in sol_new]) < 50  # the stopping rule does stop


@pytest.mark.parametrize("name", ["S1", "S4"])
def test_mapaccum_horizon_gives_the_unrolled_cost_and_gradient(setting, name) -> None:
    from cryo_gym.controllers.nmpc.problem import LocalProblem

    plant, x, u, out = setting
    r = np.array([61.0, 5.3]) if name == "S1" else np.array([out.tags["TTb130"] - 0.5])
    data = _data(plant, x, out, name, r)
    a = LocalProblem(plant, name, jit=False)
    b = LocalProblem(plant, name, jit=False, horizon="mapaccum")
    z = np.linspace(0.2, 0.8, a.n_dec)
    p = a.parameters(data, z)
    Ja, ga = (np.asarray(v).ravel() for v in a.cost_grad_symbolic(z, p))
    Jb, gb = (np.asarray(v).ravel() for v in b.cost_grad_symbolic(z, p))
    assert Ja[0] > 1.0  # away from the optimum: a gradient to compare
    assert Jb[0] == pytest.approx(Ja[0], rel=1e-12)
    np.testing.assert_allclose(gb, ga, rtol=1e-9, atol=1e-9 * np.max(np.abs(ga)))
    with pytest.raises(ValueError, match="horizon"):
        LocalProblem(plant, name, horizon="scan")


def _kernel_calls(f: ca.Function) -> dict[str, int]:
    """Calls per called function in the instructions of the SX function f."""
    isx, n = f.instructions_sx(), {}
    for k in range(f.n_instructions()):
        if f.instruction_id(k) == ca.OP_CALL:
            name = isx[k].which_function().name()
            n[name] = n.get(name, 0) + 1
    return n


@pytest.mark.parametrize("name", ["S1", "S4"])
def test_site_gradient_equals_casadis_and_evaluates_no_value_twice(setting, name):
    """The cost and gradient of ``site_jacobian.site_gradient`` (the solvers' one) against
    CasADi's own reverse mode on the same merged cost, away from the optimum; and the
    property kernel's value functions are called as often as in the cost alone (the reverse
    sweep calls only Jacobians)."""
    from cryo_gym.controllers.nmpc.problem import LocalProblem

    plant, x, u, out = setting
    r = np.array([61.0, 5.3]) if name == "S1" else np.array([out.tags["TTb130"] - 0.5])
    pb = LocalProblem(plant, name, jit=False)
    data = _data(plant, x, out, name, r)
    for z in (np.linspace(0.2, 0.8, pb.n_dec), np.linspace(0.9, 0.1, pb.n_dec)):
        p = pb.parameters(data, z)
        Ja, ga = (np.asarray(v).ravel() for v in pb.cost_grad_casadi_ad(z, p))
        Jb, gb = (np.asarray(v).ravel() for v in pb.cost_grad_symbolic(z, p))
        assert Ja[0] > 1e-3 and np.max(np.abs(ga)) > 1e-3
        assert Jb[0] == pytest.approx(Ja[0], rel=1e-14)
        np.testing.assert_allclose(gb, ga, rtol=1e-11, atol=1e-11 * np.max(np.abs(ga)))
    cost_only = _kernel_calls(ca.Function("J", [pb.z, pb.params], [pb.J_expr]))
    with_grad = _kernel_calls(pb.cost_grad_symbolic)
    values = [k for k in cost_only if not k.startswith(("jac_", "fwd", "adj"))]
    # each point once: a value call (parameters only) or a combined value-and-Jacobian call
    assert values and all(
        with_grad.get(k, 0) + with_grad.get(f"{k}_vj", 0) == cost_only[k] for k in values
    )
    assert sum(with_grad.get(f"{k}_vj", 0) for k in values) > 0
    assert not any(k.startswith(("adj", "jac_cryo_he")) for k in with_grad)
    assert _kernel_calls(pb.cost_grad_casadi_ad).get("adj1_wrap_" + values[0], 0) > 0
    separate = pb.cost_grad_separate_calls()  # the same gradient, value and Jacobian apart
    assert _kernel_calls(separate).get(f"jac_{values[0]}", 0) > 0
    for z in (np.linspace(0.2, 0.8, pb.n_dec), np.linspace(0.9, 0.1, pb.n_dec)):
        p = pb.parameters(data, z)
        for a, b in zip(pb.cost_grad_symbolic(z, p), separate(z, p), strict=True):
            a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
            assert a.view(np.int64).tolist() == b.view(np.int64).tolist()


def test_ipopts_compiled_cost_has_the_site_gradient(setting) -> None:
    """The cost IPOPT differentiates (``compiled_cost``): its Jacobian with respect to z is
    the fast gradient's gradient, with respect to p that of CasADi's AD (S4, compiled)."""
    from cryo_gym.controllers.nmpc.problem import LocalProblem

    plant, x, u, out = setting
    pb = LocalProblem(plant, "S4")
    data = _data(plant, x, out, "S4", np.array([out.tags["TTb130"] - 0.5]))
    z = np.linspace(0.2, 0.8, pb.n_dec)
    p = pb.parameters(data, z)
    f = pb.compiled_cost()
    J = float(f(z, p))
    jz, jp = (np.asarray(v).ravel() for v in f.jacobian()(z, p, J))
    J_ref, g_ref = (np.asarray(v).ravel() for v in pb.cost_grad_symbolic(z, p))
    assert J == pytest.approx(J_ref[0], rel=1e-12)
    np.testing.assert_allclose(jz, g_ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(g_ref)))
    gp = np.asarray(ca.Function("gp", [pb.z, pb.params], [ca.gradient(pb.J_expr, pb.params)])(
        z, p)).ravel()  # fmt: skip
    np.testing.assert_allclose(jp, gp, rtol=1e-9, atol=1e-9 * np.max(np.abs(gp)))


def test_converged_breakdown_names_the_instances_that_carry_the_papers_mean() -> None:
    from cryo_gym.evaluation.bench.solver import EPS, converged_breakdown, j_bar

    J = np.array([10.0, 5.0, 2e-5, 1e-4])
    J_conv = np.array([9.0, 5.0, 1e-11, 2e-4])  # two optima below EPS = 1e-3
    rec = converged_breakdown(J, J_conv)
    assert j_bar(J, J_conv) > 1e7  # the paper's mean of ratios, carried by one instance
    assert rec["n_converged_near_zero"] == 2
    assert rec["J_ratio_vs_converged_max_percent"] == pytest.approx(100 * 2e-5 / 1e-11)
    assert rec["J_bar_paper_vs_converged_above_eps_percent"] == pytest.approx(
        100 * (10 / 9 + 1) / 2
    )
    assert EPS == 1e-3


@pytest.mark.parametrize("name", ["S1", "S4"])
def test_solve_buffers_give_the_parameters_and_prediction_bitwise(setting, name) -> None:
    """The in-place parameter vector of ``LocalNMPC.solve`` (W^-1 written into the compiled
    fast gradient's input) and the prediction read from it are ``parameters`` / ``predict``
    to the last bit, also after another instance overwrote the buffers."""
    plant, x, u, out = setting
    m = LocalNMPC(plant, name)
    pb = m.problem
    r = np.array([out.tags[o] for o in pb.sub.output_names]) + 0.3
    other = _data(plant, x, out, name, r - 0.6)
    data = _data(plant, x, out, name, r)
    data.x = data.x * (1 + 1e-3 * np.arange(pb.nx) / pb.nx)  # off the steady state
    b = pb.solve_buffers(True)
    assert b.p is pb.fast_gradient.parameter_buffer
    z = np.linspace(0.3, 0.7, pb.n_dec)
    b.fill(other, 1 - z)
    p = b.fill(data, z).copy()
    np.testing.assert_array_equal(p, pb.parameters(data, z))
    uz = pb.to_inputs(z)
    got, ref = b.predict(uz), pb.predict(p, uz)
    for f in ("x", "y", "v_out", "margin"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f))
    # and a solve through them is the solve of the same instance from fresh arrays
    sol = m.solve(data, uz)
    z0 = np.clip(pb.to_scaled(uz), 0, 1)
    res = pb.fast_gradient.solve(z0, pb.parameters(data, z0), N_max=m.N_max, pg_tol=m.pg_tol,
                                 scale=m.scale)  # fmt: skip
    np.testing.assert_array_equal(sol.z, res.u)
    assert sol.J == res.J and sol.iterations == res.iterations


def test_clock_gaps_counts_the_gaps_between_readings() -> None:
    """``clock_gaps`` reports the longest gap between two clock readings and counts the
    gaps over 0.5, 1 and 2 ms (a scripted clock: gaps of 0.1 us, 0.7, 1.5 and 3 ms), stops
    after its duration and rejects a negative one; the real clock gives a finite spin."""
    from cryo_gym.evaluation.bench.solve_events import clock_gaps

    steps = iter([100, 700_000, 100, 1_500_000, 3_000_000, 100, 100, 10_000_000])
    t = [0]

    def clock() -> int:
        t[0] += next(steps, 100)
        return t[0]

    g = clock_gaps(0.006, clock)  # 6 ms: the 10 ms gap ends it
    assert g["max_gap_s"] == pytest.approx(10e-3)
    assert (g["n_gaps_over_0p5ms"], g["n_gaps_over_1ms"], g["n_gaps_over_2ms"]) == (4, 3, 2)
    assert g["duration_s"] == pytest.approx(15.2003e-3)
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="duration_s"):
            clock_gaps(bad)
    real = clock_gaps(0.01)
    assert 0.01 <= real["duration_s"] < 1.0 and real["max_gap_s"] <= real["duration_s"]


def test_solver_benchmark_prints_the_clock_gaps() -> None:
    """The printed line of the record's ``clock_gaps``, run or not."""
    from cryo_gym.evaluation.bench.solver import gaps_line

    gaps = {"duration_s": 5.0, "max_gap_s": 2.38e-3, "n_gaps_over_0p5ms": 50,
            "n_gaps_over_1ms": 9, "n_gaps_over_2ms": 1}  # fmt: skip
    line = gaps_line({"clock_gaps": gaps})
    assert "5.0 s" in line and "longest gap 2.38 ms" in line and "50 / 9 / 1" in line
    assert "not run" in gaps_line({"clock_gaps": {**gaps, "duration_s": 0.0}})


def test_solve_events_tell_interference_from_own_work() -> None:
    """A call counts as disturbed when the core was taken (run delay, an involuntary switch,
    steal or interrupt ticks of its CPU), not for its own page faults or voluntary waits;
    ticks are those of the thread's CPU, or of every CPU if it moved."""
    from types import SimpleNamespace

    from cryo_gym.evaluation.bench.solve_events import EventProbe

    def ru(nivcsw=0, nvcsw=0, minflt=0, majflt=0):
        return SimpleNamespace(ru_nivcsw=nivcsw, ru_nvcsw=nvcsw, ru_minflt=minflt,
                               ru_majflt=majflt)  # fmt: skip

    cpus = {0: (100, 50), 1: (200, 70)}
    a = (1_000, ru(), 0, cpus)
    own = EventProbe.delta(a, (1_000, ru(nvcsw=1, minflt=12), 0, cpus))
    assert not own.disturbed and own.minor_faults == 12 and own.voluntary_switches == 1
    delayed = EventProbe.delta(a, (251_000, ru(nivcsw=1), 0, cpus))
    assert delayed.disturbed and delayed.run_delay_s == pytest.approx(250e-6)
    other_cpu_steal = EventProbe.delta(a, (1_000, ru(), 0, {0: (100, 50), 1: (203, 70)}))
    assert not other_cpu_steal.disturbed  # the other core's steal, not this thread's
    moved = EventProbe.delta(a, (1_000, ru(), 1, {0: (100, 50), 1: (203, 71)}))
    assert moved.disturbed and (moved.steal_ticks, moved.irq_ticks) == (3, 1)
    live = EventProbe().read()  # on Linux: this thread's counters from /proc
    assert live[1].ru_minflt > 0 and (not live[3] or live[2] in live[3])


@pytest.mark.slow
def test_solver_benchmark_record_holds_the_new_keys() -> None:
    """A small S4 ``solver-benchmark``: the clock-gap probe ran for its duration after the
    timed solves, the separate-calls cost and gradient was timed beside the combined one,
    and the printed table says both."""
    from cryo_gym.evaluation.bench.solver import markdown_table, run_solver_benchmark

    rec = run_solver_benchmark("S4", n_data=3, n_converged=1, clock_probe_s=0.05)
    g = rec["clock_gaps"]
    assert g["duration_s"] >= 0.05 and 0 < g["max_gap_s"] <= g["duration_s"]
    assert g["n_gaps_over_0p5ms"] >= g["n_gaps_over_1ms"] >= g["n_gaps_over_2ms"] >= 0
    assert rec["cost_grad_separate_calls_us_per_call"] > 0
    text = markdown_table(rec)
    assert "clock-gap probe" in text and "with a value and a Jacobian call" in text
    with pytest.raises(ValueError, match="clock_probe_s"):
        run_solver_benchmark("S4", n_data=3, clock_probe_s=-1.0)


@pytest.mark.slow
def test_solver_benchmark_without_converged_instances() -> None:
    """``--n-converged 0`` (documented valid): the converged rows are null in the record
    and "not run" in the table, the other rows and ratios are there."""
    from cryo_gym.evaluation.bench.solver import markdown_table, run_solver_benchmark

    rec = run_solver_benchmark("S4", n_data=2, n_converged=0, clock_probe_s=0.0)
    assert rec["solvers"]["ipopt_converged"] is None and rec["n_converged"] == 0
    assert rec["J_bar_vs_converged_percent"] is None
    assert rec["solvers"]["fast_gradient"]["n"] == 2 and rec["t_max_ratio_ipopt_over_fg"] > 0
    assert "not run" in markdown_table(rec)
