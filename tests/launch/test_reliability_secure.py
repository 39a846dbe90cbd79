"""The secure profile (``python -m launch SCENARIO --secure``, launch/secure.py): mutual TLS
through a router with one identity per process and access-control rules. Impostors with
another agent's certificate, or with none, change nothing and receive nothing.
"""

from __future__ import annotations

import json
import sys

from tests.support import free_port, kill_group, launch_argv, pids_with, start, wait_for

STEPS = 1500


def _rows(run_dir):
    return [json.loads(line) for line in (run_dir / "trajectory.jsonl").read_text().splitlines()]


def _agent_stats(run_dir, i):
    lines = (run_dir / "logs" / f"agent-{i}.log").read_text().splitlines()
    return json.loads(next(line for line in reversed(lines) if line.startswith("{")))


def _secure_run(tmp, name, certs, impostors=()):
    port = free_port()
    run_dir = tmp / name
    log = tmp / f"{name}.log"
    launcher = start(launch_argv("pentagon-infinite", "--controller", "reference", "--secure", "--certs",
                                 str(certs), "--port", str(port), "--seed", "3", "--duration",
                                 str(STEPS / 10), "--out", str(run_dir), "--quiet"), log)
    started = []
    try:
        if impostors:  # once the run goes: a refusal is then the rules', not a router still starting
            assert wait_for(lambda: (run_dir / "trajectory.jsonl").is_file() and len(_rows(run_dir)) > 5, 120), \
                log.read_text()[-3000:]
        for ident in impostors:
            argv = [sys.executable, "-m", "tests.peers.impostor_peer", "--connect", f"tls/127.0.0.1:{port}",
                    "--certs", str(certs), "--namespace", "formation", "--seconds", "4",
                    "--report", str(tmp / f"{name}-impostor-{ident or 'none'}.json")]
            started.append(start(argv + (["--identity", ident] if ident else []),
                                 tmp / f"{name}-impostor-{ident or 'none'}.log"))
        code = launcher.wait(300)
        for p in started:
            assert p.wait(90) == 0, (tmp / f"{name}-impostor.log")
    finally:
        kill_group(launcher)
        for p in started:
            kill_group(p)
    assert code == 0, log.read_text()[-3000:]
    assert wait_for(lambda: not pids_with(f"127.0.0.1:{port}"), 10)
    reports = {ident: json.loads((tmp / f"{name}-impostor-{ident or 'none'}.json").read_text())
               for ident in impostors}
    return run_dir, reports


def test_an_impostor_with_another_agents_identity_or_none_changes_nothing_and_gets_nothing(tmp_path):
    from launch.secure import identities, make_pki

    certs = make_pki(tmp_path / "certs", identities(5))
    clean, _ = _secure_run(tmp_path, "clean", certs)
    attacked, reports = _secure_run(tmp_path, "attacked", certs, impostors=("agent-1", None))
    stolen, anonymous = reports["agent-1"], reports[None]
    # the impostor with agent 1's certificate was connected (it got agent 1's observations) ...
    assert stolen["connected"] and stolen["own_obs"] > 0 and stolen["sent"] > 10_000, stolen
    # ... but nothing of agent 3's reached it; the one without a certificate was refused
    assert stolen["obs3"] == 0, stolen
    assert not anonymous["connected"] and anonymous["obs3"] == 0, anonymous
    # nothing it sent was applied, or even reached the world or agent 2 (checked where it would land)
    metrics = json.loads((attacked / "metrics.json").read_text())
    assert metrics["rejected"] == {} and metrics["fallbacks"] == 0 and metrics["completed_steps"] == STEPS
    assert _agent_stats(attacked, 2)["rejected"] == {} and _agent_stats(attacked, 2)["commands"] == STEPS
    events = [json.loads(line) for line in (attacked / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e["kind"] in ("leave", "formation") and e.get("version", 0) > 0]
    a, b = _rows(clean), _rows(attacked)
    assert [r["states"] for r in a] == [r["states"] for r in b]
    assert [r.get("commands") for r in a] == [r.get("commands") for r in b]
    print("SECURE", json.dumps({"steps": STEPS, "impostor_sent": stolen["sent"], "obs3_received": stolen["obs3"],
                                "own_obs_received": stolen["own_obs"], "anonymous": anonymous["error"],
                                "world_rejected": metrics["rejected"]}), file=sys.stderr)


def test_secure_needs_its_own_router_and_complete_certificates(tmp_path):
    import subprocess

    from tests.support import REPO, env
    out = subprocess.run(launch_argv("pentagon-infinite", "--secure", "--only", "world"), cwd=REPO, env=env(),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--secure" in out.stderr
    (tmp_path / "certs").mkdir()
    out = subprocess.run(launch_argv("pentagon-infinite", "--secure", "--certs", str(tmp_path / "certs"),
                                     "--out", str(tmp_path / "run")), cwd=REPO, env=env(),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "ca.pem is missing" in out.stderr
