"""``python -m experiments.bench --inbox``: 30 agent-like processes
(``experiments.bench.inbox_child``: a session, an agent's three declarations, a pure-Python
loop in the main thread) deliver their inbox through zenoh-python's indirect callbacks
(``protocol.node``) or, the baseline, through a channel and a pump thread per declaration;
rounds alternate in one run; the work done per second and the voluntary context switches
per second."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]   # ``python -m`` imports from its working directory
INBOX_PROCESSES = 30
INBOX_SECONDS = 4.0


def inbox_round(mode: str, processes: int = INBOX_PROCESSES, seconds: float = INBOX_SECONDS) -> dict:
    """``processes`` agent-like processes delivering their inbox ``mode``'s way ("callback"
    or "pump"), all working at once for ``seconds``: medians over the processes."""
    argv = [sys.executable, "-m", "experiments.bench.inbox_child", mode, repr(seconds)]
    procs = [subprocess.Popen(argv, cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
             for _ in range(processes)]
    try:
        for p in procs:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("bench: an inbox process did not start")
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        rows = [json.loads(p.stdout.readline()) for p in procs]
    finally:
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def inbox_section(rounds: int = 2) -> dict:
    """The inbox's cost: callback against pump rounds, alternating (ABBA...) in this run."""
    order = [m for i in range(rounds) for m in (("callback", "pump") if i % 2 == 0 else ("pump", "callback"))]
    results: dict[str, list[dict]] = {"callback": [], "pump": []}
    for mode in order:
        results[mode].append(inbox_round(mode))
    med = {m: {k: float(np.median([r[k] for r in rs])) for k in rs[0]} for m, rs in results.items()}
    return {"processes": INBOX_PROCESSES, "seconds": INBOX_SECONDS, "rounds": rounds, **med,
            "work_ratio": med["callback"]["work_per_s"] / med["pump"]["work_per_s"]}


def print_inbox(r: dict) -> None:
    print(f"inbox: {r['processes']} agent-like processes (3 declarations each, a pure-Python loop in the "
          f"main thread) on the cores at once, {r['seconds']:g} s, {r['rounds']} rounds each way, alternating")
    for m in ("pump", "callback"):
        x = r[m]
        print(f"  {m:<8}  work {x['work_per_s']:8.0f}/s per process  CPU {x['cpu_per_s']:.3f} s/s  "
              f"voluntary switches {x['switches_per_s']:7.1f}/s per process")
    print(f"  callback / pump: {r['work_ratio']:.3f}x the work done; voluntary switches per process "
          f"{r['pump']['switches_per_s']:.1f}/s -> {r['callback']['switches_per_s']:.1f}/s")

