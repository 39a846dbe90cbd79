"""An impostor in the secure profile: ``python -m tests.impostor_peer --connect EP --certs DIR
[--identity agent-1] --namespace NS --seconds S --report FILE``.

With ``--identity`` it connects with that (stolen) agent certificate; without, with
no client certificate at all. Then, for ``--seconds`` after the run is seen going
(an observation of its own identity's agent arrives), it repeatedly publishes valid
commands for agent 2 (every step 0..3000), a forged observation for agent 2 and a forged
formation, declares agent 2's liveliness token, and subscribes to agent 3's
observations. The report counts what reached it: ``obs3`` must stay 0 (``own_obs``,
its own agent's observations, shows that it was connected and that the rules, not
a broken link, stopped the rest).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--certs", required=True)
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
    report = {"identity": args.identity, "connected": False, "obs3": 0, "own_obs": 0, "sent": 0, "error": None}
    if args.identity:
        tls = tls_identity(args.certs, args.identity)
    else:  # trusts the run's CA but has no certificate of its own
        from pathlib import Path
        tls = {"ca": str(Path(args.certs) / "ca.pem"), "cert": "", "key": ""}
    conf = build_config("client", connect=[args.connect], tls=tls)
    if not args.identity:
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


if __name__ == "__main__":
    sys.exit(main())
