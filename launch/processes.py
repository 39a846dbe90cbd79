"""Spawn, watch and stop the run's OS processes.

Every child is started with ``subprocess`` (fork + exec in C, no Python runs in
the child before ``exec``), in its own session and process group, so a Ctrl-C
at the terminal reaches only the launcher, which then stops the children in
order. Never start a child from a process that holds an open Zenoh session
with a Python ``preexec_fn``: see ``docs/zenoh.md`` §3.

Children's stdout and stderr are drained by one thread each (a full pipe would
block the child) into a bounded tail kept for error messages, optionally echoed
with a ``[name]`` prefix, and optionally copied to a log file.

**No orphans.** A launcher killed with SIGKILL cannot stop its children, so each
Python child asks the kernel to do it: ``prctl(PR_SET_PDEATHSIG, SIGTERM)``
(Linux ``prctl(2)``; inherited across ``exec``, not across ``fork``) is called by
a two-line bootstrap that runs first in the new interpreter (``python -c BOOT
module args``, then ``runpy`` runs the module as ``python -m`` would). It is
not a ``preexec_fn``, so it is as safe from a launcher with an open Zenoh
session as a plain ``exec``. The bootstrap also checks that its parent is
still the launcher (a launcher that died between ``fork`` and ``prctl`` would
otherwise leave it orphaned). SIGTERM, not SIGKILL: the world finishes the step
in flight, writes ``metrics.json`` (completed = false) and closes its record
and session; an agent leaves its loop. The signal is sent when the *thread*
that started the child ends: start children from a thread that lives as long
as they should (the launcher's main thread).
"""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Sequence

TAIL_LINES = 40


@dataclass
class Child:
    """One started process and the tail of what it printed.

    name   how the launcher names it in messages ("world", "agent 3").
    argv   the command line it was started with.
    """

    name: str
    argv: list[str]
    popen: subprocess.Popen
    tail: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TAIL_LINES))
    lines: list[str] = field(default_factory=list)
    _threads: list[threading.Thread] = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    def running(self) -> bool:
        return self.popen.poll() is None

    def signal(self, signum: int) -> None:
        """Send a signal to the child's whole process group (ignored once it is gone)."""
        if self.popen.poll() is not None:
            return
        try:
            os.killpg(self.popen.pid, signum)
        except ProcessLookupError:
            pass

    def wait(self, timeout: float | None = None) -> int | None:
        """Exit status, or None when still running after ``timeout`` seconds."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def join_output(self, timeout: float = 2.0) -> None:
        """Wait for the output threads to reach end of file."""
        for t in self._threads:
            t.join(timeout)

    def tail_text(self, n: int = 15) -> str:
        return "\n".join(list(self.tail)[-n:])


def _drain(stream: IO[bytes], child: Child, echo: IO[str] | None, keep_all: bool) -> None:
    prefix = f"[{child.name}] "
    for raw in iter(stream.readline, b""):
        line = raw.decode("utf-8", "replace").rstrip("\n")
        if echo is not None:    # echoed before it is kept: a line the launcher acts on is already out
            try:
                echo.write(prefix + line + "\n")
                echo.flush()
            except (ValueError, OSError):  # the launcher's own stream closed
                pass
        child.tail.append(line)
        if keep_all:
            child.lines.append(line)
    stream.close()


# Six (or a hundred) single-threaded processes share two cores: BLAS thread pools per
# process would only oversubscribe them, and so would Zenoh's receive pool of two worker
# threads per session (one each here: faster at 100 agents, docs/benchmarks.md §5.3). Set the
# variables yourself to override.
SINGLE_THREADED = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                   "NUMBA_NUM_THREADS": "1",
                   "ZENOH_RUNTIME": "(rx: (worker_threads: 1), net: (worker_threads: 1))"}


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a child: ``env`` (default: ours) with single-threaded math libraries."""
    out = dict(os.environ if env is None else env)
    for key, value in SINGLE_THREADED.items():
        out.setdefault(key, value)
    return out


# Runs first in a Python child (``python -c BOOT module args``): die with the launcher
# (PR_SET_PDEATHSIG = 1, prctl(2)), unless the launcher is already gone, then run the
# module as ``python -m module args`` would.
# On Linux it also shows itself as ``python -u -m module args`` in ``ps`` and
# /proc/PID/cmdline (rewriting its own argument area, as setproctitle does).
_BOOT = ("import os,runpy,signal,sys\n"
         "if sys.platform.startswith('linux'):\n"
         " import ctypes; ctypes.CDLL(None, use_errno=True).prctl(1, {signum}, 0, 0, 0)\n"
         " try:\n"
         "  f = open('/proc/self/stat').read().rsplit(')', 1)[1].split(); a, b = int(f[45]), int(f[46])\n"
         "  t = b'\\0'.join(x.encode() for x in [sys.executable, '-u', '-m'] + sys.argv[1:])[:b - a - 1]\n"
         "  ctypes.memmove(a, t + b'\\0' * (b - a - len(t)), b - a)\n"
         " except Exception: pass\n"
         "if os.getppid() != {parent}: os.kill(os.getpid(), {signum})\n"
         "m = sys.argv[1]; sys.argv = [m] + sys.argv[2:]\n"
         "runpy.run_module(m, run_name='__main__', alter_sys=True)")


def die_with_parent(argv: Sequence[str], signum: int = signal.SIGTERM) -> list[str]:
    """``argv`` of ``python -u -m module ...`` rewritten so the child gets ``signum`` when
    this process dies (see the module docstring); any other argv is returned unchanged."""
    argv = list(argv)
    if len(argv) >= 4 and argv[0] == sys.executable and argv[1:3] == ["-u", "-m"]:
        return [argv[0], "-u", "-c", _BOOT.format(signum=int(signum), parent=os.getpid()), *argv[3:]]
    return argv


def spawn(name: str, argv: Sequence[str], *, echo: bool = True, keep_all: bool = False,
          env: dict[str, str] | None = None, cwd: str | os.PathLike | None = None,
          death_signal: int | None = signal.SIGTERM, pass_fds: Sequence[int] = ()) -> Child:
    """Start ``argv`` in its own process group, draining its output.

    echo          copy each output line to the launcher's stderr as ``[name] line``.
    keep_all      keep every line (not only the tail), e.g. to write a log file.
    death_signal  what a ``python_module`` child gets when this process dies (None: nothing).
    pass_fds      further file descriptors the child inherits.
    """
    run = die_with_parent(argv, death_signal) if death_signal is not None else list(argv)
    # The child also holds the read ends of its own output pipes: once the launcher is
    # gone its last log lines and summary neither raise BrokenPipeError nor kill it
    # with SIGPIPE while it finishes (they fill at most the 64 KiB pipe buffer).
    out_r, out_w = os.pipe()
    err_r, err_w = os.pipe()
    try:
        popen = subprocess.Popen(
            run, stdin=subprocess.DEVNULL, stdout=out_w, stderr=err_w,
            pass_fds=(out_r, err_r, *pass_fds),
            start_new_session=True, env=child_env(env), cwd=cwd, close_fds=True,
        )
    except BaseException:
        for fd in (out_r, err_r):
            os.close(fd)
        raise
    finally:
        os.close(out_w)
        os.close(err_w)
    return adopt(name, argv, popen, out_r, err_r, echo=echo, keep_all=keep_all)


def adopt(name: str, argv: Sequence[str], popen, out_r: int, err_r: int, *, echo: bool = True,
          keep_all: bool = False) -> Child:
    """A ``Child`` for a started process (``popen``: a ``subprocess.Popen`` or anything with
    its ``pid``, ``poll()`` and ``wait(timeout)``) whose stdout/stderr are the pipes read at
    ``out_r``/``err_r``, drained from here on (see ``spawn``)."""
    child = Child(name=name, argv=list(argv), popen=popen)
    out = sys.stderr if echo else None
    for stream in (os.fdopen(out_r, "rb"), os.fdopen(err_r, "rb")):
        t = threading.Thread(target=_drain, args=(stream, child, out, keep_all),
                             name=f"drain-{name}", daemon=True)
        t.start()
        child._threads.append(t)
    return child


def stop(children: Sequence[Child], *, signum: int = signal.SIGTERM, grace: float = 5.0) -> dict[str, int]:
    """Stop children: ``signum`` to each, then SIGKILL whoever is left after ``grace`` s.

    Returns each child's exit status (negative: killed by that signal).
    """
    for c in children:
        c.signal(signum)
    deadline = time.monotonic() + grace
    for c in children:
        c.wait(max(0.0, deadline - time.monotonic()))
    for c in children:
        if c.running():
            c.signal(signal.SIGKILL)
    statuses = {}
    for c in children:
        statuses[c.name] = c.popen.wait()
        # A grandchild may still be alive in the group after the leader died.
        try:
            os.killpg(c.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        c.join_output(1.0)
    return statuses


def write_log(child: Child, path: Path) -> None:
    """Write everything the child printed (requires ``keep_all``) to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(child.lines) + ("\n" if child.lines else ""), encoding="utf-8")


def python_module(module: str, *args: str) -> list[str]:
    """argv of ``python -m module args`` with this interpreter, unbuffered output."""
    return [sys.executable, "-u", "-m", module, *args]
