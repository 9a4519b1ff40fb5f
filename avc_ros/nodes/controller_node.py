"""controller_node: the flatness tracking controller with certainty-equivalence feed-forward (eqs. 10-13, 23).

Subscribes to ``avc/state`` and ``avc/harmonic_estimate``; per state sample
makes one call into its control law (:mod:`avc_ros.core.control`, ``scheme``: the chapter's eq. 23 or the
robust law of :mod:`avc_ros.core.robust`) and publishes
the force (``avc/force_command``) stamped with the state it answers.

The feed-forward f_e, f_e', f_e'' at sample k is evaluated from the latched
estimate (omega, a, b, t_ref) that the identifier published for sample k-1,
with the same arithmetic as the identifier's own ``feedforward`` -- the order
of :mod:`avc_ros.core.simulation`. The identifier thus runs in parallel with
the controller, off the loop's critical path. In lockstep (with feed-forward
on) the controller waits until the estimate of sample k-1 is in, so the graph
computes exactly what ``avc sim`` computes; in realtime it uses the newest
estimate older than the sample.

With ``actuation_delay: 1`` the plant applies the command of sample k over
[t_{k+1}, t_{k+2}]; the chapter's law is then wrapped in
:class:`avc_ros.core.control.DelayCompensated` (it predicts the state at t_{k+1}
from the state and the command it sent for sample k-1) and the reference is
evaluated at t_{k+1}; a delay-tolerant law (the robust one) runs as it is.

Rejected and counted, never fed to the controller: states with non-finite
values, wrong joint names or entry counts; estimates with non-finite values or
the wrong layout; a state (or estimate) stamped more than a second after the
stream's newest (:mod:`avc_ros.stamps`: a forged or corrupted stamp, which would
otherwise become the time base and make every real state look old). A command is never non-finite and is clipped to
``force_limit``. With no state for ``state_timeout`` s (wall clock) the
controller reports it and commands nothing until states return.
"""

from __future__ import annotations

import math
import time
from collections import deque

from .. import interfaces as ifc
from .. import stamps
from ..core import scenario
from ..core.control import build_law
from ..core.estimator import EstimatorStatus, HarmonicEstimate
from . import messages as m
from . import qos
from .base import AvcNode
from .process import steady_clock
from .stats import RateMeter


def status_of(est: dict) -> EstimatorStatus:
    """The estimator's status from the fields of an estimate message (:data:`avc_ros.interfaces.ESTIMATE_FIELDS`)."""
    latched = None
    if est["latched"] and est["latched_omega"] > 0.0:
        latched = HarmonicEstimate(est["latched_omega"], est["latched_a"], est["latched_b"], est["latched_t_ref"])
    stage = int(est["stage"])
    return EstimatorStatus(
        est["omega_e"],
        est["amplitude_e"],
        est["phase_e"],
        bool(est["running_valid"]),
        ifc.STAGES[stage] if 0 <= stage < len(ifc.STAGES) else ifc.STAGES[0],
        latched,
        int(est["restarts"]),
    )


class ControllerNode(AvcNode):
    #: set at run time: ``feedforward`` from the next state on, ``force_limit`` the controller's clipping,
    #: ``zeta`` and ``omega_n`` the tracking-error poles of the next command on
    RUNTIME = frozenset(("feedforward", "force_limit", "state_timeout", "zeta", "omega_n"))
    TIGHTEN_ONLY = frozenset(("force_limit",))  # as the plant's: never above the start-up limit

    def __init__(self):
        super().__init__("controller_node")
        p = self.p
        self.law = build_law(p, p["sample_period"])  # the chapter's eq. (23), or the robust law (issue 11)
        self.trajectory = scenario.build_trajectory(p)
        self.feedforward = p["feedforward"]
        self.lockstep = p["timing_mode"] == "lockstep"
        sub_qos, pub_qos = qos.subscription_qos(p["timing_mode"]), qos.publisher_qos()
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.pub_command = self.publisher(WrenchStamped, ifc.COMMAND_TOPIC, pub_qos)
        self.flush_publishers += [self.pub_command]
        qos.StreamSubscription(self, JointState, ifc.STATE_TOPIC, self.on_state, sub_qos)
        # always: feedforward may be switched on at run time
        qos.StreamSubscription(self, Float64MultiArray, ifc.ESTIMATE_TOPIC, self.on_estimate, sub_qos)
        self.command_shape = m.shape("command")
        self.pending = None  # (stamp, t, measurement, applied) waiting for the estimate of the previous sample
        self.previous_t = -math.inf  # sample time of the previous state
        self.estimates = deque(maxlen=64)  # (t, EstimatorStatus), ascending t
        self.status = None  # the estimator's status in use (the newest before the sample)
        self.last_ns = -1
        self.last_command = None
        self.state_gate, self.estimate_gate = stamps.StampGate(), stamps.StampGate()
        self.counts = dict(commands=0, rejected_states=0, rejected_estimates=0, duplicate_states=0)
        self.counts.update(ahead_states=0, ahead_estimates=0, out_of_order_states=0, rebased=0)
        self.counts.update(saturated=0, nonfinite_forces=0)
        self.counts["inactive_states"] = 0  # states marked as not actuating: never answered with a command
        self.rate = RateMeter()
        self.last_state_wall = None
        self.stale = False
        self.create_timer(0.05, self.on_watch, clock=steady_clock())
        self.get_logger().info(
            f"controller: scheme {p['scheme']}, feed-forward {self.feedforward}, timing {p['timing_mode']}"
        )

    # -- callbacks -------------------------------------------------------------------------
    def on_state(self, data: bytes) -> None:
        state = m.take_state(self, data)
        if state is None:
            return
        sec, nsec, meas, applied, ns = state
        verdict = self.state_gate.classify(ns)
        if verdict == stamps.AHEAD:
            self.counts["ahead_states"] += 1
            self.warn(self.get_logger().warning, f"refused a state stamped {ns} ns: far ahead of the stream")
            return
        if verdict == stamps.OLD:
            self.counts["out_of_order_states"] += 1
            return
        if verdict == stamps.DUPLICATE and ns == self.last_ns:
            self.counts["duplicate_states"] += 1
            if self.last_command is not None:
                self.send(self.pub_command, self.last_command)
            return
        if verdict == stamps.REBASED:
            self.counts["rebased"] += 1
            self.get_logger().warning(f"the state stream's time base moved to {ns} ns; feed-forward dropped")
            self.estimates.clear()
            self.estimate_gate = stamps.StampGate()
            self.previous_t, self.status = -math.inf, None
            self.law.reset()
        self.last_state_wall = time.monotonic()
        if self.stale:
            self.stale = False
            self.get_logger().info("states are arriving again")
        self.pending = (sec, nsec, meas, applied)
        self.try_command()

    def on_estimate(self, data: bytes) -> None:
        est = m.read_estimate(data)
        if isinstance(est, str):
            self.counts["rejected_estimates"] += 1
            self.warn(self.get_logger().warning, f"rejected an estimate message: {est}")
            return
        t = est["t"]
        verdict = self.estimate_gate.classify(int(round(t * 1e9)))
        if verdict == stamps.AHEAD:
            self.counts["ahead_estimates"] += 1
            self.warn(self.get_logger().warning, f"refused an estimate for t = {t} s: far ahead of the stream")
            return
        if verdict == stamps.REBASED:
            self.estimates.clear()
        elif verdict != stamps.NEW:
            return  # a repeat (lockstep retry) or out of order
        self.estimates.append((t, status_of(est)))
        self.try_command()

    def estimate_before(self, t: float):
        """(its time, the estimator's status) of the newest estimate message older than t, or (None, None)."""
        for te, status in reversed(self.estimates):
            if te < t:
                return te, status
        return None, None

    def try_command(self) -> None:
        if self.pending is None:
            return
        sec, nsec, meas, applied = self.pending
        t = m.seconds_of(sec, nsec)
        if self.feedforward:
            te, status = self.estimate_before(t)
            if self.lockstep and self.previous_t > -math.inf and (te is None or te < self.previous_t):
                return  # lockstep: the estimate of the previous sample is on its way
            if te is not None:
                self.status = status
        self.pending = None
        self.previous_t = t
        status = self.status if self.feedforward else None
        reference = self.trajectory.evaluate(t + self.law.lead)  # lead: h with actuation_delay 1
        u = self.law.force(t, meas, reference, status, applied if math.isfinite(applied) else 0.0)
        if not math.isfinite(u):
            self.counts["nonfinite_forces"] += 1
            self.warn(self.get_logger().error, f"the controller produced a non-finite force at t = {t}; not sent")
            return
        if self.law.saturated:
            self.counts["saturated"] += 1
        self.last_ns = stamps.ns_of(sec, nsec)
        self.last_command = self.command_shape.encode(sec, nsec, (u,))
        self.send(self.pub_command, self.last_command)
        self.counts["commands"] += 1
        self.rate.tick()

    def on_watch(self) -> None:
        if self.last_state_wall is None or self.stale:
            return
        if time.monotonic() - self.last_state_wall > self.p["state_timeout"]:
            self.stale = True
            self.pending = None
            self.get_logger().error(f"no state for {self.p['state_timeout']} s: not commanding until states return")

    def apply_parameters(self, changed: dict) -> None:
        if "feedforward" in changed:
            self.feedforward = changed["feedforward"]
        if "force_limit" in changed:
            self.law.set_force_limit(changed["force_limit"])
        if "zeta" in changed or "omega_n" in changed:
            self.law.set_poles(self.p["zeta"], self.p["omega_n"])

    # -- reporting -------------------------------------------------------------------------
    def close(self) -> None:
        """The run's counts in the log too (a log is not empty when the diagnostics could not be recorded)."""
        counts = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        latched = self.status is not None and self.status.latched is not None
        self.get_logger().info(f"stopped: {counts}; feed-forward latched: {latched}")
        super().close()

    def publish_diagnostics(self) -> None:
        latched = self.status.latched if self.status is not None else None
        values = {
            "achieved_rate_hz": self.rate.overall(),
            "recent_rate_hz": self.rate.recent(),
            "feedforward": self.feedforward,
            "scheme": self.p["scheme"],
            "actuation_delay": self.p["actuation_delay"],
            "force_limit": self.law.force_limit,
            "estimate_latched": latched is not None,
            "omega_used": latched.omega if latched is not None else None,
            **self.counts,
            **self.law.counters,
        }
        if self.stale:
            level, text = 2, f"no state for more than {self.p['state_timeout']} s; not commanding"
        elif any(self.counts[k] for k in ("rejected_states", "rejected_estimates", "ahead_states", "ahead_estimates")):
            level, text = 1, "rejected input"
        else:
            level, text = 0, "commanding" if self.last_state_wall else "waiting for states"
        self.send_diagnostics(level, text, values)


def main(argv=None) -> int:
    from .process import run_node

    return run_node(ControllerNode, argv)


if __name__ == "__main__":
    from .process import exit_process

    exit_process(main())
