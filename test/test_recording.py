"""Recordings: read back by readers the project did not write, nothing lost, replayed into the graph, recovered."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import DURATION
from helpers import (
    ROOT,
    DiagnosticsListener,
    avc,
    exit_status,
    leftovers,
    log_tail,
    processes,
    start_node,
    stopped_status,
)

from avc_ros import bag
from avc_ros import interfaces as ifc
from avc_ros.analysis import analyze as analysis
from avc_ros.analysis import replay
from avc_ros.config import load_config
from avc_ros.offline.scenarios import run_sim


def _bag(lockstep_run) -> Path:
    out, r = lockstep_run
    assert r.returncode == 0, r.stderr + r.stdout
    return out / "bag"


# -- independent readers ------------------------------------------------------------------------
@pytest.mark.graph
def test_rosbags_anyreader_reads_every_message_with_the_published_values(lockstep_run):
    from rosbags.highlevel import AnyReader

    path = _bag(lockstep_run)
    _, offline, _ = run_sim(load_config(ROOT / "config" / "avc.yaml"), DURATION)
    o = offline.series
    ours = bag.read_recording(path)
    with AnyReader([path], default_typestore=bag.typestore()) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == ours.types
        decoded: dict[str, list] = {t: [] for t in ours.types}
        for conn, _t, raw in reader.messages():
            decoded[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    assert {t: len(m) for t, m in decoded.items()} == {t: len(m) for t, m in ours.messages.items()}
    # the values are those the graph computed, which equal the offline core's (lockstep); a state the
    # lockstep plant re-sent while it waited for a command, and the answers to it, count once
    ns = np.round(o["t"] * 1e9).astype(np.int64)
    states = _first_of_each(decoded["/avc/state"], _ns)
    assert list(states) == ns.tolist()
    np.testing.assert_allclose([m.position[0] for m in states.values()], o["x1"], rtol=0, atol=1e-9)
    np.testing.assert_allclose([m.velocity[1] for m in states.values()], o["v2"], rtol=0, atol=1e-9)
    assert all(list(m.name) == ["primary_cart", "absorber_cart"] for m in states.values())
    commands = _first_of_each(decoded["/avc/force_command"], _ns)
    estimates = _first_of_each(decoded["/avc/harmonic_estimate"], lambda m: round(m.data[0] * 1e9))
    np.testing.assert_allclose([commands[k].wrench.force.x for k in ns], o["u"], rtol=0, atol=1e-9)
    np.testing.assert_allclose([estimates[k].data[1] for k in ns], o["omega_e"], rtol=0, atol=1e-9)


def _ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _first_of_each(msgs, key) -> dict:
    """key -> the first message with that key, in order of first appearance."""
    out: dict = {}
    for m in msgs:
        out.setdefault(key(m), m)
    return out


@pytest.mark.graph
def test_mcap_reader_with_the_ros2_decoder_agrees_with_rosbags(lockstep_run):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = _bag(lockstep_run)
    ours = bag.read_recording(path)
    expected = {t: ours.decode(t) for t in ours.types}
    got: dict[str, list] = {t: [] for t in ours.types}
    with open(bag.find_mcap(path), "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            got[channel.topic].append(((message.log_time, message.publish_time), msg))
    assert header.profile == "ros2"
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert all("offered_qos_profiles" in c.metadata for c in summary.channels.values())
    assert summary.statistics.message_count == sum(len(v) for v in got.values())
    for topic, rows in got.items():
        assert len(rows) == len(expected[topic]), topic
    for ((log, pub), a), b in zip(got["/avc/state"], expected["/avc/state"], strict=True):
        assert list(a.position) == list(b.position) and list(a.effort) == list(b.effort)
        # publish time = the send time (wall clock, before the receive time), not the stamp (sim time)
        assert pub <= log and pub != _ns(b)
    for (_, a), b in zip(got["/avc/harmonic_estimate"], expected["/avc/harmonic_estimate"], strict=True):
        assert list(a.data) == list(b.data)
        assert a.layout.dim[0].label == b.layout.dim[0].label
    for (_, a), b in zip(got["/diagnostics"], expected["/diagnostics"], strict=True):
        assert [(kv.key, kv.value) for kv in a.status[0].values] == [(kv.key, kv.value) for kv in b.status[0].values]


@pytest.mark.graph
def test_the_recorded_times_and_type_hashes_are_as_rosbag2_writes_them(lockstep_run):
    """Each channel and metadata.yaml carry the type's RIHS01 hash (the one rclpy reports: test_bag_metadata);
    each message's publish time is its send time: strictly increasing in the order one publisher sent (the
    file's order), not after its receive time (the log time), and not its stamp (sim time, near 1970)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    path = _bag(lockstep_run)
    rows: dict[str, list] = {}
    with open(bag.find_mcap(path), "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.metadata["topic_type_hash"] == bag.type_hash(schema.name), channel.topic
            rows.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, schema.name, message.data)
            )
    with Reader(path) as r:
        assert {c.topic: c.digest for c in r.connections} == {t: bag.type_hash(v[0][2]) for t, v in rows.items()}
    assert all(h.startswith("RIHS01_") for h in bag.read_recording(path).type_hashes.values())
    for topic, got in rows.items():
        assert all(pub <= log for log, pub, _, _ in got), topic
        if topic != "/diagnostics":  # one publisher each; /diagnostics has one per node
            sent = [pub for _, pub, _, _ in got]
            assert sent == sorted(set(sent)), topic
        stamps = [bag.source_time_ns(msgtype, data) for _, _, msgtype, data in got]
        if topic in ("/avc/state", "/avc/force_command"):
            assert max(stamps) < 10**10 and min(pub for _, pub, _, _ in got) > 10**18  # 1970 against today
        assert not any(pub == st for (_, pub, _, _), st in zip(got, stamps, strict=True)), topic


@pytest.mark.graph
def test_the_bag_holds_exactly_what_the_nodes_published(lockstep_run):
    """Each node's final diagnostics count what it sent per topic; the recording has every one of them."""
    rec = bag.read_recording(_bag(lockstep_run))
    last: dict[str, dict] = {}
    for m in rec.decode("/diagnostics"):
        for s in m.status:
            last[s.name] = {kv.key: kv.value for kv in s.values}
    nodes = {"avc_ros: plant_node", "avc_ros: identifier_node", "avc_ros: controller_node"}
    assert set(last) == nodes | {"avc_ros: loop_container"}  # the composed layout's process reports too
    sent: dict[str, int] = {}
    for values in last.values():
        for key, value in values.items():
            if key.startswith("sent "):
                sent[key[5:]] = sent.get(key[5:], 0) + int(value)
    recorded = {t: len(m) for t, m in rec.messages.items()}
    assert recorded["/avc/state"] >= round(DURATION / 0.000884) + 1
    sent.pop("/clock")  # not one of the recorded topics
    # rclpy's parameter events (the nodes' declarations at start, every set) are counted by no node. This run sets
    # no parameter, so all of them are the start-up declarations, volatile, published as each node declares: the
    # recorder holds those of the nodes that declared after it matched them (a 2 s run here: the controller's and
    # the identifier's, not the plant's), and none when discovery is slower than the declarations (a fresh clone
    # of d9f78aa). Whether there are any is a race; their type is not.
    if "/parameter_events" in recorded:
        assert rec.types["/parameter_events"] == "rcl_interfaces/msg/ParameterEvent"
        recorded.pop("/parameter_events")
    assert sent == recorded


# -- replay ---------------------------------------------------------------------------------------
@pytest.mark.graph
def test_replayed_plant_stream_gives_a_fresh_identifier_the_recorded_estimates(lockstep_run, tmp_path):
    source = _bag(lockstep_run)
    params = source.parent / "params.yaml"
    out = tmp_path / "estimates"
    # not niced: the replay does not wait for it (its lockstep subscription is KEEP_ALL, so a stall loses nothing,
    # but a niced identifier behind a loaded machine's other work takes longer to catch up)
    unniced = tmp_path / "unniced.yaml"
    unniced.write_text("identifier_node:\n  ros__parameters:\n    niceness: 0\n")
    with processes() as procs:
        ident = start_node(
            procs, "identifier_node", params, "--params-file", str(unniced), log=tmp_path / "identifier.log"
        )
        rec = start_node(
            procs,
            "recorder_node",
            params,
            "-p",
            f"output:={out}",
            "-p",
            "topics:=/avc/harmonic_estimate,/avc/disturbance_estimate",
            log=tmp_path / "recorder.log",
        )
        # at half the recording's pace: the lockstep run that made it was paced by this identifier's answers, and
        # a replay does not wait for a reader that falls behind (on a loaded machine it fell more than its
        # queue of 100 behind and lost states)
        # --lossless: the replay waits for the identifier's acknowledgements every 500 states, so that a stall of
        # the identifier's process longer than the replay's 2000-deep queue (3.5 s at this pace: seen in a stress run
        # at load 11, where the identifier then never answered every state) slows the replay instead of losing states
        r = avc(
            "replay", str(source), "--topics", "/avc/state", "--wait-for-subscribers", "1", "--rate", "0.5",
            "--lossless", timeout=180,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        states = [d for _, _, d in bag.read_recording(source).messages["/avc/state"]]
        assert f"sent /avc/state {len(states)}" in r.stderr
        # the states the identifier answers: not those the plant published while inactive (marked, left out by
        # design). A recorder up before the plant's activation records one of them at the plant's 10 Hz
        # inactive rate now and then: a fresh-clone run failed here waiting for 1133 answers to 1132 active states
        n_states = sum(_frame_id(d) != ifc.INACTIVE_STATE_FRAME for d in states)
        # the identifier has answered every state (its diagnostics count what it sent) before anything stops: a
        # fixed pause let the processes stop while a loaded identifier was still working through its queue. (A
        # listener with no state publisher: the identifier adapts its subscription to a new state publisher's QoS,
        # and the states still queued on the old one would be lost.)
        probe = DiagnosticsListener()
        try:

            def answered():
                status = probe.diagnostics.get("avc_ros: identifier_node")
                return status is not None and int(status[2].get("sent /avc/harmonic_estimate", 0)) >= n_states

            probe.spin(60.0, until=answered)
            status = probe.diagnostics.get("avc_ros: identifier_node")
            keys = ("sent /avc/harmonic_estimate", "samples", "gaps", "restarts", "rejected_states", "inactive_states")
            assert answered(), f"{n_states} states replayed; identifier: " + (
                f"{status[1]!r}, " + ", ".join(f"{k} {status[2].get(k)}" for k in keys) if status else "no status"
            )
        finally:
            probe.close()
    assert stopped_status(rec) == 0 and stopped_status(ident) == 0
    original, again = bag.read_recording(source), bag.read_recording(out)
    # per sample, byte for byte (how often a lockstep retry was answered from cache depends on the run's timing)
    for topic, key in (("/avc/harmonic_estimate", _estimate_time), ("/avc/disturbance_estimate", _stamp_of_cdr)):
        expected = _first_of_each([d for _, _, d in original.messages[topic]], key)
        got = _first_of_each([d for _, _, d in again.messages[topic]], key)
        assert len(got) == len(expected) == round(DURATION / 0.000884) + 1, topic
        assert got == expected, topic
    assert not leftovers(str(tmp_path))


def _frame_id(data: bytes) -> str:
    return bag.typestore().deserialize_cdr(data, "sensor_msgs/msg/JointState").header.frame_id


def _estimate_time(data: bytes) -> float:
    return bag.typestore().deserialize_cdr(data, "std_msgs/msg/Float64MultiArray").data[0]


def _stamp_of_cdr(data: bytes) -> int:
    return bag.source_time_ns("geometry_msgs/msg/WrenchStamped", data)


def _rosbags_copy(source: Path, dest: Path, topics) -> None:
    """The recording rewritten by rosbags' own rosbag2 writer (MCAP storage), standing in for ros2 bag record."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    rec = bag.read_recording(source)
    with Writer(dest, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {t: writer.add_connection(t, rec.types[t], typestore=bag.typestore()) for t in topics}
        rows = sorted((log, t, data) for t in topics for log, _, data in rec.messages[t])
        for log, t, data in rows:
            writer.write(conns[t], log, data)


#: a subscriber process for the lossless test: a lockstep (KEEP_ALL) subscription to /avc/state; once it has taken
#: a first state, it prints how many it took after 60 empty waits of 0.05 s in a row (3 s of its own running: the
#: time it spends stopped does not count), then exits
_COUNTER = """
import rclpy
from sensor_msgs.msg import JointState
from avc_ros.nodes.qos import subscription_qos
rclpy.init()
node = rclpy.create_node("state_counter")
got = []
node.create_subscription(JointState, "/avc/state", got.append, subscription_qos("lockstep"))
print("subscribed", flush=True)
empty = 0
while not got or empty < 60:
    before = len(got)
    rclpy.spin_once(node, timeout_sec=0.05)
    empty = 0 if len(got) > before else empty + 1
print("took", len(got), flush=True)
"""


@pytest.mark.graph
def test_a_lossless_replay_waits_for_a_reader_that_stalls(tmp_path):
    """A reader's process stopped (SIGSTOP) for 4 s in the middle of a replay of 6000 states (5.3 s): with
    ``--lossless`` the replay waits for the acknowledgements every 500 messages, slows down and the reader takes
    every state. (Without it the replay does not wait, as ros2 bag play does not, and the reader lost states
    in 5 of 6 runs of this scenario on a loaded machine: whether a publisher's 2000-deep queue overflows depends
    on how much the replay sent while the reader was stopped, so that case is not asserted.)"""
    import signal
    import subprocess
    import sys

    from helpers import env
    from test_bag_faults import _small_bag

    source = tmp_path / "states"
    _small_bag(source, n=6000)
    with processes() as procs:
        counter = subprocess.Popen(
            [sys.executable, "-c", _COUNTER], stdout=subprocess.PIPE, text=True, env=env(), cwd=ROOT
        )
        procs.append(counter)
        assert counter.stdout.readline().strip() == "subscribed"
        cmd = [sys.executable, "-m", "avc_ros", "replay", str(source), "--wait-for-subscribers", "1"]
        replay_log = tmp_path / "replay.log"
        with open(replay_log, "w") as log:
            player = subprocess.Popen([*cmd, "--lossless"], stdout=log, stderr=subprocess.STDOUT, env=env(), cwd=ROOT)
        procs.append(player)
        deadline = time.monotonic() + 60
        while "replaying" not in replay_log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # the replay has started publishing (it waits 0.2 s for the reader to settle)
        counter.send_signal(signal.SIGSTOP)
        time.sleep(4.0)
        counter.send_signal(signal.SIGCONT)
        assert exit_status(player, 120, log=replay_log) == 0, log_tail(replay_log)
        out, _ = counter.communicate(timeout=60)
    assert int(out.split()[-1]) == 6000, log_tail(replay_log)
    assert "lossless: waited" in replay_log.read_text()


@pytest.mark.graph
def test_a_bag_written_by_rosbags_is_analysed_and_its_bare_mcap_replayed(lockstep_run, tmp_path):
    source = _bag(lockstep_run)
    topics = ["/avc/state", "/avc/force_command", "/avc/disturbance_true", "/avc/harmonic_estimate"]
    other = tmp_path / "other"
    _rosbags_copy(source, other, topics)
    # analysed: no stored parameters, so the parameter file of the run is given; the metrics are the run's
    r = avc("analyze", str(other), "--out", str(tmp_path / "a"), "--params-file", str(source.parent / "params.yaml"))
    assert r.returncode == 0, r.stderr
    theirs = json.loads((tmp_path / "a" / "metrics.json").read_text())
    ours = json.loads((source.parent / "metrics.json").read_text())
    for key in ("omega_rel_err", "amplitude_rel_err", "u_max_abs", "duration"):
        assert theirs[key] == ours[key], key
    # replayed from the bare .mcap file (no metadata.yaml) into a recorder: the same bytes arrive
    (mcap_file,) = other.glob("*.mcap")
    bare = tmp_path / "bare.mcap"
    mcap_file.rename(bare)
    out = tmp_path / "replayed"
    with processes() as procs:
        start_node(procs, "recorder_node", source.parent / "params.yaml", "-p", f"output:={out}",
                   "-p", "topics:=/lab/state", log=tmp_path / "recorder.log")  # fmt: skip
        r = avc(
            "replay", str(bare), "--topics", "/avc/state", "--remap", "/avc/state:=/lab/state",
            "--wait-for-subscribers", "1", "--rate", "4", timeout=60,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
    got = bag.read_recording(out)
    assert got.types == {"/lab/state": "sensor_msgs/msg/JointState"}
    assert [d for _, _, d in got.messages["/lab/state"]] == [
        d for _, _, d in bag.read_recording(bare).messages["/avc/state"]
    ]


@pytest.mark.graph
def test_replay_names_bad_input(lockstep_run, tmp_path):
    source = _bag(lockstep_run)
    cases = [
        ((str(tmp_path / "nope"),), "no such bag or file"),
        ((str(source), "--topics", "/not/there"), "no topic /not/there in this recording"),
        ((str(source), "--remap", "/avc/state"), "expected FROM:=TO"),
        ((str(source), "--topics", "/avc/state", "--remap", "/avc/force_command:=/x"), "which is not replayed"),
        ((str(source), "--rate", "0"), "--rate 0.0: must be a positive number"),
        ((str(source), "--wait-for-client"), "--wait-for-client and --live-time apply to --live"),
        ((str(source), "--live", "--wait-for-client", "-1"), "--wait-for-client -1: must be >= 0"),
        ((str(source), "--live", "--live-time", "wall"), "invalid choice: 'wall'"),
    ]
    for args, text in cases:
        r = avc("replay", *args, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert text in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
    # a type that is not installed: the bag is fine, the type is unknown here
    odd = tmp_path / "odd"
    w = bag.BagWriter(odd)
    topic = w.add_topic("/odd", "odd_msgs/msg/Thing", definition=b"float64 x\n")
    w.write(topic, 1, b"\x00\x01\x00\x00" + bytes(8))
    w.close()
    r = avc("replay", str(odd), timeout=60)
    assert r.returncode == 2 and "odd_msgs/msg/Thing" in r.stderr and "not installed" in r.stderr, r.stderr


def test_replay_plan_orders_by_receive_time_and_scales_by_the_rate():
    rec = bag.Recording(Path("x.mcap"), Path("x.mcap"))
    rec.types = {"/a": "std_msgs/msg/String", "/b": "std_msgs/msg/String"}
    rec.messages = {"/a": [(100, 0, b"a0"), (300, 0, b"a1")], "/b": [(50, 0, b"b0"), (300, 0, b"b1")]}
    plan = replay.plan_replay(rec, remaps={"/b": "/c"})
    assert plan.topics == ["/a", "/c"]
    assert plan.data == [b"b0", b"a0", b"a1", b"b1"]
    assert plan.offsets_ns.tolist() == [0, 50, 250, 250]
    np.testing.assert_allclose(replay.due_times(plan, 2.0), [0, 25e-9, 125e-9, 125e-9])
    assert plan.counts() == {"/a": 2, "/c": 2}
    with pytest.raises(bag.BagError, match="two topics on one name"):
        replay.plan_replay(rec, remaps={"/b": "/a"})


# -- recovery -------------------------------------------------------------------------------------
def _small_bag(path: Path, n: int = 3000) -> bag.Recording:
    """A bag of JointState-sized messages written by the project's writer, small chunks so a cut loses little."""
    w = bag.BagWriter(path, chunk_size=1 << 14)
    topic = w.add_topic("/avc/state", "sensor_msgs/msg/JointState")
    ts = bag.typestore()
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    for k in range(n):
        msg = JointState(
            Header(Time(0, k * 884_000), ""),
            ["primary_cart", "absorber_cart"],
            np.array([1e-3 * k, -1e-3 * k]),
            np.array([0.5, -0.5]),
            np.array([0.0, float(k)]),
        )
        w.write(topic, 1_000_000_000 + k * 884_000, bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/JointState")))
    w.add_parameters({"plant_node": {"m1": 10.0}})
    w.close()
    return bag.read_recording(path)


@pytest.mark.graph
def test_recover_a_cut_bag_keeps_a_byte_exact_prefix_readable_by_rosbags(tmp_path):
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    whole = _small_bag(tmp_path / "whole")
    data = (tmp_path / "whole" / "whole.mcap").read_bytes()
    with open(tmp_path / "whole" / "whole.mcap", "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    for fraction in (0.3, 0.77):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        # what the cut leaves whole: the chunks that end before it (written in log-time order)
        complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= int(len(data) * fraction)]
        kept = sum(1 for log, _, _ in whole.messages["/avc/state"] if log <= max(c.message_end_time for c in complete))
        dst = tmp_path / f"recovered{fraction}"
        r = avc("bag", "recover", str(cut), "--out", str(dst), timeout=60)
        assert r.returncode == 0, r.stderr
        assert "was cut short" in r.stdout
        got = bag.read_recording(dst)
        assert not got.truncated
        n = len(got.messages["/avc/state"])
        # every message of the chunks the cut left whole, and at most one 16 KiB chunk (about 100 of these
        # messages, compressed) besides the cut part is lost
        assert n == kept and fraction * 3000 - 400 < n
        assert got.messages["/avc/state"] == whole.messages["/avc/state"][:n]
        assert got.parameters() is None  # the parameters were to be written at the end, after the cut
        with AnyReader([dst], default_typestore=bag.typestore()) as reader:
            assert sum(1 for _ in reader.messages()) == n


@pytest.mark.graph
def test_recover_of_a_healthy_bag_is_a_copy(tmp_path):
    whole = _small_bag(tmp_path / "whole", n=500)
    r = avc("bag", "recover", str(tmp_path / "whole"), timeout=60)
    assert r.returncode == 0, r.stderr
    assert "nothing to recover" in r.stdout
    copy = bag.read_recording(tmp_path / "whole-recovered")
    assert copy.messages == whole.messages and copy.types == whole.types and copy.qos == whole.qos
    assert copy.definitions == whole.definitions and copy.parameters() == {"plant_node": {"m1": 10.0}}
    again = avc("bag", "recover", str(tmp_path / "whole"), timeout=60)
    assert again.returncode == 2 and "exists already" in again.stderr


# -- the shipped recording --------------------------------------------------------------------------
@pytest.mark.graph
def test_the_shipped_recording_is_the_section6_run_of_the_current_code(tmp_path):
    """bags/section6 was recorded by ``avc run`` in lockstep; it still equals the offline core's result."""
    shipped = ROOT / "bags" / "section6"
    rec = bag.read_recording(shipped)
    assert not rec.truncated
    series = analysis.load_series(rec)
    cfg, stored = analysis.config_of(rec)
    assert stored
    _, offline, _ = run_sim(cfg, 20.0)
    for name in ("t", "x1", "x2", "u", "f", "f_e", "omega_e", "amplitude_e"):
        np.testing.assert_allclose(series[name], offline.series[name], rtol=0, atol=1e-9, err_msg=name)
    r = avc("analyze", str(shipped), "--out", str(tmp_path), timeout=120)
    assert r.returncode == 0, r.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["tracking_err_max_steady"] < 2e-6 and metrics["attenuation_db"] > 75


# -- stopping the recorder ----------------------------------------------------------------------------
@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
@pytest.mark.graph
def test_sigterm_finalises_the_bag_and_sigkill_leaves_a_recoverable_one(tmp_path, how):
    import signal

    from avc_ros.config import params_file_text

    params = tmp_path / "params.yaml"
    params.write_text(
        params_file_text(
            load_config(
                None, ["all.timing_mode=realtime", "plant_node.wait_for_subscribers=0", "plant_node.duration=8"]
            )
        )
    )
    out = tmp_path / "bag"
    with processes() as procs:
        rec = start_node(
            procs, "recorder_node", params, "-p", f"output:={out}", "-p", "topics:=/avc/state", log=tmp_path / "r.log"
        )
        plant = start_node(procs, "plant_node", params, log=tmp_path / "plant.log")
        deadline = time.monotonic() + 30
        while "graph connected" not in (tmp_path / "plant.log").read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(4.0)  # about 4500 samples: a few 256 KiB chunks
        rec.send_signal(getattr(signal, how))
        exit_status(rec, 20)
        exit_status(plant, 30)
    if how == "SIGTERM":
        assert rec.returncode == 0, log_tail(rec.log)
        got = bag.read_recording(out)
        assert not got.truncated and (out / "metadata.yaml").is_file()
        assert len(got.messages["/avc/state"]) > 3000
        return
    assert rec.returncode == -signal.SIGKILL
    cut = bag.read_recording(out)  # no summary, no metadata.yaml: walked record by record
    assert cut.truncated and not (out / "metadata.yaml").exists()
    n = len(cut.messages["/avc/state"])
    # at most the chunk being written is lost (256 KiB, about 1600 states of 132 bytes plus record headers)
    assert n > 4000 - 1700
    r = avc("bag", "recover", str(out), timeout=60)
    assert r.returncode == 0 and "was cut short" in r.stdout, r.stderr
    recovered = bag.read_recording(tmp_path / "bag-recovered")
    assert not recovered.truncated and recovered.messages["/avc/state"] == cut.messages["/avc/state"]
