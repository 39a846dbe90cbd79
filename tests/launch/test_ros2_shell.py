"""Running inside a sourced ROS 2 shell, where ROS 2's own ``launch`` Python package is on PYTHONPATH
(docs/ros2-compat.md). ROS 2's package is stood for by a ``launch`` package on PYTHONPATH that
prints who it is; each way of starting the project is run as a real process."""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys

import pytest

from tests.support import REPO


@pytest.fixture()
def ros_site(tmp_path):
    site = tmp_path / "opt_ros_site_packages"
    (site / "launch").mkdir(parents=True)
    (site / "launch" / "__init__.py").write_text("")
    (site / "launch" / "__main__.py").write_text("print('ROS 2 launch')\n")
    return site


def _run(argv, cwd, pythonpath):
    e = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath is not None:
        e["PYTHONPATH"] = pythonpath
    p = subprocess.run([sys.executable, *argv], cwd=cwd, env=e, capture_output=True, text=True, timeout=60)
    return "ROS 2 launch" if "ROS 2 launch" in p.stdout else "project" if "usage: python -m launch" in p.stdout \
        else p.stdout + p.stderr


def test_the_ros2_wheels_ship_no_launch_package_of_their_own():
    assert set(importlib.metadata.packages_distributions().get("launch", [])) <= {"formation-runtime"}
    import rclpy  # noqa: F401  the wheels are installed (test extra)
    import launch
    assert os.path.dirname(launch.__file__) == str(REPO / "launch")


def test_from_the_repository_root_python_m_launch_is_the_project_even_in_a_ros2_shell(ros_site, tmp_path):
    assert _run(["-m", "launch", "--help"], REPO, str(ros_site)) == "project"
    # the project's directory ahead of ROS 2's on PYTHONPATH works from anywhere
    assert _run(["-m", "launch", "--help"], tmp_path, f"{REPO}{os.pathsep}{ros_site}") == "project"


def test_elsewhere_or_with_python_p_ros2s_launch_wins(ros_site, tmp_path):
    assert _run(["-m", "launch", "--help"], tmp_path, str(ros_site)) == "ROS 2 launch"
    assert _run(["-P", "-m", "launch", "--help"], REPO, str(ros_site)) == "ROS 2 launch"
