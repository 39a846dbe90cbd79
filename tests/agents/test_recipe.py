"""One recipe for a run's controller config (agents.recipe.run_config): the launcher refuses
what an agent would refuse, and the in-process runner controls at the runtime's Δt."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from agents.config import ConfigError
from agents.recipe import run_config
from launch import catalog
from protocol.scenario import dump_scenario, load_scenario
from world.record import read_record

from tests.support import REPO, env


def _pentagon_cuf(tmp_path, dt: float, **controller) -> str:
    sc = load_scenario(catalog.resolve("pentagon-cuf"))
    sc = dataclasses.replace(sc, world=dataclasses.replace(sc.world, dt=dt),
                             controller_params={**sc.controller_params, **controller})
    path = tmp_path / f"pentagon-cuf-dt{dt}.toml"
    path.write_text(dump_scenario(sc))
    return str(path)


def test_the_recipe_takes_dt_from_the_world_then_the_table_then_the_overrides(tmp_path):
    sc = load_scenario(_pentagon_cuf(tmp_path, 0.2, lam=50.0))
    config = run_config(sc, ["beta=0.25"])
    assert config.dt == 0.2 and config.lam == 50.0 and config.beta == 0.25
    assert config.tau_steps == tuple(round(t / 0.2) for t in config.taus)
    assert run_config(sc, {"lam": 7}).lam == 7.0


def test_a_controller_dt_other_than_the_worlds_step_is_refused(tmp_path):
    sc = load_scenario(_pentagon_cuf(tmp_path, 0.1))
    with pytest.raises(ConfigError, match=r"controller\.dt.*world\.dt"):
        run_config(sc, ["dt=0.2"])


def test_the_launcher_refuses_taus_that_are_not_multiples_of_world_dt_before_starting_anything(tmp_path):
    path = _pentagon_cuf(tmp_path, 0.3)
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "launch", path, "--out", str(out)], capture_output=True,
                          text=True, cwd=REPO, env=env(), timeout=60)
    assert done.returncode == 2, done.stderr
    assert "controller.taus" in done.stderr and "world.dt" in done.stderr
    assert not out.exists()     # nothing was started, nothing was written


def test_the_in_process_runner_refuses_the_same_scenario(tmp_path):
    done = subprocess.run([sys.executable, "-m", "experiments.inprocess", _pentagon_cuf(tmp_path, 0.3),
                           "--out", str(tmp_path / "run")], capture_output=True, text=True, cwd=REPO,
                          env=env(), timeout=60)
    assert done.returncode == 2 and "controller.taus" in done.stderr


@pytest.mark.parametrize("dt", [0.1, 0.2])
def test_in_process_and_distributed_runs_write_the_same_trajectory_at_any_valid_dt(tmp_path, dt):
    from experiments import inprocess

    path = _pentagon_cuf(tmp_path, dt)
    seed, duration = 11, 20 * dt     # 20 steps of the CUF smoother
    done = subprocess.run([sys.executable, "-m", "launch", path, "--seed", str(seed), "--duration", str(duration),
                           "--out", str(tmp_path / "runtime"), "--quiet"],
                          capture_output=True, text=True, cwd=REPO, env=env(), timeout=300)
    assert done.returncode in (0, 1), done.stderr[-2000:]
    plan = catalog.plan(path, seed=seed, duration=duration)
    assert plan.config.dt == dt
    inprocess.run_episode(plan, tmp_path / "inprocess")
    a, b = read_record(tmp_path / "runtime"), read_record(tmp_path / "inprocess")
    assert a.completed_steps == b.completed_steps == 20
    assert np.array_equal(a.states, b.states)
    assert np.array_equal(a.applied[:-1], b.applied[:-1])


def test_the_recipe_takes_the_robot_radius_from_the_worlds_collision_radius_then_the_overrides():
    sc = load_scenario(catalog.resolve("pentagon-cuf"))
    sc = dataclasses.replace(sc, world=dataclasses.replace(sc.world, collision_radius=0.35))
    assert run_config(sc).robot_radius == 0.35
    assert run_config(sc, ["robot_radius=0.5"]).robot_radius == 0.5


def test_a_scenario_with_obstacles_takes_gauss_newton_and_refuses_ipls_naming_the_field():
    from protocol.scenario import ObstacleSpec

    sc = load_scenario(catalog.resolve("pentagon-cuf"))
    sc = dataclasses.replace(sc, obstacles=(ObstacleSpec(40.0, 40.0, 1.0),))
    assert run_config(sc).smoother == "unscented"
    assert run_config(sc, ["smoother='iterated'"]).smoother == "iterated"
    with pytest.raises(ConfigError, match=r"controller\.smoother: smoother=iterated-posterior does not take "
                                          r"obstacles"):
        run_config(sc, ["smoother='iterated-posterior'"])


def test_the_mpc_baseline_is_refused_before_a_run_with_obstacles_or_a_plug_in_law():
    from pathlib import Path

    from protocol.scenario import load_scenario
    root = Path(__file__).resolve().parents[2]
    sc = load_scenario(root / "launch" / "scenarios" / "pentagon-obstacles.toml").with_overrides(controller="mpc")
    with pytest.raises(ConfigError, match="controller.mode: the mpc baseline .* obstacles"):
        run_config(sc)
    plain = sc.with_overrides(obstacles=())
    with pytest.raises(ConfigError, match="controller.reference: the mpc baseline"):
        run_config(plain)
