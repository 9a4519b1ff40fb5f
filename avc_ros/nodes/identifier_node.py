"""identifier_node: estimation of the harmonic disturbance (section 4), by the estimator the ``method`` selects.

Subscribes to ``avc/state``; per accepted sample makes one call into the
estimator (:mod:`avc_ros.core.estimator`; the default ``algebraic`` is the
chapter's identifier, :class:`avc_ros.core.harmonic.AlgebraicEstimator`) and
publishes the estimate (``avc/harmonic_estimate``, fields in
:data:`avc_ros.interfaces.ESTIMATE_FIELDS`) and the reconstructed disturbance
f_e(t_k) (``avc/disturbance_estimate``, from the estimate latched up to sample
k-1: the feed-forward the controller uses at t_k), both stamped with the sample
they answer.

A state with non-finite values, the wrong joint names or the wrong number of
entries is rejected and counted, never fed to the estimator. A repeated stamp
(the lockstep plant's retry) is answered from cache; an older one is dropped.

``~/restart`` (std_srvs/Trigger) restarts the identification at the next sample (the
estimator's ``restart``), as ``restart_period`` does on its own; the estimate's
``restarts`` field and the diagnostics count it.
(the lockstep plant's retry) is answered from cache; an older one is dropped; one
more than a second after the stream's newest is refused and counted
(:mod:`avc_ros.stamps`), never adopted as the time base.
"""

from __future__ import annotations

import os
import time

from .. import interfaces as ifc
from .. import stamps
from ..config import ConfigError
from ..core import estimator, scenario
from . import messages as m
from . import qos
from .base import AvcNode
from .stats import RateMeter


def estimate_values(t: float, status: estimator.EstimatorStatus) -> tuple[float, ...]:
    """The estimate message's numbers (:data:`avc_ros.interfaces.ESTIMATE_FIELDS`) for a status at time t."""
    est = status.latched
    latched = (1.0, est.omega, est.a, est.b, est.t_ref) if est is not None else (0.0, 0.0, 0.0, 0.0, 0.0)
    return (
        t,
        status.omega,
        status.amplitude,
        status.phase,
        1.0 if status.valid else 0.0,
        float(ifc.STAGES.index(status.stage)),
        *latched,
        float(status.restarts),
    )


class IdentifierNode(AvcNode):
    def __init__(self):
        super().__init__("identifier_node")
        p = self.p
        try:
            self.estimator = estimator.load(p["method"], scenario.model_parameters(p), p["sample_period"], p)
        except (ValueError, TypeError) as e:
            raise ConfigError(f"node identifier_node: method = {p['method']!r}: {e}") from None
        why = estimator.status_problem(self.estimator.status())
        if why:  # a plug-in whose status the estimate message cannot carry: refused before any sample
            raise ConfigError(f"node identifier_node: method = {p['method']!r}: its status is not publishable: {why}")
        sub_qos, pub_qos = qos.subscription_qos(p["timing_mode"], critical=False), qos.publisher_qos()
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.pub_estimate = self.publisher(Float64MultiArray, ifc.ESTIMATE_TOPIC, pub_qos)
        self.pub_fe = self.publisher(WrenchStamped, ifc.DISTURBANCE_ESTIMATE_TOPIC, pub_qos)
        self.flush_publishers += [self.pub_estimate, self.pub_fe]
        qos.StreamSubscription(self, JointState, ifc.STATE_TOPIC, self.on_state, sub_qos)
        from std_srvs.srv import Trigger

        self.create_service(Trigger, "~/restart", self.on_restart)
        self.estimate_shape, self.force_shape = m.shape("estimate"), m.shape("disturbance")
        self.last_ns = -1
        self.cache = None
        self.gate = stamps.StampGate()
        self.counts = dict(samples=0, rejected_states=0, duplicate_states=0, out_of_order_states=0)
        self.counts["restart_requests"] = 0
        self.counts["inactive_states"] = 0  # states marked as not actuating: not integrated / not answered
        self.counts.update(ahead_states=0, rebased=0, unpublishable_statuses=0)
        self.rate = RateMeter()
        self.last_state_wall = None
        self.get_logger().info(f"identifier: method {p['method']}, h = {p['sample_period']} s")

    def on_state(self, data: bytes) -> None:
        state = m.take_state(self, data)
        if state is None:
            return
        sec, nsec, meas, applied, ns = state
        verdict = self.gate.classify(ns)
        if verdict == stamps.DUPLICATE:
            self.counts["duplicate_states"] += 1
            for pub, msg in zip((self.pub_estimate, self.pub_fe), self.cache, strict=True):
                self.send(pub, msg)
            return
        if verdict == stamps.OLD:
            self.counts["out_of_order_states"] += 1
            return
        if verdict == stamps.AHEAD:
            self.counts["ahead_states"] += 1
            self.warn(self.get_logger().warning, f"refused a state stamped {ns} ns: far ahead of the stream")
            return
        if verdict == stamps.REBASED:
            self.counts["rebased"] += 1
            self.get_logger().warning(f"the state stream's time base moved to {ns} ns; identification restarts")
            self.estimator.restart()
        if self.last_ns < 0 and self.p["niceness"]:
            if self.shares_process:  # it would slow the loop's thread too
                self.get_logger().info("niceness not applied: the node shares its process (loop_container)")
            else:  # only now: a process niced from its start is slow to discover its peers (seconds, busy machine)
                os.nice(self.p["niceness"])
        self.last_ns = ns
        self.last_state_wall = time.monotonic()
        t = m.seconds_of(sec, nsec)
        est = self.estimator
        f_e = est.feedforward(t)[0]  # from the estimate as it stood before this sample: what the controller uses
        est.update(t, meas, applied)
        status = est.status()
        why = estimator.status_problem(status)
        if why:  # never published as it is: no estimate for this sample (no feed-forward), counted and said
            self.counts["unpublishable_statuses"] += 1
            self.warn(self.get_logger().error, f"method {self.p['method']}: status not publishable ({why}); sent none")
            status = estimator.EstimatorStatus()
        values = estimate_values(t, status)
        self.cache = (self.estimate_shape.encode(0, 0, values), self.force_shape.encode(sec, nsec, (f_e,)))
        self.send(self.pub_estimate, self.cache[0])
        self.send(self.pub_fe, self.cache[1])
        self.counts["samples"] += 1
        self.rate.tick()

    def on_restart(self, request, response):
        self.estimator.restart()
        self.counts["restart_requests"] += 1
        response.success = True
        response.message = f"identification restarts at the next sample (after {self.counts['samples']} samples)"
        self.get_logger().info(f"~/restart: {response.message}")
        return response

    def close(self) -> None:
        """The run's counts in the log too (a log is not empty when the diagnostics could not be recorded)."""
        counters = {**self.counts, **self.estimator.counters}
        status = self.estimator.status()
        self.get_logger().info(
            f"stopped at stage {status.stage}: " + ", ".join(f"{k} {v}" for k, v in counters.items())
        )
        super().close()

    def publish_diagnostics(self) -> None:
        status = self.estimator.status()
        silent = self.last_state_wall is not None and time.monotonic() - self.last_state_wall > 1.0
        values = {
            "method": self.p["method"],
            "stage": status.stage,
            "omega_e": status.omega,
            "amplitude_e": status.amplitude,
            "phase_e": status.phase,
            **self.estimator.counters,
            "achieved_rate_hz": self.rate.overall(),
            "recent_rate_hz": self.rate.recent(),
            **self.counts,
        }
        if silent:
            level, text = 2, "no state for more than 1 s"
        elif self.counts["rejected_states"] or self.counts["ahead_states"]:
            n = self.counts["rejected_states"] + self.counts["ahead_states"]
            level, text = 1, f"{n} state messages rejected"
        else:
            level, text = 0, status.stage
        self.send_diagnostics(level, text, values)


def main(argv=None) -> int:
    from .process import run_node

    return run_node(IdentifierNode, argv)


if __name__ == "__main__":
    from .process import exit_process

    exit_process(main())
