"""Offline closed-loop simulation of section 6: the same core calls the nodes make, in the same order.

Per sample k, at t = t0 + k h:

1. the sensor measures the plant state (the plant node's publish),
2. the controller computes u from the measurement, the reference and the
   latched disturbance estimate as it stood after sample k-1 (the controller
   node),
3. the identifier takes the measurement (the identifier node, which in the
   graph runs in parallel with the controller, so its result for sample k
   reaches the controller in time for sample k+1),
4. the plant advances one sample under u held (the plant node).

The one-sample delay of the estimate in step 2 is what a distributed
implementation has anyway; it keeps the identifier off the loop's critical
path (plant -> controller -> plant), and it only matters at the sample where
a new estimate latches.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .flatness import FlatnessController
from .harmonic import HarmonicIdentifier
from .trajectory import BezierTrajectory

#: Columns of the logged time series, all SI.
COLUMNS = (
    "t",  # s
    "x1",  # measured primary position, m
    "v1",  # measured primary velocity, m/s
    "x2",  # measured absorber position, m
    "v2",  # measured absorber velocity, m/s
    "u",  # applied control force, N
    "f",  # true disturbance, N
    "f_e",  # disturbance estimate used by the controller, N
    "omega_e",  # identifier's current omega, rad/s
    "amplitude_e",  # identifier's current F0, N
    "phase_e",  # identifier's current phase at t = 0, rad
    "reference",  # L*(t), m
    "x1_true",  # true primary position, m
)


def control_step(controller: FlatnessController, reference, feedforward, measurement) -> float:
    """The controller node's one call: u (N) for a measurement.

    ``reference`` is L* and its four derivatives at the measurement's time,
    ``feedforward`` is ``(f_e, f_e', f_e'')`` there, or zeros when the
    controller runs without the disturbance estimate.
    """
    x1, v1, x2, v2 = measurement
    f, df, ddf = feedforward
    return controller.force(x1, v1, x2, v2, reference, f, df, ddf)


@dataclass
class SimulationResult:
    series: dict[str, np.ndarray]
    wall_time: float
    duration: float
    identifier: HarmonicIdentifier | None = None
    meta: dict = field(default_factory=dict)


def simulate_closed_loop(
    plant,
    sensor,
    identifier: HarmonicIdentifier | None,
    controller: FlatnessController | None,
    trajectory: BezierTrajectory | None,
    sample_period: float,
    duration: float,
    feedforward: bool = True,
    progress=None,
) -> SimulationResult:
    """Run the loop for ``duration`` s; ``controller=None`` gives the uncontrolled plant (u = 0).

    ``progress(done, total)`` is called every 1000 samples when given.
    """
    h = float(sample_period)
    n = int(round(duration / h))
    t0 = plant.t
    rows = []
    append = rows.append
    zero = (0.0, 0.0, 0.0)
    dist = plant.disturbance.force
    start = time.perf_counter()
    for k in range(n + 1):
        t = t0 + k * h
        x1t, v1t, x2t, v2t = plant.state
        meas = sensor.measure(x1t, v1t, x2t, v2t)
        if identifier is not None:
            ff = identifier.feedforward(t) if feedforward else zero
            identifier.update(t, *meas)
            ident = (identifier.omega_e, identifier.amplitude_e, identifier.phase_e)
        else:
            ff, ident = zero, zero
        if controller is not None:
            reference = trajectory.evaluate(t)
            u = control_step(controller, reference, ff, meas)
            ref = reference[0]
        else:
            u, ref = 0.0, 0.0
        append((t, *meas, u, dist(t), ff[0], *ident, ref, x1t))
        if progress is not None and k % 1000 == 0:
            progress(k, n + 1)
        if k < n:
            plant.step(u, h)
    wall = time.perf_counter() - start
    data = np.array(rows)
    series = {name: data[:, i] for i, name in enumerate(COLUMNS)}
    return SimulationResult(series, wall, n * h, identifier)


def simulate_estimated_loop(
    plant,
    sensor,
    estimator,
    controller,
    trajectory: BezierTrajectory | None,
    sample_period: float,
    duration: float,
    progress=None,
) -> SimulationResult:
    """The loop of :func:`simulate_closed_loop` for an :class:`~avc_ros.core.estimator.Estimator` and a
    controller with the per-sample call ``controller.force(t, state, reference, status, applied)``
    (:class:`~avc_ros.core.robust.RobustController`).

    Same order as the nodes: the controller sees the estimator's status after sample k-1 and the force
    applied since sample k-1 (what the plant node reports); then the estimator takes sample k with that
    force. ``estimator=None`` runs the controller without one; ``controller=None`` gives u = 0.
    The time series have the columns of :data:`COLUMNS`; ``f_e`` is the controller's feed-forward when it
    has one (its ``law``), else the estimate's.
    """
    h = float(sample_period)
    n = int(round(duration / h))
    t0 = plant.t
    rows = []
    append = rows.append
    dist = plant.disturbance.force
    status = estimator.status() if estimator is not None else None
    applied = 0.0
    start = time.perf_counter()
    for k in range(n + 1):
        t = t0 + k * h
        x1t, v1t, x2t, v2t = plant.state
        meas = sensor.measure(x1t, v1t, x2t, v2t)
        if controller is not None:
            reference = trajectory.evaluate(t)
            u = controller.force(t, meas, reference, status, applied)
            ref = reference[0]
        else:
            u, ref = 0.0, 0.0
        if estimator is not None:
            estimator.update(t, meas, applied)
            status = estimator.status()
            ident = (status.omega, status.amplitude, status.phase)
            fe = status.latched.derivatives(t)[0] if status.latched is not None else 0.0
        else:
            ident, fe = (0.0, 0.0, 0.0), 0.0
        obs = getattr(controller, "observers", None)
        if obs is not None:
            fe = obs.primary.lumped_force()[0]
        append((t, *meas.with_velocities(), u, dist(t), fe, *ident, ref, x1t))
        if progress is not None and k % 1000 == 0:
            progress(k, n + 1)
        if k < n:
            plant.step(u, h)
            applied = u
    wall = time.perf_counter() - start
    data = np.array(rows)
    series = {name: data[:, i] for i, name in enumerate(COLUMNS)}
    return SimulationResult(series, wall, n * h, None, meta={"estimator": estimator, "controller": controller})
