"""identifier_node: on-line algebraic identification of the harmonic disturbance (section 4).

Subscribes to ``avc/state``; per accepted sample makes one call into
:class:`avc_ros.core.harmonic.HarmonicIdentifier` and publishes the estimate
(``avc/harmonic_estimate``, fields in :data:`avc_ros.nodes.common.ESTIMATE_FIELDS`)
and the reconstructed disturbance f_e(t_k) (``avc/disturbance_estimate``, from
the estimate latched up to sample k-1: the feed-forward the controller uses at
t_k), both stamped with the sample they answer.

A state with non-finite values, the wrong joint names or the wrong number of
entries is rejected and counted, never fed to the identifier. A repeated stamp
(the lockstep plant's retry) is answered from cache; an older one is dropped.
"""

from __future__ import annotations

import os
import time

from ..core import scenario
from . import common as c
from .base import AvcNode


class IdentifierNode(AvcNode):
    def __init__(self):
        super().__init__("identifier_node")
        p = self.p
        self.identifier = scenario.build_identifier(p, p["sample_period"])
        qos, pub_qos = c.subscription_qos(p["timing_mode"]), c.publisher_qos()
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.pub_estimate = self.publisher(Float64MultiArray, c.ESTIMATE_TOPIC, pub_qos)
        self.pub_fe = self.publisher(WrenchStamped, c.DISTURBANCE_ESTIMATE_TOPIC, pub_qos)
        self.flush_publishers += [self.pub_estimate, self.pub_fe]
        self.create_subscription(JointState, c.STATE_TOPIC, self.on_state, qos, raw=True)
        self.estimate_shape, self.force_shape = c.shape("estimate"), c.shape("disturbance")
        self.last_ns = -1
        self.cache = None
        self.counts = dict(samples=0, rejected_states=0, duplicate_states=0, out_of_order_states=0)
        self.rate = c.RateMeter()
        self.last_state_wall = None

    def on_state(self, data: bytes) -> None:
        state = c.take_state(self, data)
        if state is None:
            return
        sec, nsec, meas, ns = state
        if ns == self.last_ns:
            self.counts["duplicate_states"] += 1
            for pub, m in zip((self.pub_estimate, self.pub_fe), self.cache, strict=True):
                self.send(pub, m)
            return
        if ns < self.last_ns:
            self.counts["out_of_order_states"] += 1
            return
        if self.last_ns < 0 and self.p["niceness"]:
            # only now: a process niced from its start is slow to discover its peers (seconds, on a busy machine)
            os.nice(self.p["niceness"])
        self.last_ns = ns
        self.last_state_wall = time.monotonic()
        t = c.seconds_of(sec, nsec)
        idf = self.identifier
        f_e = idf.feedforward(t)[0]  # from the estimate as it stood before this sample: what the controller uses
        idf.update(t, *meas)
        est = idf.estimate
        latched = (1.0, est.omega, est.a, est.b, est.t_ref) if est is not None else (0.0, 0.0, 0.0, 0.0, 0.0)
        values = (
            t,
            idf.omega_e,
            idf.amplitude_e,
            idf.phase_e,
            1.0 if idf.running_valid else 0.0,
            float(c.STAGES.index(idf.stage)),
            *latched,
            float(idf.restarts),
        )
        self.cache = (self.estimate_shape.encode(0, 0, values), self.force_shape.encode(sec, nsec, (f_e,)))
        self.send(self.pub_estimate, self.cache[0])
        self.send(self.pub_fe, self.cache[1])
        self.counts["samples"] += 1
        self.rate.tick()

    def publish_diagnostics(self) -> None:
        idf = self.identifier
        silent = self.last_state_wall is not None and time.monotonic() - self.last_state_wall > 1.0
        values = {
            "stage": idf.stage,
            "omega_e": idf.omega_e,
            "amplitude_e": idf.amplitude_e,
            "phase_e": idf.phase_e,
            "latches": idf.latches,
            "restarts": idf.restarts,
            "gaps": idf.gaps,
            "filled_samples": idf.filled,
            "achieved_rate_hz": self.rate.overall(),
            "recent_rate_hz": self.rate.recent(),
            **self.counts,
        }
        if silent:
            level, text = 2, "no state for more than 1 s"
        elif self.counts["rejected_states"]:
            level, text = 1, f"{self.counts['rejected_states']} state messages rejected"
        else:
            level, text = 0, idf.stage
        self.send_diagnostics(level, text, values)


def main(argv=None) -> int:
    return c.run_node(IdentifierNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
