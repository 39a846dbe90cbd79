"""`python -m experiments.bench --quick` runs and reports its figures (a smoke test of the command)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.support import REPO, env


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


def test_the_within_run_viewer_measure_splits_steps_by_phase():
    import numpy as np

    from experiments.bench.viewer import split_by_phase

    arrivals = np.arange(0.0, 10.01, 0.5)                  # a step every 0.5 s
    phases = [(1.0, True), (4.0, False), (7.0, True)]      # viewer running, stopped, running again
    split = split_by_phase(arrivals, phases)
    assert len(split[True]) == 6 + 6 and len(split[False]) == 6   # intervals wholly inside a phase
    assert np.allclose(split[True], 0.5) and np.allclose(split[False], 0.5)
    assert len(split_by_phase(arrivals, [])[True]) == 0    # never streamed: nothing to compare


def test_the_inbox_measure_runs_both_deliveries_and_counts_their_wakeups():
    """Two agent-like processes each way, briefly: the figures exist and the channel pumps,
    which wake every 100 ms each to check for signals, switch more than the callbacks."""
    from experiments.bench.inbox import inbox_round

    pump = inbox_round("pump", processes=2, seconds=1.0)
    callback = inbox_round("callback", processes=2, seconds=1.0)
    for r in (pump, callback):
        assert r["work_per_s"] > 0 and r["cpu_per_s"] > 0
    # 3 pumps x 10 wake-ups/s each, against threads that sleep until an item comes
    assert pump["switches_per_s"] >= 20 > callback["switches_per_s"]


def test_the_headline_names_the_machine_and_the_blas_kernels_it_ran_on():
    """The headline's machine line: the BLAS libraries loaded (numpy's and scipy's), each with the
    kernel set it chose (threadpoolctl), the numba CPU target, and the math environment."""
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401

    import agents.smoother  # noqa: F401  (fixes numba's CPU target)
    from experiments.bench.headline import machine_line, machine_section

    m = machine_section()
    assert m["blas"] and all(b["kernels"] and b["version"] for b in m["blas"])
    assert m["numba_cpu"] in ("generic", "host") or "NUMBA_CPU_NAME" in m["math_env"]
    line = machine_line(m)
    assert line.startswith("machine: ") and m["blas"][0]["kernels"] in line and m["cpu"] in line
