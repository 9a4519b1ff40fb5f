"""loop_container: the loop's nodes in one process, on one executor, in the manner of ``component_container``.

``ros2 run avc_ros loop_container --ros-args --params-file F`` hosts the nodes
its parameter ``nodes`` names (default ``plant_node,controller_node``): the
same classes ``ros2 run avc_ros plant_node`` runs, each with its own name,
parameters (its section of the file), topics, diagnostics and lifecycle. They
still talk over their topics; in one process the middleware delivers those
messages without crossing a process boundary, and one executor thread runs
every callback, so a state sample is answered without a context switch to
another process. The container's own node, ``loop_container``, holds the
process's parameters: ``executor`` and the opt-in real-time knobs
(``realtime_priority``, ``cpu_affinity``, ``lock_memory``; see
:mod:`avc_ros.nodes.realtime`), which it reports in its diagnostics
(``avc_ros: loop_container``) and which the plant repeats in its own.

The process ends when the plant ends (its duration, a fault, the lifecycle
shutdown), or on SIGINT/SIGTERM; its status is the plant's (or, without a
plant, the first hosted node's). The nodes are closed in order, the plant
first: zero force and its final diagnostics before anything else stops.
"""

from __future__ import annotations

from rclpy.node import Node
from rclpy.task import Future

from .. import interfaces as ifc
from ..config import ConfigError
from ..core.plugins import load_target
from . import intra, realtime
from .parameters import declare_section
from .process import spin_until_done, steady_clock, wait_for_acks
from .qos import stream_qos
from .stats import diagnostic_array, write_sent_counts

#: The nodes a container can host: name -> "module:class".
HOSTABLE = {
    "plant_node": "avc_ros.nodes.plant_node:PlantNode",
    "controller_node": "avc_ros.nodes.controller_node:ControllerNode",
    "identifier_node": "avc_ros.nodes.identifier_node:IdentifierNode",
}


def node_class(name: str):
    return load_target(HOSTABLE[name])


def parse_nodes(text: str) -> list[str]:
    """The ``nodes`` parameter as a list; raises ConfigError for an unknown, repeated or missing node."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    where = f"node loop_container: nodes = {text!r}"
    if not names:
        raise ConfigError(f"{where}: names no node (hostable: {', '.join(HOSTABLE)})")
    for n in names:
        if n not in HOSTABLE:
            raise ConfigError(f"{where}: {n!r} is not a hostable node (hostable: {', '.join(HOSTABLE)})")
    if len(set(names)) != len(names):
        raise ConfigError(f"{where}: names a node twice")
    # the plant first: it is the primary (the process ends with it) and is closed first
    return sorted(names, key=lambda n: n != "plant_node")


class LoopContainer(Node):
    """The container's own node: its parameters, its diagnostics; ``done`` is completed by signals only."""

    def __init__(self):
        super().__init__("loop_container")
        self.p = declare_section(self, "loop_container")
        self.names = parse_nodes(self.p["nodes"])
        self.executor_kind = self.p["executor"]
        self.done = Future()
        self.rt: dict = {}
        self.intra = None  # the hosted nodes' intra-process delivery (nodes/intra.py), when on
        self.diag_sent = 0
        from diagnostic_msgs.msg import DiagnosticArray

        self.pub_diag = self.create_publisher(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC, stream_qos(100, True))
        self.create_timer(1.0, self.on_diagnostics_timer, clock=steady_clock())

    def apply_realtime(self) -> None:
        """The real-time knobs (nodes/realtime.py): SCHED_FIFO and mlockall in realtime timing mode only (a lockstep
        run is paced by its messages, and a FIFO loop there would only take the CPU from the identifier and the
        recorder); the CPU affinity in either mode."""
        log = self.get_logger()
        rt = self.p["timing_mode"] == "realtime"
        self.rt = realtime.apply(
            self.p["realtime_priority"] if rt else 0,
            self.p["cpu_affinity"],
            self.p["lock_memory"] and rt,
            log.info,
            log.warning,
            log.error,
        )

    def on_diagnostics_timer(self) -> None:
        intra.in_slack(self.intra, self.publish_diagnostics)

    def publish_diagnostics(self) -> None:
        refused = any(str(v).startswith(("refused", "demoted")) for v in self.rt.values())
        self.diag_sent += 1
        values = {"nodes": ",".join(self.names), "executor": self.executor_kind, **realtime.status}
        values["intra_process"] = self.intra is not None
        if self.intra is not None:
            values.update(self.intra.counts)
        values[f"sent {self.pub_diag.topic_name}"] = self.diag_sent  # for the recorder's gap count
        text = "a real-time setting was refused" if refused else "hosting " + ", ".join(self.names)
        self.pub_diag.publish(diagnostic_array(self, "avc_ros: loop_container", 1 if refused else 0, text, values))

    def close(self) -> None:
        self.publish_diagnostics()
        write_sent_counts(self.get_fully_qualified_name(), {self.pub_diag.topic_name: self.diag_sent})
        wait_for_acks([self.pub_diag])


def build():
    """The container and its nodes, for :func:`avc_ros.nodes.process.run_nodes`."""
    container = LoopContainer()
    hosted = []
    delivery = intra.enable() if container.p["intra_process"] and len(container.names) > 1 else None
    try:
        for name in container.names:
            hosted.append(node_class(name)())
            hosted[-1].shares_process = len(container.names) > 1
    except BaseException:
        for node in hosted:
            node.destroy_node()
        container.destroy_node()
        raise
    finally:
        intra.disable()
    if delivery is not None:
        delivery.connect()
        container.intra = delivery
    nodes = [*hosted, container]
    primary = hosted[0]
    # once every node (and the middleware's threads) exists, so that all of them get the settings, and with a plant
    # only at its activation: the driver's configure before it ran 0.2 s of CPU without sleeping on a busy machine,
    # and RLIMIT_RTTIME demoted the loop before its first sample
    if hasattr(primary, "before_activation"):
        primary.before_activation = container.apply_realtime
    else:
        container.apply_realtime()

    def run(executor):
        # until the primary ends; another hosted node that ends with a failure ends the process too
        watched = [n for n in hosted if n is not primary]
        if delivery is not None:
            delivery.attach(executor)
        failed = (lambda: delivery.failure is not None) if delivery is not None else (lambda: False)
        while not primary.done.done():
            spin_until_done(executor, primary.done, until=lambda: failed() or any(n.done.done() for n in watched))
            if delivery is not None:
                delivery.raise_failure()  # a callback that raised, as it would have out of the executor
            for n in watched:
                if n.done.done() and n.done.result()[0] != ifc.EXIT_OK:
                    return n.done.result()
                if n.done.done():
                    watched.remove(n)
        return primary.done.result()

    return nodes, container.executor_kind, run


def main(argv=None) -> int:
    from .process import run_nodes

    return run_nodes(build, argv)


if __name__ == "__main__":
    from .process import exit_process

    exit_process(main())
