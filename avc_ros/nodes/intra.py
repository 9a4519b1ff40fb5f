"""Intra-process delivery between the nodes one container hosts (rclcpp's ``use_intra_process_comms``).

rclpy has no intra-process communication: between two nodes of one process a
message still goes through the middleware (Fast DDS's intra-process path: its
history, its listener, the executor's take), and every ``publish`` also
delivers to the other processes' readers (the identifier, the recorder), over
shared memory, before it returns. On the loop's critical path (state to the
controller, force back to the plant) that is most of the latency: measured in
the composed layout, ``publish`` of the state took 91 us median and 275 us at
p99, the force 39 / 236 us.

With intra-process delivery (``loop_container``'s ``intra_process``, on by
default) a message one hosted node sends on a topic another hosted node
subscribes to is handed to that subscription's callback, as the same
serialized bytes, through the executor (a task, ``create_task``, runs the
queued deliveries: the callback runs after the sending callback returns, in the
order sent, as a subscription callback would; never re-entrantly). Everything else is as before:

- Every message is still published on its topic for the other processes (the
  recorder records exactly what was sent, and a node in another process sees
  the same stream). While the plant holds the loop (:meth:`IntraProcess.hold`,
  realtime with the controller hosted: from the publication of sample k until
  its force is in), those
  publications are queued and go out, in order, when it lets go
  (:meth:`IntraProcess.release`): the middleware's work then no longer
  delays the force.
- A hosted subscription makes its middleware subscription only when its
  topic has a publisher outside the hosted nodes (a driver or a controller in
  another process, a replay): at :meth:`IntraProcess.connect` when no hosted
  node publishes the topic, otherwise as soon as such a publisher is
  discovered (checked every ``POLL`` s). Without that, every message of a
  hosted publisher would arrive twice, once over the middleware. Once the
  middleware subscription exists, the copies of what arrived intra-process
  are recognised (same bytes) and dropped (``intra_duplicates``).

A node constructed outside a container (``ros2 run avc_ros plant_node``) has
no intra-process delivery: :func:`current` is None and nothing changes.
"""

from __future__ import annotations

import sys
import traceback
from collections import deque
from collections.abc import Callable

_current: IntraProcess | None = None


def current() -> IntraProcess | None:
    """The delivery of the container constructing nodes now, or None (a node on its own)."""
    return _current


class Subscriber:
    """One hosted subscription: its callback, and the copies it got intra-process that the middleware may
    deliver again."""

    __slots__ = ("callback", "pending", "local_only")

    def __init__(self, callback: Callable[[bytes], None]):
        self.callback = callback
        self.pending: dict[bytes, int] = {}  # payload -> times delivered intra-process, not yet seen over DDS
        self.local_only = True  # no middleware subscription (yet): nothing arrives twice

    def remember(self, data: bytes) -> None:
        if self.local_only:
            return
        self.pending[data] = self.pending.get(data, 0) + 1
        if len(self.pending) > 256:  # copies the middleware never delivered (best effort): forget the oldest
            del self.pending[next(iter(self.pending))]

    def is_copy(self, data: bytes) -> bool:
        """A middleware delivery of a message this subscription already got intra-process (dropped)."""
        n = self.pending.get(data)
        if not n:
            return False
        if n == 1:
            del self.pending[data]
        else:
            self.pending[data] = n - 1
        return True


class IntraProcess:
    """The intra-process delivery of one container: hosted publishers, subscribers, the executor."""

    POLL = 1.0  # s (wall) between checks for a publisher outside the hosted nodes
    BUDGET = 16  # deliveries one executor task runs (a lockstep sample is four)

    def __init__(self):
        self.subscribers: dict[tuple[str, type], list[Subscriber]] = {}
        self.publishers: set[tuple[str, type]] = set()
        self.node_names: set[str] = set()  # fully qualified names of the hosted nodes
        self.executor = None
        self.queue: deque = deque()  # (callback, bytes) to run, in order (drained by _drain tasks)
        self.scheduled = False  # a _drain task is queued in the executor (or running)
        self.held = False
        self.deferred: list[tuple[object, object]] = []  # (publisher, message) held back from the middleware
        self.paced = False  # a real-time loop runs: periodic work waits for the slack after a sample (in_slack)
        self.slack_jobs: deque = deque()
        self.connectors: list[Callable[[], None]] = []
        self.failure: BaseException | None = None
        self.counts = {"intra_deliveries": 0, "intra_duplicates": 0}

    # -- set-up ----------------------------------------------------------------------------
    def add_node(self, node) -> None:
        self.node_names.add(node.get_fully_qualified_name())

    def advertise(self, topic: str, cls: type) -> None:
        self.publishers.add((topic, cls))

    def subscribe(self, topic: str, cls: type, callback: Callable[[bytes], None]) -> Subscriber:
        sub = Subscriber(callback)
        self.subscribers.setdefault((topic, cls), []).append(sub)
        return sub

    def on_connect(self, connector: Callable[[], None]) -> None:
        """``connector()`` runs at :meth:`connect`, once every hosted node exists."""
        self.connectors.append(connector)

    def connect(self) -> None:
        for connector in self.connectors:
            connector()
        self.connectors = []

    def attach(self, executor) -> None:
        self.executor = executor
        if self.queue:  # deliveries before the executor was attached
            self.scheduled = True
            executor.create_task(self._drain)

    def has_local_publisher(self, topic: str, cls: type) -> bool:
        return (topic, cls) in self.publishers

    def is_hosted(self, info) -> bool:
        """An endpoint (rclpy TopicEndpointInfo) of a hosted node."""
        ns = info.node_namespace.rstrip("/")
        return f"{ns}/{info.node_name}" in self.node_names

    def local_subscriber_count(self, topic: str, cls: type) -> int:
        """Hosted subscriptions of the topic that have no middleware subscription (the middleware's count
        does not include them)."""
        return sum(s.local_only for s in self.subscribers.get((topic, cls), ()))

    # -- delivery ----------------------------------------------------------------------------
    def deliver(self, topic: str, cls: type, data) -> bool:
        """Hand ``data`` to the hosted subscribers of the topic, through the executor; whether there were any."""
        subs = self.subscribers.get((topic, cls))
        if not subs:
            return False
        if not isinstance(data, bytes):
            from rclpy.serialization import serialize_message

            data = serialize_message(data)
        for sub in subs:
            sub.remember(data)
            self.queue.append((sub.callback, data))
        if not self.scheduled and self.executor is not None:
            self.scheduled = True
            self.executor.create_task(self._drain)
        self.counts["intra_deliveries"] += len(subs)
        return True

    def _drain(self) -> None:
        """Run queued deliveries in order, those they queue too, up to ``BUDGET``; then leave the executor
        its other events (timers, the middleware) and go on in a new task. One task for a sample's
        deliveries, not one each: a task costs about 6 us of the loop's thread (lockstep profile: 13 % of
        the loop process in the task machinery)."""
        for _ in range(self.BUDGET):
            if not self.queue:
                break
            callback, data = self.queue.popleft()
            self._run(callback, data)
        if self.queue:
            self.executor.create_task(self._drain)
        else:
            self.scheduled = False

    def _run(self, callback, data) -> None:
        # an exception escaping a task ends the process in the EventsExecutor of these wheels (a crash, not a
        # traceback): keep the first, which the container raises from its spin loop
        try:
            callback(data)
        except BaseException as e:  # noqa: BLE001 - re-raised by the container (raise_failure)
            if self.failure is None:
                self.failure = e
                traceback.print_exception(e, file=sys.stderr)

    def raise_failure(self) -> None:
        if self.failure is not None:
            raise self.failure

    def hold(self) -> None:
        """Queue the hosted nodes' middleware publications until :meth:`release`."""
        self.held = True

    def release(self) -> None:
        """Publish what :meth:`hold` queued, in the order it was sent."""
        self.held = False
        deferred, self.deferred = self.deferred, []
        for pub, msg in deferred:
            pub.publish(msg)

    def in_slack(self, job: Callable[[], None]) -> None:
        """Run ``job`` (periodic work: diagnostics, graph queries) now, or, while a real-time loop runs, in the
        slack after a sample's force is in (:meth:`idle`), so that it does not delay a sample."""
        if self.paced:
            self.slack_jobs.append(job)
        else:
            job()

    def idle(self) -> None:
        """The loop has answered its sample: one waiting job (one per sample, so that they spread)."""
        if self.slack_jobs:
            self.slack_jobs.popleft()()

    def stop_pacing(self) -> None:
        self.paced = False
        while self.slack_jobs:
            self.slack_jobs.popleft()()


def in_slack(delivery: IntraProcess | None, job: Callable[[], None]) -> None:
    """``job`` in the slack of ``delivery``'s loop (:meth:`IntraProcess.in_slack`), or now without one."""
    if delivery is None:
        job()
    else:
        delivery.in_slack(job)


def enable() -> IntraProcess:
    """Nodes constructed from now on (until :func:`disable`) share this delivery."""
    global _current
    _current = IntraProcess()
    return _current


def disable() -> None:
    global _current
    _current = None
