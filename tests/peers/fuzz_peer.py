"""A hostile Zenoh peer: hypothesis-generated payloads on every key the world and agents subscribe to.

    python -m tests.peers.fuzz_peer --namespace NS --robots N --connect EP ... --count C --report FILE

Prints ``fuzz: ready`` on stderr once connected, then waits until the world publishes its first ``{ns}/world/state`` (the run has
started), then sends ``--count`` payloads, each to one of

    {ns}/agent/{i}/cmd     (world)   i in 0..N−1, an unknown id N, and bad keys
                                     {ns}/agent/x/cmd, {ns}/agent/007/cmd
    {ns}/agent/{i}/obs     (agent i)
    {ns}/formation         (every agent)

drawn (seeded ``random.Random``; a pool of 300 msgpack values drawn by hypothesis
feeds the structural mutations) from: random bytes; byte-level mutations of valid msgpack
messages (flip, insert, delete, truncate, overwrite); structural mutations of
valid messages (a field dropped, added, or given a value of another type, NaN,
inf, huge ints, nested lists, wrong schema or kind); arbitrary msgpack values;
DELETE samples; a few oversized payloads. It also declares and undeclares
liveliness tokens the world and agents watch ({ns}/alive/agent/<junk>,
{ns}/alive/world) and sends queries with random payloads to the formation
queryable.

Payloads the protocol *must* accept are not hostile input but forgeries (a
well-formed command for agent i's current step on i's key is indistinguishable
from agent i's, absent authentication: that is the secure profile's job). So a
payload that decodes as a Command with the key's own agent id is re-encoded
with step 2**53 (always a future step, rejected), and one that decodes as an
Observation for the key's agent or as any Formation is not sent (counted as
``forgeries_skipped``). Everything sent must therefore be rejected and counted.

The report (JSON): sent per target ("cmd" for the world, "obs/i", "formation"),
tokens, queries, forgeries_skipped, first and last world step seen while sending.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import threading
import time

import msgpack
from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

from protocol.codec import MAX_PAYLOAD_BYTES, decode, encode
from protocol.keys import Keys
from protocol.messages import (MAX_STEP, Command, Formation, NeighborCorrection, ObservedNeighbor,
                               Observation, ProtocolError, WorldState)


def valid_messages(n: int) -> list:
    """One valid message of each kind per agent (seeds for mutations)."""
    out = []
    for i in range(n):
        others = [m for m in range(n) if m != i]
        out.append(Observation(i, 3, 0.3, 1.0, tuple(ObservedNeighbor(m, (1.0 + m, -2.0), 0.1, 1.2)
                                                    for m in others), 0))
        out.append(Command(i, 3, 0.1, -0.2, 0.05, -0.1, 0.05, -0.1,
                           tuple(NeighborCorrection(m, 0.01, 0.02) for m in others), 1.5, False))
    out.append(WorldState(3, 0.3, tuple(range(n)), tuple((float(i), 1.0, 0.0, 1.0) for i in range(n))))
    out.append(Formation(0, "polygon", tuple(tuple(0.0 if a == b else 5.0 for b in range(n))
                                             for a in range(n)), True))
    return out


def body_of(message) -> dict:
    return msgpack.unpackb(encode(message), raw=False)


msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-2 ** 63, max_value=2 ** 64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20) | st.binary(max_size=20),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12)


def _mutate_bytes(data: bytes, ops: list[tuple[int, int, int]]) -> bytes:
    buf = bytearray(data)
    for op, pos, byte in ops:
        if not buf:
            buf.append(byte)
            continue
        p = pos % len(buf)
        if op == 0:
            buf[p] ^= 1 << (byte % 8)
        elif op == 1:
            buf.insert(p, byte)
        elif op == 2:
            del buf[p]
        elif op == 3:
            del buf[p:]
        else:
            buf[p] = byte
    return bytes(buf)


def _stable(text: str) -> int:
    return sum(ord(c) * (k + 1) for k, c in enumerate(text))


def _mutate_body(body: dict, op: int, field: str, value) -> bytes:
    body = dict(body)
    names = sorted(body)
    name = names[_stable(field) % len(names)] if op != 1 else field
    if op == 0:
        body.pop(name, None)
    elif op in (1, 2):
        body[name] = value
    elif op == 3:
        body["schema"] = value
    elif op == 4:
        body["kind"] = value if not isinstance(value, str) or value else "commandx"
    else:  # a numeric field made non-finite or huge
        body[name] = [math.nan, math.inf, -math.inf, 2 ** 64 - 1, -2 ** 63, 1e308][_stable(field) % 6]
    return msgpack.packb(body, use_bin_type=True)


def hypothesis_pool(size: int, seed_no: int) -> list:
    """``size`` msgpack values drawn by hypothesis (nested, typed, non-finite...)."""
    pool: list = []

    @seed(seed_no)
    @settings(max_examples=size, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(msgpack_values)
    def collect(value):
        pool.append(value)

    collect()
    return pool


def random_payload(rng: random.Random, seeds: list[bytes], bodies: list[dict], pool: list) -> bytes | None:
    """One hostile payload (None = a DELETE sample); hypothesis values mixed into mutations."""
    r = rng.random()
    if r < 0.15:
        return rng.randbytes(rng.randrange(400))
    if r < 0.45:
        ops = [(rng.randrange(5), rng.randrange(10 ** 6), rng.randrange(256)) for _ in range(rng.randint(1, 6))]
        return _mutate_bytes(rng.choice(seeds), ops)
    if r < 0.80:
        field = "".join(rng.choice("abcdefghijklmnopqrstuvwxyz_") for _ in range(rng.randrange(12)))
        return _mutate_body(rng.choice(bodies), rng.randrange(6), field, rng.choice(pool))
    if r < 0.97:
        data = msgpack.packb(rng.choice(pool), use_bin_type=True)
        if rng.random() < 0.5:
            data = _mutate_bytes(data, [(rng.randrange(5), rng.randrange(10 ** 6), rng.randrange(256))])
        return data
    return None


class Fuzzer:
    def __init__(self, session, keys: Keys, n: int):
        import zenoh

        self.zenoh, self.session, self.keys, self.n = zenoh, session, keys, n
        self.sent: dict[str, int] = {}
        self.forgeries_skipped = 0
        self.steps: list[int] = []
        self._lock = threading.Lock()
        self._state_sub = session.declare_subscriber(keys.world_state, self._on_state)
        ns = keys.namespace
        self.targets = ([("cmd", keys.cmd(i), i) for i in range(n)]
                        + [("cmd", keys.cmd(n), None), ("cmd", f"{ns}/agent/x/cmd", None),
                           ("cmd", f"{ns}/agent/007/cmd", None)]
                        + [(f"obs/{i}", keys.obs(i), i) for i in range(n)]
                        + [("formation", keys.formation, None)])

    def _on_state(self, sample) -> None:
        try:
            step = decode(sample.payload.to_bytes(), expect=WorldState).step
        except ProtocolError:
            return
        with self._lock:
            self.steps.append(step)

    def last_step(self) -> int | None:
        with self._lock:
            return self.steps[-1] if self.steps else None

    def disarm(self, target: tuple, payload: bytes | None) -> bytes | None | bool:
        """The payload to send, or False for a forgery (not sent)."""
        tag, _, agent = target
        if payload is None:
            return None
        try:
            if tag == "cmd":
                cmd = decode(payload, expect=Command)
                if agent is not None and cmd.agent_id == agent:
                    body = msgpack.unpackb(payload, raw=False)
                    body["step"] = MAX_STEP
                    return msgpack.packb(body, use_bin_type=True)
            elif tag.startswith("obs/"):
                if decode(payload, expect=Observation).agent_id == agent:
                    return False
            else:
                decode(payload, expect=Formation)
                return False
        except ProtocolError:
            pass
        return payload

    def send(self, target: tuple, payload: bytes | None) -> None:
        payload = self.disarm(target, payload)
        if payload is False:
            self.forgeries_skipped += 1
            return
        block = self.zenoh.CongestionControl.BLOCK
        if payload is None:
            self.session.delete(target[1], congestion_control=block)
        else:
            self.session.put(target[1], payload, congestion_control=block)
        self.sent[target[0]] = self.sent.get(target[0], 0) + 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.peers.fuzz_peer")
    p.add_argument("--namespace", required=True)
    p.add_argument("--robots", type=int, required=True)
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--count", type=int, default=10_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=1500.0, help="payloads per second at most")
    p.add_argument("--report", required=True)
    args = p.parse_args(argv)

    import zenoh

    from protocol.zconfig import build_config

    keys = Keys(args.namespace)
    seeds_msgs = valid_messages(args.robots)
    seed_bytes = [encode(m) for m in seeds_msgs]
    bodies = [body_of(m) for m in seeds_msgs]
    conf = build_config("peer", connect=args.connect, lease_ms=1000)
    # The last agent starts after "fuzz: ready" and the world then starts at once (a peer's open
    # has no scouting delay on loopback): retry its endpoint every 50 ms, not every second, so the
    # fuzzer reaches it within a few steps of the run.
    conf.insert_json5("connect/retry", "{period_init_ms: 20, period_max_ms: 50, period_increase_factor: 1.5}")
    with zenoh.open(conf) as session:
        fz = Fuzzer(session, keys, args.robots)
        pool = hypothesis_pool(300, args.seed)
        print("fuzz: ready", file=sys.stderr, flush=True)
        deadline = time.monotonic() + 120
        while fz.last_step() is None:
            if time.monotonic() > deadline:
                print("fuzz: the run never started", file=sys.stderr)
                return 1
            time.sleep(0.01)
        # Every agent's subscriptions must be known here (a link to each agent) before
        # sending, or early puts would go nowhere and could not be counted.
        probes = [session.declare_publisher(keys.obs(i)) for i in range(args.robots)]
        probes.append(session.declare_publisher(keys.cmd(0)))
        while not all(p.matching_status.matching for p in probes):
            if time.monotonic() > deadline:
                print("fuzz: not every subscriber is reachable", file=sys.stderr)
                return 1
            time.sleep(0.01)
        for p in probes:
            p.undeclare()
        first = fz.last_step()
        rng = random.Random(args.seed)
        tokens = queries = 0
        junk_tokens = [f"{args.namespace}/alive/agent/{args.robots + 7}", f"{args.namespace}/alive/agent/x",
                       f"{args.namespace}/alive/agent/-1", keys.alive_world]
        # Oversized payloads: one per target (they are expensive, and all alike).
        for target in fz.targets:
            fz.send(target, b"\x92" + b"\x00" * (MAX_PAYLOAD_BYTES + 1))
        interval = 1.0 / args.rate
        started = time.monotonic()
        done = 0
        while sum(fz.sent.values()) < args.count:
            fz.send(rng.choice(fz.targets), random_payload(rng, seed_bytes, bodies, pool))
            done += 1
            ahead = started + done * interval - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            if done % 1000 == 0:
                # now and then: liveliness tokens and queries the processes must survive
                tok = session.liveliness().declare_token(junk_tokens[tokens % len(junk_tokens)])
                tokens += 1
                time.sleep(0.05)
                tok.undeclare()
                body = rng.randbytes(rng.randrange(64))
                for _reply in session.get(keys.formation, payload=body, timeout=1.0):
                    pass
                queries += 1
        last = fz.last_step()
        time.sleep(0.5)  # let the last puts arrive before reporting
        report = {"sent": fz.sent, "total": sum(fz.sent.values()), "forgeries_skipped": fz.forgeries_skipped,
                  "tokens": tokens, "queries": queries, "first_step": first, "last_step": last,
                  "seconds": time.monotonic() - started}
    with open(args.report, "w") as fh:
        json.dump(report, fh)
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
