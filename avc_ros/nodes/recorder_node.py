"""recorder_node: records the graph's topics, serialized, into a rosbag2 MCAP bag (see :mod:`avc_ros.bag`).

Subscriptions are raw (no deserialization) and deep, so the recorder keeps up
with the sample rate. Each topic is subscribed once a publisher is seen, with a
profile adapted to what its publishers offer (:func:`avc_ros.nodes.qos.adapted_qos`,
as ``ros2 bag record`` does): a driver's ``create_publisher(JointState, 'avc/state', 10)``
(reliable, volatile) and a sensor-data publisher (best effort) are recorded as
well as the graph's own reliable TRANSIENT_LOCAL streams; a publisher that
appears later offering less than the subscription asks for (a rogue volatile or
best-effort one) is recorded through a second subscription (:class:`RecordedTopic`),
the repeats it brings of the other publishers' messages dropped. Times and type
hashes are what ``ros2 bag record`` (Jazzy) stores: log time is the middleware's
receive timestamp of the message (this node's ROS clock when use_sim_time is
set), publish time the publisher's source timestamp (the send time; the receive
time where the middleware gives none), both from the message info rclpy hands
over with each serialized message; each channel's type description hash is the
one the topic's publishers announce (rclpy's ``TopicEndpointInfo.topic_type_hash``;
``""`` when they announce none or disagree). SIGINT/SIGTERM drain what is still
queued (recording it, until 0.3 s without a message or ``DRAIN_LIMIT``) and
finalise the file; the parameters of the run (``parameters_file``) are stored in
the bag.
"""

from __future__ import annotations

import inspect
import os
import time
from pathlib import Path

from rclpy.node import Node
from rclpy.task import Future

from .. import bag
from .. import interfaces as ifc
from ..config import ConfigError, safe_load, section_of
from ..stamps import parts_of
from .messages import message_class
from .parameters import declare_section
from .process import spin_until_done, steady_clock, teardown_paused
from .qos import accepting, adapted_qos

#: the types of the topics recorded by default: the graph's and every node's parameter changes
KNOWN_TYPES = {**ifc.GRAPH_TOPICS, ifc.PARAMETER_EVENTS_TOPIC: ifc.PARAMETER_EVENT_TYPE}

#: s the recorder goes on recording queued messages after a stop signal, at most (it stops earlier once the
#: graph has been quiet for 0.3 s); well inside the teardown's bound (process.TEARDOWN_TIMEOUT)
DRAIN_LIMIT = 5.0


def _qos_of(info) -> object:
    """rosbags Qos from an rclpy TopicEndpointInfo's profile."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    q = info.qos_profile

    def t(d):
        ns = d.nanoseconds
        return QosTime(*parts_of(ns))

    return Qos(
        QosHistory(int(q.history)),
        q.depth,
        QosReliability(int(q.reliability)),
        QosDurability(int(q.durability)),
        t(q.deadline),
        t(q.lifespan),
        QosLiveliness(int(q.liveliness)),
        t(q.liveliness_lease_duration),
        q.avoid_ros_namespace_conventions,
    )


def type_hash_of(endpoints, warn=None) -> str:
    """The topic's type description hash from its publishers' endpoint infos, as ``ros2 bag record`` takes it
    (rosbag2_transport's ``type_description_hash_for_topic``): the hash they all announce, ``""`` when none
    announces one (version 0) or two disagree (``warn`` is told)."""
    found = None
    for info in endpoints:
        h = info.topic_type_hash
        if h.version <= 0:
            continue
        if found is None:
            found = h
        elif (h.version, h.value) != (found.version, found.value):
            if warn is not None:
                warn(f"type description hashes for topic type '{info.topic_type}' conflict: '{found}' != '{h}'")
            return ""
    if found is None or found.version != 1:  # RIHS01 is the only version rosbag2 Jazzy writes
        return ""
    return str(found)


def with_message_info(handler):
    """A raw subscription's callback that gets ``handler(data, info)``: rclpy passes the message info (a dict
    with ``source_timestamp`` and ``received_timestamp``, ns) to a callback of two parameters. The
    SingleThreadedExecutor calls it with the two; the EventsExecutor of these wheels (rclpy 7.1) with one,
    the ``(data, info)`` tuple. This callback takes either."""

    def callback(*args):
        if len(args) == 1:
            args = args[0]
        handler(*args)

    positional = inspect.Parameter.POSITIONAL_ONLY
    callback.__signature__ = inspect.Signature(
        [inspect.Parameter("msg", positional), inspect.Parameter("info", positional)]
    )
    return callback


#: queue depth of each recorded topic's subscriptions (messages), the recorder's backlog while it is busy
DEPTH = 10000


class RecordedTopic:
    """The subscriptions of one recorded topic: as many as its publishers' offers need, so that every publisher
    is recorded whatever its durability or reliability.

    The first subscription follows the offers seen when the topic is first subscribed
    (:func:`avc_ros.nodes.qos.adapted_qos`: reliable and TRANSIENT_LOCAL for the graph's publishers). A publisher
    that appears later and offers less (a volatile ``create_publisher(..., 10)``, a best-effort sensor-data
    one) matches nothing of it: the middleware raises the incompatible-QoS event, and a second subscription is
    added that accepts every offer on the topic (:func:`avc_ros.nodes.qos.accepting`). The first one stays, so
    that the graph's publishers are still recorded reliably; the weaker one receives their messages too, and
    those repeats are dropped (:meth:`repeat`: the same source timestamp, publication sequence number, length
    and CRC-32, within the last :data:`DEPTH` x 4 messages, more than any queue holds).
    """

    def __init__(self, node, name: str, msgtype: str, offers):
        from .process import steady_clock

        self.node, self.name, self.type = node, name, msgtype
        self.topic = None  # the bag's channel, written at the first message
        self.subs: list = []
        self.profiles: list = []
        self.weaken: set = set()
        self.seen: dict = {}  # (source ns, sequence, length, crc) of recent messages, oldest first
        self.repeats = 0
        self.adapt_timer = node.create_timer(0.05, self.adapt, clock=steady_clock())
        self.adapt_timer.cancel()
        self.add(adapted_qos(offers, DEPTH))

    def add(self, profile) -> None:
        from rclpy.event_handler import SubscriptionEventCallbacks

        events = SubscriptionEventCallbacks(incompatible_qos=self.on_incompatible)
        self.profiles.append(profile)
        self.subs.append(
            self.node.create_subscription(
                message_class(self.type),
                self.name,
                with_message_info(lambda data, info: self.node.on_message(self, data, info)),
                profile,
                event_callbacks=events,
                raw=True,
            )
        )

    def on_incompatible(self, event) -> None:
        """A publisher offers less than a subscription asks for: adapt, outside this callback."""
        self.weaken.add(event.last_policy_kind)
        self.adapt_timer.reset()

    def adapt(self) -> None:
        """Add a subscription that accepts every publisher's offer, unless one of them already does."""
        self.adapt_timer.cancel()
        offers = [p.qos_profile for p in self.node.get_publishers_info_by_topic(self.name)]
        profile = accepting(self.profiles[-1], offers, self.weaken)
        self.weaken = set()
        kinds = {(p.reliability, p.durability) for p in self.profiles}
        if (profile.reliability, profile.durability) in kinds:
            return
        self.node.get_logger().info(
            f"{self.name}: a publisher offers less than the recorder's subscription asks for; recording it "
            f"through a second subscription ({profile.reliability.name.lower()}, {profile.durability.name.lower()}),"
            " repeats of the other publishers' messages dropped"
        )
        self.add(profile)

    def repeat(self, data: bytes, info: dict) -> bool:
        """Whether this message came already through another of the topic's subscriptions."""
        import zlib

        if len(self.subs) < 2 or not info.get("source_timestamp"):
            return False
        key = (info["source_timestamp"], info.get("publication_sequence_number", 0), len(data), zlib.crc32(data))
        if key in self.seen:
            self.repeats += 1
            return True
        self.seen[key] = None
        if len(self.seen) > 4 * DEPTH:
            del self.seen[next(iter(self.seen))]
        return False

    def get_publisher_count(self) -> int:
        return max(sub.get_publisher_count() for sub in self.subs)


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder_node")
        p = declare_section(self, "recorder_node")
        self.output = Path(p["output"] or f"bags/avc-{time.strftime('%Y%m%d-%H%M%S')}")
        topics, compression, params_file = p["topics"], p["compression"], p["parameters_file"]
        self.executor_kind = p["executor"]
        last = p["subscribe_last"]
        self.connect_timeout = p["connect_timeout"]
        self.drain_quiet = p["drain_quiet"]
        try:
            self.writer = bag.BagWriter(self.output, compression)
        except (bag.BagError, OSError) as e:
            raise ConfigError(f"node recorder_node: output = {str(self.output)!r}: {e}") from None
        if params_file:
            import yaml

            try:
                data = safe_load(Path(params_file).read_text())
            except (OSError, yaml.YAMLError) as e:
                raise ConfigError(f"node recorder_node: parameters_file = {params_file!r}: {e}") from None
            self.writer.add_parameters({section_of(str(k)): v["ros__parameters"] for k, v in data.items()})
        run_id = os.environ.get(ifc.RUN_ID_ENV, "")
        if run_id:  # the run this recording belongs to: the analysis takes that run's plant statuses
            self.writer.add_metadata(ifc.RUN_METADATA, {"run_id": run_id})
        self.done = Future()
        self.wanted = {}
        for name in (t.strip() for t in topics.split(",")):
            if name:
                self.wanted[self.resolve_topic_name(name)] = KNOWN_TYPES.get(ifc.absolute(name))
        for msgtype in {t for t in self.wanted.values() if t}:
            bag.message_definition(msgtype)  # load the type store now, not while the first messages arrive
        self.last = self.resolve_topic_name(last) if last else None
        if self.last is not None and self.last not in self.wanted:
            raise ConfigError(f"node recorder_node: subscribe_last = {last!r}: not one of the recorded topics")
        self.started = time.monotonic()
        self.subs = {}
        # receive time: the middleware's receive timestamp (rosbag2's recv_timestamp), or the ROS clock
        # (/clock) under use_sim_time, as ros2 bag record --use-sim-time does
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.received = 0
        self.write_failed = False
        self.sent = {}  # (diagnostics status name, topic) -> the newest "sent TOPIC" count it reported
        self.discovery = self.create_timer(0.2, self.discover, clock=steady_clock())
        self.discover()
        self.get_logger().info(f"recording {len(self.wanted)} topics to {self.output}")

    def resolve_topic_name(self, name: str) -> str:
        from rclpy.expand_topic_name import expand_topic_name

        return expand_topic_name(name, self.get_name(), self.get_namespace())

    def discover(self) -> None:
        """Subscribe to each wanted topic once its type is known (from the table or the graph)."""
        if len(self.subs) == len(self.wanted):
            self.discovery.cancel()
            return
        for name, msgtype in self.wanted.items():
            if name in self.subs or (name == self.last and not self.others_connected()):
                continue
            pubs = self.get_publishers_info_by_topic(name)
            if not pubs:
                continue  # the subscription's profile follows the publishers' offers: wait for one
            if msgtype is None:
                msgtype = pubs[0].topic_type
            self.subs[name] = RecordedTopic(self, name, msgtype, [p.qos_profile for p in pubs])

    def others_connected(self) -> bool:
        """Every recorded topic but ``subscribe_last`` has a matched publisher, or the wait is over."""
        waiting = [
            n for n in self.wanted if n != self.last and (n not in self.subs or not self.subs[n].get_publisher_count())
        ]
        if not waiting:
            return True
        if time.monotonic() - self.started > self.connect_timeout:
            self.get_logger().warning(
                f"no publisher connected after {self.connect_timeout} s on {', '.join(waiting)}; "
                f"subscribing to {self.last} anyway"
            )
            return True
        return False

    def on_message(self, slot: RecordedTopic, data: bytes, info: dict | None = None) -> None:
        # after a stop signal the queued messages are still recorded (run() drains them); only a failed write
        # ends the recording
        if self.write_failed:
            return
        info = info or {}
        if slot.repeat(data, info):  # the same message through a second subscription of the topic
            return
        # rmw gives 0 for a timestamp it does not support: the time of the take stands in for it
        if self.sim_time:
            log_ns = self.get_clock().now().nanoseconds
        else:
            log_ns = info.get("received_timestamp") or time.time_ns()
        publish_ns = info.get("source_timestamp") or log_ns
        topic = slot.topic
        try:
            if topic is None:  # the channel is written at the first message, when the publishers' QoS is known
                pubs = self.get_publishers_info_by_topic(slot.name)
                digest = type_hash_of(pubs, self.get_logger().warning)
                topic = slot.topic = self.writer.add_topic(
                    slot.name, slot.type, [_qos_of(p) for p in pubs], digest=digest
                )
            self.writer.write(topic, log_ns, data, publish_ns)
        except bag.OutputError as e:  # a full disk: say where, end with the documented status
            self.write_failed = True
            if not self.done.done():
                self.done.set_result((ifc.EXIT_USAGE, str(e)))
            return
        self.received += 1
        if slot.name == ifc.DIAGNOSTICS_TOPIC:
            self.take_sent_counts(data)

    def take_sent_counts(self, data: bytes) -> None:
        """The publishers' ``sent TOPIC`` counts from their diagnostics: what the recording should hold."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.serialization import deserialize_message

        try:
            msg = deserialize_message(data, DiagnosticArray)
        except Exception:  # a malformed message is recorded as it came; it just reports nothing
            return
        for status in msg.status:
            for kv in status.values:
                if kv.key.startswith("sent ") and kv.value.isdigit():
                    key = (status.name, kv.key[5:])
                    self.sent[key] = max(self.sent.get(key, 0), int(kv.value))

    def gaps(self) -> dict:
        """topic -> (sent, recorded) for every topic the publishers report sending more of than was recorded."""
        sent: dict = {}
        for (_name, topic), n in self.sent.items():
            sent[topic] = sent.get(topic, 0) + n
        out = {}
        for topic, n in sent.items():
            t = self.writer.topics.get(topic)
            recorded = t.count if t is not None else 0
            if topic in self.wanted and recorded < n:
                out[topic] = (n, recorded)
        return out

    def run(self, executor):
        spin_until_done(executor, self.done)
        status, reason = self.done.result()
        # drain: keep recording what is queued until the graph has been quiet for drain_quiet s, for at most
        # DRAIN_LIMIT s (a publisher that never stops cannot hold the recorder; within the teardown's bound)
        start = quiet_since = time.monotonic()
        last = self.received
        while time.monotonic() - quiet_since < self.drain_quiet and time.monotonic() - start < DRAIN_LIMIT:
            executor.spin_once(timeout_sec=0.05)
            if self.received != last:
                last, quiet_since = self.received, time.monotonic()
        return status, reason

    def close(self) -> None:
        """Finish the bag. The teardown watchdog (process.py) is paused meanwhile: finishing takes what the
        data takes, and a recording is never cut short by it."""
        gaps = self.gaps()
        try:
            with teardown_paused():
                self.writer.add_metadata(
                    bag.GAPS_METADATA, {topic: str(sent - recorded) for topic, (sent, recorded) in gaps.items()}
                )
                self.writer.close()
        except bag.OutputError as e:
            self.get_logger().error(str(e))
        for topic, (sent, recorded) in gaps.items():
            self.get_logger().error(f"{topic}: {sent - recorded} of the {sent} messages sent are not in the bag")
        counts = ", ".join(f"{t.name} {t.count}" for t in self.writer.topics.values())
        self.get_logger().info(f"wrote {self.output} ({counts})")


def main(argv=None) -> int:
    from .process import run_node

    return run_node(RecorderNode, argv)


if __name__ == "__main__":
    from .process import exit_process

    exit_process(main())
