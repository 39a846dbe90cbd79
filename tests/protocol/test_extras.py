"""The core install and its extras (protocol/extras.py, pyproject.toml).

A missing extra is played, in a real process, by ``sys.modules[name] = None``:
Python's own import block, under which ``import casadi`` raises ImportError as in
an environment without it. Every entry point that can choose a feature then
exits 2 with the exact pip command, before it starts anything (no run directory).
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from protocol import extras
from tests.support import REPO, env

MPC, CLUSTER, ROS2 = ("casadi",), ("distributed", "dask"), ("rosbags", "xxhash")


def run_without(modules, module, *args, cwd=None, timeout=120):
    """``python -m module args`` with ``modules`` blocked; (status, stderr)."""
    code = (f"import runpy, sys\nfor m in {list(modules)!r}:\n    sys.modules[m] = None\n"
            f"sys.argv = [{module!r}, *{list(args)!r}]\nrunpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd or REPO, env=env(),
                       timeout=timeout, stdin=subprocess.DEVNULL)
    return p.returncode, p.stderr


@pytest.mark.parametrize("blocked, module, args, extra", [
    (MPC, "launch", ["pentagon-cuf", "--controller", "mpc", "--duration", "3"], "mpc"),
    (MPC, "agents", ["--id", "0", "--controller", "mpc"], "mpc"),
    (MPC, "experiments.inprocess", ["pentagon-cuf", "--controller", "mpc"], "mpc"),
    (MPC, "experiments.batch", ["pentagon-cuf", "--seeds", "1", "--controllers", "cuf,mpc"], "mpc"),
    (CLUSTER, "experiments.batch", ["pentagon-cuf", "--seeds", "1", "--executor", "dask"], "cluster"),
    (ROS2, "launch", ["pentagon-ros2", "--ros2-sim", "--duration", "3"], "ros2"),
    (ROS2, "world", ["--scenario", "launch/scenarios/pentagon-ros2.toml"], "ros2"),
    (MPC, "experiments.reproduce", ["--quick"], "mpc"),
])
def test_a_feature_without_its_extra_exits_2_with_the_pip_command_before_anything_starts(
        tmp_path, blocked, module, args, extra):
    out = tmp_path / "out"
    if module in ("launch", "world", "experiments.inprocess"):
        args = [*args, "--out", str(out)]
    code, err = run_without(blocked, module, *args)
    assert code == 2, err
    assert f"pip install 'formation-runtime[{extra}]'" in err, err
    assert not out.exists() and "Traceback" not in err


def test_the_core_modules_import_without_any_extra():
    """Only the MPC baseline's own modules need casadi at import; nothing needs Dask or rosbags."""
    code = ("import importlib, pkgutil, sys\n"
            f"for m in {list(MPC + CLUSTER + ROS2)!r}:\n    sys.modules[m] = None\n"
            "failed = []\n"
            "for pkg in ('protocol', 'agents', 'world', 'launch', 'analysis', 'experiments', 'viewing'):\n"
            "    for info in pkgutil.walk_packages(importlib.import_module(pkg).__path__, pkg + '.'):\n"
            "        if info.name.endswith('__main__'):\n            continue\n"
            "        try:\n            importlib.import_module(info.name)\n"
            "        except ImportError as exc:\n            failed.append(info.name)\n"
            "print(sorted(failed))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=env(), timeout=300)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "['agents.mpc', 'analysis.mpc_compare']", p.stdout + p.stderr


def test_the_ros2_codec_without_its_extra_names_the_pip_command():
    code = ("import sys\nsys.modules['rosbags'] = None\nsys.modules['xxhash'] = None\n"
            "import protocol.ros2 as r\n"
            "for f in (r.Codec, lambda: r.gid_of('k')):\n"
            "    try:\n        f()\n    except r.Ros2Error:\n        raise\n"
            "    except Exception as exc:\n        print(type(exc).__name__, exc.pip_command)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=env(), timeout=60)
    assert p.stdout.splitlines() == ["MissingExtra pip install 'formation-runtime[ros2]'"] * 2, p.stdout + p.stderr


def test_require_passes_when_installed_and_names_feature_and_command_when_not(monkeypatch):
    for extra in extras.EXTRAS:
        extras.require(extra, "x")      # the suite's environment has every extra
    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(extras.MissingExtra) as info:
        extras.require_controller("mpc")
    assert str(info.value) == ("--controller mpc needs the 'mpc' extra (casadi not installed): "
                               "pip install 'formation-runtime[mpc]'")
    assert isinstance(info.value, extras.ScenarioError)
    extras.require_controller("cuf")    # needs nothing
    with pytest.raises(ValueError):
        extras.require("gpu", "x")


def test_the_pyproject_keeps_the_core_light_and_the_test_extra_complete():
    meta = tomllib.loads((Path(REPO) / "pyproject.toml").read_text())["project"]
    names = lambda reqs: {r.split("[")[0].split("=")[0].split(">")[0].split("<")[0].strip().lower()  # noqa: E731
                          for r in reqs}
    core, opt = names(meta["dependencies"]), meta["optional-dependencies"]
    assert not core & {"casadi", "dask", "distributed", "rosbags", "xxhash"}
    assert names(opt["mpc"]) == {"casadi"} and names(opt["cluster"]) == {"distributed"}
    assert names(opt["ros2"]) == {"rosbags", "xxhash"}
    assert "formation-runtime[mpc,cluster,ros2]" in opt["test"]
    assert {"ros-rclpy", "ros-geometry-msgs", "ros-nav-msgs", "ros-std-msgs"} <= names(opt["test"])
    assert "shared/" not in (Path(REPO) / "pyproject.toml").read_text()
