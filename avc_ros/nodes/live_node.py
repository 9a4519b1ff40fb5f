"""live_node: the graph's topics, live, on a Foxglove WebSocket server (see :mod:`avc_ros.net.live`).

Subscriptions are raw (the serialized CDR goes to the server as it came: no
deserialization), BEST_EFFORT and VOLATILE: the publishers never repair or wait
for this node, so a live view that falls behind loses samples and the graph
does not notice. Each message is forwarded with its receive time (the system
clock) as log time, subject to the topic's rate limit (``rate_limits``).
Diagnostics (1 Hz) count per topic what was forwarded, rate-limited and
skipped for want of a subscribed client, the SDK's reports of client queues
that overflowed (their oldest messages dropped) and of clients it disconnected
for being too slow, and this process's CPU time per received message.

The clients get and set the graph's ROS parameters (``controller_node.omega_n``)
through the nodes' own parameter services, and call the graph's Trigger services
(``/identifier_node/restart``) (:mod:`avc_ros.nodes.live_params`).

Parameters: host, port, topics, rate_limits, backlog, time_base, parameters_file, executor
(the ``live_node`` section of :data:`avc_ros.config.SCHEMA`).
"""

from __future__ import annotations

import time
from pathlib import Path

from .. import interfaces as ifc
from ..config import ConfigError
from .base import AvcNode
from .live_params import GraphParameters, GraphServices
from .messages import message_class
from .process import steady_clock


def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=100,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


class LiveNode(AvcNode):
    def __init__(self):
        super().__init__("live_node")
        from ..net import live

        where = "node live_node"
        p = self.p
        reference = None
        if p["parameters_file"]:
            from ..config import load_config

            try:
                reference = live.reference_of_config(load_config(Path(p["parameters_file"])))
            except ConfigError as e:
                raise ConfigError(f"{where}: parameters_file = {p['parameters_file']!r}: {e}") from None
        self.wanted = {}
        for name in (t.strip() for t in p["topics"].split(",")):
            if name:
                self.wanted[ifc.absolute(name)] = ifc.GRAPH_TOPICS.get(ifc.absolute(name))
        # the contract's topics are channels before the server listens: no client sees one appear while it
        # connects (only a topic whose type the graph tells later is added then)
        known = [(name, msgtype, None) for name, msgtype in self.wanted.items() if msgtype is not None]
        self.graph_parameters = GraphParameters(self)  # the clients' parameter requests, on the graph's nodes
        try:
            limits = live.parse_rate_limits(p["rate_limits"], where)
            self.bridge = live.LiveBridge(p["host"], p["port"], limits, p["backlog"], reference, topics_first=known,
                                          parameters=self.graph_parameters, services=True,
                                          connection_graph=True, time_base=p["time_base"])  # fmt: skip
        except live.LiveError as e:
            raise ConfigError(f"{where}: {e}") from None
        self.graph_parameters.on_change = self.bridge.publish_parameters
        self.graph_services = GraphServices(self, self.bridge, self.graph_parameters)  # identifier restart, ...
        self.subs = {}
        self.discovery = self.create_timer(0.2, self.discover, clock=steady_clock())
        self.discover()
        self.get_logger().info(
            f"serving {len(self.wanted)} topics on ws://{p['host']}:{self.bridge.bound_port} "
            f"(Foxglove, subprotocol {' or '.join(live.SUBPROTOCOLS)})"
        )

    def discover(self) -> None:
        """Subscribe to each wanted topic once its type is known (from the contract or the graph) and a publisher
        of it is on the graph.

        The subscriptions are best effort, and a best-effort reader drops what a writer sends before the reader
        has matched it. A reader created after its participant has discovered the writer matches it at once,
        before the writer can learn of the reader; one created earlier may match it only after the writer has
        started sending (in lockstep, right after the plant counts its subscribers: the live node missed up to 37
        of the 566 states of a 0.5 s run). So a topic is subscribed only once its publisher is known."""
        if len(self.subs) == len(self.wanted):
            self.discovery.cancel()
            return
        graph = dict(self.get_topic_names_and_types())
        for name, msgtype in self.wanted.items():
            if name in self.subs or not self.count_publishers(name):
                continue
            if msgtype is None:
                types = graph.get(name)
                if not types:
                    continue
                msgtype = types[0]
            topic = self.bridge.add_topic(name, msgtype)
            self.subs[name] = self.create_subscription(
                message_class(msgtype),
                name,
                lambda data, t=topic, forward=self.bridge.forward, now=time.time_ns: forward(t, data, now()),
                _qos(),
                raw=True,
            )

    def publish_diagnostics(self) -> None:
        values = {"port": self.bridge.bound_port, **self.bridge.counts()}
        dropped = values["client_queue_overflows"] + values["clients_disconnected_slow"]
        level, text = (1, "a client was too slow: messages dropped for it") if dropped else (0, "serving")
        self.send_diagnostics(level, text, values)

    def close(self) -> None:
        super().close()
        self.bridge.close()


def main(argv=None) -> int:
    from .process import run_node

    return run_node(LiveNode, argv)


if __name__ == "__main__":
    from .process import exit_process

    exit_process(main())
