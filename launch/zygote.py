"""A template ("zygote") process that forks the agents: one import and one warm-up for all.

Why: an agent started with ``exec`` imports numpy, numba, zenoh and the
controller and loads the compiled kernels on its own (≈ 1-3 s of CPU each, and
≈ 80 MB PSS each, measured at 64 agents). The zygote does that once, then forks
each agent: the child shares the zygote's pages copy-on-write (so its PSS is its
own dirty pages plus a 1/N share of the rest) and starts at the first line of
``agents.process.main``. Each agent is still its own OS process with its own
Zenoh session, computing from its own observations only.

Fork safety (``docs/zenoh.md`` §3: never fork after opening a
session): the zygote imports ``zenoh`` but never opens a session, is
single-threaded when it forks (checked; the math libraries are held to one
thread by ``launch.processes.child_env``), and every agent opens its session
after the fork. The launcher forks nothing: it sends the zygote a request (the
agent's argv and the write ends of two pipes for its stdout/stderr, over a Unix
socket, ``SCM_RIGHTS``) and drains the pipes as for any child.

A forked agent: is its own session and process group (``setsid``), gets SIGKILL
when the zygote dies (``PR_SET_PDEATHSIG``; the zygote gets SIGKILL when the
launcher dies, ``launch.processes``), shows the agent's command line in ``ps``
(its ``/proc/PID/cmdline`` is rewritten in the argument area the zygote reserved,
as setproctitle does), and ends with ``os._exit`` (no interpreter teardown).
The zygote reaps its children and reports each exit status to the launcher, so
``Child.poll()``/``wait()`` work as for a subprocess.

Wire, one JSON object per line on the socket. Launcher -> zygote: ``{"argv":
[...]}`` with 4 file descriptors. Zygote -> launcher: ``{"ready": warm_s}``
once, ``{"error": text}`` if the warm-up failed, ``{"pid": P}`` per request,
``{"exit": P, "status": S}`` (S negative: killed by signal -S).

    python -m launch.zygote --fd FD --controller MODE [--scenario FILE] [--param N=V ...]
"""

from __future__ import annotations

import argparse
import array
import gc
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Sequence

from . import processes
from .processes import Child

PR_SET_PDEATHSIG = 1   # prctl(2)
CMDLINE_RESERVE = 4096  # bytes of argument area reserved for the agents' command lines
# What the agent imports lazily, imported here once before any fork.
# (agents.process imports most at module level; a name that does not exist is skipped.)
PRELOAD = ("zenoh", "numpy", "msgpack", "agents.process", "agents.controller", "agents.config",
           "agents.view", "agents.wire", "agents.model", "agents.smoother", "agents.reference",
           "protocol.node", "protocol.codec", "protocol.messages", "protocol.keys", "protocol.scenario",
           "protocol.zconfig")


# ================================================================ zygote side
def _prctl_pdeathsig(signum: int) -> None:
    if sys.platform.startswith("linux"):
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)


def _arg_area() -> tuple[int, int] | None:
    """(start, end) addresses of this process's argument area (``proc(5)``, stat fields 48-49)."""
    try:
        fields = open("/proc/self/stat").read().rsplit(")", 1)[1].split()
        return int(fields[45]), int(fields[46])
    except (OSError, IndexError, ValueError):
        return None


def _set_cmdline(argv: Sequence[str]) -> None:
    """Show ``argv`` as this process's command line (``/proc/self/cmdline``, ``ps``)."""
    area = _arg_area()
    if area is None:
        return
    import ctypes

    start, end = area
    text = b"\0".join(a.encode() for a in argv)[:end - start - 1]
    ctypes.memmove(start, text + b"\0" * (end - start - len(text)), end - start)


def _os_threads() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _send(sock: socket.socket, obj: dict) -> None:
    sock.sendall((json.dumps(obj) + "\n").encode())


def _child(sock: socket.socket, fds: list[int], argv: list[str], zygote_pid: int, ready_w: int) -> None:
    """In the forked agent: become its own process, then run ``python -m agents`` there."""
    code = 1
    try:
        os.setsid()
        _prctl_pdeathsig(signal.SIGKILL)
        if os.getppid() != zygote_pid:
            os._exit(1)
        os.write(ready_w, b"1")   # its own process group exists: the launcher may signal it
        os.close(ready_w)
        sock.close()
        out_w, err_w, _out_r, _err_r = fds   # the read ends stay open: see launch.processes
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(out_w, 1)
        os.dup2(err_w, 2)
        for fd in (devnull, out_w, err_w):
            os.close(fd)
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL if sig != signal.SIGPIPE else signal.SIG_IGN)
        _set_cmdline([sys.executable, "-u", "-m", *argv])
        module, args = argv[0], argv[1:]
        sys.argv = [module, *args]
        from agents.process import main
        try:
            code = main(args)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:
        import traceback
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) else 1)


def serve(fd: int, mode: str, scenario: str | None, params: Sequence[str]) -> int:
    """The zygote's loop: warm up, then fork one agent per request until the socket closes."""
    sock = socket.socket(fileno=fd)
    started = time.perf_counter()
    try:
        import importlib
        for name in PRELOAD:
            try:
                importlib.import_module(name)
            except ModuleNotFoundError as exc:
                if exc.name != name:   # the module exists but an import inside it failed
                    raise
        from agents.controller import warm_up
        from agents.recipe import run_config
        from . import catalog
        config = (run_config(None, list(params)) if scenario is None else
                  catalog.with_params(catalog.plan(scenario, controller=mode), list(params)).config)
        warm_up(mode, config)
    except Exception as exc:
        _send(sock, {"error": f"{type(exc).__name__}: {exc}"})
        return 1
    threads = _os_threads()
    if threads != 1:   # a fork would copy locks held by threads that do not exist in the child
        _send(sock, {"error": f"{threads} threads before the first fork; expected 1"})
        return 1
    gc.collect()
    gc.freeze()        # the children's garbage collector leaves the shared objects' pages alone
    _send(sock, {"ready": time.perf_counter() - started})
    me = os.getpid()
    children: set[int] = set()
    buf = b""
    fds: list[int] = []
    open_ = True
    while open_ or children:
        ready, _, _ = select.select([sock] if open_ else [], [], [], 0.05)
        if ready:
            data, more, _flags, _addr = socket.recv_fds(sock, 65536, 4)
            fds += more
            if not data:
                open_ = False
                for pid in children:   # the launcher is gone or done: so are they
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                request = json.loads(line)
                sys.stdout.flush()
                sys.stderr.flush()
                ready_r, ready_w = os.pipe()
                pid = os.fork()
                if pid == 0:
                    os.close(ready_r)
                    _child(sock, fds, list(request["argv"]), me, ready_w)
                os.close(ready_w)
                os.read(ready_r, 1)    # b"" if it died first: reaped and reported below
                os.close(ready_r)
                for f in fds:
                    os.close(f)
                fds = []
                children.add(pid)
                _send(sock, {"pid": pid})
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                break
            if pid == 0:
                break
            children.discard(pid)
            code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
            if open_:
                try:
                    _send(sock, {"exit": pid, "status": code})
                except OSError:
                    open_ = False
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m launch.zygote",
                                description="Template process that forks agents (started by "
                                            "python -m launch; not for direct use).")
    p.add_argument("--fd", type=int, required=True, help="the Unix socket to the launcher")
    p.add_argument("--controller", required=True, help="controller mode to warm up")
    p.add_argument("--scenario", help="scenario file (its [controller] table)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--reserve", default="", help="padding: room for the agents' command lines")
    args = p.parse_args(argv)
    return serve(args.fd, args.controller, args.scenario, args.param)


# ================================================================ launcher side
class ForkedProcess:
    """The part of ``subprocess.Popen`` the launcher uses, for a child of the zygote."""

    def __init__(self, pid: int, owner: "Zygote") -> None:
        self.pid = pid
        self.returncode: int | None = None
        self._owner = owner

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        with self._owner._changed:
            if not self._owner._changed.wait_for(lambda: self.returncode is not None, timeout):
                raise subprocess.TimeoutExpired(f"agent pid {self.pid}", timeout)
        return self.returncode  # type: ignore[return-value]


class Zygote:
    """The launcher's handle on a zygote child: ``spawn(name, argv)`` -> ``Child``."""

    def __init__(self, mode: str, scenario: str | None, params: Sequence[str] = (),
                 echo: bool = False) -> None:
        self._sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        argv = processes.python_module("launch.zygote", "--fd", str(theirs.fileno()),
                                       "--controller", mode,
                                       *(["--scenario", str(scenario)] if scenario else []),
                                       *[a for p in params for a in ("--param", p)],
                                       "--reserve", "x" * CMDLINE_RESERVE)
        try:
            self.child = processes.spawn("zygote", argv, echo=echo, keep_all=True,
                                         death_signal=signal.SIGKILL, pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()
        self._lock = threading.Lock()            # one request at a time
        self._changed = threading.Condition()
        self._replies: list[dict] = []
        self._procs: dict[int, ForkedProcess] = {}
        self._exits: dict[int, int] = {}
        self.ready: float | None = None
        self.error: str | None = None
        self.closed = False
        self._reader = threading.Thread(target=self._read, name="zygote-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                data = self._sock.recv(65536)
            except OSError:
                data = b""
            if not data:
                break
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                msg = json.loads(line)
                with self._changed:
                    if "exit" in msg:
                        proc = self._procs.get(msg["exit"])
                        if proc is None:
                            self._exits[msg["exit"]] = msg["status"]
                        else:
                            proc.returncode = msg["status"]
                    elif "ready" in msg:
                        self.ready = msg["ready"]
                    elif "error" in msg:
                        self.error = msg["error"]
                    else:
                        self._replies.append(msg)
                    self._changed.notify_all()
        # The zygote is gone; its children got SIGKILL (PR_SET_PDEATHSIG): wait until they are.
        deadline = time.monotonic() + 5.0
        with self._changed:
            pending = [p for p in self._procs.values() if p.returncode is None]
        for p in pending:
            while _exists(p.pid) and time.monotonic() < deadline:
                time.sleep(0.02)
        with self._changed:
            self.closed = True
            for p in pending:
                p.returncode = -signal.SIGKILL
            self._changed.notify_all()

    def wait_ready(self, timeout: float, should_stop=lambda: False) -> bool:
        """True once the zygote has warmed up; False on error, exit, timeout or ``should_stop()``."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while self.ready is None and self.error is None and not self.closed:
                if time.monotonic() >= deadline or should_stop():
                    return False
                self._changed.wait(0.05)
            return self.ready is not None

    @staticmethod
    def can_fork(argv: Sequence[str]) -> bool:
        """True for ``python -u -m agents ...`` with this interpreter (what the zygote runs)."""
        return len(argv) >= 4 and argv[0] == sys.executable and list(argv[1:4]) == ["-u", "-m", "agents"]

    def spawn(self, name: str, argv: Sequence[str], *, echo: bool = True, keep_all: bool = False,
              timeout: float = 10.0) -> Child:
        """Fork ``argv`` (``python -u -m agents ...``) from the zygote; its output drained here."""
        argv = list(argv)
        if not self.can_fork(argv):
            raise ValueError(f"zygote: forks only 'python -u -m agents' children, not {argv[:4]}")
        out_r, out_w = os.pipe()
        err_r, err_w = os.pipe()
        try:
            with self._lock:
                socket.send_fds(self._sock, [(json.dumps({"argv": argv[3:]}) + "\n").encode()],
                                [out_w, err_w, out_r, err_r])
                with self._changed:
                    if not self._changed.wait_for(lambda: self._replies or self.closed, timeout) \
                            or not self._replies:
                        raise OSError(f"zygote: no pid for {name} within {timeout:g} s")
                    pid = self._replies.pop(0)["pid"]
                    proc = ForkedProcess(pid, self)
                    self._procs[pid] = proc
                    if pid in self._exits:
                        proc.returncode = self._exits.pop(pid)
        except BaseException:
            os.close(out_r)
            os.close(err_r)
            raise
        finally:
            os.close(out_w)
            os.close(err_w)
        return processes.adopt(name, argv, proc, out_r, err_r, echo=echo, keep_all=keep_all)

    def close(self, grace: float = 5.0) -> int | None:
        """Close the socket (the zygote SIGKILLs any child left and exits) and wait for it."""
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        status = processes.stop([self.child], signum=signal.SIGTERM, grace=grace)
        self._reader.join(grace)
        return status.get("zygote")


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


if __name__ == "__main__":
    sys.exit(main())
