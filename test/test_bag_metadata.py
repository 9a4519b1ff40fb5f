"""Bag metadata as rosbag2 Jazzy writes it: type description hashes (RIHS01) and the two message times.

rosbag2's mcap plugin (rosbag2_storage_mcap, ``MCAPStorage::create_topic`` and ``write``) puts the topic's
type description hash into the channel metadata ``topic_type_hash`` (and metadata.yaml's
``type_description_hash``), the receive time into each message's log time and the send time (the publisher's
source timestamp, in ``ros2 bag record``) into its publish time. The header stamp is neither.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import exit_status, log_tail, params_file, processes, start_node

from avc_ros import bag
from avc_ros import interfaces as ifc
from avc_ros.bag import summary

WALL = 1_797_000_000_000_000_000  # a wall-clock time (ns since 1970, in 2026)
H_NS = 884_000  # the sample period (ns): lockstep stamps are k * H_NS, near 1970
TYPES = sorted({*ifc.GRAPH_TOPICS.values(), ifc.CLOCK_TYPE})


def _cdr(msgtype: str, k: int) -> bytes:
    """A message of ``msgtype`` (one of the graph's) for sample k, stamped with its sample time."""
    ts = bag.typestore()
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    header = Header(Time(0, k * H_NS), "")
    if msgtype == ifc.STATE_TYPE:
        t = ts.types[msgtype]
        msg = t(header, ["primary_cart", "absorber_cart"], np.array([1e-3 * k, 0.0]), np.zeros(2), np.zeros(2))
    elif msgtype == ifc.WRENCH_TYPE:
        v = ts.types["geometry_msgs/msg/Vector3"]
        w = ts.types["geometry_msgs/msg/Wrench"](v(0.1 * k, 0.0, 0.0), v(0.0, 0.0, 0.0))
        msg = ts.types[msgtype](header, w)
    else:
        layout = ts.types["std_msgs/msg/MultiArrayLayout"]([], 0)
        msg = ts.types[msgtype](layout, np.array([k * H_NS * 1e-9, 12.0]))
    return bytes(ts.serialize_cdr(msg, msgtype))


def _stamp(msgtype: str, data: bytes) -> int | None:
    return bag.source_time_ns(msgtype, data)


def _metadata_hashes(path: Path) -> dict[str, str]:
    """topic -> type_description_hash in the bag's metadata.yaml."""
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {
        e["topic_metadata"]["name"]: e["topic_metadata"]["type_description_hash"]
        for e in info["topics_with_message_count"]
    }


# -- offline: the writer ----------------------------------------------------------------------------
GRAPH = {
    ifc.absolute(t): ifc.GRAPH_TOPICS[ifc.absolute(t)] for t in (ifc.STATE_TOPIC, ifc.COMMAND_TOPIC, ifc.ESTIMATE_TOPIC)
}


def _written(path: Path, n: int = 40, send: bool = True) -> dict[str, list[tuple[int, int]]]:
    """A bag of the graph's three streams with wall-clock receive times (sent 50 us before, if ``send``);
    returns topic -> [(log ns, publish ns)] as written."""
    times: dict[str, list] = {t: [] for t in GRAPH}
    with bag.BagWriter(path, chunk_size=1 << 12) as w:
        topics = {t: w.add_topic(t, m) for t, m in GRAPH.items()}
        for k in range(n):
            for i, (t, m) in enumerate(GRAPH.items()):
                log = WALL + k * H_NS + i * 1000
                pub = log - 50_000 if send else None
                w.write(topics[t], log, _cdr(m, k), pub)
                times[t].append((log, log if pub is None else pub))
    return times


def test_the_writer_stores_hashes_and_times_as_rosbag2_does_for_the_mcap_reader(tmp_path):
    from mcap.reader import make_reader

    times = _written(tmp_path / "b")
    with open(tmp_path / "b" / "b.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        got: dict[str, list] = {t: [] for t in GRAPH}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema.name == GRAPH[channel.topic] and schema.encoding == "ros2msg"
            got[channel.topic].append((message.log_time, message.publish_time))
            assert message.publish_time != _stamp(schema.name, message.data)
    assert got == times
    for channel in summary.channels.values():
        msgtype = summary.schemas[channel.schema_id].name
        assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert channel.metadata["topic_type_hash"] == bag.type_hash(msgtype)
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_") and len(bag.type_hash(msgtype)) == 71
    assert _metadata_hashes(tmp_path / "b") == {t: bag.type_hash(m) for t, m in GRAPH.items()}


def test_rosbags_reads_the_writers_hashes_and_receive_times(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader

    times = _written(tmp_path / "b")
    for open_reader in (lambda: Reader(tmp_path / "b"), lambda: AnyReader([tmp_path / "b"])):
        with open_reader() as reader:
            assert {c.topic: c.digest for c in reader.connections} == {t: bag.type_hash(m) for t, m in GRAPH.items()}
            got: dict[str, list] = {t: [] for t in GRAPH}
            for conn, timestamp, _data in reader.messages():
                got[conn.topic].append(timestamp)
        assert got == {t: [log for log, _ in rows] for t, rows in times.items()}  # rosbags' timestamp: log time


def test_both_readers_of_the_project_return_the_hashes_and_both_times(tmp_path):
    times = _written(tmp_path / "b")
    for rec in (bag.read_recording(tmp_path / "b"), summary.read_finished(tmp_path / "b")):
        assert rec.type_hashes == {t: bag.type_hash(m) for t, m in GRAPH.items()}
        assert {t: [(log, pub) for log, pub, _ in rows] for t, rows in rec.messages.items()} == times


def test_without_a_send_time_the_publish_time_is_the_receive_time_not_the_header_stamp(tmp_path):
    """rosbag2's ``Writer::write(message, topic, type, time)`` stores ``time`` as both; the stamp (sample time,
    near 1970 in lockstep) stays in the message."""
    times = _written(tmp_path / "b", send=False)
    rec = bag.read_recording(tmp_path / "b")
    for topic, rows in rec.messages.items():
        assert [(log, pub) for log, pub, _ in rows] == times[topic]
        assert all(pub >= WALL for _, pub, _ in rows)


def test_metadata_yaml_starts_at_the_earliest_receive_time_also_when_written_out_of_order(tmp_path):
    """Receive timestamps of two topics need not arrive in order; rosbag2's SequentialWriter keeps the minimum
    as starting_time and the latest minus it as duration."""
    with bag.BagWriter(tmp_path / "b") as w:
        a, b = w.add_topic("/a", ifc.ESTIMATE_TYPE), w.add_topic("/b", ifc.ESTIMATE_TYPE)
        w.write(a, WALL + 5_000, _cdr(ifc.ESTIMATE_TYPE, 0))
        w.write(b, WALL + 1_000, _cdr(ifc.ESTIMATE_TYPE, 0))
        w.write(a, WALL + 9_000, _cdr(ifc.ESTIMATE_TYPE, 1))
    info = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == WALL + 1_000
    assert info["duration"]["nanoseconds"] == 8_000
    assert info["files"][0]["starting_time"]["nanoseconds_since_epoch"] == WALL + 1_000


def test_a_type_outside_the_store_or_with_another_definition_has_no_hash(tmp_path):
    assert bag.type_hash("odd_msgs/msg/Thing") == ""
    assert bag.type_hash(ifc.ESTIMATE_TYPE, b"float64 x\n") == ""
    assert bag.type_hash(ifc.ESTIMATE_TYPE, bag.message_definition(ifc.ESTIMATE_TYPE).encode()) != ""
    with bag.BagWriter(tmp_path / "b") as w:
        odd = w.add_topic("/odd", "odd_msgs/msg/Thing", definition=b"float64 x\n")
        given = w.add_topic("/given", ifc.ESTIMATE_TYPE, digest="RIHS01_" + "ab" * 32)
        w.write(odd, WALL, b"\x00\x01\x00\x00" + bytes(8))
        w.write(given, WALL, _cdr(ifc.ESTIMATE_TYPE, 0))
    assert bag.read_recording(tmp_path / "b").type_hashes == {"/odd": "", "/given": "RIHS01_" + "ab" * 32}


def test_recover_keeps_hashes_and_times_and_gives_a_bag_without_them_the_stores_hashes(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    times = _written(tmp_path / "b")
    data = (tmp_path / "b" / "b.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    bag.recover(tmp_path / "cut.mcap", tmp_path / "r")
    got = bag.read_recording(tmp_path / "r")
    assert got.type_hashes == {t: bag.type_hash(m) for t, m in GRAPH.items()}
    for topic, rows in got.messages.items():
        assert rows and [(log, pub) for log, pub, _ in rows] == times[topic][: len(rows)]
    # rosbags' mcap writer stores no topic_type_hash on the channels (its metadata.yaml has the digest)
    ts = bag.typestore()
    with Writer(tmp_path / "rb", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(ifc.STATE_TOPIC, ifc.STATE_TYPE, typestore=ts)
        w.write(conn, WALL, _cdr(ifc.STATE_TYPE, 0))
    src = bag.read_recording(tmp_path / "rb")
    assert src.type_hashes == {}
    bag.recover(tmp_path / "rb", tmp_path / "rb-copy")
    assert bag.read_recording(tmp_path / "rb-copy").type_hashes == {ifc.STATE_TOPIC: bag.type_hash(ifc.STATE_TYPE)}


# -- rclpy: the hashes it reports, the message info it gives -----------------------------------------------
def _rclpy_hashes(types) -> dict[str, str]:
    """msgtype -> the type description hash rclpy reports for a publisher of it (TopicEndpointInfo)."""
    import rclpy
    from rclpy.context import Context

    from avc_ros.nodes.messages import message_class

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("hash_probe", context=ctx)
        out = {}
        for i, msgtype in enumerate(types):
            topic = f"/hash_probe/t{i}"
            node.create_publisher(message_class(msgtype), topic, 1)
            (info,) = node.get_publishers_info_by_topic(topic)
            out[msgtype] = str(info.topic_type_hash)
        node.destroy_node()
        return out
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.graph
def test_the_offline_hashes_are_the_ones_rclpy_reports():
    """rosbags' RIHS01 (``hash_rihs01``, REP 2011) of each graph type equals what rclpy announces for it."""
    reported = _rclpy_hashes(TYPES)
    assert all(h.startswith("RIHS01_") for h in reported.values()), reported
    assert {t: bag.type_hash(t) for t in TYPES} == reported


def test_the_recorder_takes_the_hash_the_publishers_announce_as_rosbag2_does():
    from rclpy.type_hash import TypeHash

    from avc_ros.nodes.recorder_node import type_hash_of

    class Info:
        topic_type = ifc.STATE_TYPE

        def __init__(self, version, value):
            self.topic_type_hash = TypeHash(version, value)

    a, b, none = Info(1, bytes(range(32))), Info(1, bytes(32)), Info(0, bytes(32))
    assert type_hash_of([none, a, a]) == "RIHS01_" + bytes(range(32)).hex()
    assert type_hash_of([none]) == "" and type_hash_of([]) == ""
    warned = []
    assert type_hash_of([a, b], warned.append) == "" and "conflict" in warned[0]


@pytest.mark.graph
@pytest.mark.parametrize("executor", ["events", "single"])
def test_a_raw_subscription_gets_the_message_info_under_both_executors(executor):
    """The EventsExecutor of these wheels calls a callback of two parameters with one argument, the
    (message, info) tuple; the SingleThreadedExecutor with two. with_message_info takes either."""
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import JointState

    from avc_ros.nodes.recorder_node import with_message_info

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("info_probe", context=ctx)
        got = []
        node.create_subscription(
            JointState, "/info_probe/s", with_message_info(lambda d, i: got.append((d, i))), 10, raw=True
        )
        pub = node.create_publisher(JointState, "/info_probe/s", 10)
        if executor == "events":
            from rclpy.experimental import EventsExecutor

            ex = EventsExecutor(context=ctx)
        else:
            from rclpy.executors import SingleThreadedExecutor

            ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + 10
        while not pub.get_subscription_count() and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        before = time.time_ns()
        pub.publish(JointState())
        after = time.time_ns()
        while not got and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    ((data, info),) = got
    assert isinstance(data, bytes)
    assert before <= info["source_timestamp"] <= after and info["source_timestamp"] <= info["received_timestamp"]


# -- live: the recorder --------------------------------------------------------------------------------------
@pytest.mark.graph
def test_the_recorder_stores_the_send_time_and_the_hash_rclpy_reports(tmp_path):
    """A driver publishes lockstep-like stamps (near 1970) and notes the wall clock around each publish: each
    recorded publish time lies in its message's send window, strictly increases in send order, precedes its
    log time (the receive time) and is not the stamp; each channel carries the hash rclpy reports. Read with
    the mcap reader (file order), rosbags and the project's reader."""
    import rclpy
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    from avc_ros.nodes.messages import message_class
    from avc_ros.nodes.qos import publisher_qos

    out = tmp_path / "bag"
    params = params_file(tmp_path)
    n = 40
    windows: dict[str, dict[int, tuple[int, int]]] = {t: {} for t in GRAPH}  # topic -> stamp -> send window
    with processes() as procs:
        rec = start_node(
            procs, "recorder_node", params, "-p", f"output:={out}", "-p", "compression:=none", log=tmp_path / "r.log"
        )
        rclpy.init()
        node = rclpy.create_node("driver_like")
        try:
            pubs = {t: node.create_publisher(message_class(m), t, publisher_qos()) for t, m in GRAPH.items()}
            end = time.monotonic() + 30
            while time.monotonic() < end and not all(p.get_subscription_count() for p in pubs.values()):
                rclpy.spin_once(node, timeout_sec=0.05)
            assert all(p.get_subscription_count() for p in pubs.values()), (tmp_path / "r.log").read_text()
            reported = {m: str(node.get_publishers_info_by_topic(t)[0].topic_type_hash) for t, m in GRAPH.items()}
            start = time.time_ns()
            for k in range(n):
                for topic, msgtype in GRAPH.items():
                    data = _cdr(msgtype, k)
                    before = time.time_ns()
                    pubs[topic].publish(data)  # serialized bytes: what was sent is what is recorded
                    windows[topic][k] = (before, time.time_ns())
                time.sleep(0.002)
            for p in pubs.values():
                p.wait_for_all_acked()
            time.sleep(0.3)
        finally:
            node.destroy_node()
            rclpy.shutdown()
        rec.send_signal(signal.SIGINT)
        assert exit_status(rec, 20) == 0, log_tail(rec.log)
        stop = time.time_ns()
    assert all(h.startswith("RIHS01_") for h in reported.values()), reported
    rows: dict[str, list] = {t: [] for t in GRAPH}
    with open(bag.find_mcap(out), "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.metadata["topic_type_hash"] == reported[schema.name], channel.topic
            rows[channel.topic].append((message.log_time, message.publish_time, message.data, schema.name))
    for topic, got in rows.items():
        assert len(got) == n, topic
        pubs_ns = [pub for _, pub, _, _ in got]
        assert pubs_ns == sorted(set(pubs_ns)), topic  # strictly increasing in send (= file) order
        for k, (log, pub, data, msgtype) in enumerate(got):
            before, after = windows[topic][k]
            assert before <= pub <= after, (topic, k, before, pub, after)  # the send time
            assert pub <= log <= stop, (topic, k)  # received after it was sent, on the same wall clock
            assert start <= log
            stamp = _stamp(msgtype, data)
            assert stamp is None or (stamp == k * H_NS and pub != stamp)  # the sample time stays in the message
    hashes = _metadata_hashes(out)
    assert {t: hashes[t] for t in GRAPH} == {t: reported[m] for t, m in GRAPH.items()}
    with Reader(out) as reader:
        digests = {c.topic: c.digest for c in reader.connections if c.topic in GRAPH}
        logs = {t: [] for t in GRAPH}
        for conn, timestamp, _ in reader.messages():
            if conn.topic in GRAPH:
                logs[conn.topic].append(timestamp)
    assert digests == {t: reported[m] for t, m in GRAPH.items()}
    ours = bag.read_recording(out)
    assert {t: ours.type_hashes[t] for t in GRAPH} == digests
    for topic in GRAPH:
        assert logs[topic] == [log for log, _, _ in ours.messages[topic]]
        assert sorted((log, pub) for log, pub, _, _ in rows[topic]) == sorted(
            (log, pub) for log, pub, _ in ours.messages[topic]
        )
