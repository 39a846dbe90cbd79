"""`python -m experiments.bench --quick` runs and reports its figures (a smoke test of the command)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.launch_support import REPO, env


def test_bench_reports_overhead_and_episode_wall_time():
    done = subprocess.run([sys.executable, "-m", "experiments.bench", "--quick", "--json"],
                          capture_output=True, text=True, cwd=REPO, env=env(), timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    assert figures["episode_steps"] == 100
    # which of the two is larger depends on the machine's load (a benchmark, not a timed test)
    assert figures["baseline_ms_median"] > 0 and figures["runtime_ms_median"] > 0
    assert 0 < figures["episode_stepping_wall_s"] < figures["episode_total_wall_s"]
    assert "transport overhead" in done.stdout
