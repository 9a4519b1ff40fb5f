"""plant_node: hosts the plant's driver (``sim``, ``udp`` or a third-party one) behind the safety limits.

Publishes the measured state (``avc/state``, with the force the actuator was
applying at the sample as the absorber cart's effort), the true disturbance
(``avc/disturbance_true``, when the driver knows it: a simulation) and
``/clock``; subscribes to ``avc/force_command``. Every force goes through
:class:`avc_ros.drivers.safety.SafeActuator` (force and slew limits, travel
limits that latch a fault until ``~/reset_fault`` is called, the command
watchdog), whichever driver is hosted. The driver follows the node's lifecycle, as
ros2_control's hardware components do: configure opens it, activate enables the
actuator at zero force, deactivate commands zero force and disables it, cleanup,
shutdown and error processing release it (on exit, on a fault and on Ctrl-C too).
The run's first sample is taken once the node is active and the graph connected.

While it is inactive (configured but not active, after a deactivation too),
the plant publishes the measured state at ``inactive_state_rate`` (wall clock),
marked ``header.frame_id = "inactive"`` (:data:`avc_ros.interfaces.INACTIVE_STATE_FRAME`)
with zero force, as ros2_control reads its hardware while inactive
(:meth:`PlantNode.on_inactive_tick`). Unconfigured (before configure, after
cleanup or error processing) the driver is released and nothing is published;
active and waiting for the graph, nothing either (with ``autostart`` the first
state a consumer sees is still the run's first sample): a sample-synchronous driver
(``sim``) is not read, so its time does not pass; one on its own clock (``udp``) is
read and written zero force every watch tick, which keeps the link alive and its
target's watchdog fed, and the states it delivers meanwhile are not the run's.

The timing modes (lockstep, realtime with a sample-synchronous driver, realtime
with a driver on its own clock) are in :mod:`avc_ros.nodes.plant_timing`; the
host loop (samples, command acceptance, the safety limits) is
:class:`avc_ros.drivers.host.HostLoop`, which the conformance checks drive too.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn

from .. import drivers
from .. import interfaces as ifc
from ..config import ConfigError
from ..drivers.base import DriverError
from ..drivers.host import HostLoop, SampleClock
from ..drivers.safety import SafetyLimits
from ..stamps import ns_of_time
from . import messages as m
from . import qos, realtime
from .base import AvcNode
from .lifecycle_client import parse_run_transition
from .plant_timing import PlantTiming
from .process import steady_clock
from .stats import LatencyStats, RateMeter


class PublisherWatch:
    """The publishers of one of the loop's topics, seen through the graph: how many there are now and the most
    seen during the run, with their nodes. Diagnostics keys ``PREFIX_publishers``, ``PREFIX_publishers_max``
    and ``PREFIX_publisher_nodes`` (the nodes at the most)."""

    def __init__(self, node, prefix: str, topic: str):
        self.node, self.prefix, self.topic = node, prefix, topic
        self.now = (0, "")
        self.most = (0, "")  # (count, their nodes) at the most seen during the run

    def check(self) -> tuple[int, str]:
        """How many publishers the topic has now, and their nodes (``/ns/name``, comma-separated)."""
        infos = self.node.get_publishers_info_by_topic(self.topic)
        names = ", ".join(sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos))
        most, most_names = self.most
        # a node's name can follow its endpoint in discovery (_NODE_NAME_UNKNOWN_): named later, when known
        if len(infos) > most or (len(infos) == most and "_UNKNOWN_" in most_names):
            self.most = (len(infos), names)
        self.now = (len(infos), names)
        return self.now

    def statistics(self) -> dict:
        p = self.prefix
        most, nodes = self.most
        return {f"{p}_publishers": self.now[0], f"{p}_publishers_max": most, f"{p}_publisher_nodes": nodes}


class PlantNode(PlantTiming, LifecycleNodeMixin, AvcNode):
    """A managed (lifecycle) node: configure opens the driver, activate lets the run start (once the graph is
    connected), deactivate, shutdown and errors command zero force. With ``autostart`` it takes the
    configure and activate transitions itself; ``avc run`` sets it false and performs them.

    The safety limits, the lockstep timeout and ``wait_for_subscribers`` may be set at run time
    (``ros2 param set``); a new limit applies from the next sample on. A safety limit may only be tightened:
    a value looser than its start-up one is refused (``TIGHTEN_ONLY``)."""

    RUNTIME = frozenset(
        ("force_limit", "slew_limit", "x1_limit", "x2_limit", "command_timeout", "lockstep_timeout")
        + ("wait_for_subscribers",)
    )
    TIGHTEN_ONLY = frozenset(f.name for f in dataclasses.fields(SafetyLimits))

    def __init__(self):
        AvcNode.__init__(self, "plant_node")
        LifecycleNodeMixin.__init__(self)
        self.guard_change_state()
        self.fault_pending = False
        p = self.p
        self.realtime = p["timing_mode"] == "realtime"
        try:
            self.driver = drivers.load(p["driver"])
        except DriverError as e:
            raise ConfigError(f"node plant_node: {e}") from None
        if not self.realtime and not self.driver.synchronous:
            raise ConfigError(
                f"node plant_node: driver = {p['driver']!r} runs on its own clock; timing_mode must be realtime"
            )
        self.host = HostLoop(self.driver, SafetyLimits.from_params(p), p["actuation_delay"])
        self.active = False
        self.h = p["sample_period"]
        self.clock = SampleClock(self.h, p["duration"])  # when samples are taken and waits given up

        sub_qos, pub_qos = qos.subscription_qos(p["timing_mode"]), qos.publisher_qos()
        from builtin_interfaces.msg import Time
        from geometry_msgs.msg import WrenchStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        self.Clock, self.Time = Clock, Time

        self.pub_state = self.publisher(JointState, ifc.STATE_TOPIC, pub_qos)
        self.pub_disturbance = self.publisher(WrenchStamped, ifc.DISTURBANCE_TOPIC, pub_qos)
        self.pub_clock = self.publisher(Clock, ifc.CLOCK_TOPIC, pub_qos) if p["publish_clock"] else None
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension

        self.pub_latency = self.publisher(Float64MultiArray, ifc.LATENCY_TOPIC, pub_qos)
        self.latency_msg = Float64MultiArray()
        self.latency_msg.layout.dim = [MultiArrayDimension(label=",".join(ifc.LATENCY_FIELDS), size=2, stride=2)]
        self.latency_batch = []  # (sample time, latency) pairs since the last latency message
        self.latency_sent = 0.0
        self.flush_publishers += [self.pub_state, self.pub_disturbance, self.pub_latency]
        self.sub_command = qos.StreamSubscription(
            self, WrenchStamped, ifc.COMMAND_TOPIC, self.on_command_message, sub_qos
        )
        self.create_service(Trigger, "~/reset_fault", self.on_reset)
        self.force_shape = m.shape("disturbance")

        # loop bookkeeping (the samples and commands themselves: self.host)
        self.started = False
        self.state_bytes = b""  # the newest sample's serialized state (re-sent as it is by the lockstep retry)
        self.secondary = None  # the newest sample's (sec, nsec, true disturbance, clock due) not yet published
        self.publish_wall = {}  # stamp ns -> monotonic publish time, for latency
        self.clock_every = max(1, int(round(p["clock_period"] / self.h)))
        self.next_clock_k = 0
        self.latency = LatencyStats()
        self.rate = RateMeter()
        self.counts = dict(retransmits=0, refused_transitions=0, foreign_transitions=0)
        self.run_brought_up = False  # a run's plant, configured and activated: any further transition is foreign
        self.foreign = ""  # the last foreign transition: which, when, requested by whom
        # not actuating: marked states published, driver reads that failed, commands that came while not running
        self.counts.update(inactive_states=0, inactive_read_errors=0, commands_while_inactive=0)
        self.fault = ""
        # every publisher of the loop's streams, counted and named: one each is expected (the controller's
        # commands, this plant's states, the identifier's estimates); a second is a rogue or another graph
        from rclpy.expand_topic_name import expand_topic_name

        def resolved(topic: str) -> str:
            return expand_topic_name(topic, self.get_name(), self.get_namespace())

        self.publisher_watches = [
            PublisherWatch(self, prefix, resolved(topic))
            for prefix, topic in (
                ("command", ifc.COMMAND_TOPIC),
                ("state", ifc.STATE_TOPIC),
                ("estimate", ifc.ESTIMATE_TOPIC),
                ("disturbance_estimate", ifc.DISTURBANCE_ESTIMATE_TOPIC),
            )
        ]

        self.create_timer(0.05, self.on_watch, clock=steady_clock())
        if p["inactive_state_rate"] > 0:
            self.create_timer(1.0 / p["inactive_state_rate"], self.on_inactive_tick, clock=steady_clock())
        self.tick_timer = None
        # realtime, hosted with the controller: the middleware publications wait for the sample's force. Not
        # when the force comes from another process: that controller needs the state published at once
        self.hold_loop = False
        # called once, at the first activation before the driver's (a container's real-time knobs: the start-up's
        # work, the driver's configure among it, runs before them at normal priority; a driver on its own clock
        # starts streaming at its activation, and mlockall must not hold its first samples back)
        self.before_activation = None
        mode = p["timing_mode"]
        self.get_logger().info(
            f"{mode} plant, h = {self.h} s, driver {self.driver.name}, "
            f"duration {p['duration'] or 'unbounded'} s, executor {self.executor_kind}"
        )
        if p["autostart"]:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ConfigError(f"node plant_node: driver {p['driver']!r}: {self.fault}")
            self.trigger_activate()

    # -- lifecycle ---------------------------------------------------------------------------
    def lifecycle_state(self) -> str:
        return self._state_machine.current_state[1]

    def guard_change_state(self) -> None:
        """``~/change_state`` answers a transition that is not available from the current state with
        success=false, as rclcpp does; rclpy in these wheels raises inside the service callback instead, which
        ends the process. Refusals are counted (``refused_transitions``)."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        service = self._service_change_state
        inner = service.callback

        def guarded(request, response):
            t = request.transition
            label, token = parse_run_transition(t.label)
            if token is not None:  # a run's request (avc run's lifecycle client): this plant's run only
                if token != os.environ.get(ifc.RUN_ID_ENV, "") or not token:
                    self.warn(
                        self.get_logger().warning,
                        f"refused lifecycle transition {label}: requested by another run ({token})",
                    )
                    self.counts["refused_transitions"] += 1
                    response.success = False
                    return response
                t.label = label
            available = self._state_machine.available_transitions
            match = [a for a in available if (t.label and t.label == a[1]) or (not t.label and t.id == a[0])]
            if not match:
                names = ", ".join(a[1] for a in available)
                self.warn(
                    self.get_logger().warning,
                    f"refused lifecycle transition {t.label or t.id}: not available in state "
                    f"{self.lifecycle_state()} (available: {names})",
                )
                self.counts["refused_transitions"] += 1
                response.success = False
                return response
            if self.run_brought_up:  # a run's plant: configure and activate were the run's, nothing since
                self.foreign_transition(match[0][1])
                response.success = False
                return response
            try:
                return inner(request, response)
            except (_rclpy.RCLError, RuntimeError) as e:  # a transition refused inside rcl: the node lives on
                self.warn(self.get_logger().warning, f"refused lifecycle transition {t.label or t.id}: {e}")
                self.counts["refused_transitions"] += 1
                response.success = False
                return response

        service.callback = guarded

    def foreign_transition(self, label: str) -> None:
        """A lifecycle transition requested (``~/change_state``) after a run brought the plant up: the run asked
        for none, so it is a fault: zero force, the run ends here (no second run into the same bag, no lockstep
        plant left waiting), counted (``foreign_transitions``) and named with the node(s) that have a client of
        the service (``foreign_transition``), which ``avc run`` reports as the fault ``foreign_transition``."""
        service = self._service_change_state.service_name
        who = ", ".join(self.service_clients(service)) or "a node that left the graph"
        t = self.host.sample.t if self.host.sample is not None else 0.0
        self.counts["foreign_transitions"] += 1
        self.foreign = f"{label} at t = {t:.4f} s, requested by {who}"
        reason = f"lifecycle transition {self.foreign}: not the run's; zero force, the run ends"
        self.get_logger().error(reason)
        self.stop_actuator()
        self.finish(ifc.EXIT_OK, reason)  # the run is analysed and ends with this fault (exit status 3)

    def service_clients(self, service: str) -> list[str]:
        """The nodes (``/ns/name``) that have a client of ``service`` now."""
        names = []
        for name, ns in self.get_node_names_and_namespaces():
            try:
                clients = self.get_client_names_and_types_by_node(name, ns)
            except Exception:  # noqa: BLE001 -- a node that left the graph meanwhile
                continue
            if any(c == service for c, _types in clients):
                names.append(f"{ns.rstrip('/')}/{name}")
        return sorted(names)

    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            if self.driver.state == "finalized":  # after cleanup or an error: a new run
                self.driver = drivers.load(self.p["driver"])
                self.host = HostLoop(self.driver, SafetyLimits.from_params(self.p), self.p["actuation_delay"])
                self.publish_wall.clear()
                self.next_clock_k = 0
                self.started = False
            self.driver.configure(self.p)
        except DriverError as e:
            self.fault = str(e)
            self.get_logger().error(f"configure: {e}")
            return TransitionCallbackReturn.FAILURE
        self.fault = ""
        self.get_logger().info(f"configured: driver {self.driver.name}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        if self.before_activation is not None:
            hook, self.before_activation = self.before_activation, None
            hook()
        try:
            self.driver.activate()  # the actuator enabled, at zero force until the run's first command
        except DriverError as e:
            self.fault = str(e)
            self.get_logger().error(f"activate: {e}")
            return TransitionCallbackReturn.FAILURE
        self.active = True
        # a run's plant (exit_on_fault: avc run manages it) is brought up once; a later transition is not the run's
        self.run_brought_up = self.p["exit_on_fault"]
        self.get_logger().info("active: the run starts once the graph is connected")
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.stop_ticking()
        self.stop_actuator()
        self.started = False
        if self.fault_pending:  # a fault: deactivating fails, into error processing (on_error)
            return TransitionCallbackReturn.ERROR
        self.get_logger().info("inactive: zero force")
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self.driver.shutdown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.stop_actuator()
        self.driver.shutdown()
        self.finish(ifc.EXIT_OK, "shut down through the lifecycle interface")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        """Error processing (a fault, or a transition callback that failed): zero force, the driver shut down;
        the node ends unconfigured, from which configure and activate start a new run."""
        self.active = False
        self.started = False
        self.stop_ticking()
        self.stop_actuator()
        try:
            self.driver.shutdown()
        except DriverError as e:
            self.get_logger().error(f"driver shutdown: {e}")
        self.fault_pending = False
        self.get_logger().error(
            f"error processing: {self.fault or 'a transition failed'}; zero force, unconfigured "
            "(configure and activate start a new run)"
        )
        return TransitionCallbackReturn.SUCCESS

    # -- start -----------------------------------------------------------------------------
    def graph_ready(self) -> bool:
        """The run starts when ``wait_for_subscribers`` nodes take the state, each of ``wait_for_nodes`` among
        them, and a controller is there."""
        need = self.p["wait_for_subscribers"]
        subscribers = self.pub_state.get_subscription_count()
        if self.intra is not None:  # hosted subscribers without a middleware subscription count too
            subscribers += self.intra.local_subscriber_count(self.topic_of[self.pub_state], self.pub_state.msg_type)
        if subscribers < need or self.count_publishers(self.sub_command.topic_name) < (1 if need else 0):
            return False
        named = {n.strip() for n in self.p["wait_for_nodes"].split(",") if n.strip()}
        if not named:
            return True
        ns = self.get_namespace()
        seen = {
            i.node_name
            for i in self.get_subscriptions_info_by_topic(self.pub_state.topic_name)
            if i.node_namespace == ns
        }
        if self.intra is not None:  # hosted nodes: their subscriptions may be hosted only
            seen |= {n.rsplit("/", 1)[1] for n in self.intra.node_names if (n.rsplit("/", 1)[0] or "/") == ns}
        return named <= seen

    # -- the sample ------------------------------------------------------------------------
    def publish_sample(self, s) -> None:
        host = self.host
        host.observe(s)
        ns = host.sample_ns
        sec, nsec = m.stamp_of_ns(ns)
        now = time.monotonic()
        applied = host.safety.applied if s.applied is None else s.applied
        self.state_bytes = m.encode_state(sec, nsec, s.state, applied)
        # first: it is on the loop's critical path. Hosted with the controller (intra-process), the state's
        # publication for the other processes waits until the sample's force is in (publish_secondary)
        if self.hold_loop:
            self.intra.hold()
        self.send(self.pub_state, self.state_bytes)
        f = self.driver.true_disturbance()
        clock = self.pub_clock is not None and host.k >= self.next_clock_k
        if clock:
            self.next_clock_k = host.k + self.clock_every
        if self.secondary is not None:  # the previous sample's are still pending (its command did not come)
            self.send_secondary()
        self.secondary = (sec, nsec, f, clock)
        if not self.realtime:
            self.publish_secondary()
        # realtime: after the command (on_command), so that the controller's answer does not wait for them
        self.publish_wall[ns] = now
        if len(self.publish_wall) > 256:
            self.publish_wall.pop(next(iter(self.publish_wall)))
        self.clock.published(now)
        self.rate.tick()
        if host.safety.fault and not self.fault:
            self.warn(self.get_logger().error, f"travel fault: {host.safety.fault}; zero force until ~/reset_fault")

    # -- not actuating ---------------------------------------------------------------------
    def on_inactive_tick(self) -> None:
        """While the node is inactive (the driver configured but not active): the driver's newest measurement,
        published on the state topic marked as not actuating (``frame_id`` :data:`ifc.INACTIVE_STATE_FRAME`),
        with the force the driver reports applying (zero: the actuator is off). Not observed by the host loop:
        no sample count, no travel check (nothing is actuated). A read that fails is counted, not a fault."""
        if self.started or self.done.done() or self.lifecycle_state() != "inactive":
            return
        try:
            s = self.driver.read_inactive()
        except DriverError as e:
            self.counts["inactive_read_errors"] += 1
            self.warn(self.get_logger().warning, f"reading the driver while inactive: {e}")
            return
        if s is None:
            return
        applied = 0.0 if s.applied is None else s.applied
        state = s.state.with_velocities()
        if not all(math.isfinite(v) for v in (*state, applied, s.t)):
            self.counts["inactive_read_errors"] += 1
            return
        sec, nsec = m.stamp_of_ns(ns_of_time(s.t))
        self.send(self.pub_state, m.encode_state(sec, nsec, state, applied, inactive=True))
        self.counts["inactive_states"] += 1

    def on_command_message(self, data: bytes) -> None:
        """A force command: taken only while the run is running (the actuator active); one that comes while
        not actuating (it answers nothing the loop published, or came after a deactivation) is counted."""
        if not self.started:
            self.counts["commands_while_inactive"] += 1
            return
        self.on_command(data)

    def publish_secondary(self) -> None:
        """The newest sample's true disturbance and ``/clock`` (when due), once: off the critical path; and
        what the hosted nodes held back from the middleware while the loop was held."""
        if self.intra is not None and self.intra.held:
            self.intra.release()
        if self.secondary is not None:
            self.send_secondary()
        if self.intra is not None:
            self.intra.idle()  # the sample is answered: one of the hosted nodes' periodic jobs, in the slack

    def send_secondary(self) -> None:
        """Publish the pending sample's ``/clock`` (when due) and true disturbance: every sample has its own,
        whether or not its command came before the next sample (a sample published over a pending one
        sends the pending one's first)."""
        sec, nsec, f, clock = self.secondary
        self.secondary = None
        if clock:
            self.send(self.pub_clock, self.Clock(clock=self.Time(sec=sec, nanosec=nsec)))
        if f is not None:
            self.send(self.pub_disturbance, self.force_shape.encode(sec, nsec, (f,)))

    def on_reset(self, request, response):
        why = self.host.safety.reset()
        response.success = not why
        response.message = why or "travel fault cleared"
        self.get_logger().info(f"~/reset_fault: {response.message}")
        return response

    def apply_parameters(self, changed: dict) -> None:
        """The safety limits are a frozen value: a new one replaces it (from the next sample on)."""
        self.host.safety.limits = SafetyLimits.from_params(self.p)

    # -- reporting -------------------------------------------------------------------------
    def statistics(self) -> dict:
        lat = self.latency.summary()
        stats = {
            "timing_mode": self.p["timing_mode"],
            "achieved_rate_hz": self.rate.overall(),
            "loop_latency_p50": lat["p50"],
            "loop_latency_p99": lat["p99"],
            "loop_latency_max": lat["max"],
        }
        stats.update(self.host.statistics(self.counts))
        # the process's real-time settings, when a loop_container applied them (nodes/realtime.py)
        stats.update(realtime.status)
        return {**stats, "cpu_seconds": time.process_time(), "fault": self.fault, "foreign_transition": self.foreign}

    def publish_diagnostics(self, final: bool = False) -> None:
        stats = self.statistics()
        stats["recent_rate_hz"] = self.rate.recent()
        stats.update(dataclasses.asdict(self.host.safety.limits))  # the limits in force (set at run time too)
        crowded, crowded_before = [], []  # (topic, count, nodes) with more than one publisher now / during the run
        for watch in self.publisher_watches:
            n_pub, pub_nodes = watch.check()
            stats.update(watch.statistics())
            if n_pub > 1:
                crowded.append((watch.topic, n_pub, pub_nodes))
            elif watch.most[0] > 1:
                crowded_before.append((watch.topic, watch.most[0]))
        stats["lifecycle_state"] = self.lifecycle_state()
        stats["actuating"] = self.driver.state == "active"  # False: zero force, states marked inactive
        if self.fault or self.host.safety.fault:
            level, text = 2, self.fault or f"travel fault: {self.host.safety.fault}"
        elif crowded:  # a second controller, plant or identifier, or a rogue: the loop takes whichever comes first
            level, text = 2, "; ".join(f"{n} publishers on {t} (expected one): {nodes}" for t, n, nodes in crowded)
        elif crowded_before:
            level, text = 2, "; ".join(f"there were {n} publishers on {t} during the run" for t, n in crowded_before)
        elif not self.started:
            level, text = 1, "waiting for the graph" if self.active else f"{self.lifecycle_state()}: not actuating"
        elif self.realtime and stats["late_command_fraction"] and stats["late_command_fraction"] > 0.01:
            level, text = 1, "more than 1 % of the commands late"
        else:
            level, text = 0, "run complete" if final else "running"
        self.send_diagnostics(level, text, stats)

    def fail(self, reason: str) -> None:
        """A fault ends the run: zero force at once, then the error-processing transition (deactivate fails,
        on_error shuts the driver down); with ``exit_on_fault`` the process then ends with status 3."""
        self.fault = reason
        self.stop_actuator()
        self.stop_ticking()
        if self.lifecycle_state() == "active":
            self.fault_pending = True
            self.trigger_deactivate()
        if self.p["exit_on_fault"]:
            self.finish(ifc.EXIT_FAULT, reason)

    def stop_actuator(self) -> None:
        """Zero force and deactivate; the driver is shut down in close(). A sample-synchronous driver that was never
        run (active, the graph not yet connected) is not written: its time would pass, and it applied no force."""
        try:
            if self.driver.state == "active" and (self.started or not self.driver.synchronous):
                self.host.zero()
            self.driver.deactivate()
        except DriverError as e:
            self.get_logger().error(f"while stopping the actuator: {e}")

    def finish(self, status: int, reason: str) -> None:
        self.stop_ticking()
        if not self.done.done():
            self.done.set_result((status, reason))

    def close(self) -> None:
        """Zero force, driver shut down, final statistics; waits briefly until the subscribers have everything."""
        self.stop_actuator()
        try:
            self.driver.shutdown()
        except DriverError as e:
            self.get_logger().error(f"driver shutdown: {e}")
        self.publish_secondary()
        self.publish_latency()
        self.publish_diagnostics(final=True)
        s = self.statistics()
        self.get_logger().info(
            f"stopped at t = {s['sample_time']:.4f} s: {s['samples']} samples, "
            f"rate {s['achieved_rate_hz'] or 0:.1f} Hz, latency p50 {1e3 * (s['loop_latency_p50'] or 0):.3f} ms "
            f"p99 {1e3 * (s['loop_latency_p99'] or 0):.3f} ms, late {s['late_commands']}"
        )
        self.flush()


def main(argv=None) -> int:
    from .process import run_node

    return run_node(PlantNode, argv)


if __name__ == "__main__":
    from .process import exit_process

    exit_process(main())
