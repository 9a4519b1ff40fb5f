"""replay_node: publishes a recording's messages with their recorded timing (``avc replay`` runs it).

Any rosbag2 MCAP recording whose message types are installed can be replayed:
a bag directory (metadata.yaml plus .mcap) or a bare .mcap file, also one cut
short (everything before the damage is replayed). Messages go out as the
recorded CDR bytes on their recorded log (receive) times, divided by ``rate``;
``clock`` publishes ``/clock`` from those times, every ``clock_period`` s of
recorded time, for nodes with ``use_sim_time``. ``topics`` selects and
``remap`` renames topics. With ``wait_for_subscribers`` the replay starts once
that many nodes subscribe to the replayed topics (so that nothing is published
before a node under test listens). Publishers are reliable with a deep queue
(TRANSIENT_LOCAL on the graph's per-sample streams, as the graph offers them).

A replay does not wait for its readers, as ``ros2 bag play`` does not: a reader
whose process stalls for longer than a publisher's queue (2000 messages) loses
what it did not acknowledge. With ``lossless`` the replay waits, every
:data:`LOSSLESS_BATCH` messages, until every reliable reader has acknowledged all
it was sent (at most ``wait_timeout`` s), and its schedule moves on by the time
waited: a reader that falls behind slows the replay instead of losing samples
(a reader whose own queue is KEEP_LAST can still drop what it has acknowledged
but not taken; the graph's lockstep subscriptions are KEEP_ALL).

Parameters: bag (path), rate (1.0), topics ("" = all; comma-separated),
remap ("" or "FROM:=TO,..."), clock (false), clock_period (0.01 s), loop
(false), wait_for_subscribers (0), wait_timeout (30 s), into_run (false), lossless (false), executor.

A ROS domain an ``avc run`` holds is refused unless ``into_run`` is set; a free one is held (as a run holds
it) while the replay publishes, so that a run started meanwhile takes another domain.
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from rclpy.task import Future

from .. import bag
from .. import interfaces as ifc
from ..analysis import replay
from ..config import ConfigError
from ..net.domains import DomainLock
from .messages import message_class, stamp_of_ns
from .parameters import declare_section
from .process import wait_for_acks
from .qos import stream_qos

#: messages between two waits for the readers' acknowledgements with ``lossless`` (well inside the publishers'
#: 2000-deep queues)
LOSSLESS_BATCH = 500


class ReplayNode(Node):
    def __init__(self, parameter_overrides=None):
        super().__init__("replay_node", parameter_overrides=parameter_overrides or [])
        where = "node replay_node"
        p = declare_section(self, "replay_node")
        path, topics, remaps = p["bag"], p["topics"], p["remap"]
        self.rate, self.clock, self.clock_period, self.loop = p["rate"], p["clock"], p["clock_period"], p["loop"]
        self.wait_subscribers, self.wait_timeout = p["wait_for_subscribers"], p["wait_timeout"]
        self.executor_kind = p["executor"]
        self.lossless = p["lossless"]
        self.waited_acks = 0.0  # s the lossless replay waited for acknowledgements
        if not path:
            raise ConfigError(f"{where}: bag = '': name the bag directory or .mcap file to replay")
        self.domain_lock = claim_replay_domain(self.context.get_domain_id(), p["into_run"])
        try:
            selected = [t.strip() for t in topics.split(",") if t.strip()]
            renames = replay.parse_remaps(r.strip() for r in remaps.split(",") if r.strip())
            rec = bag.read_recording(path, selected or None)
            self.plan = replay.plan_replay(rec, selected, renames)
            self.due = replay.due_times(self.plan, float(self.rate))
        except bag.BagError as e:
            raise ConfigError(str(e)) from None
        if rec.truncated:
            self.get_logger().warning(f"{rec.mcap_file} is cut short ({rec.error}); replaying what precedes it")
        if self.clock and ifc.CLOCK_TOPIC in self.plan.topics:
            raise ConfigError(f"{where}: clock = true, but {rec.mcap_file} has a {ifc.CLOCK_TOPIC} topic of its own")
        self.pubs = []
        for name, msgtype, latched in zip(self.plan.topics, self.plan.types, self.plan.transient_local, strict=True):
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                raise ConfigError(
                    f"{rec.mcap_file}: topic {name} has the message type {msgtype!r}, which is not installed"
                ) from None
            self.pubs.append(self.create_publisher(cls, name, stream_qos(2000, transient_local=latched)))
        if self.clock:
            from builtin_interfaces.msg import Time
            from rosgraph_msgs.msg import Clock

            self.pub_clock = self.create_publisher(Clock, ifc.CLOCK_TOPIC, stream_qos(10))
            self.Clock, self.Time = Clock, Time
        self.sent = dict.fromkeys(self.plan.topics, 0)
        self.done = Future()
        counts = ", ".join(f"{t} {n}" for t, n in self.plan.counts().items())
        self.get_logger().info(
            f"replaying {len(self.plan)} messages ({counts}) from {rec.mcap_file}, "
            f"{self.plan.duration_ns * 1e-9:.3f} s at rate {self.rate}"
        )

    def subscriber_nodes(self) -> int:
        """Distinct nodes that subscribe to any replayed topic."""
        nodes = set()
        for name in self.plan.topics:
            for info in self.get_subscriptions_info_by_topic(name):
                nodes.add((info.node_namespace, info.node_name))
        return len(nodes)

    def wait_for_graph(self) -> str:
        """'' when the wanted subscribers are there, else why not."""
        deadline = time.monotonic() + self.wait_timeout
        while self.subscriber_nodes() < self.wait_subscribers:
            if self.done.done():
                return "stopped while waiting for subscribers"
            if time.monotonic() > deadline:
                return f"{self.subscriber_nodes()} of {self.wait_subscribers} subscribers after {self.wait_timeout} s"
            time.sleep(0.05)
        if self.wait_subscribers:
            time.sleep(0.2)  # let the matched readers' acknowledgements settle before the first sample
        return ""

    def play_once(self) -> bool:
        """One pass through the recording; False if stopped before the end."""
        plan, due, pubs = self.plan, self.due, self.pubs
        n = len(plan)
        clock_every = int(round(self.clock_period * 1e9))
        next_clock = None
        start = time.perf_counter()
        i = 0
        while i < n:
            if self.done.done():
                return False
            now = time.perf_counter() - start
            if due[i] > now:
                time.sleep(min(due[i] - now, 0.05))
                continue
            j = int(np.searchsorted(due, now, side="right"))
            if self.lossless:
                j = min(j, (i // LOSSLESS_BATCH + 1) * LOSSLESS_BATCH)  # up to the next batch boundary
            for k in range(i, j):
                if self.clock and (next_clock is None or plan.log_ns[k] >= next_clock):
                    sec, nsec = stamp_of_ns(int(plan.log_ns[k]))
                    self.pub_clock.publish(self.Clock(clock=self.Time(sec=sec, nanosec=nsec)))
                    next_clock = int(plan.log_ns[k]) + clock_every
                topic = plan.topic_index[k]
                pubs[topic].publish(plan.data[k])
                self.sent[plan.topics[topic]] += 1
            i = j
            if self.lossless and i % LOSSLESS_BATCH == 0 and i < n:
                start += self.wait_for_readers()
        return True

    def wait_for_readers(self) -> float:
        """Wait until every reliable reader has acknowledged everything sent (``lossless``); returns the s waited.
        Raises RuntimeError when a reader has not within ``wait_timeout`` s (a lossless replay cannot go on)."""
        from rclpy.duration import Duration

        t0 = time.perf_counter()
        for pub in self.pubs:
            if not pub.wait_for_all_acked(Duration(seconds=self.wait_timeout)):
                raise RuntimeError(
                    f"lossless replay: a reader of {pub.topic_name} acknowledged nothing for {self.wait_timeout} s"
                )
        waited = time.perf_counter() - t0
        self.waited_acks += waited
        return waited

    def run(self, executor):
        why = self.wait_for_graph()
        if why:
            return (ifc.EXIT_OK, why) if self.done.done() else (ifc.EXIT_FAULT, f"replay did not start: {why}")
        passes = 0
        try:
            while self.play_once():
                passes += 1
                if not self.loop:
                    break
        except RuntimeError as e:  # a lossless replay whose reader stopped acknowledging
            return ifc.EXIT_FAULT, str(e)
        if self.done.done():
            return self.done.result()
        return ifc.EXIT_OK, f"replayed {self.plan.source} {passes} time(s)"

    def close(self) -> None:
        wait_for_acks(self.pubs)
        self.get_logger().info("sent " + ", ".join(f"{t} {n}" for t, n in self.sent.items()))
        if self.lossless:
            self.get_logger().info(f"lossless: waited {self.waited_acks:.3f} s for the readers' acknowledgements")
        if self.domain_lock is not None:
            self.domain_lock.release()


def claim_replay_domain(domain_id: int, into_run: bool) -> DomainLock | None:
    """The run lock of the replay's ROS domain (:class:`avc_ros.net.domains.DomainLock`), held while it replays, so
    that no ``avc run`` starts into it; None with ``into_run`` when a run holds it. Raises ConfigError (one line,
    exit status 2) when a run holds it and ``into_run`` is false: a replay there would publish states, commands
    and the plant's diagnostics into the run, take over its controller and hide its plant."""
    lock = DomainLock(domain_id)
    if lock.acquire():
        return lock
    if into_run:
        return None
    raise ConfigError(
        f"node replay_node: ROS domain {domain_id} is held by an avc run (pid {lock.holder()}): a replay would "
        "publish into that run; set ROS_DOMAIN_ID to another domain, or into_run (avc replay --into-run) to "
        "publish there anyway"
    )


def main(argv=None, parameter_overrides=None) -> int:
    from .process import run_node

    return run_node(lambda: ReplayNode(parameter_overrides), argv)


if __name__ == "__main__":
    from .process import exit_process

    exit_process(main())
