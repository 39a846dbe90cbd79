"""``python -m experiments.rogue``: one wild robot beside an honest team, with and without limits.

Three runs of a scenario (default pentagon-infinite, seed 3, 60 s) through the real
runtime (``python -m launch``, one process per agent):

    clean      every agent honest
    rogue      agent 1 replaced (``--agents 0,2,3,4``) by a rogue peer on agent 1's own key
               (``tests.peers.impostor_peer --rogue``: absurd but finite commands, 1e6 rad/s, 1e6 m/s²,
               1e300, ...), under the default actuation limits
    unlimited  the same rogue with every limit raised to 1e9 (in effect none: the runtime
               before the limits, docs/actuation.md)

``--secure`` runs all three in the secure profile, the rogue with agent 1's certificate
(a stolen key). Writes the figure (the other robots' mutual formation error
Σ_{i<j, i,j≠1} |r_ij − δ_ij| against time, and robot 1's speed) to
results/figures/actuation_rogue.png and the numbers to results/tables/actuation_rogue.json,
and prints them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ROGUE = 1
UNLIMITED = 1e9


def others_error(rec, rogue: int = ROGUE) -> np.ndarray:
    """(K,) Σ over pairs of the robots other than ``rogue`` of |r_ij − δ_ij|, m."""
    idx = np.array([i for i in range(rec.states.shape[1]) if i != rogue])
    p = rec.states[:, idx, :2]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
    iu, ju = np.triu_indices(len(idx), 1)
    deltas = rec.deltas[:, idx][:, :, idx]
    return np.abs(d[:, iu, ju] - deltas[:, iu, ju]).sum(axis=1)


def _env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    return e


def _start(argv: list[str], log: Path) -> subprocess.Popen:
    with open(log, "wb") as fh:
        return subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, cwd=REPO, env=_env())


def _end(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()


def run(out: Path, name: str, scenario: str, *, seed: int = 3, duration: float = 60.0, rogue: bool = True,
        certs: Path | None = None, timeout: float = 600.0) -> tuple[Path, dict | None]:
    """One launcher run into ``out/name``, agent ``ROGUE`` replaced by the rogue peer when ``rogue``;
    ``certs``: the secure profile with that PKI. Returns (run directory, the rogue's report)."""
    from protocol.zconfig import free_port

    out.mkdir(parents=True, exist_ok=True)
    port, run_dir, log = free_port(), out / name, out / f"{name}.log"
    argv = [sys.executable, "-u", "-m", "launch", scenario, "--port", str(port), "--seed", str(seed),
            "--duration", str(duration), "--out", str(run_dir), "--quiet"]
    if certs is not None:
        argv += ["--secure", "--certs", str(certs)]
    if rogue:
        argv += ["--agents", "0,2,3,4"]
    launcher, peer = _start(argv, log), None
    report_path = out / f"{name}-rogue.json"
    try:
        if rogue:
            deadline = time.monotonic() + 120
            while not (run_dir / "events.jsonl").is_file() and time.monotonic() < deadline:
                if launcher.poll() is not None:
                    break
                time.sleep(0.1)
            peer_argv = [sys.executable, "-m", "tests.peers.impostor_peer", "--rogue", "--namespace", "formation",
                         "--seconds", str(timeout), "--report", str(report_path)]
            peer_argv += (["--connect", f"tls/127.0.0.1:{port}", "--certs", str(certs), "--identity", f"agent-{ROGUE}"]
                          if certs is not None else ["--connect", f"tcp/127.0.0.1:{port}"])
            peer = _start(peer_argv, out / f"{name}-rogue.log")
        code = launcher.wait(timeout)
        if peer is not None:
            peer.wait(60)
    finally:
        _end(launcher)
        if peer is not None:
            _end(peer)
    if code != 0:
        raise RuntimeError(f"{name}: the launcher exited {code}; see {log}")
    report = json.loads(report_path.read_text()) if rogue and report_path.exists() else None
    return run_dir, report


def unlimited_scenario(scenario: str, path: Path) -> str:
    """A copy of ``scenario`` with every actuation limit at ``UNLIMITED``, written to ``path``."""
    from launch import catalog
    from protocol.scenario import dump_scenario

    sc = catalog.plan(scenario).scenario
    world = dataclasses.replace(sc.world, max_speed=UNLIMITED, max_omega=UNLIMITED, max_accel=UNLIMITED)
    path.write_text(dump_scenario(dataclasses.replace(sc, world=world)), encoding="utf-8")
    return str(path)


def summary(rec) -> dict:
    rows = slice(0, rec.completed_steps)
    m = rec.metrics or {}
    return {"completed": m.get("completed"), "steps": rec.completed_steps,
            "others_error_final_m": float(others_error(rec)[-1]),
            "others_error_max_after_20s_m": float(others_error(rec)[rec.t >= 20].max()),
            "speed_max": {str(i): float(np.abs(rec.states[:, i, 3]).max()) for i in range(rec.states.shape[1])},
            "applied_omega_max": float(np.abs(rec.applied[rows, :, 0]).max()),
            "applied_accel_max": float(np.abs(rec.applied[rows, :, 1]).max()),
            "others_applied_omega_max": float(np.abs(np.delete(rec.applied[rows, :, 0], ROGUE, axis=1)).max()),
            "others_applied_accel_max": float(np.abs(np.delete(rec.applied[rows, :, 1], ROGUE, axis=1)).max()),
            "nan_in_record": bool(np.isnan(rec.states).any() or np.isnan(rec.applied[rows]).any()),
            "clipped": m.get("clipped"), "clamped_neighbors": m.get("clamped_neighbors"),
            "fallbacks": m.get("fallbacks")}


def figure(recs: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    style = {"clean": ("tab:green", "no rogue"), "rogue": ("tab:blue", "rogue agent 1, default limits"),
             "unlimited": ("tab:red", "rogue agent 1, no limits (1e9)")}
    for key, rec in recs.items():
        color, label = style[key]
        ax.semilogy(rec.t, np.maximum(others_error(rec), 1e-3), color=color, label=label)
        bx.semilogy(rec.t, np.maximum(np.abs(rec.states[:, ROGUE, 3]), 1e-3), color=color, label=label)
    ax.set(xlabel="t (s)", ylabel="Σ |r_ij − δ_ij| over robots 0, 2, 3, 4 (m)",
           title="the other robots' mutual formation error")
    bx.axhline(10.0, color="k", lw=0.8, ls="--")
    bx.set(xlabel="t (s)", ylabel="|v_1| (m/s)", title="the rogue robot's speed (dashed: world.max_speed)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.rogue", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="pentagon-infinite")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--secure", action="store_true", help="the secure profile; the rogue holds agent 1's certificate")
    p.add_argument("--out", default="runs/rogue", help="the runs' directory")
    p.add_argument("--figure", default=str(REPO / "results" / "figures" / "actuation_rogue.png"))
    p.add_argument("--table", default=str(REPO / "results" / "tables" / "actuation_rogue.json"))
    args = p.parse_args(argv)
    from world.record import read_record

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    certs = None
    if args.secure:
        from launch.secure import identities, make_pki
        certs = make_pki(out / "certs", identities(5))
    runs = {"clean": (args.scenario, False), "rogue": (args.scenario, True),
            "unlimited": (unlimited_scenario(args.scenario, out / "unlimited.toml"), True)}
    recs, table = {}, {"scenario": args.scenario, "seed": args.seed, "duration": args.duration,
                       "secure": args.secure, "runs": {}}
    for key, (scenario, rogue) in runs.items():
        run_dir, report = run(out, key, scenario, seed=args.seed, duration=args.duration, rogue=rogue, certs=certs)
        recs[key] = read_record(run_dir)
        table["runs"][key] = {**summary(recs[key]), "rogue_answered": report and report.get("answered")}
        print(key, json.dumps(table["runs"][key]), flush=True)
    figure(recs, Path(args.figure))
    Path(args.table).parent.mkdir(parents=True, exist_ok=True)
    Path(args.table).write_text(json.dumps(table, indent=2) + "\n", encoding="utf-8")
    print(f"figure: {args.figure}\ntable: {args.table}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
