"""The base of the graph's nodes: parameters from the schema, the exit Future, the throttle, the final flush."""

from __future__ import annotations

from rclpy.node import Node
from rclpy.task import Future

from .. import interfaces as ifc
from . import intra, messages
from .parameters import SchemaParameters, declare_section
from .process import spin_until_done, steady_clock, wait_for_acks
from .qos import stream_qos
from .stats import Throttle, diagnostic_array, write_sent_counts


def source_values() -> dict:
    """Who sends a status: ``run_id`` (the ``avc run`` it belongs to, :data:`avc_ros.interfaces.RUN_ID_ENV`; ""
    outside one) and ``process`` (host and pid). A replayed or foreign status differs in one of them."""
    import os
    import socket

    return {"run_id": os.environ.get(ifc.RUN_ID_ENV, ""), "process": f"{socket.gethostname()} pid {os.getpid()}"}


class AvcNode(SchemaParameters, Node):
    """A node whose parameters are the schema section of its name (:data:`avc_ros.config.SCHEMA`).

    Parameters in ``RUNTIME`` may be set while the node runs (``ros2 param set``): they are checked by the
    schema, ``self.p`` is updated and ``apply_parameters`` makes them take effect; the others are read-only.

    Provides what :func:`avc_ros.nodes.process.run_node` needs: ``executor_kind``,
    ``done`` (completed with ``(status, reason)``), ``run`` and ``close``.
    ``publish_diagnostics`` (which subclasses implement) runs at 1 Hz on the
    wall clock and publishes through ``send_diagnostics``; subclasses add the
    publishers to wait for at exit to ``flush_publishers``. Messages sent with
    ``send`` are counted per topic, and every diagnostics message carries the
    counts (``sent TOPIC``, including itself), so that a recording can be
    checked for loss against what was published.
    """

    RUNTIME: frozenset = frozenset()
    #: set by a container that hosts the node with others: process-wide settings (niceness) are not its own
    shares_process: bool = False

    def __init__(self, name: str):
        super().__init__(name)
        #: the container's intra-process delivery when hosted with other nodes (nodes/intra.py), else None
        self.intra = intra.current()
        if self.intra is not None:
            self.intra.add_node(self)
        self.p = declare_section(self, name, self.RUNTIME)
        self.watch_parameters(name, self.p)
        self.executor_kind = self.p["executor"]
        self.done = Future()
        self.warn = Throttle()
        from diagnostic_msgs.msg import DiagnosticArray

        self.sent: dict = {}
        self.topic_of: dict = {}
        self.pub_diag = self.publisher(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC, stream_qos(100, transient_local=True))
        self.create_timer(1.0, self.on_diagnostics_timer, clock=steady_clock())
        self.flush_publishers = [self.pub_diag]
        messages.prepare_shapes()

    def publisher(self, cls, topic: str, qos):
        """A publisher whose messages ``send`` counts."""
        pub = self.create_publisher(cls, topic, qos)
        self.sent[pub] = 0
        self.topic_of[pub] = pub.topic_name  # resolved; the property asks rcl each time
        if self.intra is not None:
            self.intra.advertise(pub.topic_name, cls)
        return pub

    def send(self, pub, msg) -> None:
        """Publish ``msg`` (a message, or its serialized bytes); hosted in a container, first hand it to the
        hosted subscribers of the topic, and queue the publication while the plant holds the loop."""
        self.sent[pub] += 1
        intra = self.intra
        if intra is not None:
            intra.deliver(self.topic_of[pub], pub.msg_type, msg)
            if intra.held:
                intra.deferred.append((pub, msg))
                return
        pub.publish(msg)

    def on_diagnostics_timer(self) -> None:
        intra.in_slack(self.intra, self.publish_diagnostics)

    def send_diagnostics(self, level: int, message: str, values: dict) -> None:
        """This node's status (named ``avc_ros: NODE``) with ``values`` and the per-topic sent counts."""
        self.sent[self.pub_diag] += 1
        values = {**values, **source_values(), **{f"sent {pub.topic_name}": n for pub, n in self.sent.items()}}
        self.pub_diag.publish(diagnostic_array(self, f"avc_ros: {self.get_name()}", level, message, values))

    def run(self, executor):
        spin_until_done(executor, self.done)
        return self.done.result()

    def close(self) -> None:
        """Last diagnostics, then wait briefly until the subscribers have everything."""
        self.publish_diagnostics()
        self.flush()

    def flush(self) -> None:
        """At the end (after the final diagnostics): the sent counts to avc run (:func:`.stats.write_sent_counts`),
        then wait briefly until the subscribers have everything."""
        if self.intra is not None:
            self.intra.release()
        write_sent_counts(self.get_fully_qualified_name(), {self.topic_of[p]: n for p, n in self.sent.items()})
        wait_for_acks(self.flush_publishers)

    def publish_diagnostics(self) -> None:  # pragma: no cover - every node overrides it
        raise NotImplementedError
