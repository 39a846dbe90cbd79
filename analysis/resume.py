"""The studies' one resumable loop: each job's record appended to a JSONL log as it finishes.

A study reads the records it already has from its log (its own filter: a duration, a path
count), passes the jobs still to do, and a study stopped halfway (a budget, a signal, a
crash) resumes from the last flushed line. Used by ``analysis.sweep`` (the sweep, the
smoother and terminal studies), ``analysis.obstacle_study``, ``analysis.pi_importance`` and
``analysis.far_states``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator


def appended(log: Path, todo: Iterable, run: Callable[[Any], dict], *, progress: bool = False, desc: str = "",
             unit: str = "ep", total: int | None = None, initial: int = 0,
             mininterval: float = 2.0) -> Iterator[tuple[Any, dict]]:
    """For each job of ``todo`` (any iterable, taken lazily): ``rec = run(job)``, written to ``log``
    as one JSON line and flushed, then yielded as ``(job, rec)``. Leaving the loop early closes the log.

    progress: a tqdm bar of ``total`` jobs (default: those of ``todo``), ``initial`` of them
    already done.
    """
    bar = None
    if progress:
        from tqdm import tqdm
        if total is None:
            todo = list(todo)
            total = len(todo) + initial
        bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, mininterval=mininterval)
    try:
        with open(log, "a", encoding="utf-8") as fh:
            for job in todo:
                rec = run(job)
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                yield job, rec
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
