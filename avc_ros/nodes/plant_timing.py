"""The plant node's three timing modes: when samples are taken and commands applied.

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

With ``actuation_delay: 1`` (sample-synchronous drivers only) the command for sample k acts over
[t_{k+1}, t_{k+2}] (:class:`avc_ros.drivers.host.HostLoop` holds it back one sample; zero force over
[t_0, t_1]). In lockstep the plant still waits for the command of sample k before it publishes sample k+1,
so the run stays deterministic; in realtime the command of sample k is late only if it has not arrived by
tick k+2, so a controller has two sample periods.

Loop latency is measured from the publication of sample k to the arrival of
the command stamped t_k, on the monotonic clock of this process (the
plant publishes each sample's latency on ``avc/loop_latency``, so that the
recording holds the authoritative distribution).
"""

from __future__ import annotations

import time

from .. import interfaces as ifc
from .. import stamps
from ..drivers.base import DriverError
from ..drivers.host import ACCEPTED, DUPLICATE
from . import messages as m
from .process import steady_clock


class PlantTiming:
    """The sample loop of :class:`avc_ros.nodes.plant_node.PlantNode` (a mixin: it uses the node's host loop,
    driver, publishers and parameters). What is rclpy-free stays out of it: the samples and commands in
    :class:`~avc_ros.drivers.host.HostLoop`, the timing decisions in :class:`~avc_ros.drivers.host.SampleClock`."""

    def start(self) -> None:
        # what a driver on its own clock sent while the graph connected is not the run's
        if not self.driver.synchronous and not self.keep_alive():
            return
        self.started = True
        self.get_logger().info("graph connected, starting at t = 0")
        if self.realtime and self.intra is not None:
            self.hold_loop = self.intra.has_local_publisher(self.sub_command.topic_name, self.sub_command.cls)
            self.intra.paced = True  # the hosted nodes' periodic work now waits for the slack after a sample
        if self.driver.synchronous:
            self.publish_sample(self.driver.read(0.0))
            if self.realtime:
                # the tick base continues the sample count: after a deactivation the loop resumes at its rate
                self.clock.start_ticks(self.host.k, time.monotonic())
                self.tick_timer = self.create_timer(self.h, self.on_tick, clock=steady_clock())
        else:
            self.tick_timer = self.create_timer(self.h / 4, self.on_poll, clock=steady_clock())

    def stop_ticking(self) -> None:
        if self.tick_timer is not None:
            self.tick_timer.cancel()
        if self.intra is not None:
            self.intra.stop_pacing()

    def republish(self) -> None:
        """Lockstep retry: the same sample again (the identifier and controller answer duplicates from cache)."""
        self.send(self.pub_state, self.state_bytes)
        self.clock.republished(time.monotonic())
        self.counts["retransmits"] += 1

    def finished(self) -> bool:
        """The run's duration (``duration``) is reached."""
        return self.clock.finished(self.host.k)

    def on_command(self, data: bytes) -> None:
        now = time.monotonic()
        cmd = m.read_force(data)
        if isinstance(cmd, str):
            self.host.counts["rejected_commands"] += 1
            self.warn(self.get_logger().warning, f"rejected a force command: {cmd}")
            return
        sec, nsec, u = cmd
        ns = stamps.ns_of(sec, nsec)
        verdict = self.host.command(u, ns)
        if verdict != ACCEPTED:
            if verdict != DUPLICATE:
                self.warn(self.get_logger().warning, f"rejected a command stamped {ns} ns: {verdict}")
            return
        sent = self.publish_wall.get(ns)
        if sent is not None:
            self.latency.add(now - sent)
            self.latency_batch += (ns * 1e-9, now - sent)
        if ns != self.host.sample_ns or self.done.done():
            return
        if not self.driver.synchronous:  # the target applies it at its next tick
            self.write_or_fail()
            self.publish_secondary()  # the sample's command is in: the rest of its messages
        elif self.realtime:
            self.publish_secondary()
        else:  # lockstep: the command of the current sample has arrived
            if self.finished():
                self.finish(ifc.EXIT_OK, "run complete")
                return
            self.host.step()
            self.publish_sample(self.driver.read(0.0))

    def on_tick(self) -> None:
        """Realtime, synchronous driver: catch up with the wall clock, one sample per elapsed period."""
        host = self.host
        due = self.clock.due(time.monotonic())
        if due - host.k > 1:
            host.counts["overruns"] += due - host.k - 1
        self.publish_secondary()  # a sample whose command did not come: its messages before the next one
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
        self.publish_secondary()
        self.publish_sample(s)
        self.host.counts["samples"] += 1
        if self.finished():
            self.finish(ifc.EXIT_OK, "run complete")
            return
        self.write_or_fail()

    def keep_alive(self) -> bool:
        """Active, before the run (a driver on its own clock): take every state the driver has (they are not the
        run's samples: not published) and write zero force, so that the link stays alive and the target's
        watchdog fed. False if the driver reports a lost target: that ends the run on a fault."""
        try:
            for _ in range(self.driver.INACTIVE_READ_LIMIT):
                if self.driver.read(0.0) is None:
                    break
            self.host.zero()
        except DriverError as e:
            self.fail(str(e))
            return False
        return True

    def write_or_fail(self) -> None:
        try:
            self.host.step(count=False)
        except DriverError as e:
            self.fail(str(e))

    def publish_latency(self) -> None:
        """The per-sample latencies measured since the last call, as (sample time, latency) pairs."""
        if self.latency_batch:
            self.latency_msg.data = self.latency_batch
            self.latency_batch = []
            self.send(self.pub_latency, self.latency_msg)
        self.latency_sent = time.monotonic()

    def on_watch(self) -> None:
        if self.done.done():
            return
        if time.monotonic() - self.latency_sent >= 0.1:
            self.publish_latency()
        if not self.started:
            if self.active and self.graph_ready():
                self.start()
            elif self.active and not self.driver.synchronous:
                self.keep_alive()
            return
        if self.realtime:
            return
        verdict = self.clock.lockstep_watch(time.monotonic(), self.p["lockstep_timeout"])
        if verdict == "timeout":
            t = self.host.sample.t
            self.fail(f"no force command for t = {t:.6f} s within {self.p['lockstep_timeout']} s; zero force")
        elif verdict == "retry":
            self.republish()
