"""The live view (issue 15, part 1): the graph on a Foxglove WebSocket server, decoded as the app decodes it."""

from __future__ import annotations

import asyncio
import json
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from helpers import ROOT, avc, env, leftovers

from avc_ros import bag
from avc_ros.net import live

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

STATE, COMMAND = "/avc/state", "/avc/force_command"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


DURATION = 1.0  # s of sample time of the live run


class Client(threading.Thread):
    """A Foxglove WebSocket client (websockets) in a thread: serverInfo, advertisements, subscriptions, frames.

    ``read=False``: after subscribing it stops reading (its socket's receive buffer is small), as a
    client that hangs does.
    """

    def __init__(self, port: int, topics, read: bool = True, timeout: float = 60.0, protocol: str = live.SUBPROTOCOL):
        super().__init__(daemon=True)
        self.port, self.topics, self.read, self.timeout = port, set(topics), read, timeout
        self.protocol = protocol
        self.subprotocol = None
        self.server_info = None
        self.channels: dict[int, dict] = {}  # channel id -> advertised channel
        self.frames: list[tuple[int, int, bytes]] = []  # (subscription id, log ns, payload)
        self.times: list[int] = []  # the server's time messages (ns)
        self.subscriptions: dict[int, str] = {}  # subscription id -> topic
        self.subscribed = threading.Event()
        self.stop = threading.Event()
        self.error = None

    def run(self):
        try:
            asyncio.run(self.main())
        except Exception as e:  # noqa: BLE001 -- reported by the test
            self.error = e

    async def connect(self):
        deadline = time.monotonic() + self.timeout
        while True:
            try:
                sock = socket.socket()
                if not self.read:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                sock.settimeout(1.0)
                sock.connect(("127.0.0.1", self.port))
                sock.setblocking(False)
                return await websockets.connect(
                    f"ws://127.0.0.1:{self.port}", sock=sock, subprotocols=[self.protocol], max_size=None
                )
            except OSError:
                sock.close()
                if time.monotonic() > deadline or self.stop.is_set():
                    raise
                await asyncio.sleep(0.05)

    async def main(self):
        ws = await self.connect()
        self.subprotocol = ws.subprotocol
        try:
            while not self.subscribed.is_set():
                msg = json.loads(await asyncio.wait_for(ws.recv(), self.timeout))
                if msg["op"] == "serverInfo":
                    self.server_info = msg
                elif msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["id"]] = ch
                    wanted = [c for c in self.channels.values() if c["topic"] in self.topics]
                    if len(wanted) == len(self.topics):
                        subs = [{"id": i + 1, "channelId": c["id"]} for i, c in enumerate(wanted)]
                        self.subscriptions = {i + 1: c["topic"] for i, c in enumerate(wanted)}
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        self.subscribed.set()
            if not self.read:
                ws.transport.pause_reading()
                while not self.stop.is_set():
                    await asyncio.sleep(0.05)
                return
            while not self.stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.1)
                except asyncio.TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[:1] == b"\x01":
                    self.frames.append(live.message_frame(frame))
                elif isinstance(frame, bytes) and frame[:1] == b"\x02":  # Time: the server's time (ns)
                    self.times.append(struct.unpack_from("<Q", frame, 1)[0])
                elif isinstance(frame, str):
                    msg = json.loads(frame)
                    for ch in msg.get("channels", []) if msg["op"] == "advertise" else []:
                        self.channels[ch["id"]] = ch
        except websockets.ConnectionClosed:
            pass
        finally:
            ws.transport.abort() if not self.read else await ws.close()


def _typestore_of(channel: dict):
    """A rosbags type store built from the advertised schema alone (what the app has)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
    ts = get_typestore(Stores.EMPTY)
    ts.register(get_types_from_msg(channel["schema"], channel["schemaName"]))
    return ts


def _live_diagnostics(rec: bag.Recording) -> dict:
    last = {}
    for m in rec.decode("/diagnostics"):
        for status in m.status:
            if status.name == "avc_ros: live_node":
                last = {kv.key: kv.value for kv in status.values}
    return last


@pytest.mark.graph
def test_a_foxglove_client_of_each_subprotocol_sees_the_lockstep_run_as_the_bag_holds_it(tmp_path):
    port = free_tcp_port()
    client = Client(port, [STATE, COMMAND])
    legacy = Client(port, [STATE, COMMAND], protocol="foxglove.websocket.v1")  # Lichtblick's subprotocol
    stalled = Client(port, [STATE, COMMAND], read=False)
    for c in (client, legacy, stalled):
        c.start()
    try:
        # the default per-client queue (live_node.backlog, 1024): a smaller one would cost the reading client
        # its frames too (this run's --set live_node.backlog=8 reached the node only once issue 30.12 was fixed)
        r = avc("run", "--duration", str(DURATION), "--out", str(tmp_path), "--live", "--live-port", str(port),
                timeout=240)  # fmt: skip
    finally:
        for c in (client, legacy, stalled):
            c.stop.set()
            c.join(10)
    assert r.returncode == 0, r.stderr + r.stdout
    assert (client.error, legacy.error, stalled.error) == (None, None, None)
    assert client.subprotocol == "foxglove.sdk.v1" and legacy.subprotocol == "foxglove.websocket.v1"
    rec = bag.read_recording(tmp_path / "bag")
    for c in (client, legacy):
        _check_frames_against_the_bag(c, rec)
    n_samples = int(round(DURATION / 0.000884)) + 1
    # the client that stopped reading did not stall the run: every sample is in the bag
    assert len({bag.source_time_ns(rec.types[STATE], d) for _, _, d in rec.messages[STATE]}) == n_samples
    diag = _live_diagnostics(rec)
    # (whether the stalled client's outbox overflows here depends on the kernel's socket buffers: 2,264 messages,
    # about 0.3 MB, can all fit; the drop count is tested where the overflow is certain, below)
    assert float(diag["cpu_per_message_us"]) > 0
    assert int(diag["clients"]) == 3
    assert not leftovers(str(tmp_path))


def _check_frames_against_the_bag(client: Client, rec: bag.Recording) -> None:
    """The client's state and command frames, decoded with the advertised schema alone, equal the bag's."""
    assert client.server_info is not None and client.server_info["name"] == "avc_ros"
    topics = {c["topic"] for c in client.channels.values()}
    assert {STATE, COMMAND, "/avc/harmonic_estimate", "/avc/disturbance_true", live.REFERENCE_TOPIC} <= topics
    by_topic = {t: {} for t in (STATE, COMMAND)}
    for sub, log_ns, payload in client.frames:
        by_topic[client.subscriptions[sub]][log_ns] = payload
    channel = {c["topic"]: c for c in client.channels.values()}
    n_samples = int(round(DURATION / 0.000884)) + 1
    for topic, field in ((STATE, "position"), (COMMAND, "wrench")):
        got = list(by_topic[topic].values())
        assert len(got) > n_samples // 2, f"{topic}: {len(got)} frames"  # best effort, unthrottled: most of them
        ts = _typestore_of(channel[topic])
        recorded = {bag.source_time_ns(rec.types[topic], d): d for _, _, d in rec.messages[topic]}
        for payload in got:
            msg = ts.deserialize_cdr(payload, channel[topic]["schemaName"])
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            want = bag.typestore().deserialize_cdr(recorded[stamp], rec.types[topic])
            if field == "position":
                np.testing.assert_array_equal(msg.position, want.position)
                np.testing.assert_array_equal(msg.velocity, want.velocity)
                np.testing.assert_array_equal(msg.effort, want.effort)
            else:
                assert msg.wrench.force.x == want.wrench.force.x


def _small_graph_bag(path, n: int = 400) -> bag.Recording:
    from avc_ros.core.state import CartState
    from avc_ros.nodes import messages

    w = bag.BagWriter(path)
    state = w.add_topic(STATE, "sensor_msgs/msg/JointState")
    for k in range(n):
        sec, nsec = messages.stamp_of_ns(k * 884_000)
        data = messages.encode_state(sec, nsec, CartState(1e-3 * k, 0.5, -1e-3 * k, 0.25), 0.1 * k)
        w.write(state, 1_000_000_000 + k * 2_500_000, data)  # 2.5 ms apart: 1 s in all
    w.close()
    return bag.read_recording(path)


def test_replay_live_serves_a_recording_on_its_recorded_times_with_a_rate_limit(tmp_path):
    rec = _small_graph_bag(tmp_path / "b")
    port = free_tcp_port()
    client = Client(port, [STATE], timeout=30)
    client.start()
    bridge = live.LiveBridge(port=port, rate_limits={STATE: 100.0})
    bridge.add_topic(STATE, rec.types[STATE], rec.definitions[STATE])  # advertised now, served below
    try:
        assert client.subscribed.wait(30), client.error
        time.sleep(0.2)  # the subscription reaches the server
        start = time.monotonic()
        assert live.serve_recording(bridge, rec) == 1
        elapsed = time.monotonic() - start
        time.sleep(0.3)
        counts = bridge.counts()
    finally:
        client.stop.set()
        client.join(10)
        bridge.close()
    assert elapsed > 0.99  # 1 s of recorded time at rate 1, never faster
    assert client.server_info["capabilities"] == [] and client.times == []  # receive times: no server time
    # 400 messages 2.5 ms apart, at most 100 Hz: every 4th, on the recorded receive times
    logs = [log for _, log, _ in client.frames]
    assert counts[f"forwarded {STATE}"] == len(logs) == 100
    assert counts[f"rate_limited {STATE}"] == 300
    recorded = {log: d for log, _, d in rec.messages[STATE]}
    assert all(recorded[log] == payload for _, log, payload in client.frames)
    assert np.all(np.diff(logs) >= 10_000_000)


def test_replay_live_on_the_sample_time_base_logs_and_sends_the_sample_time(tmp_path):
    """``--live-time sample``: each state's log time is its header stamp (the sample time), and the server sends
    that time (Foxglove's Time capability) at most every 10 ms of it; the default base advertises no time."""
    rec = _small_graph_bag(tmp_path / "b")
    port = free_tcp_port()
    client = Client(port, [STATE], timeout=30)
    client.start()
    bridge = live.LiveBridge(port=port, topics_first=live.recording_topics(rec), time_base="sample")
    try:
        assert client.subscribed.wait(30), client.error
        time.sleep(0.2)  # the subscription reaches the server
        assert live.serve_recording(bridge, rec) == 1
        time.sleep(0.3)
    finally:
        client.stop.set()
        client.join(10)
        bridge.close()
    assert "time" in client.server_info["capabilities"]
    stamps = [bag.source_time_ns(rec.types[STATE], d) for _, _, d in rec.messages[STATE]]
    assert stamps == [k * 884_000 for k in range(400)]
    assert [log for _, log, _ in client.frames] == stamps  # log time = sample time, every message
    times = client.times
    assert set(times) <= set(stamps) and times == sorted(times) and len(times) > 25
    gaps = np.diff([0, *times])
    assert gaps.min() >= live.TIME_PERIOD_NS and gaps.max() < live.TIME_PERIOD_NS + 884_000
    assert stamps[-1] - times[-1] < live.TIME_PERIOD_NS


@pytest.mark.slow
def test_the_live_node_refuses_a_bad_rate_limit_and_a_taken_port_in_one_line(tmp_path):
    bad = subprocess.run(
        [sys.executable, "-m", "avc_ros.nodes.live_node", "--ros-args", "-p", "rate_limits:=/avc/state=fast"],
        capture_output=True, text=True, env=env(), cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and "rate_limits item '/avc/state=fast'" in bad.stderr, bad.stderr
    assert "Traceback" not in bad.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        busy = subprocess.run(
            [sys.executable, "-m", "avc_ros.nodes.live_node", "--ros-args", "-p", f"port:={port}"],
            capture_output=True, text=True, env=env(), cwd=ROOT, timeout=60,
        )  # fmt: skip
    assert busy.returncode == 2 and f"cannot serve on 127.0.0.1:{port}" in busy.stderr, busy.stderr
    assert "Traceback" not in busy.stderr


def test_the_layout_file_has_the_panels_of_fig4():
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    paths = json.dumps(layout["configById"])
    for path in (
        "/avc/state.position[0]",  # x1
        "/avc/live/reference.L_star",
        "/avc/state.position[1]",  # x2
        "/avc/force_command.wrench.force.x",  # u
        "/avc/harmonic_estimate.data[1]",  # omega_e
        "/avc/live/reference.omega",
        "/avc/harmonic_estimate.data[2]",  # F0_e
        "/avc/live/reference.F0",
        "/avc/disturbance_true.wrench.force.x",  # f
        "/avc/disturbance_estimate.wrench.force.x",  # f_e
    ):
        assert path in paths, path
    plots = [k for k in layout["configById"] if k.startswith("Plot!")]
    assert len(plots) == 6


def test_the_server_speaks_both_subprotocols_and_refuses_a_client_that_offers_neither():
    """The SDK server alone answers a legacy-only client with HTTP 400; through the relay it gets the
    subprotocol it offered, and a client that offers both gets the SDK's own."""
    bridge = live.LiveBridge(port=0)
    url = f"ws://127.0.0.1:{bridge.bound_port}"

    async def handshake(*protocols: str, port=None):
        target = f"ws://127.0.0.1:{port}" if port else url
        async with websockets.connect(target, subprotocols=list(protocols), open_timeout=10) as ws:
            return ws.subprotocol, json.loads(await asyncio.wait_for(ws.recv(), 10))["op"]

    try:
        assert asyncio.run(handshake("foxglove.sdk.v1")) == ("foxglove.sdk.v1", "serverInfo")
        assert asyncio.run(handshake("foxglove.websocket.v1")) == ("foxglove.websocket.v1", "serverInfo")
        assert asyncio.run(handshake("foxglove.websocket.v1", "foxglove.sdk.v1")) == ("foxglove.sdk.v1", "serverInfo")
        with pytest.raises(websockets.InvalidStatus):  # the SDK's own refusal, passed on
            asyncio.run(handshake("another.v1"))
        with pytest.raises(websockets.InvalidStatus):  # what the relay is for: the SDK server refuses legacy
            asyncio.run(handshake("foxglove.websocket.v1", port=bridge.server.port))
    finally:
        bridge.close()


def test_the_relay_counts_the_message_data_frames_of_any_stream_split():
    """FrameCounter against websockets' own frame encoder: message data (binary, first byte 1), other binary
    frames (time, opcode 2), text frames and pings, of every length class, fed in random splits."""
    frames_module = pytest.importorskip("websockets.frames")  # (websockets: a dev dependency, not the package's)
    Frame, Opcode = frames_module.Frame, frames_module.Opcode

    from avc_ros.net.live_relay import FrameCounter

    rng = np.random.default_rng(29)
    frames, want = [], 0
    for k in range(600):
        size = int(rng.choice([1, 20, 125, 126, 300, 65535, 65536, 70000]))
        kind = k % 4
        if kind == 0:
            payload, op = b"\x01" + bytes(size), Opcode.BINARY
            want += 1
        elif kind == 1:
            payload, op = b"\x02" + bytes(size), Opcode.BINARY
        elif kind == 2:
            payload, op = b"{" + b"x" * size, Opcode.TEXT
        else:
            payload, op = b"\x01" * min(size, 125), Opcode.PING
        frames.append(Frame(op, payload).serialize(mask=False))
    stream = b"".join(frames)
    for _ in range(5):
        counter = FrameCounter()
        cuts = np.sort(rng.integers(0, len(stream), 400))
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(stream)], strict=True):
            counter.feed(stream[a:b])
        assert counter.messages == want == 150


def test_a_stalled_client_overflows_its_outbox_and_the_bridge_counts_it():
    """The drop count comes from the SDK's own report ("outbox ... full"): a client that stops reading, and more
    than its queue and the socket buffers hold, sent through the bridge's hot path."""
    bridge = live.LiveBridge(port=0, backlog=8)
    try:
        topic = bridge.add_topic(STATE, "sensor_msgs/msg/JointState")
        stalled = Client(bridge.bound_port, [STATE], read=False)
        stalled.start()
        assert stalled.subscribed.wait(30), stalled.error
        time.sleep(0.2)  # the subscription reaches the server
        payload = bytes(200)
        deadline = time.monotonic() + 20
        k = 0
        while bridge.counts()["client_queue_overflows"] == 0 and time.monotonic() < deadline:
            for _ in range(1000):
                bridge.forward(topic, payload, k)
                k += 1
            time.sleep(0.01)
        assert bridge.counts()["client_queue_overflows"] >= 1, (k, bridge.counts())
    finally:
        stalled.stop.set()
        stalled.join(10)
        bridge.close()


@pytest.mark.graph
def test_replay_live_waits_for_a_legacy_and_an_sdk_client_and_sends_each_every_message_of_the_bag(tmp_path):
    """The demo bag (17.2 s, 113,180 messages, bursts of about 1,000 messages within 1 ms of receive time)
    through ``avc replay --live --wait-for-client 2``: a client of each subprotocol gets every message, in the
    bag's order, byte for byte, and the replay's own report says so."""
    rec = bag.read_recording(ROOT / "bags" / "section6")
    topics = sorted(t for t in rec.types if rec.messages[t])
    port = free_tcp_port()
    clients = [Client(port, topics, timeout=120, protocol=p) for p in ("foxglove.websocket.v1", "foxglove.sdk.v1")]
    for c in clients:
        c.start()
    proc = subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "replay", "bags/section6", "--live", "--live-port", str(port),
         "--wait-for-client", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip
    try:
        out, err = proc.communicate(timeout=180)
        for c in clients:
            c.join(30)  # each ends when the server closes its connection
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for c in clients:
            c.stop.set()
            c.join(10)
    assert proc.returncode == 0, err + out
    for c in clients:
        assert c.error is None, c.error
        assert c.subprotocol == c.protocol
        got = {t: [] for t in topics}
        for sub, _log, payload in c.frames:
            got[c.subscriptions[sub]].append(payload)
        for t in topics:
            want = [d for _, _, d in rec.messages[t]]
            assert len(got[t]) == len(want), (c.protocol, t, len(got[t]), len(want))
            assert got[t] == want, (c.protocol, t)
    total = sum(len(rec.messages[t]) for t in topics)
    assert f"due {2 * total}, sent {2 * total}, not sent (lost) 0" in out, out
    assert "foxglove.websocket.v1 sent" in out and "foxglove.sdk.v1 sent" in out, out


class StartupClient(threading.Thread):
    """Connects as soon as the port answers, subscribes to each channel the moment it is advertised (as the
    app does), and records the server's status errors and the frames of each subscription. It leaves once it
    has a frame of each of ``expect`` channels, or after ``seconds``: a channel still without a frame then is
    dead, however slow the machine (a test beside others once needed more than 1 s)."""

    def __init__(self, port: int, seconds: float, protocol: str, expect: int):
        super().__init__(daemon=True)
        self.port, self.seconds, self.protocol, self.expect = port, seconds, protocol, expect
        self.subscribed: dict[int, str] = {}  # subscription id -> topic
        self.frames: dict[int, int] = {}
        self.errors: list[str] = []
        self.error = None

    def run(self):
        try:
            asyncio.run(self.main())
        except Exception as e:  # noqa: BLE001 -- reported by the test
            self.error = e

    async def main(self):
        deadline = time.monotonic() + 20
        while True:
            try:
                # (the close handshake is not this test's: foxglove-sdk's server does not answer a client's close
                # frame, and the client would wait its default close_timeout, 10 s, each time)
                ws = await websockets.connect(
                    f"ws://127.0.0.1:{self.port}", subprotocols=[self.protocol], close_timeout=0.2
                )
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.001)
        end = time.monotonic() + self.seconds
        async with ws:
            while (left := end - time.monotonic()) > 0:
                try:
                    frame = await asyncio.wait_for(ws.recv(), left)
                except asyncio.TimeoutError:
                    break
                if isinstance(frame, bytes):
                    if frame[:1] == b"\x01":
                        sub = live.message_frame(frame)[0]
                        self.frames[sub] = self.frames.get(sub, 0) + 1
                        if len(self.subscribed) >= self.expect and not self.dead():
                            break
                    continue
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        sid = len(self.subscribed) + 1
                        self.subscribed[sid] = ch["topic"]
                        subs.append({"id": sid, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif msg["op"] == "status" and msg.get("level", 0) >= 2:
                    self.errors.append(msg["message"])

    def dead(self) -> list[str]:
        """Topics subscribed that never delivered a frame."""
        return [t for sid, t in self.subscribed.items() if not self.frames.get(sid)]


def _start_up_once(rng, rec, topics_first: bool) -> StartupClient:
    """One client connecting at a random moment of a replay server's start-up (0-30 ms either side of it)."""
    port = free_tcp_port()
    protocol = ("foxglove.sdk.v1", "foxglove.websocket.v1")[int(rng.integers(2))]
    client = StartupClient(port, 5.0, protocol, expect=len(live.recording_topics(rec)))
    offset = float(rng.uniform(-0.03, 0.03))
    if offset < 0:
        client.start()
        time.sleep(-offset)
    bridge = live.LiveBridge(port=port, topics_first=live.recording_topics(rec) if topics_first else [])
    try:
        if offset >= 0:
            client.start()
            time.sleep(offset)
        topics = [bridge.add_topic(*t) for t in live.recording_topics(rec)]  # what serve_recording does
        stop = time.monotonic() + client.seconds + 0.2
        k = 0
        while time.monotonic() < stop and client.is_alive():
            for t in topics:
                bridge.forward(t, rec.messages[t.name][0][2], k)
            k += 1
            time.sleep(0.002)
        client.join(10)
    finally:
        bridge.close()
    return client


@pytest.mark.slow
def test_no_client_gets_a_dead_channel_whenever_it_connects_during_start_up():
    """50 clients, each at a random moment 30 ms either side of a replay server's start (seed 29 here; seeds
    1-3 were for development): every channel advertised takes its subscription and delivers frames. With the
    channels made after the server started (what the replay did), the same harness found dead channels."""
    rec = bag.read_recording(ROOT / "bags" / "section6")
    rng = np.random.default_rng(29)
    dead, errors = [], []
    for _ in range(50):
        c = _start_up_once(rng, rec, topics_first=True)
        assert c.error is None, c.error
        assert len(c.subscribed) == 6, c.subscribed
        dead += c.dead()
        errors += c.errors
    assert dead == [] and errors == [], (dead, errors)


async def _connect_retry(port: int, protocol: str, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[protocol], max_size=None)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)


async def _tune_omega_n(port: int, record: dict) -> None:
    """A legacy-subprotocol client, as the app's Parameters panel is: reads controller_node.omega_n and subscribes
    to its updates once the run is past 0.5 s of sample time, sets it to 20 past 1 s, then tries -5."""
    ws = await _connect_retry(port, "foxglove.websocket.v1")
    name = "controller_node.omega_n"
    async with ws:
        record["subprotocol"] = ws.subprotocol
        state_sub = None
        last_stamp = 0
        sent = {}

        async def send(op: str, **fields):
            await ws.send(json.dumps({"op": op, **fields}))

        while True:
            frame = await asyncio.wait_for(ws.recv(), 120)
            if isinstance(frame, bytes):
                if frame[:1] == b"\x01" and live.message_frame(frame)[0] == state_sub:
                    last_stamp = bag.source_time_ns("sensor_msgs/msg/JointState", live.message_frame(frame)[2])
                    if last_stamp > 500_000_000 and "get" not in sent:  # the graph is up
                        sent["get"] = last_stamp
                        await send("subscribeParameterUpdates", parameterNames=[name])
                        await send("getParameters", parameterNames=[name], id="get")
                    if last_stamp > 1_000_000_000 and "set" not in sent:
                        sent["set"] = time.time_ns()  # the recorder's log times are on this clock too
                        await send("setParameters", parameters=[{"name": name, "value": 20.0}], id="set")
                continue
            msg = json.loads(frame)
            op = msg["op"]
            if op == "serverInfo":
                record["capabilities"] = msg["capabilities"]
            elif op == "advertise":
                for ch in msg["channels"]:
                    if ch["topic"] == STATE and state_sub is None:
                        state_sub = 1
                        await send("subscribe", subscriptions=[{"id": 1, "channelId": ch["id"]}])
            elif op == "parameterValues":
                values = {p["name"]: p["value"] for p in msg["parameters"]}
                record.setdefault("values", []).append((msg.get("id"), values.get(name), last_stamp))
                if msg.get("id") == "set":
                    await send("setParameters", parameters=[{"name": name, "value": -5.0}], id="bad")
                elif msg.get("id") == "bad":
                    record["set_sent_after"] = sent["set"]
                    return
            elif op == "status" and msg.get("level", 0) >= 2:
                record.setdefault("errors", []).append(msg["message"])


@pytest.mark.graph
def test_a_client_sets_the_controller_s_omega_n_in_a_realtime_run_and_the_next_commands_use_it(tmp_path):
    """Parameters over the socket: a get, a set of controller_node.omega_n through the node's own service, a
    refusal with the node's own reason, the update pushed. The commands of the bag (the chapter's law with
    feed-forward off, so that u is the flatness law of the recorded state alone, eq. 23) are the law with
    omega_n = 10 up to one sample and the law with omega_n = 20 from the next, which comes after the set was
    sent."""
    from avc_ros.config import load_config
    from avc_ros.core import scenario
    from avc_ros.core.simulation import control_step
    from avc_ros.core.state import CartState

    port = free_tcp_port()
    record: dict = {}
    proc = subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "run", "--mode", "realtime", "--duration", "4", "--out", str(tmp_path),
         "--live", "--live-port", str(port), "--set", "controller_node.feedforward=false",
         "--set", "controller_node.scheme=chapter", "--set", "identifier_node.method=algebraic"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip
    try:
        asyncio.run(asyncio.wait_for(_tune_omega_n(port, record), 150))
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    # (a run whose commands came late now and then on this loaded machine exits 3, the watchdog having zeroed
    # some samples: what the plant applied is not what this test checks, the commands the controller sent are)
    assert proc.returncode in (0, 3) and (tmp_path / "bag").exists(), err
    assert record["subprotocol"] == "foxglove.websocket.v1" and "parameters" in record["capabilities"]
    by_id = {i: v for i, v, _ in record["values"] if i}
    assert by_id == {"get": 10.0, "set": 20.0, "bad": 20.0}, record["values"]
    assert any(i is None and v == 20.0 for i, v, _ in record["values"]), record["values"]  # the update pushed
    # the node's own reason (avc_ros.nodes.parameters: the node, the parameter, the value, the rule)
    assert any("controller_node.omega_n" in e and "-5.0" in e and "node controller_node" in e
               for e in record["errors"]), record.get("errors")  # fmt: skip
    p = load_config(tmp_path / "params.yaml" if (tmp_path / "params.yaml").exists() else ROOT / "config" / "avc.yaml",
                    ["controller_node.feedforward=false", "controller_node.scheme=chapter"]
                    ).section("controller_node")  # fmt: skip
    trajectory = scenario.build_trajectory(p)
    laws = {}
    for wn in (10.0, 20.0):
        laws[wn] = scenario.build_controller({**p, "omega_n": wn})
    rec = bag.read_recording(tmp_path / "bag")
    states = {}
    for msg in rec.decode(STATE):
        if msg.header.frame_id == "":
            states[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = msg
    used = []
    for log_ns, _pub, data in rec.messages[COMMAND]:
        msg = bag.typestore().deserialize_cdr(data, rec.types[COMMAND])
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        s = states[ns]
        meas = CartState(s.position[0], s.velocity[0], s.position[1], s.velocity[1])
        u = msg.wrench.force.x
        match = [wn for wn, c in laws.items() if u == pytest.approx(
            control_step(c, trajectory.evaluate(ns * 1e-9), (0.0, 0.0, 0.0), meas), abs=1e-9)]  # fmt: skip
        assert match, (ns, u)  # each command is one of the two laws
        if len(match) == 1:  # (at rest on the reference both give the same force: no information)
            used.append((ns, match[0], log_ns))
    used.sort()
    switch = [i for i in range(1, len(used)) if used[i][1] != used[i - 1][1]]
    assert len(switch) == 1 and used[0][1] == 10.0 and used[-1][1] == 20.0, switch
    # the first command of the new law was received after the set was sent (wall clock: the controller may
    # lag the plant's sample time on a loaded machine, so sample stamps do not order it against the client)
    assert used[switch[0]][2] > record["set_sent_after"]
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_avc_run_live_takes_the_live_node_s_settings(tmp_path):
    """`avc run --live --set live_node.rate_limits=...` (as the README shows for a weak machine): the live node
    got the run's parameter file without its section, so the limit was silently ignored (0 rate-limited)."""
    r = avc("run", "--duration", "1.0", "--out", str(tmp_path), "--live", "--live-port", str(free_tcp_port()),
            "--set", "live_node.rate_limits=/avc/state=50", timeout=240)  # fmt: skip
    assert r.returncode == 0, r.stderr + r.stdout
    diag = _live_diagnostics(bag.read_recording(tmp_path / "bag"))
    limited = int(diag[f"rate_limited {STATE}"])
    passed = int(diag[f"forwarded {STATE}"]) + int(diag[f"unsubscribed {STATE}"])  # (no client: unsubscribed)
    # about 1,100 of the 1,132 states received (best effort) in 1-2 s of wall time, at most 50 per s let through
    assert limited > 5 * passed, diag
    assert int(diag[f"rate_limited {COMMAND}"]) == 0, diag
    assert not leftovers(str(tmp_path))


async def _restart_identifier(port: int, record: dict) -> None:
    """An SDK-subprotocol client calls /identifier_node/restart (std_srvs/srv/Trigger, CDR) once offered, and
    subscribes to the connection graph."""
    from rclpy.serialization import deserialize_message, serialize_message
    from std_srvs.srv import Trigger

    ws = await _connect_retry(port, "foxglove.sdk.v1")
    async with ws:
        while True:
            frame = await asyncio.wait_for(ws.recv(), 120)
            if isinstance(frame, bytes):
                if frame[:1] == b"\x03":  # Service Call Response: service id, call id, encoding, payload
                    service, call, n = struct.unpack_from("<III", frame, 1)
                    record["encoding"] = frame[13 : 13 + n].decode()
                    record["response"] = deserialize_message(frame[13 + n :], Trigger.Response)
                    record["ids"] = (service, call)
                if "response" in record and "/avc/state" in record.get("published", {}):
                    return
                continue
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                record["capabilities"] = msg["capabilities"]
                record["encodings"] = msg.get("supportedEncodings")
                await ws.send(json.dumps({"op": "subscribeConnectionGraph"}))
            elif msg["op"] == "connectionGraphUpdate":
                for kind, ids in (("published", "publisherIds"), ("subscribed", "subscriberIds"),
                                  ("advertised", "providerIds")):  # fmt: skip
                    key = {"published": "publishedTopics", "subscribed": "subscribedTopics"}.get(
                        kind, "advertisedServices"
                    )
                    for item in msg.get(key, []):
                        record.setdefault(kind, {})[item["name"]] = set(item[ids])
                if "response" in record and "/avc/state" in record.get("published", {}):
                    return
            elif msg["op"] == "advertiseServices":
                for s in msg["services"]:
                    record.setdefault("services", {})[s["name"]] = s
                if "/identifier_node/restart" in record["services"] and "called" not in record:
                    record["called"] = time.time_ns()
                    sid = record["services"]["/identifier_node/restart"]["id"]
                    payload = serialize_message(Trigger.Request())
                    await ws.send(struct.pack("<BIII", 2, sid, 7, 3) + b"cdr" + payload)


@pytest.mark.graph
def test_a_client_restarts_the_identifier_and_sees_the_connection_graph_through_the_live_view(tmp_path):
    """Services over the socket: the graph's Trigger services are offered (the identifier's restart, the plant's
    reset_fault); a call goes to the ROS service and its response comes back; the identifier counts it. The
    connection graph names the nodes on each topic and service. The run lasts 30 s of sample time (about 13 s of
    wall time in lockstep): the exchange must fit in it, and with 6 s (about 3 s of wall time since the faster
    start-up of 5ddff0d) the run ended first in 1 of 4 fresh-clone suite runs."""
    port = free_tcp_port()
    record: dict = {}
    proc = subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "run", "--duration", "30", "--out", str(tmp_path), "--live",
         "--live-port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip
    try:
        asyncio.run(asyncio.wait_for(_restart_identifier(port, record), 150))
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "services" in record["capabilities"] and record["encodings"] == ["cdr"]
    assert {"/identifier_node/restart", "/plant_node/reset_fault"} <= set(record["services"])
    assert record["services"]["/identifier_node/restart"]["type"] == "std_srvs/srv/Trigger"
    assert record["encoding"] == "cdr" and record["ids"][1] == 7
    assert record["response"].success, record["response"].message
    # the connection graph: who publishes and subscribes what, who offers which service
    assert "connectionGraph" in record["capabilities"]
    assert record["published"]["/avc/state"] == {"/plant_node"}
    # (the controller and the identifier, hosted with the plant in lockstep, take it intra-process: not on DDS)
    assert {"/recorder_node", "/live_node"} <= record["subscribed"]["/avc/state"], record["subscribed"]
    assert record["published"]["/avc/force_command"] == {"/controller_node"}, record["published"]
    assert record["advertised"]["/identifier_node/restart"] == {"/identifier_node"}
    rec = bag.read_recording(tmp_path / "bag")
    identifier = {}
    for m in rec.decode("/diagnostics"):
        for status in m.status:
            if status.name == "avc_ros: identifier_node":
                identifier = {kv.key: kv.value for kv in status.values}
    assert identifier["restart_requests"] == "1", identifier
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_a_lockstep_run_live_on_the_sample_time_base(tmp_path):
    """`avc run --live --set live_node.time_base=sample`: the client's states carry their sample time as log
    time and the server's time follows the sample time (not the wall clock)."""
    port = free_tcp_port()
    client = Client(port, [STATE, COMMAND])
    client.start()
    try:
        r = avc("run", "--duration", str(DURATION), "--out", str(tmp_path), "--live", "--live-port", str(port),
                "--set", "live_node.time_base=sample", timeout=240)  # fmt: skip
    finally:
        client.stop.set()
        client.join(10)
    assert r.returncode == 0, r.stderr + r.stdout
    assert client.error is None and "time" in client.server_info["capabilities"]
    assert len(client.frames) > 1000
    for sub, log_ns, payload in client.frames:
        msgtype = (
            "sensor_msgs/msg/JointState" if client.subscriptions[sub] == STATE else "geometry_msgs/msg/WrenchStamped"
        )
        assert log_ns == bag.source_time_ns(msgtype, payload)
    assert client.times and max(client.times) <= DURATION * 1e9 + 1e6  # sample time, not 1.8e18 ns
    assert not leftovers(str(tmp_path))


def _big_bag(path):
    """20 MB in 2,000 strings 10 kB long, 5 ms apart on /big: more than a socket and a client queue hold."""
    w = bag.BagWriter(path)
    big = w.add_topic("/big", "std_msgs/msg/String")
    text = b"x" * 10_000
    for k in range(2000):
        w.write(
            big, 1_000_000_000 + k * 5_000_000, b"\x00\x01\x00\x00" + struct.pack("<I", len(text) + 1) + text + b"\x00"
        )
    w.close()
    return path


@pytest.mark.slow
def test_a_replay_with_a_client_that_stops_reading_ends_and_counts_what_it_missed(tmp_path):
    """The replay's pacing waits for the clients, but not for one that stopped reading: after 1 s without
    progress it goes on at the recorded times and the end does not wait either; what was not sent is counted."""
    rec = bag.read_recording(_big_bag(tmp_path / "b"))
    port = free_tcp_port()
    reader, stalled = Client(port, ["/big"], timeout=30), Client(port, ["/big"], read=False, timeout=30)
    reader.start()
    stalled.start()
    bridge = live.LiveBridge(port=port, backlog=16, topics_first=live.recording_topics(rec))
    try:
        start = time.monotonic()
        assert live.serve_recording(bridge, rec, rate=4.0, wait_for=2) == 1  # 2.5 s at rate 4
        elapsed = time.monotonic() - start
        time.sleep(0.3)
        due, sent = bridge.due(), bridge.sent()
    finally:
        for c in (reader, stalled):
            c.stop.set()
            c.join(10)
        bridge.close()
    assert elapsed < 2.5 + 0.5 + 2 * 1.0 + 2.0, elapsed  # the pass, the wait for clients, two stalls at most
    assert due == 2 * 2000 and sent < due, (due, sent)  # what the stalled client's socket took, no more
    assert len(reader.frames) > 0 and stalled.frames == []


@pytest.mark.slow
def test_avc_replay_that_waits_for_its_clients_exits_3_when_one_of_them_missed_messages(tmp_path):
    """``avc replay --live --wait-for-client 2`` with one client that stops reading: the report counts what was
    not sent, and because the command was asked to wait for its clients, it says so in a line of its own and
    exits 3 (it exited 0 with the loss only in its report)."""
    _big_bag(tmp_path / "b")
    port = free_tcp_port()
    reader, stalled = Client(port, ["/big"], timeout=60), Client(port, ["/big"], read=False, timeout=60)
    reader.start()
    stalled.start()
    try:
        r = avc("replay", str(tmp_path / "b"), "--live", "--live-port", str(port), "--wait-for-client", "2",
                "--rate", "4", timeout=120)  # fmt: skip
    finally:
        for c in (reader, stalled):
            c.stop.set()
            c.join(10)
    lost = int(re.search(r"not sent \(lost\) (\d+)", r.stdout).group(1))
    sent = [int(n) for n in re.findall(r"foxglove\.sdk\.v1 sent (\d+)", r.stdout)]
    # the report counts what was flushed to each client's socket when it was written; the reader may still get
    # what was in flight then, and on a loaded machine the SDK drops a few messages for it too (two such runs in
    # parallel, 12 runs: the reader got 1999-2000 where the report said 1993-2000). The report never claims more
    # than a client got, and the stalled client lost most of the bag
    reader_sent, stalled_sent = max(sent), min(sent)
    assert len(sent) == 2 and sum(sent) == 4000 - lost, r.stdout
    assert reader_sent <= len(reader.frames) <= 2000, (r.stdout, len(reader.frames))
    assert stalled_sent < 1000 < reader_sent and lost > 1000, r.stdout
    line = f"avc replay: {lost} message(s) due to the clients were not sent (a client stopped reading)"
    assert r.returncode == 3 and r.stderr.splitlines().count(line) == 1, r.stderr  # (among the server's log)


JS = ROOT / "test" / "js"


def _foxglove_js_client() -> list[str]:
    """The command of test/js/client.mjs (Foxglove's @foxglove/ws-protocol with ws); its packages are installed
    from test/js/package-lock.json (.ci/run does it; here too if they are missing)."""
    node = shutil.which("node")
    assert node, "these tests need Node (v18 or later) for Foxglove's own client library"
    if not (JS / "node_modules" / "@foxglove" / "ws-protocol").exists():
        subprocess.run(["npm", "ci", "--no-audit", "--no-fund"], cwd=JS, check=True, capture_output=True, timeout=300)
    return [node, str(JS / "client.mjs")]


@pytest.mark.graph
def test_foxglove_s_own_client_library_of_each_subprotocol_gets_every_message_of_a_replay(tmp_path):
    """Foxglove's TypeScript client (@foxglove/ws-protocol over ws), once with the established subprotocol (the
    library's own, as Lichtblick and the ws-protocol tools offer it) and once with foxglove.sdk.v1, against
    ``avc replay bags/section6 --live --wait-for-client 2``: each gets every message of every topic, in the
    bag's order, byte for byte (SHA-256 of the payloads in order)."""
    import hashlib

    rec = bag.read_recording(ROOT / "bags" / "section6")
    port = free_tcp_port()
    cmd = _foxglove_js_client()
    url = f"ws://127.0.0.1:{port}"
    clients = [subprocess.Popen([*cmd, url, p], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for p in ("foxglove.websocket.v1", "foxglove.sdk.v1")]  # fmt: skip
    replay = subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "replay", "bags/section6", "--live", "--live-port", str(port),
         "--wait-for-client", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 180
        while replay.poll() is None and time.monotonic() < deadline:
            failed = [c for c in clients if c.poll() not in (None, 0)]
            assert not failed, failed[0].communicate()[1]  # a client that gave up: the replay would wait on
            time.sleep(0.2)
        out, err = replay.communicate(timeout=10)
        results = [c.communicate(timeout=60) for c in clients]
    finally:
        for p in (replay, *clients):
            if p.poll() is None:
                p.kill()
                p.communicate()
    assert replay.returncode == 0, err + out
    want_counts = {t: len(m) for t, m in rec.messages.items() if m}
    want_digests = {t: hashlib.sha256(b"".join(d for _, _, d in m)).hexdigest() for t, m in rec.messages.items() if m}
    for (stdout, stderr), protocol, proc in zip(results, ("foxglove.websocket.v1", "foxglove.sdk.v1"), clients,
                                                strict=True):  # fmt: skip
        assert proc.returncode == 0, stderr
        got = json.loads(stdout.strip().splitlines()[-1])
        assert got["subprotocol"] == protocol
        assert {t: got["counts"].get(t, 0) for t in want_counts} == want_counts, protocol
        assert {t: got["digests"].get(t) for t in want_digests} == want_digests, protocol
