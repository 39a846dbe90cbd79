"""One agent-like process of the inbox benchmark (``experiments.bench.inbox``), run as
``python -m experiments.bench.inbox_child MODE SECONDS`` from the repository's root.

A Zenoh session (loopback, listening nowhere) and the three declarations an agent has
(observations, formation, the world's liveliness), delivered into one inbox either the
project's way (MODE "callback": ``protocol.node.Node``, zenoh-python's indirect callback) or
the baseline way (MODE "pump": a FifoChannel per declaration and a pump thread calling
``recv``, as the node did before the inbox change). Its main thread does the agent's part:
pure-Python work (a stand-in for the controller) in a loop. It prints "ready", waits for a
line on stdin, works for SECONDS, then prints one JSON line: the work done per second, the
process's CPU per second and its threads' voluntary context switches per second.
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import time

import zenoh

from protocol.node import Node, Transport

KEYS = ("bench/obs", "bench/formation", "bench/alive")


def switches() -> int:
    """Voluntary context switches of all this process's threads so far."""
    total = 0
    for t in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{t}/status") as fh:
            for line in fh:
                if line.startswith("voluntary_ctxt_switches"):
                    total += int(line.split()[1])
    return total


def pump(inbox: queue.SimpleQueue, tag: str, sub) -> None:
    try:
        while True:
            inbox.put((tag, sub.recv()))
    except Exception:
        return


def main(argv: list[str]) -> int:
    mode, seconds = argv[0], float(argv[1])
    node = Node(Transport(), "bench").open()
    subs = []
    if mode == "callback":
        for k in KEYS:
            node.subscribe(k, k)
    else:
        inbox = queue.SimpleQueue()
        for k in KEYS:
            sub = node.session.declare_subscriber(k, zenoh.handlers.FifoChannel(256))
            subs.append(sub)
            threading.Thread(target=pump, args=(inbox, k, sub), daemon=True).start()
    print("ready", flush=True)
    sys.stdin.readline()
    c0, s0, t0, work = time.process_time(), switches(), time.monotonic(), 0
    while time.monotonic() - t0 < seconds:
        x = 0
        for i in range(2000):
            x += i * i
        work += 1
    dt = time.monotonic() - t0
    print(json.dumps({"work_per_s": work / dt, "cpu_per_s": (time.process_time() - c0) / dt,
                      "switches_per_s": (switches() - s0) / dt}), flush=True)
    node.close()
    if mode != "callback":   # the pump threads block in recv: do not wait for them
        os._exit(0)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
