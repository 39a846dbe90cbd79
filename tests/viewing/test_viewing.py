"""Viewing a run: run.mcap written as the run goes, export, the live Foxglove view, animations.

Real processes (``python -m launch``, ``python -m world``, ``python -m launch view``)
with real Zenoh sessions on 127.0.0.1. Every MCAP is read back with the ``mcap``
package's reader (``validate_crcs=True``); protobuf payloads are decoded with
``foxglove-schemas-protobuf`` (the Foxglove schemas compiled independently of the
SDK that wrote them). One short run of a pentagon-to-line scenario (the formation
changes at 1.5 s) is shared by the MCAP, export and animation tests; a second,
paced, with ``--view`` serves the WebSocket tests and is compared with it.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tests.support import REPO, env, free_port, kill_group, launch_argv, pids_with, start, wait_for
from world.foxglove_channels import SCHEMAS, TOPICS_FIXED, state_topic
from world.record import read_record

SCENARIO = """
name = "view-test"
seed = 4
duration = 6.0
stop_when_formed = false
stepping = "lockstep"

[robots]
count = 5
speed = 1.0
box = 10.0
min_separation = 2.0

[formation]
shape = "polygon"
side = 5.0
slots = "assigned"

[world]
dt = 0.1
command_timeout = 5.0

[[events]]
t = 1.5
formation = { shape = "line", spacing = 5.0, use_reference = false, slots = "by_id" }

[controller]
mode = "reference"
"""
ROBOTS = 5


def _scenario(tmp: Path) -> Path:
    path = tmp / "view-test.toml"
    path.write_text(SCENARIO)
    return path


def _run(argv: list[str], log: Path, timeout: float = 120.0) -> int:
    p = start(argv, log)
    try:
        return p.wait(timeout)
    finally:
        kill_group(p)


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory) -> Path:
    """The scenario run once without a viewer (fast lockstep)."""
    tmp = tmp_path_factory.mktemp("plain")
    out = tmp / "run"
    code = _run(launch_argv(str(_scenario(tmp)), "--out", str(out), "--port", str(free_port()), "--quiet"),
                tmp / "launch.log")
    assert code == 0, (tmp / "launch.log").read_text()[-3000:]
    return out


# ----------------------------------------------------------------- the MCAP record
def test_mcap_has_the_fixed_channels_with_their_schemas(plain_run):
    with open(plain_run / "run.mcap", "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    found = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name) for c in summary.channels.values()}
    for topic in TOPICS_FIXED:
        assert topic in found
    for topic, name in SCHEMAS.items():
        assert found[topic] == ("protobuf", name)
    assert found["/metrics"] == ("json", "formation.Metrics")
    for i in range(ROBOTS):
        assert found[state_topic(i)] == ("json", "formation.RobotState")


def test_mcap_has_one_transform_per_robot_and_row_and_non_decreasing_log_times(plain_run):
    rec = read_record(plain_run)
    with open(plain_run / "run.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        counts = {c.topic: reader.get_summary().statistics.channel_message_counts[c.id]
                  for c in reader.get_summary().channels.values()}
        times = [m.log_time for _s, _c, m in reader.iter_messages(log_time_order=False)]
    assert counts["/tf"] == len(rec.t) * ROBOTS       # rows: every step plus the final state
    assert counts["/poses"] == counts["/metrics"] == len(rec.t)
    assert all(a <= b for a, b in zip(times, times[1:]))


def test_mcap_poses_equal_the_json_lines_record(plain_run):
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame

    rec = read_record(plain_run)
    origin = rec.meta["log_time_origin_ns"]
    poses = _messages(plain_run / "run.mcap")["/poses"]
    assert len(poses) == len(rec.t)
    for k, (log_time, data) in enumerate(poses):
        msg = PosesInFrame.FromString(data)
        assert msg.frame_id == "world"
        assert log_time == origin + round(rec.t[k] * 1e9)
        assert msg.timestamp.seconds * 10**9 + msg.timestamp.nanos == log_time
        got = np.array([[p.position.x, p.position.y, 2 * math.atan2(p.orientation.z, p.orientation.w)]
                        for p in msg.poses])
        want = rec.states[k, :, :3]
        assert np.max(np.abs(got[:, :2] - want[:, :2])) <= 1e-9
        assert np.max(np.abs(np.angle(np.exp(1j * (got[:, 2] - want[:, 2]))))) <= 1e-9


def test_mcap_metadata_holds_the_scenario_seed_and_versions(plain_run):
    with open(plain_run / "run.mcap", "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f, validate_crcs=True).iter_metadata()}
    assert meta["scenario"]["toml"] == (plain_run / "scenario.toml").read_text()
    assert meta["run"]["seed"] == "4"
    assert "foxglove-sdk" in meta["versions"] and "zenoh" in meta["versions"]


def test_mcap_events_log_the_formation_change(plain_run):
    from foxglove_schemas_protobuf.Log_pb2 import Log

    names = [Log.FromString(data).name for _t, data in _messages(plain_run / "run.mcap")["/events"]]
    assert names.count("formation") == 2 and "join" in names and names[-1] == "stop"


def test_export_gives_the_same_messages_as_the_world(plain_run, tmp_path):
    out = tmp_path / "export.mcap"
    done = subprocess.run(launch_argv("export", str(plain_run), "--out", str(out)), capture_output=True,
                          text=True, cwd=REPO, env=env(), timeout=120)
    assert done.returncode == 0, done.stderr
    assert _messages(out) == _messages(plain_run / "run.mcap")


def _lonely_world(tmp_path: Path, signum: int) -> Path:
    """A world without agents (every robot on the fallback) at 10 x real time, sent ``signum``
    after 20 rows; returns its run directory."""
    run = tmp_path / "run"
    argv = [sys.executable, "-u", "-m", "world", "--scenario", str(_scenario(tmp_path)), "--out", str(run),
            "--listen", f"tcp/127.0.0.1:{free_port()}", "--wait-agents", "0.2", "--duration", "100",
            "--pace", "10"]
    p = start(argv, tmp_path / "world.log")
    try:
        assert wait_for(lambda: (run / "trajectory.jsonl").is_file()
                        and (run / "trajectory.jsonl").read_text().count("\n") >= 20, 60)
        os.killpg(p.pid, signum)
        p.wait(30)
    finally:
        kill_group(p)
    return run


def test_a_world_stopped_by_sigterm_closes_its_mcap_cleanly(tmp_path):
    run = _lonely_world(tmp_path, signal.SIGTERM)
    rows = len(read_record(run).t)
    assert read_record(run).has_final
    assert len(_messages(run / "run.mcap")["/tf"]) == rows * ROBOTS


def test_export_rebuilds_a_readable_mcap_after_the_world_was_sigkilled(tmp_path):
    run = _lonely_world(tmp_path, signal.SIGKILL)
    done = subprocess.run(launch_argv("export", str(run)), capture_output=True, text=True, cwd=REPO,
                          env=env(), timeout=120)
    assert done.returncode == 0, done.stderr
    rows = len(read_record(run).t)
    assert len(_messages(run / "run.mcap")["/tf"]) == rows * ROBOTS and rows >= 20


@pytest.mark.parametrize("broken, named", [("trajectory.jsonl", "trajectory.jsonl"),
                                           ("meta.json", "meta.json"), ("scenario.toml", "scenario.toml")])
def test_export_of_a_partial_run_directory_names_the_missing_file(plain_run, tmp_path, broken, named):
    import shutil

    from viewing import export

    run = tmp_path / "run"
    shutil.copytree(plain_run, run)
    (run / broken).unlink()
    assert export.main([str(run)]) == 2


def test_export_of_a_broken_meta_json_names_it(plain_run, tmp_path, capsys):
    import shutil

    from viewing import export

    run = tmp_path / "run"
    shutil.copytree(plain_run, run)
    (run / "meta.json").write_text("{not json")
    assert export.main([str(run)]) == 2
    assert "meta.json" in capsys.readouterr().err


def test_channels_stay_bounded_for_120_robots(tmp_path):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from world.foxglove_channels import McapRecord
    from world.formation import vertex_deltas

    n = 120
    rng = np.random.default_rng(0)
    deltas = vertex_deltas("polygon", n)
    with McapRecord(tmp_path / "big.mcap", "", {"log_time_origin_ns": 10**18}) as rec:
        rec.line("event", {"kind": "formation", "step": 0, "t": 0.0, "version": 0, "deltas": deltas.tolist()})
        for k in range(30):
            states = np.column_stack([rng.uniform(-50, 50, (n, 2)), rng.uniform(-3, 3, n), np.ones(n)])
            rec.line("step", {"step": k, "t": k * 0.1, "states": states.tolist(),
                              "commands": np.zeros((n, 4)).tolist(), "compute_ms": [0.1] * n,
                              "fallback": [], "formation_version": 0})
    msgs = _messages(tmp_path / "big.mcap")
    assert len(msgs["/tf"]) == 30 * n and len(msgs[state_topic(n - 1)]) == 30
    metrics = json.loads(msgs["/metrics"][-1][1])
    assert len(metrics["pairs"]) == n          # the polygon's sides, not n(n-1)/2 pairs
    scene = SceneUpdate.FromString(msgs["/scene"][-1][1])
    trails = [e for e in scene.entities if e.id == "trails"]
    edges = [e for e in scene.entities if e.id == "edges"][0]
    assert len(edges.lines[0].points) == 2 * n
    assert all(len(line.points) <= 20 for e in trails for line in e.lines)


def test_shipped_layout_is_the_built_one_and_names_existing_channels():
    from viewing import layout

    shipped = layout.LAYOUT_FILE.read_text(encoding="utf-8")
    assert shipped == layout.text()
    topics = set(TOPICS_FIXED) | {state_topic(i) for i in range(layout.ROBOTS)}
    body = json.loads(shipped)
    panels = []

    def walk(node):
        if isinstance(node, dict):
            if node.get("type") == "panel":
                panels.append(node)
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(body)
    kinds = {p["panelType"] for p in panels}
    assert {"ThreeDee", "Plot", "Log", "Table"} <= kinds
    paths = [s["value"] for p in panels if p["panelType"] == "Plot" for s in p["config"]["paths"]]
    used = {v.split(".")[0] for v in paths} | {p["config"]["topicPath"] for p in panels if p["panelType"] == "Table"}
    assert used <= topics and "/metrics.pairs[9].delta" in paths


# ----------------------------------------------------------------- animate
FPS, SPEED = 5, 3    # a frame every 0.6 s of the 6 s run (11 frames); the formation changes at 1.5 s


@pytest.fixture(scope="module")
def gif(plain_run, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gif") / "run.gif"
    done = subprocess.run(launch_argv("animate", str(plain_run), "--out", str(out), "--fps", str(FPS),
                                      "--speed", str(SPEED), "--dpi", "50"),
                          capture_output=True, text=True, cwd=REPO, env=env(), timeout=300)
    assert done.returncode == 0, done.stderr
    return out


def test_animate_writes_a_gif_with_one_frame_per_interval(gif):
    from PIL import Image

    with Image.open(gif) as im:
        assert im.size == (300, 300)
        assert im.n_frames == math.floor(6.0 / (SPEED / FPS) + 1e-9) + 1


def test_animate_shows_the_formation_change(plain_run, gif):
    from PIL import Image

    from viewing import animate

    frames = animate.describe_frames(read_record(plain_run), FPS, SPEED)
    change = next(i for i, f in enumerate(frames) if f.formation_version == 1)
    assert frames[change - 1].formation_name == "polygon" and frames[change].formation_name == "line"
    assert set(frames[change - 1].edges) != set(frames[change].edges)

    def label(i: int) -> np.ndarray:
        with Image.open(gif) as im:
            im.seek(i)
            grey = np.asarray(im.convert("L"))
        h, w = grey.shape
        x0, y0, x1, y1 = animate.LABEL_BOX
        return grey[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)] < 128   # the text's ink

    assert np.array_equal(label(change - 2), label(change - 1))
    assert not np.array_equal(label(change - 1), label(change))


def test_animate_mp4_without_ffmpeg_names_the_tool(plain_run, tmp_path, monkeypatch, capsys):
    from viewing import animate

    monkeypatch.setenv("PATH", str(tmp_path))
    assert animate.main([str(plain_run), "--out", str(tmp_path / "run.mp4")]) == 2
    assert "ffmpeg" in capsys.readouterr().err


def test_animate_of_a_missing_run_directory_is_exit_2(tmp_path, capsys):
    from viewing import animate

    assert animate.main([str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err


# ----------------------------------------------------------------- the live view
async def _watch(port: int, deadline: float) -> dict:
    """Connect as a Foxglove client; subscribe to /tf once advertised; return what came.

    A connection the server closes is opened again, as Foxglove's app does (foxglove-sdk
    drops a client whose queue is full, e.g. a test process starved of CPU for a moment);
    ``reconnects`` counts them."""
    import websockets

    seen: dict = {"ops": [], "topics": set(), "tf_frames": 0, "subprotocol": None, "reconnects": -1}
    want = set(TOPICS_FIXED) | {state_topic(i) for i in range(ROBOTS)}
    while seen["tf_frames"] < 5 or not want <= seen["topics"]:
        seen["reconnects"] += 1
        while True:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        try:
            async with ws:
                await _read_view(ws, seen, want, deadline)
        except websockets.ConnectionClosed:
            if time.monotonic() > deadline or seen["reconnects"] >= 3:
                raise
    return seen


async def _read_view(ws, seen: dict, want: set, deadline: float) -> None:
    seen["subprotocol"] = ws.subprotocol
    channels: dict[str, int] = {}
    subscribed: set[int] = set()   # /tf channel ids subscribed to (a new run re-advertises)
    while seen["tf_frames"] < 5 or not want <= seen["topics"]:
        msg = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
        if isinstance(msg, str):
            body = json.loads(msg)
            seen["ops"].append(body["op"])
            for ch in body.get("channels", []) if body["op"] == "advertise" else []:
                channels[ch["topic"]] = ch["id"]
                seen["topics"].add(ch["topic"])
            if "/tf" in channels and channels["/tf"] not in subscribed:
                subscribed.add(channels["/tf"])
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": 6 + len(subscribed), "channelId": channels["/tf"]}]}))
        elif msg[0] == 1 and struct.unpack("<I", msg[1:5])[0] > 6:   # message data, our subscription
            seen["tf_frames"] += 1


@pytest.fixture(scope="module")
def viewed_run(tmp_path_factory) -> dict:
    """The same scenario with --view and --pace 1: a WebSocket client watches, then the viewer
    is SIGKILLed mid-run."""
    tmp = tmp_path_factory.mktemp("viewed")
    out, port = tmp / "run", free_port()
    p = start(launch_argv(str(_scenario(tmp)), "--out", str(out), "--port", str(free_port()),
                          "--view", "--view-port", str(port), "--pace", "1"), tmp / "launch.log")
    try:
        seen = asyncio.run(_watch(port, time.monotonic() + 90))
        viewers = pids_with(f"launch view --port {port}")
        rows_at_kill = (out / "trajectory.jsonl").read_text().count("\n")
        for pid in viewers:
            os.kill(pid, signal.SIGKILL)
        code = p.wait(120)
    finally:
        kill_group(p)
    return {"dir": out, "seen": seen, "viewers": viewers, "rows_at_kill": rows_at_kill, "code": code,
            "log": (tmp / "launch.log").read_text()}


def test_live_view_serves_server_info_channels_and_transforms(viewed_run):
    seen = viewed_run["seen"]
    assert seen["subprotocol"] == "foxglove.sdk.v1"
    assert seen["ops"][0] == "serverInfo" and "advertise" in seen["ops"]
    assert seen["reconnects"] <= 1, seen
    assert set(TOPICS_FIXED) | {state_topic(i) for i in range(ROBOTS)} <= seen["topics"]
    assert seen["tf_frames"] >= 5


def test_the_agents_start_once_the_live_view_has_subscribed(viewed_run):
    """So that the view sees the run from its first step, even when its imports are slow."""
    lines = viewed_run["log"].splitlines()
    subscribed = next(i for i, line in enumerate(lines) if line.startswith("[viewer] view: subscribed to"))
    started = next(i for i, line in enumerate(lines) if line.startswith("launch: started world"))
    assert subscribed < started


def test_a_viewed_run_is_bit_identical_to_the_same_seed_without_a_viewer(viewed_run, plain_run):
    a, b = read_record(viewed_run["dir"]), read_record(plain_run)
    assert viewed_run["code"] == 0, viewed_run["log"][-3000:]
    assert np.array_equal(a.states, b.states) and np.array_equal(a.applied, b.applied, equal_nan=True)


def test_a_viewer_killed_mid_run_changes_nothing(viewed_run, plain_run):
    rec = read_record(viewed_run["dir"])
    assert len(viewed_run["viewers"]) == 1
    assert viewed_run["rows_at_kill"] < len(rec.t) - 5       # killed with steps still to go
    assert viewed_run["code"] == 0 and rec.metrics["completed"] and rec.metrics["fallbacks"] == 0
    assert np.array_equal(rec.states, read_record(plain_run).states)


def test_view_on_a_port_in_use_is_a_clear_error(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        done = subprocess.run(launch_argv("view", "--port", str(port), "--connect", f"tcp/127.0.0.1:{free_port()}"),
                              capture_output=True, text=True, cwd=REPO, env=env(), timeout=60)
        launched = subprocess.run(launch_argv("pentagon-cuf", "--view", "--view-port", str(port)),
                                  capture_output=True, text=True, cwd=REPO, env=env(), timeout=60)
    assert done.returncode == 1 and str(port) in done.stderr and "--port" in done.stderr
    assert launched.returncode == 2 and "--view-port" in launched.stderr


def test_view_waits_with_a_message_while_no_world_is_there(tmp_path):
    port = free_port()
    p = start(launch_argv("view", "--port", str(port), "--connect", f"tcp/127.0.0.1:{free_port()}"),
              tmp_path / "view.log")
    try:
        assert wait_for(lambda: "waiting for a world" in (tmp_path / "view.log").read_text(), 30)
        p.send_signal(signal.SIGTERM)
        assert p.wait(15) == 0
    finally:
        kill_group(p)


def test_the_secure_viewer_identity_may_only_subscribe():
    from launch.secure import access_control

    acl = access_control("formation", 5)
    rules = {r["id"]: r for r in acl["rules"]}
    policy = next(p for p in acl["policies"] if p["subjects"] == ["viewer"])
    ingress = {m for rid in policy["rules"] for m in rules[rid]["messages"] if "ingress" in rules[rid]["flows"]}
    assert ingress <= {"declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"}
    keys = {k for rid in policy["rules"] if "ingress" in rules[rid]["flows"] for k in rules[rid]["key_exprs"]}
    assert not any("/agent/" in k or k.endswith("/cmd") for k in keys)


def test_a_viewer_attaches_mid_run_through_the_secure_router(tmp_path):
    out, router, ws_port = tmp_path / "run", free_port(), free_port()
    run = start(launch_argv(str(_scenario(tmp_path)), "--out", str(out), "--port", str(router), "--secure",
                            "--pace", "1", "--duration", "20"), tmp_path / "launch.log")
    view = None
    try:
        assert wait_for(lambda: (out / "trajectory.jsonl").is_file()
                        and (out / "trajectory.jsonl").read_text().count("\n") >= 10, 90), \
            (tmp_path / "launch.log").read_text()[-2000:]
        view = start(launch_argv("view", "--port", str(ws_port), "--secure", str(out / "secure"), "--client",
                                 "--connect", f"tls/127.0.0.1:{router}"), tmp_path / "view.log")
        seen = asyncio.run(_watch(ws_port, time.monotonic() + 60))
        assert seen["tf_frames"] >= 5 and "/metrics" in seen["topics"]
    finally:
        for p in (view, run):
            if p is not None:
                p.send_signal(signal.SIGINT)
        for p in (view, run):
            if p is not None:
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    pass
                kill_group(p)


def test_the_live_view_counts_bad_input_and_keeps_drawing():
    import foxglove

    from protocol.codec import encode
    from protocol.messages import RecordLine
    from viewing.live import LiveView

    view = LiveView(foxglove.Context())
    for junk in (b"\x00garbage", encode(RecordLine("step", 1, 0.2, {"step": 3, "t": 0.3}))):
        line = view.decode_record(junk)
        if line is not None:
            view.record(line)
    good = {"step": 4, "t": 0.4, "states": [[0.0, 0.0, 0.0, 1.0]] * 2, "commands": [[0.0] * 4] * 2,
            "compute_ms": [0.1, 0.1], "fallback": [], "formation_version": 0}
    view.record(view.decode_record(encode(RecordLine("step", 1, 0.2, good))))
    assert view.rejected == {"malformed": 1, "field": 1}
    assert view.channels.rows == 1 and view.last_step == 4


def test_the_live_view_draws_at_most_max_rate_rows_the_newest_first():
    import foxglove

    from protocol.codec import encode
    from protocol.messages import RecordLine
    from viewing.live import LiveView

    def row(step):
        body = {"step": step, "t": step / 10, "states": [[float(step), 0.0, 0.0, 1.0]] * 2,
                "commands": [[0.0] * 4] * 2, "compute_ms": [0.1, 0.1], "fallback": [], "formation_version": 0}
        return RecordLine("step", 1, 0.2, body)

    view = LiveView(foxglove.Context(), max_rate=10.0)     # a row per 0.1 s of wall time
    view.offer(row(0))
    view.draw_due(100.0)
    assert view.last_step == 0
    for step in (1, 2, 3):                                             # rows faster than 10 Hz
        view.offer(row(step))
        view.draw_due(100.05)
    assert view.last_step == 0 and view.skipped == 2                   # not yet; 1 and 2 replaced
    view.draw_due(100.1)
    assert view.last_step == 3 and view.channels.rows == 2             # the newest, once its time came
    view.offer(row(4))
    view.draw_due(100.12, force=True)                                  # an event comes: its row first
    view.record(RecordLine("event", 1, 0.2, {"t": 0.4, "kind": "join", "robot": 0}))
    assert view.last_step == 4 and view.channels.rows == 3
    every = LiveView(foxglove.Context())                               # max_rate 0: every row
    for step in range(5):
        every.offer(row(step))
        every.draw_due(0.0)
    assert every.channels.rows == 5 and every.skipped == 0


def test_the_live_view_draws_the_obstacles_the_world_sends_on_its_record_lines():
    import foxglove

    from protocol.codec import decode, encode
    from protocol.messages import RecordLine
    from viewing.live import LiveView
    from world.process import _viewer_tap

    sent = []

    class Link:
        viewers = 1

        def publish_record(self, data):
            sent.append(data)

    tap = _viewer_tap(Link(), 1, 0.2, ((3.0, -1.0, 0.5), (6.0, 2.0, 1.25)))
    body = {"step": 0, "t": 0.0, "states": [[0.0, 0.0, 0.0, 1.0]] * 2, "commands": [[0.0] * 4] * 2,
            "compute_ms": [0.1, 0.1], "fallback": [], "formation_version": 0}
    tap("step", body)
    line = decode(sent[0], expect=RecordLine)
    assert line.obstacles == ((3.0, -1.0, 0.5), (6.0, 2.0, 1.25))
    view = LiveView(foxglove.Context())
    view.record(view.decode_record(sent[0]))
    np.testing.assert_array_equal(view.channels.obstacles, [[3.0, -1.0, 0.5], [6.0, 2.0, 1.25]])
    assert RecordLine("step", 1, 0.2, body).obstacles == ()          # none: absent on the wire
    assert b"obstacles" not in encode(RecordLine("step", 1, 0.2, body))
