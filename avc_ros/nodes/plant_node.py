"""plant_node: hosts the plant's driver (``sim``, ``udp`` or a third-party one) behind the safety limits.

Publishes the measured state (``avc/state``, with the force the actuator was
applying at the sample as the absorber cart's effort), the true disturbance
(``avc/disturbance_true``, when the driver knows it: a simulation) and
``/clock``; subscribes to ``avc/force_command``. Every force goes through
:class:`avc_ros.drivers.safety.SafeActuator` (force and slew limits, travel
limits that latch a fault until ``~/reset_fault`` is called, the command
watchdog), whichever driver is hosted. The driver is configured when the node
starts, activated when the graph is connected and the run begins, and
deactivated (zero force) and shut down on exit, on a fault and on Ctrl-C.

lockstep (sample-synchronous drivers: ``sim``)
    Sample k is published; the plant advances only when the command stamped
    t_k arrives (re-publishing the sample every 0.2 s while it waits, which the
    other nodes answer idempotently). Deterministic: the same arithmetic as
    ``avc sim``. No command within ``lockstep_timeout`` s of wall time ends the
    run on a fault with zero force.
realtime, sample-synchronous driver
    A wall-clock tick every sample period. At each tick the plant applies the
    newest command over the interval just ended and publishes the next sample;
    a command for sample k that has not arrived by tick k+1 is late and the
    previous one is held, and one older than ``command_timeout`` gives zero
    force. Sample time stays locked to the wall clock: a delayed tick is caught
    up, not dropped.
realtime, driver on its own clock (``udp``)
    The driver is polled every quarter period; each new sample is published at
    once and the command answering it is written as soon as it arrives. At each
    new sample the held command (or zero, once stale) is written again, so that
    the target's own watchdog stays fed. A driver that reports a lost target
    ends the run on a fault (exit status 3) after commanding zero force.

Loop latency is measured from the publication of sample k to the arrival of
the command stamped t_k, on the monotonic clock of this process.
"""

from __future__ import annotations

import time

from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn

from .. import drivers
from .. import interfaces as ifc
from ..config import ConfigError
from ..drivers.base import DriverError
from ..drivers.host import ACCEPTED, DUPLICATE, HostLoop
from ..drivers.safety import SafetyLimits
from . import messages as m
from . import qos
from .base import AvcNode
from .process import steady_clock
from .stats import LatencyStats, RateMeter


class PlantNode(LifecycleNodeMixin, AvcNode):
    """A managed (lifecycle) node: configure opens the driver, activate lets the run start (once the graph is
    connected), deactivate, shutdown and errors command zero force. With ``autostart`` it takes the
    configure and activate transitions itself; ``avc run`` sets it false and performs them."""

    def __init__(self):
        AvcNode.__init__(self, "plant_node")
        LifecycleNodeMixin.__init__(self)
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
        self.host = HostLoop(self.driver, SafetyLimits.from_params(p))
        self.active = False
        self.h = p["sample_period"]
        self.n_last = int(round(p["duration"] / self.h)) if p["duration"] > 0 else None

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
        self.flush_publishers += [self.pub_state, self.pub_disturbance]
        self.sub_command = self.create_subscription(
            WrenchStamped, ifc.COMMAND_TOPIC, self.on_command, sub_qos, raw=True
        )
        self.create_service(Trigger, "~/reset_fault", self.on_reset)
        self.force_shape = m.shape("disturbance")

        # loop bookkeeping (the samples and commands themselves: self.host)
        self.started = False
        self.state_bytes = b""  # the newest sample's serialized state (re-sent as it is by the lockstep retry)
        self.publish_wall = {}  # stamp ns -> monotonic publish time, for latency
        self.clock_every = max(1, int(round(p["clock_period"] / self.h)))
        self.next_clock_k = 0
        self.latency = LatencyStats()
        self.rate = RateMeter()
        self.counts = dict(retransmits=0)
        self.fault = ""
        self.last_publish_wall = 0.0
        self.wait_since = None

        self.create_timer(0.05, self.on_watch, clock=steady_clock())
        self.tick_timer = None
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
    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            if self.driver.state == "finalized":
                self.driver = drivers.load(self.p["driver"])
                self.host = HostLoop(self.driver, SafetyLimits.from_params(self.p))
            self.driver.configure(self.p)
        except DriverError as e:
            self.fault = str(e)
            self.get_logger().error(f"configure: {e}")
            return TransitionCallbackReturn.FAILURE
        self.fault = ""
        self.get_logger().info(f"configured: driver {self.driver.name}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self.active = True
        self.get_logger().info("active: the run starts once the graph is connected")
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.active = False
        if self.tick_timer is not None:
            self.tick_timer.cancel()
        self.stop_actuator()
        self.started = False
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
        self.active = False
        self.stop_actuator()
        return TransitionCallbackReturn.SUCCESS

    # -- start -----------------------------------------------------------------------------
    def graph_ready(self) -> bool:
        """The run starts when ``wait_for_subscribers`` nodes take the state and a controller is there."""
        need = self.p["wait_for_subscribers"]
        return self.pub_state.get_subscription_count() >= need and self.count_publishers(
            self.sub_command.topic_name
        ) >= (1 if need else 0)

    def start(self) -> None:
        self.started = True
        self.driver.activate()
        self.get_logger().info("graph connected, starting at t = 0")
        if self.driver.synchronous:
            self.publish_sample(self.driver.read(0.0))
            if self.realtime:
                self.rt_start = time.monotonic()
                self.tick_timer = self.create_timer(self.h, self.on_tick, clock=steady_clock())
        else:
            self.tick_timer = self.create_timer(self.h / 4, self.on_poll, clock=steady_clock())

    # -- the sample ------------------------------------------------------------------------
    def publish_sample(self, s) -> None:
        host = self.host
        host.observe(s)
        ns = host.sample_ns
        sec, nsec = m.stamp_of_ns(ns)
        now = time.monotonic()
        applied = host.safety.applied if s.applied is None else s.applied
        self.state_bytes = m.encode_state(sec, nsec, s.state, applied)
        # first: it is on the loop's critical path
        self.send(self.pub_state, self.state_bytes)
        if self.pub_clock is not None and host.k >= self.next_clock_k:
            self.send(self.pub_clock, self.Clock(clock=self.Time(sec=sec, nanosec=nsec)))
            self.next_clock_k = host.k + self.clock_every
        f = self.driver.true_disturbance()
        if f is not None:
            self.send(self.pub_disturbance, self.force_shape.encode(sec, nsec, (f,)))
        self.publish_wall[ns] = now
        if len(self.publish_wall) > 256:
            self.publish_wall.pop(next(iter(self.publish_wall)))
        self.last_publish_wall = now
        self.wait_since = now
        self.rate.tick()
        if host.safety.fault and not self.fault:
            self.warn(self.get_logger().error, f"travel fault: {host.safety.fault}; zero force until ~/reset_fault")

    def republish(self) -> None:
        """Lockstep retry: the same sample again (the identifier and controller answer duplicates from cache)."""
        self.send(self.pub_state, self.state_bytes)
        self.last_publish_wall = time.monotonic()
        self.counts["retransmits"] += 1

    def finished(self) -> bool:
        return self.n_last is not None and self.host.k >= self.n_last

    # -- callbacks -------------------------------------------------------------------------
    def on_command(self, data: bytes) -> None:
        now = time.monotonic()
        cmd = m.read_force(data)
        if isinstance(cmd, str):
            self.host.counts["rejected_commands"] += 1
            self.warn(self.get_logger().warning, f"rejected a force command: {cmd}")
            return
        sec, nsec, u = cmd
        ns = sec * 1_000_000_000 + nsec
        verdict = self.host.command(u, ns)
        if verdict != ACCEPTED:
            if verdict != DUPLICATE:
                self.warn(self.get_logger().warning, f"rejected a command stamped {ns} ns: {verdict}")
            return
        sent = self.publish_wall.get(ns)
        if sent is not None:
            self.latency.add(now - sent)
        if ns != self.host.sample_ns or self.done.done():
            return
        if not self.driver.synchronous:  # the target applies it at its next tick
            self.write_or_fail()
        elif not self.realtime:  # lockstep: the command of the current sample has arrived
            if self.finished():
                self.finish(ifc.EXIT_OK, "run complete")
                return
            self.host.step()
            self.publish_sample(self.driver.read(0.0))

    def on_tick(self) -> None:
        """Realtime, synchronous driver: catch up with the wall clock, one sample per elapsed period."""
        host = self.host
        due = int((time.monotonic() - self.rt_start) / self.h)
        if due - host.k > 1:
            host.counts["overruns"] += due - host.k - 1
        while host.k < due and not self.done.done():
            if self.finished():
                self.finish(ifc.EXIT_OK, "run complete")
                return
            host.count_late()
            host.step()
            self.publish_sample(self.driver.read(0.0))

    def on_poll(self) -> None:
        """Realtime, driver on its own clock: publish each new sample, keep the target's command fed."""
        if self.done.done():
            return
        try:
            s = self.driver.read(0.0)
        except DriverError as e:
            self.fail(str(e))
            return
        if s is None:
            return
        self.host.count_late()
        self.publish_sample(s)
        self.host.counts["samples"] += 1
        if self.finished():
            self.finish(ifc.EXIT_OK, "run complete")
            return
        self.write_or_fail()

    def write_or_fail(self) -> None:
        try:
            self.host.step(count=False)
        except DriverError as e:
            self.fail(str(e))

    def on_watch(self) -> None:
        if self.done.done():
            return
        if not self.started:
            if self.active and self.graph_ready():
                self.start()
            return
        if self.realtime:
            return
        now = time.monotonic()
        if now - self.wait_since > self.p["lockstep_timeout"]:
            t = self.host.sample.t
            self.fail(f"no force command for t = {t:.6f} s within {self.p['lockstep_timeout']} s; zero force")
        elif now - self.last_publish_wall > 0.2:
            self.republish()

    def on_reset(self, request, response):
        why = self.host.safety.reset()
        response.success = not why
        response.message = why or "travel fault cleared"
        self.get_logger().info(f"~/reset_fault: {response.message}")
        return response

    # -- reporting -------------------------------------------------------------------------
    def statistics(self) -> dict:
        lat = self.latency.summary()
        host, safety = self.host, self.host.safety
        counts = {**host.counts, **self.counts}
        samples = counts["samples"]
        return {
            "timing_mode": self.p["timing_mode"],
            "driver": self.driver.name,
            "driver_state": self.driver.state,
            "sample_time": host.sample.t if host.sample is not None else 0.0,
            "achieved_rate_hz": self.rate.overall(),
            "loop_latency_p50": lat["p50"],
            "loop_latency_p99": lat["p99"],
            "loop_latency_max": lat["max"],
            "late_command_fraction": counts["late_commands"] / samples if samples else None,
            "states_published": host.k + 1,
            **counts,
            "stale_zero_force": safety.counts["watchdog_zero"],
            **{k: v for k, v in safety.counts.items() if k != "watchdog_zero"},
            **{f"driver_{k}": v for k, v in self.driver.counters.items()},
            "travel_fault": safety.fault,
            "cpu_seconds": time.process_time(),
            "fault": self.fault,
        }

    def publish_diagnostics(self, final: bool = False) -> None:
        stats = self.statistics()
        stats["recent_rate_hz"] = self.rate.recent()
        if self.fault or self.host.safety.fault:
            level, text = 2, self.fault or f"travel fault: {self.host.safety.fault}"
        elif not self.started:
            level, text = 1, "waiting for the graph"
        elif self.realtime and stats["late_command_fraction"] and stats["late_command_fraction"] > 0.01:
            level, text = 1, "more than 1 % of the commands late"
        else:
            level, text = 0, "run complete" if final else "running"
        self.send_diagnostics(level, text, stats)

    def fail(self, reason: str) -> None:
        self.fault = reason
        self.stop_actuator()
        self.finish(ifc.EXIT_FAULT, reason)

    def stop_actuator(self) -> None:
        """Zero force and deactivate; the driver is shut down in close()."""
        try:
            if self.driver.state == "active":
                self.host.zero()
            self.driver.deactivate()
        except DriverError as e:
            self.get_logger().error(f"while stopping the actuator: {e}")

    def finish(self, status: int, reason: str) -> None:
        if self.tick_timer is not None:
            self.tick_timer.cancel()
        if not self.done.done():
            self.done.set_result((status, reason))

    def close(self) -> None:
        """Zero force, driver shut down, final statistics; waits briefly until the subscribers have everything."""
        self.stop_actuator()
        try:
            self.driver.shutdown()
        except DriverError as e:
            self.get_logger().error(f"driver shutdown: {e}")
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
    raise SystemExit(main())
