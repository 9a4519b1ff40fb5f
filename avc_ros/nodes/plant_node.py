"""plant_node: the simulated ECP rectilinear plant (or, later, a real one behind a driver).

Publishes the measured state (``avc/state``, with the force the actuator
was applying at the sample as the absorber cart's effort), the true disturbance (``avc/disturbance_true``, a
simulation only) and ``/clock``; subscribes to ``avc/force_command``.

lockstep
    Sample k is published; the plant advances only when the command stamped
    t_k arrives (re-publishing the sample every 0.2 s while it waits, which the
    other nodes answer idempotently). Deterministic: the same arithmetic as
    ``avc sim``. No command within ``lockstep_timeout`` s of wall time ends the
    run on a fault with zero force.
realtime
    A wall-clock tick every sample period. At each tick the plant applies the
    newest command over the interval just ended and publishes the next sample;
    a command for sample k that has not arrived by tick k+1 is late and the
    previous one is held, and one older than ``command_timeout`` gives zero
    force. Sample time stays locked to the wall clock: a delayed tick is caught
    up, not dropped.

Loop latency is measured from the publication of sample k to the arrival of
the command stamped t_k, on the monotonic clock of this process.
"""

from __future__ import annotations

import math
import time

from ..drivers.sim import SimDriver
from . import common as c
from .base import AvcNode


class PlantNode(AvcNode):
    def __init__(self):
        super().__init__("plant_node")
        p = self.p
        self.realtime = p["timing_mode"] == "realtime"
        self.driver = SimDriver(p)
        self.h = p["sample_period"]
        self.limit = p["force_limit"]
        self.n_last = int(round(p["duration"] / self.h)) if p["duration"] > 0 else None

        qos, pub_qos = c.subscription_qos(p["timing_mode"]), c.publisher_qos()
        from builtin_interfaces.msg import Time
        from geometry_msgs.msg import WrenchStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        self.Clock, self.Time = Clock, Time

        self.pub_state = self.publisher(JointState, c.STATE_TOPIC, pub_qos)
        self.pub_disturbance = self.publisher(WrenchStamped, c.DISTURBANCE_TOPIC, pub_qos)
        self.pub_clock = self.publisher(Clock, c.CLOCK_TOPIC, pub_qos) if p["publish_clock"] else None
        self.flush_publishers += [self.pub_state, self.pub_disturbance]
        self.sub_command = self.create_subscription(WrenchStamped, c.COMMAND_TOPIC, self.on_command, qos, raw=True)
        self.state_shape, self.force_shape = c.shape("state"), c.shape("disturbance")

        # loop bookkeeping
        self.started = False
        self.published_ns = -1  # stamp of the newest published sample
        self.publish_wall = {}  # stamp ns -> monotonic publish time, for latency
        self.command = None  # (stamp ns, u) newest accepted command
        self.applied = 0.0  # force (N) held over the interval that ended at the current sample
        self.clock_every = max(1, int(round(p["clock_period"] / self.h)))
        self.next_clock_k = 0
        self.answered_ns = -1  # newest sample whose command has arrived
        self.latency = c.LatencyStats()
        self.rate = c.RateMeter()
        self.counts = dict(
            samples=0, late_commands=0, stale_zero_force=0, rejected_commands=0, duplicate_commands=0, retransmits=0
        )
        self.counts.update(states_published=0, commands_received=0, clipped_commands=0, overruns=0)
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

    # -- start -----------------------------------------------------------------------------
    def graph_ready(self) -> bool:
        """The run starts when ``wait_for_subscribers`` nodes take the state and a controller is there."""
        need = self.p["wait_for_subscribers"]
        return self.pub_state.get_subscription_count() >= need and self.count_publishers(
            self.sub_command.topic_name
        ) >= (1 if need else 0)

    def start(self) -> None:
        self.started = True
        self.get_logger().info("graph connected, starting at t = 0")
        self.publish_sample()
        if self.realtime:
            self.rt_start = time.monotonic()
            self.tick_timer = self.create_timer(self.h, self.on_tick, clock=c.steady_clock())

    # -- the sample ------------------------------------------------------------------------
    def publish_sample(self) -> None:
        t, x1, v1, x2, v2 = self.driver.read()
        ns = int(round(t * 1e9))
        sec, nsec = c.stamp_of_ns(ns)
        now = time.monotonic()
        # first: it is on the loop's critical path
        self.send(self.pub_state, self.state_shape.encode(sec, nsec, (x1, x2, v1, v2, 0.0, self.applied)))
        if self.pub_clock is not None and self.driver.k >= self.next_clock_k:
            self.send(self.pub_clock, self.Clock(clock=self.Time(sec=sec, nanosec=nsec)))
            self.next_clock_k = self.driver.k + self.clock_every
        self.send(self.pub_disturbance, self.force_shape.encode(sec, nsec, (self.driver.true_disturbance(),)))
        self.publish_wall[ns] = now
        if len(self.publish_wall) > 256:
            self.publish_wall.pop(next(iter(self.publish_wall)))
        self.published_ns = ns
        self.last_publish_wall = now
        self.wait_since = now
        self.counts["states_published"] += 1
        self.rate.tick()

    def republish(self) -> None:
        """Lockstep retry: the same sample again (the identifier and controller answer duplicates from cache)."""
        t, x1, v1, x2, v2 = self.driver.read()
        sec, nsec = c.stamp_of_ns(int(round(t * 1e9)))
        self.send(self.pub_state, self.state_shape.encode(sec, nsec, (x1, x2, v1, v2, 0.0, self.applied)))
        self.last_publish_wall = time.monotonic()
        self.counts["retransmits"] += 1

    def apply(self, u: float) -> None:
        """Clip, apply u over the interval that starts at the current sample, report it, advance."""
        if u > self.limit or u < -self.limit:
            self.counts["clipped_commands"] += 1
            u = math.copysign(self.limit, u)
        self.applied = u
        self.driver.write(u)
        self.counts["samples"] += 1

    def finished(self) -> bool:
        return self.n_last is not None and self.driver.k >= self.n_last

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
        self.counts["commands_received"] += 1
        self.answered_ns = ns
        sent = self.publish_wall.get(ns)
        if sent is not None:
            self.latency.add(now - sent)
        self.command = (ns, u)
        if self.realtime or ns != self.published_ns:
            return
        # lockstep: the command of the current sample has arrived
        if self.finished():
            self.finish(c.EXIT_OK, "run complete")
            return
        self.apply(u)
        self.publish_sample()

    def on_tick(self) -> None:
        """Realtime: catch up with the wall clock, one sample per elapsed period."""
        due = int((time.monotonic() - self.rt_start) / self.h)
        if due - self.driver.k > 1:
            self.counts["overruns"] += due - self.driver.k - 1
        while self.driver.k < due and not self.done.done():
            if self.finished():
                self.finish(c.EXIT_OK, "run complete")
                return
            current = self.published_ns
            cmd = self.command
            if cmd is None or cmd[0] != current:
                self.counts["late_commands"] += 1
            if cmd is None or (current - cmd[0]) * 1e-9 > self.p["command_timeout"]:
                if cmd is not None or self.driver.k > 0:
                    self.counts["stale_zero_force"] += 1
                u = 0.0
            else:
                u = cmd[1]
            self.apply(u)
            self.publish_sample()

    def on_watch(self) -> None:
        if self.done.done():
            return
        if not self.started:
            if self.graph_ready():
                self.start()
            return
        if self.realtime:
            return
        now = time.monotonic()
        if now - self.wait_since > self.p["lockstep_timeout"]:
            t = self.driver.t
            self.fault = f"no force command for t = {t:.6f} s within {self.p['lockstep_timeout']} s; zero force"
            self.command = None
            self.applied = 0.0
            self.finish(c.EXIT_FAULT, self.fault)
        elif now - self.last_publish_wall > 0.2:
            self.republish()

    # -- reporting -------------------------------------------------------------------------
    def statistics(self) -> dict:
        lat = self.latency.summary()
        samples = self.counts["samples"]
        return {
            "timing_mode": self.p["timing_mode"],
            "driver": self.driver.name,
            "sample_time": self.driver.t,
            "achieved_rate_hz": self.rate.overall(),
            "loop_latency_p50": lat["p50"],
            "loop_latency_p99": lat["p99"],
            "loop_latency_max": lat["max"],
            "late_command_fraction": self.counts["late_commands"] / samples if samples else None,
            **self.counts,
            "cpu_seconds": time.process_time(),
            "fault": self.fault,
        }

    def publish_diagnostics(self, final: bool = False) -> None:
        stats = self.statistics()
        stats["recent_rate_hz"] = self.rate.recent()
        if self.fault:
            level, text = 2, self.fault
        elif not self.started:
            level, text = 1, "waiting for the graph"
        elif self.realtime and stats["late_command_fraction"] and stats["late_command_fraction"] > 0.01:
            level, text = 1, "more than 1 % of the commands late"
        else:
            level, text = 0, "run complete" if final else "running"
        self.send_diagnostics(level, text, stats)

    def finish(self, status: int, reason: str) -> None:
        if self.tick_timer is not None:
            self.tick_timer.cancel()
        if not self.done.done():
            self.done.set_result((status, reason))

    def close(self) -> None:
        """Zero force and final statistics; waits briefly until the subscribers have everything."""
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
