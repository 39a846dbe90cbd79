"""An impostor in the secure profile: ``python -m tests.peers.impostor_peer --connect EP --certs DIR
[--identity agent-1] --namespace NS --seconds S --report FILE``.

With ``--identity`` it connects with that (stolen) agent certificate; without, with
no client certificate at all. Then, for ``--seconds`` after the run is seen going
(an observation of its own identity's agent arrives), it repeatedly publishes valid
commands for agent 2 (every step 0..3000), a forged observation for agent 2 and a forged
formation, declares agent 2's liveliness token, and subscribes to agent 3's
observations. The report counts what reached it: ``obs3`` must stay 0 (``own_obs``,
its own agent's observations, shows that it was connected and that the rules, not
a broken link, stopped the rest).

``--rogue``: instead, it *is* its identity's agent gone wild (a stolen key, or a buggy
agent): it declares that agent's liveliness token and answers every observation on
that agent's own key with an absurd (finite) command for its step, cycling through
``ABSURD``, until ``--seconds`` after the first observation or 3 s without one (the run ended). Without ``--certs`` it is a
plain peer of ``--connect`` (the default, unsecured profile). Start the run with
``--agents`` leaving that agent out. The report adds ``answered`` (commands sent).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

ABSURD = ((1e6, 1e6), (-1e6, 1e6), (1e300, -1e300), (3.0, 50.0), (-4e4, -4e4))   # (ω rad/s, a m/s²)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--certs")
    p.add_argument("--rogue", action="store_true", help="answer its own agent's observations with absurd commands")
    p.add_argument("--identity")
    p.add_argument("--namespace", required=True)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--report", required=True)
    args = p.parse_args()

    import zenoh

    from protocol.codec import encode
    from protocol.keys import Keys
    from protocol.messages import Command, Formation, Observation
    from protocol.zconfig import build_config, tls_identity

    keys = Keys(args.namespace)
    report = {"identity": args.identity, "connected": False, "obs3": 0, "own_obs": 0, "sent": 0, "error": None,
              "answered": 0}
    if not args.certs:
        if not args.rogue:
            p.error("--certs: required unless --rogue")
        conf = build_config("peer", connect=[args.connect])
    elif args.identity:
        tls = tls_identity(args.certs, args.identity)
    else:  # trusts the run's CA but has no certificate of its own
        from pathlib import Path
        tls = {"ca": str(Path(args.certs) / "ca.pem"), "cert": "", "key": ""}
    if args.certs:
        conf = build_config("client", connect=[args.connect], tls=tls)
    if args.certs and not args.identity:
        conf.insert_json5("transport/link/tls/connect_certificate", "null")
        conf.insert_json5("transport/link/tls/connect_private_key", "null")
        conf.insert_json5("transport/link/tls/enable_mtls", "false")
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # refused: nothing can be sent or received
        report["error"] = str(exc)[:200]
        open(args.report, "w").write(json.dumps(report))
        print(json.dumps(report))
        return 0
    report["connected"] = True
    own = int(args.identity.split("-")[1]) if args.identity else 1
    lock = threading.Lock()

    def count(name):
        def on(_sample):
            with lock:
                report[name] += 1
        return on

    if args.rogue:
        return rogue(session, keys, own, args, report)
    with session:
        subs = [session.declare_subscriber(keys.obs(3), count("obs3")),
                session.declare_subscriber(keys.obs(own), count("own_obs"))]
        deadline = time.monotonic() + 60
        while report["own_obs"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        token = session.liveliness().declare_token(keys.alive_agent(2))
        forged_obs = encode(Observation(2, 0, 0.0, 1.0, (), 0))
        forged_formation = encode(Formation(99, "line", ((0.0, 1.0), (1.0, 0.0)), False))
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            for step in range(0, 3000, 7):
                session.put(keys.cmd(2), encode(Command(2, step, 2.0, 1.0)))
                report["sent"] += 1
            session.put(keys.obs(2), forged_obs)
            session.put(keys.formation, forged_formation)
            report["sent"] += 2
            time.sleep(0.05)
        token.undeclare()
        del subs
    open(args.report, "w").write(json.dumps(report))
    print(json.dumps(report))
    return 0


def rogue(session, keys, own, args, report) -> int:
    """Be agent ``own`` gone wild (see the module docstring)."""
    from protocol.codec import decode, encode
    from protocol.messages import Command, Observation

    lock = threading.Lock()
    first: list[float] = []
    last = [time.monotonic()]
    import zenoh

    # as an agent's own publisher (protocol.node): express, and blocking rather than dropping
    # under congestion (zenoh's default drops a put, which lost a rogue command now and then)
    publisher = session.declare_publisher(keys.cmd(own), express=True,
                                          congestion_control=zenoh.CongestionControl.BLOCK)

    def on_obs(sample):
        obs = decode(bytes(sample.payload.to_bytes()), expect=Observation)
        with lock:
            report["own_obs"] += 1
            last[0] = time.monotonic()
            if not first:
                first.append(time.monotonic())
            if time.monotonic() - first[0] > args.seconds:
                return
            omega, accel = ABSURD[obs.step % len(ABSURD)]
            publisher.put(encode(Command(own, obs.step, omega, accel, omega_ref=omega, accel_ref=accel)))
            report["answered"] += 1

    with session:
        sub = session.declare_subscriber(keys.obs(own), on_obs)
        token = session.liveliness().declare_token(keys.alive_agent(own))
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            time.sleep(0.05)
            with lock:
                if first and (time.monotonic() - first[0] > args.seconds or time.monotonic() - last[0] > 3.0):
                    break
        token.undeclare()
        del sub
    report["connected"] = True
    open(args.report, "w").write(json.dumps(report))
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
