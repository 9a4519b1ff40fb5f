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
from ..config import ConfigError
from ..drivers.base import DriverError
from ..drivers.safety import SafeActuator, SafetyLimits
from . import common as c
from .base import AvcNode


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
        self.safety = SafeActuator(self.driver, SafetyLimits.from_params(p))
        self.active = False
        self.h = p["sample_period"]
        self.n_last = int(round(p["duration"] / self.h)) if p["duration"] > 0 else None

        qos, pub_qos = c.subscription_qos(p["timing_mode"]), c.publisher_qos()
        from builtin_interfaces.msg import Time
        from geometry_msgs.msg import WrenchStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        self.Clock, self.Time = Clock, Time

        self.pub_state = self.publisher(JointState, c.STATE_TOPIC, pub_qos)
        self.pub_disturbance = self.publisher(WrenchStamped, c.DISTURBANCE_TOPIC, pub_qos)
        self.pub_clock = self.publisher(Clock, c.CLOCK_TOPIC, pub_qos) if p["publish_clock"] else None
        self.flush_publishers += [self.pub_state, self.pub_disturbance]
        self.sub_command = self.create_subscription(WrenchStamped, c.COMMAND_TOPIC, self.on_command, qos, raw=True)
        self.create_service(Trigger, "~/reset_fault", self.on_reset)
        self.state_shape, self.force_shape = c.shape("state"), c.shape("disturbance")

        # loop bookkeeping
        self.started = False
        self.k = -1  # index of the newest sample (published)
        self.sample = None  # the newest sample
        self.state_bytes = b""  # its serialized state message (re-sent as it is by the lockstep retry)
        self.published_ns = -1  # stamp of the newest published sample
        self.publish_wall = {}  # stamp ns -> monotonic publish time, for latency
        self.clock_every = max(1, int(round(p["clock_period"] / self.h)))
        self.next_clock_k = 0
        self.answered_ns = -1  # newest sample whose command has arrived
        self.latency = c.LatencyStats()
        self.rate = c.RateMeter()
        self.counts = dict(samples=0, late_commands=0, rejected_commands=0, duplicate_commands=0, retransmits=0)
        self.counts.update(commands_received=0, overruns=0)
        self.fault = ""
        self.last_publish_wall = 0.0
        self.wait_since = None

        steady = c.steady_clock()
        self.create_timer(0.05, self.on_watch, clock=steady)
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
                self.safety = SafeActuator(self.driver, SafetyLimits.from_params(self.p))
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
        self.finish(c.EXIT_OK, "shut down through the lifecycle interface")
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
                self.tick_timer = self.create_timer(self.h, self.on_tick, clock=c.steady_clock())
        else:
            self.tick_timer = self.create_timer(self.h / 4, self.on_poll, clock=c.steady_clock())

    # -- the sample ------------------------------------------------------------------------
    def publish_sample(self, s) -> None:
        ns = int(round(s.t * 1e9))
        sec, nsec = c.stamp_of_ns(ns)
        now = time.monotonic()
        self.k += 1
        self.sample = s
        self.safety.observe(s)
        applied = self.safety.applied if s.applied is None else s.applied
        v1, v2 = (0.0 if v is None else v for v in (s.v1, s.v2))
        self.state_bytes = self.state_shape.encode(sec, nsec, (s.x1, s.x2, v1, v2, 0.0, applied))
        # first: it is on the loop's critical path
        self.send(self.pub_state, self.state_bytes)
        if self.pub_clock is not None and self.k >= self.next_clock_k:
            self.send(self.pub_clock, self.Clock(clock=self.Time(sec=sec, nanosec=nsec)))
            self.next_clock_k = self.k + self.clock_every
        f = self.driver.true_disturbance()
        if f is not None:
            self.send(self.pub_disturbance, self.force_shape.encode(sec, nsec, (f,)))
        self.publish_wall[ns] = now
        if len(self.publish_wall) > 256:
            self.publish_wall.pop(next(iter(self.publish_wall)))
        self.published_ns = ns
        self.last_publish_wall = now
        self.wait_since = now
        self.rate.tick()
        if self.safety.fault and not self.fault:
            self.warn(self.get_logger().error, f"travel fault: {self.safety.fault}; zero force until ~/reset_fault")

    def republish(self) -> None:
        """Lockstep retry: the same sample again (the identifier and controller answer duplicates from cache)."""
        self.send(self.pub_state, self.state_bytes)
        self.last_publish_wall = time.monotonic()
        self.counts["retransmits"] += 1

    def apply(self) -> None:
        """Write the limited force for the interval that starts at the current sample (the driver advances)."""
        self.safety.step(self.sample.t)
        self.counts["samples"] += 1

    def finished(self) -> bool:
        return self.n_last is not None and self.k >= self.n_last

    # -- callbacks -------------------------------------------------------------------------
    def on_command(self, data: bytes) -> None:
        now = time.monotonic()
        cmd = c.read_force(data)
        if isinstance(cmd, str):
            self.counts["rejected_commands"] += 1
            self.warn(self.get_logger().warning, f"rejected a force command: {cmd}")
            return
        sec, nsec, u = cmd
        ns = sec * 1_000_000_000 + nsec
        if ns <= self.answered_ns:
            self.counts["duplicate_commands"] += 1
            return
        if ns > self.published_ns:
            self.counts["rejected_commands"] += 1
            self.warn(self.get_logger().warning, f"rejected a command stamped {ns} ns, ahead of the newest sample")
            return
        if not self.safety.set_command(u, c.seconds_of(sec, nsec)):
            self.counts["rejected_commands"] += 1
            return
        self.counts["commands_received"] += 1
        self.answered_ns = ns
        sent = self.publish_wall.get(ns)
        if sent is not None:
            self.latency.add(now - sent)
        if ns != self.published_ns or self.done.done():
            return
        if not self.driver.synchronous:  # the target applies it at its next tick
            self.write_or_fail()
        elif not self.realtime:  # lockstep: the command of the current sample has arrived
            if self.finished():
                self.finish(c.EXIT_OK, "run complete")
                return
            self.apply()
            self.publish_sample(self.driver.read(0.0))

    def on_tick(self) -> None:
        """Realtime, synchronous driver: catch up with the wall clock, one sample per elapsed period."""
        due = int((time.monotonic() - self.rt_start) / self.h)
        if due - self.k > 1:
            self.counts["overruns"] += due - self.k - 1
        while self.k < due and not self.done.done():
            if self.finished():
                self.finish(c.EXIT_OK, "run complete")
                return
            if self.answered_ns != self.published_ns:
                self.counts["late_commands"] += 1
            self.apply()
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
        if self.k >= 0 and self.answered_ns != self.published_ns:
            self.counts["late_commands"] += 1
        self.publish_sample(s)
        self.counts["samples"] += 1
        if self.finished():
            self.finish(c.EXIT_OK, "run complete")
            return
        self.write_or_fail()

    def write_or_fail(self) -> None:
        try:
            self.safety.step(self.sample.t)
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
            t = self.sample.t
            self.fail(f"no force command for t = {t:.6f} s within {self.p['lockstep_timeout']} s; zero force")
        elif now - self.last_publish_wall > 0.2:
            self.republish()

    def on_reset(self, request, response):
        why = self.safety.reset()
        response.success = not why
        response.message = why or "travel fault cleared"
        self.get_logger().info(f"~/reset_fault: {response.message}")
        return response

    # -- reporting -------------------------------------------------------------------------
    def statistics(self) -> dict:
        lat = self.latency.summary()
        samples = self.counts["samples"]
        return {
            "timing_mode": self.p["timing_mode"],
            "driver": self.driver.name,
            "driver_state": self.driver.state,
            "sample_time": self.sample.t if self.sample is not None else 0.0,
            "achieved_rate_hz": self.rate.overall(),
            "loop_latency_p50": lat["p50"],
            "loop_latency_p99": lat["p99"],
            "loop_latency_max": lat["max"],
            "late_command_fraction": self.counts["late_commands"] / samples if samples else None,
            "states_published": self.k + 1,
            **self.counts,
            "stale_zero_force": self.safety.counts["watchdog_zero"],
            **{k: v for k, v in self.safety.counts.items() if k != "watchdog_zero"},
            **{f"driver_{k}": v for k, v in self.driver.counters.items()},
            "travel_fault": self.safety.fault,
            "cpu_seconds": time.process_time(),
            "fault": self.fault,
        }

    def publish_diagnostics(self, final: bool = False) -> None:
        stats = self.statistics()
        stats["recent_rate_hz"] = self.rate.recent()
        if self.fault or self.safety.fault:
            level, text = 2, self.fault or f"travel fault: {self.safety.fault}"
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
        self.finish(c.EXIT_FAULT, reason)

    def stop_actuator(self) -> None:
        """Zero force and deactivate; the driver is shut down in close()."""
        try:
            if self.driver.state == "active":
                self.safety.zero()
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
    return c.run_node(PlantNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
