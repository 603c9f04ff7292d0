"""The sweep executor: warm local workers, registrations that reach them, a store that
resumes a killed sweep, plugins by entry point or module:Class, and Ray when installed."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cryo_gym import jsonio
from cryo_gym.controllers import DecentralizedPI, register_controller
from cryo_gym.controllers.registry import CONTROLLERS
from cryo_gym.evaluation.cli import main
from cryo_gym.evaluation.executor import EpisodeJob, EpisodeStore, Executor, run_episodes
from cryo_gym.scenarios import Scenario, register_scenario
from cryo_gym.scenarios.registry import unregister_scenario

ROOT = Path(__file__).resolve().parents[1]


class _Tagged(DecentralizedPI):
    """A PI known only to a registration of the test process."""


def test_registrations_of_the_calling_process_reach_every_worker() -> None:
    register_controller("tagged-pi", lambda **kw: _Tagged(**kw))
    register_scenario("short-test-day", Scenario("short-test-day", 20.0, 300.0), overwrite=True)
    try:
        jobs = [EpisodeJob("tagged-pi", "short-test-day", seed, 2.0) for seed in range(4)]
        ex = Executor(workers=2)
        res = run_episodes(jobs, ex)
    finally:
        CONTROLLERS.pop("tagged-pi")
        unregister_scenario("short-test-day")
    assert [r.get("error") for r in res] == [None] * 4  # an unknown name would be an error
    assert {r["controller_key"] for r in res} == {"tagged-pi"}
    assert {r["scenario"] for r in res} == {"short-test-day"}
    t = ex.throughput.as_dict()
    assert t["units"] == 4 and t["workers"] == 2
    assert t["units_per_s_per_worker"] == pytest.approx(t["units_per_s"] / 2)


def test_the_store_skips_finished_episodes_and_fresh_reruns_them(tmp_path) -> None:
    jobs = [EpisodeJob("pi", "nominal", seed, 2.0, 10.0) for seed in range(3)]
    first = run_episodes(jobs, store=tmp_path)
    assert len(list(tmp_path.glob("*.json"))) == 3
    ex = Executor(workers=1)
    again = run_episodes(jobs, ex, store=tmp_path)
    assert ex.throughput.skipped == 3 and ex.throughput.units == 0
    assert [r["J_c_cl"] for r in again] == [r["J_c_cl"] for r in first]
    ex = Executor(workers=1)
    run_episodes(jobs, ex, store=tmp_path, fresh=True)
    assert ex.throughput.units == 3
    # a damaged file is rerun, not trusted
    EpisodeStore(tmp_path).path(jobs[0]).write_text("{half")
    ex = Executor(workers=1)
    run_episodes(jobs, ex, store=tmp_path)
    assert (ex.throughput.units, ex.throughput.skipped) == (1, 2)


def test_the_key_depends_on_everything_that_makes_the_result() -> None:
    base = EpisodeJob("pi", "nominal", 0, 2.0, 10.0)
    others = [
        EpisodeJob("pi-classic", "nominal", 0, 2.0, 10.0),
        EpisodeJob("pi", "prbs", 0, 2.0, 10.0),
        EpisodeJob("pi", "nominal", 1, 2.0, 10.0),
        EpisodeJob("pi", "nominal", 0, 1.0, 10.0),
        EpisodeJob("pi", "nominal", 0, 2.0, 20.0),
        EpisodeJob("pi", "nominal", 0, 2.0, 10.0, {"pairing": "classic"}),
        EpisodeJob("pi", Scenario("nominal", 1500.0, 407.0), 0, 2.0, 10.0),  # other content
    ]
    assert len({base.key(), *(o.key() for o in others)}) == 1 + len(others)
    assert EpisodeJob("pi", "nominal", 0, 2.0, 10.0, label="x").key() == base.key()


KILLED = """
import os, sys
sys.path.insert(0, {root!r})
from cryo_gym.controllers import DecentralizedPI, register_controller
from cryo_gym.evaluation.leaderboard import run_leaderboard

class Dies(DecentralizedPI):
    name = "mortal"
    def reset(self, obs, info, env=None):
        if {die} and self.seed_now == 3:
            os._exit(9)  # as kill -9: no cleanup, nothing written after this point
        super().reset(obs, info, env)

def factory(**kw):
    c = Dies(**kw)
    c.seed_now = int(os.environ["SEED_NOW"]) if "SEED_NOW" in os.environ else -1
    return c

import cryo_gym.evaluation.executor as ex
run = ex.run_job
def run_job(job):
    os.environ["SEED_NOW"] = str(job.seed)
    return run(job)
ex.run_job = run_job
register_controller("mortal", factory)
if __name__ == "__main__":
    rec = run_leaderboard(["mortal"], ["nominal"], list(range(6)), workers=1, out={out!r},
                          episode_length=10.0)
    print(rec["throughput"]["skipped"], rec["throughput"]["units"])
"""


def test_a_killed_sweep_resumes_where_it_stopped(tmp_path) -> None:
    out = tmp_path / "board"
    script = tmp_path / "sweep.py"
    script.write_text(KILLED.format(root=str(ROOT), die=True, out=str(out)))
    killed = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert killed.returncode == 9
    kept = list((out / "episodes").glob("*.json"))
    assert 1 <= len(kept) <= 3  # the seeds before the kill (long scenarios first, any order)
    script.write_text(KILLED.format(root=str(ROOT), die=False, out=str(out)))
    rerun = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    skipped, units = map(int, rerun.stdout.split())
    assert (skipped, units) == (len(kept), 6 - len(kept))
    board = json.loads((out / "leaderboard.json").read_text())
    assert board["rows"][0]["seeds"] == list(range(6))


def test_address_needs_the_ray_backend(tmp_path, capsys) -> None:
    argv = ["leaderboard", "--controllers", "pi", "--scenarios", "nominal", "--seeds", "0",
            "--address", "127.0.0.1:6379", "--out", str(tmp_path), "--no-progress"]  # fmt: skip
    assert main(argv) == 2
    assert "needs backend ray" in capsys.readouterr().err


def test_module_class_and_import_on_the_command_line(tmp_path, capsys, monkeypatch) -> None:
    pkg = tmp_path / "my_plugins"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        textwrap.dedent("""
        from cryo_gym.controllers import DecentralizedPI, register_controller
        from cryo_gym.scenarios import Scenario, register_scenario

        class LevelP(DecentralizedPI):
            def __init__(self, **kw):
                super().__init__(**kw)
                self.name = "level-p"

        QUIET = Scenario("quiet", 20.0, 350.0)
        register_controller("imported-pi", lambda **kw: DecentralizedPI(**kw))
    """)
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        argv = ["run", "--controller", "my_plugins:LevelP", "--scenario", "my_plugins:QUIET",
                "--json", "--no-progress"]  # fmt: skip
        assert main(argv) == 0
        rec = jsonio.loads_strict(capsys.readouterr().out)
        assert (rec["controller"], rec["scenario"]) == ("level-p", "my_plugins:QUIET")
        argv = ["run", "--import", "my_plugins", "--controller", "imported-pi", "--scenario",
                "nominal", "--episode-length", "4", "--json", "--no-progress"]  # fmt: skip
        assert main(argv) == 0
        assert main(["run", "--controller", "my_plugins:Nope", "--episode-length", "4"]) == 2
        assert "has no 'Nope'" in capsys.readouterr().err
        assert main(["run", "--import", "no_such_module_xyz", "--episode-length", "4"]) == 2
        assert "--import no_such_module_xyz" in capsys.readouterr().err
    finally:
        CONTROLLERS.pop("imported-pi", None)
        CONTROLLERS.pop("my_plugins:LevelP", None)
        unregister_scenario("my_plugins:QUIET")


def test_ray_backend_runs_the_same_episodes() -> None:
    ray = pytest.importorskip("ray")
    jobs = [EpisodeJob("pi", "nominal", seed, 2.0, 10.0) for seed in range(2)]
    local = run_episodes(jobs)
    try:
        ex = Executor("ray")
        remote = run_episodes(jobs, ex)
    finally:
        ray.shutdown()
    assert [r["J_c_cl"] for r in remote] == [r["J_c_cl"] for r in local]
    assert ex.throughput.workers >= 1


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory) -> Path:
    """The example plugin (examples/cryo-gym-example-plugin) installed as a distribution
    into a folder of its own (no dependencies, no network)."""
    site = tmp_path_factory.mktemp("site")
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
           "--target", str(site), str(ROOT / "examples" / "cryo-gym-example-plugin")]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"pip could not install the example plugin: {done.stderr[-500:]}")
    return site


def test_an_installed_plugin_reaches_the_leaderboard(plugin_site, tmp_path) -> None:
    """A controller and a scenario of an installed third-party distribution, named by their
    entry points on the command line, run in the leaderboard's worker processes."""
    env = {**__import__("os").environ, "PYTHONPATH": str(plugin_site)}
    cmd = [sys.executable, "-m", "cryo_gym.evaluation.cli", "leaderboard", "--controllers", "pi",
           "level-p", "cryo_gym_example_plugin:LevelP", "--scenarios", "evening-ramp",
           "--seeds", "0", "--episode-length", "60", "--workers", "2", "--out", str(tmp_path),
           "--no-progress", "--json"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = {r["controller"]: r for r in jsonio.loads_strict(done.stdout)["rows"]}
    assert set(rows) == {"pi", "level-p", "cryo_gym_example_plugin:LevelP"}
    for name in ("level-p", "cryo_gym_example_plugin:LevelP"):  # entry point, module:Class
        assert rows[name]["scenario"] == "evening-ramp" and not rows[name]["errors"]
        assert rows[name]["J_c_cl_mean"] > 0
    # the same class by its entry point and by module:Class: the same episode
    assert rows["cryo_gym_example_plugin:LevelP"]["J_c_cl_mean"] == rows["level-p"]["J_c_cl_mean"]
