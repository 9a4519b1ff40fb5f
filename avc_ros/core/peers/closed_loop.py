"""An offline closed loop with a canceller in the controller's feed-forward slot (issue 16 comparison).

The same order of calls as :func:`avc_ros.core.simulation.simulate_closed_loop`
(measure, control with the estimate after the previous sample, update the
canceller, step the plant), but the feed-forward comes from a
:class:`~avc_ros.core.peers.cancellers.Canceller`, which also gets the measured
tracking error e = x1 - L*. Cancellers and estimators see positions only
(velocities None) and the force applied over the previous sample; the
controller gets the sensor's velocities (differenced, on an ECP).
"""

from __future__ import annotations

import time

import numpy as np

from ..flatness import FlatnessController
from ..state import CartState
from ..trajectory import BezierTrajectory
from .cancellers import Canceller


def simulate_with_canceller(
    plant,
    sensor,
    canceller: Canceller | None,
    controller: FlatnessController | None,
    trajectory: BezierTrajectory,
    sample_period: float,
    duration: float,
) -> dict[str, np.ndarray]:
    """Series t, x1_true, x1, reference, u, f, f_e, omega_e and cost_us (canceller work per sample)."""
    h = float(sample_period)
    n = int(round(duration / h))
    t0 = plant.t
    dist = plant.disturbance.force
    cols = {k: np.zeros(n + 1) for k in ("t", "x1_true", "x1", "reference", "u", "f", "f_e", "omega_e", "cost_us")}
    applied = 0.0
    zero = (0.0, 0.0, 0.0)
    for k in range(n + 1):
        t = t0 + k * h
        x1t, v1t, x2t, v2t = plant.state
        meas = sensor.measure(x1t, v1t, x2t, v2t)
        ref = trajectory.evaluate(t)
        ff = canceller.feedforward(t) if canceller is not None else zero
        u = controller.force(meas.x1, meas.v1, meas.x2, meas.v2, ref, *ff) if controller is not None else 0.0
        c0 = time.perf_counter()
        if canceller is not None:
            canceller.update(t, CartState(meas.x1, None, meas.x2, None), applied, meas.x1 - ref[0])
        cost = time.perf_counter() - c0
        w = canceller.omega() if canceller is not None else None
        for key, val in (
            ("t", t),
            ("x1_true", x1t),
            ("x1", meas.x1),
            ("reference", ref[0]),
            ("u", u),
            ("f", dist(t)),
            ("f_e", ff[0]),
            ("omega_e", 0.0 if w is None else w),
            ("cost_us", cost * 1e6),
        ):
            cols[key][k] = val
        if k < n:
            plant.step(u, h)
            applied = u
    return cols
