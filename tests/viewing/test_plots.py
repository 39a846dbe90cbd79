"""`python -m launch plot RUN_DIR` writes the figures of a record (paper Figs. 4-7)."""

from __future__ import annotations

import subprocess
import sys

from viewing import plots
from tests.support import REPO, env, fake_run_dir


def _is_png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_writes_every_figure_of_a_record(tmp_path):
    run = fake_run_dir(tmp_path / "run")
    written = plots.plot_run(run, times=[0.0, 4.0, 7.9])
    assert sorted(p.name for p in written) == sorted(plots.FIGURES)
    assert all(_is_png(p) and p.stat().st_size > 5000 for p in written)


def test_plot_command_prints_the_files_it_wrote(tmp_path):
    run = fake_run_dir(tmp_path / "run")
    out = tmp_path / "figs"
    done = subprocess.run([sys.executable, "-m", "launch", "plot", str(run), "--out", str(out)],
                          capture_output=True, text=True, cwd=REPO, env=env(), timeout=120)
    assert done.returncode == 0, done.stderr
    listed = [line for line in done.stdout.splitlines() if line.endswith(".png")]
    assert sorted(p.rsplit("/", 1)[-1] for p in listed) == sorted(plots.FIGURES)
    assert all(_is_png(out / name) for name in plots.FIGURES)


def test_plot_of_a_missing_run_directory_is_a_clear_error(tmp_path):
    done = subprocess.run([sys.executable, "-m", "launch", "plot", str(tmp_path / "nope")],
                          capture_output=True, text=True, cwd=REPO, env=env(), timeout=60)
    assert done.returncode == 2
    assert "no such run directory" in done.stderr


def test_formation_error_vanishes_on_the_nominal_pentagon(tmp_path):
    run = plots.load_run(fake_run_dir(tmp_path / "run"))
    err = plots.formation_error(run.states, run.delta)
    assert err[0] > 1.0 and err[-1] < 1e-9
