"""``python -m experiments.reproduce`` (or ``formation reproduce``): every figure and table of the
paper's section 5, one command.

    python -m experiments.reproduce [--quick] [--out DIR] [--seeds N] [--jobs J] [--reuse]
                                    [--report-only] [--quick-analyses] [--sweep-budget S]

Writes into DIR (default ``results/``):

    RESULTS.md                 experiments/results_template.md with its placeholders
                               filled from the run's data: tables, each figure beside
                               the paper's numbers, a verdict per figure at λ = 100 and
                               λ = 1 by the rules of ``verdicts`` (never a finding
                               written into the prose)
    figures/*.png              Figs. 3-9 and the batch / λ-sweep statistics
    tables/*.md|csv|json       the batch tables
    analysis/                  the JSON of the grid and Monte-Carlo analyses
    runs/                      every run directory (big; not for git)

Everything that moves robots runs through the real runtime (``python -m
launch`` in a subprocess: world and agents as processes over Zenoh), via
``experiments.batch``; the grid and Monte-Carlo analyses (Fig. 3, the path-integral
check, the MPC timing on fixed states) call the controller directly; so does
the enhancement sweep (``analysis.sweep``), which runs the world's own dynamics
code in process. Finished runs and analyses are reused (resumable: the sweep and
the importance-sampled check append per-episode / per-state JSON Lines), so an
interrupted reproduce continues where it stopped; delete ``DIR/runs`` to start
afresh. ``--reuse`` takes a batch's table and figures from ``DIR/tables`` and
``DIR/figures`` when its run directories are not on this machine (run
directories are not committed); ``--report-only`` starts nothing new and writes
RESULTS.md from what is finished, listing the rest.

``--quick`` (CI): 1 seed, 5 s episodes, a morph at 2 s, coarse grids, the
analyses' quick settings, a 2-robot MPC episode (λ = 100 only: the λ = 1 MPC
runs are the same code), one sweep cell of 3 s: a few minutes on 2 cores.
It checks that the pipeline produces every file, not the paper's numbers.

The package, by concern:

    pipeline.py    the steps and what each runs (``STEPS``, ``Reproduction``, ``run_reproduce``)
    verdicts.py    the paper's claims, the thresholds and the verdict rules, as data
    report.py      RESULTS.md: the template filled from the data (no prose in code but the
                   data-chosen sentences), ``write_results``
    figures.py     the figures drawn from the runs' records (error bands, λ sweep, Fig. 8b)
    cli.py         the flags and ``main(argv)``
"""

from .cli import main
from .pipeline import STEPS, NotFinished, Reproduction, Settings, run_reproduce
from .report import TEMPLATE, write_results
from .verdicts import RULES, v_success

__all__ = ["main", "run_reproduce", "Reproduction", "Settings", "NotFinished", "STEPS", "write_results",
           "TEMPLATE", "RULES", "v_success"]
