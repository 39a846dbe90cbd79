"""Sweeps on Dask distributed (``experiments.batch --executor dask``): same rows as the sequential
runner, resumable, and a clear error, with nothing written, when the scheduler is away."""

from __future__ import annotations

import time

import pytest

from experiments import batch
from launch.catalog import ScenarioError
from protocol.zconfig import free_port

SEEDS = 2
DURATION = 3.0   # s simulated, lockstep: 30 steps
# Columns that measure the machine, not the episode.
MACHINE = {"compute_ms_median", "compute_ms_p99", "wall_per_step_ms_median", "batch_wall_s", "run_dir"}


def _rows(result):
    return sorted(({k: v for k, v in r.items() if k not in MACHINE} for r in result["episodes"]),
                  key=lambda r: (r["controller"], r["seed"]))


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """The same small sweep run sequentially and through a 2-worker LocalCluster."""
    tmp = tmp_path_factory.mktemp("sweeps")
    args = dict(scenario="pentagon-infinite", seeds=SEEDS, controllers=["reference"],
                duration=DURATION, progress=False)
    sequential = batch.run_batch(out=tmp / "local", **args)
    dask = batch.run_batch(out=tmp / "dask", executor="dask", workers=2, **args)
    return tmp, args, sequential, dask


def test_a_dask_sweep_on_a_local_cluster_equals_the_sequential_sweep_row_by_row(sweeps):
    _, _, sequential, dask = sweeps
    assert not sequential["meta"]["failures"] and not dask["meta"]["failures"]
    assert len(dask["episodes"]) == SEEDS
    assert _rows(dask) == _rows(sequential)
    assert dask["meta"]["executor"] == "dask"


def test_a_dask_sweep_resumes_without_rerunning_finished_episodes(sweeps):
    tmp, args, _, dask = sweeps
    notes = []
    again = batch.run_batch(out=tmp / "dask", executor="dask", workers=1, log=notes.append, **args)
    assert notes and all(n.endswith(": cached") for n in notes), notes
    assert _rows(again) == _rows(dask)


def test_an_unreachable_scheduler_is_a_clear_error_within_10_s_and_nothing_is_written(tmp_path):
    out = tmp_path / "sweep"
    started = time.monotonic()
    with pytest.raises(ScenarioError, match="--scheduler: cannot reach"):
        batch.run_batch("pentagon-infinite", 2, ["reference"], out, executor="dask",
                        scheduler=f"tcp://127.0.0.1:{free_port()}", progress=False)
    assert time.monotonic() - started < 10.0
    assert not out.exists()
