"""Offline closed-loop simulation of section 6: the same core calls the nodes make, in the same order.

Per sample k, at t = t0 + k h:

1. the sensor measures the plant state (the plant node's publish),
2. the controller computes u from the measurement, the reference and the
   latched disturbance estimate as it stood after sample k-1 (the controller
   node),
3. the estimator takes the measurement and the force applied since the
   previous sample (the identifier node, which in the
   graph runs in parallel with the controller, so its result for sample k
   reaches the controller in time for sample k+1),
4. the plant advances one sample under u held (the plant node); with
   ``actuation_delay = 1`` under the command of sample k-1 instead (zero at
   k = 0), u being held over the next sample (the plant node's delay mode).

The one-sample delay of the estimate in step 2 is what a distributed
implementation has anyway; it keeps the identifier off the loop's critical
path (plant -> controller -> plant), and it only matters at the sample where
a new estimate latches.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .control import CertaintyEquivalence, ControlLaw
from .estimator import Estimator
from .flatness import FlatnessController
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
    """u (N) of the flatness law for a measurement.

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
    estimator: Estimator | None = None
    controller: ControlLaw | None = None
    meta: dict = field(default_factory=dict)


class DirectPlant:
    """The core plant model and sensor as the loop's plant: what :func:`run_loop` reads and writes.

    The plant port of the offline loop. ``read()`` returns the current sample ``(t, measurement, applied,
    x1_true, f_true)``: its time t0 + k h (s), the sensor's measurement (a
    :class:`~avc_ros.core.state.CartState`), the force held since the previous sample (N), the true x1 (m) and
    the true disturbance (N); ``write(u)`` holds the command u (N) over the interval to the next sample, or with
    ``actuation_delay = 1`` the command of the previous sample (zero over [t0, t0 + h]), and advances to it.
    ``avc sim`` runs its driver through :class:`avc_ros.drivers.offline.HostedDriver` instead, the other
    port: the same loop, the driver behind the plant node's safety limits.
    """

    def __init__(self, plant, sensor, sample_period: float, actuation_delay: int = 0):
        if actuation_delay not in (0, 1):
            raise ValueError(f"actuation_delay = {actuation_delay!r}: 0 or 1 samples")
        self.plant, self.sensor = plant, sensor
        self.h = float(sample_period)
        self.delay = actuation_delay
        self.t0 = plant.t
        self.k = 0
        self.applied = 0.0  # the force held since the previous sample
        self.queued = 0.0  # with the delay: the command of the previous sample, for the interval from this one
        self.force = plant.disturbance.force

    def read(self):
        t = self.t0 + self.k * self.h
        x1t, v1t, x2t, v2t = self.plant.state
        return t, self.sensor.measure(x1t, v1t, x2t, v2t), self.applied, x1t, self.force(t)

    def write(self, u: float) -> None:
        if self.delay:
            u, self.queued = self.queued, u
        self.plant.step(u, self.h)
        self.applied = u
        self.k += 1


def simulate_closed_loop(
    plant,
    sensor,
    estimator: Estimator | None,
    controller: ControlLaw | FlatnessController | None,
    trajectory: BezierTrajectory | None,
    sample_period: float,
    duration: float,
    feedforward: bool = True,
    progress=None,
    record_cost: bool = False,
    actuation_delay: int = 0,
) -> SimulationResult:
    """Run the loop for ``duration`` s on the core ``plant`` model measured by ``sensor``, in the order of the
    module docstring: :func:`run_loop` on a :class:`DirectPlant`.

    ``actuation_delay`` (0 or 1): the plant applies the command of sample k over [t_{k+d}, t_{k+d+1}]; the
    controller's law knows it or not (:class:`~avc_ros.core.control.DelayCompensated`, whose ``lead`` moves the
    reference to t + h). The other arguments are :func:`run_loop`'s.
    """
    port = DirectPlant(plant, sensor, sample_period, actuation_delay)
    return run_loop(
        port, estimator, controller, trajectory, sample_period, duration, feedforward, progress, record_cost
    )


def run_loop(
    port,
    estimator: Estimator | None,
    controller: ControlLaw | FlatnessController | None,
    trajectory: BezierTrajectory | None,
    sample_period: float,
    duration: float,
    feedforward: bool = True,
    progress=None,
    record_cost: bool = False,
) -> SimulationResult:
    """Run the loop for ``duration`` s on the plant ``port`` (:class:`DirectPlant`'s ``read`` and ``write``), in
    the order of the module docstring.

    ``controller`` is a :class:`~avc_ros.core.control.ControlLaw`; a bare
    :class:`~avc_ros.core.flatness.FlatnessController` is run as the chapter's certainty-equivalence law
    (with ``feedforward``). ``controller=None`` gives the uncontrolled plant (u = 0); ``estimator=None`` the
    loop without identification. The series have the columns of :data:`COLUMNS` (``f_e`` is what the
    controller fed forward). ``progress(done, total)`` is called every 1000 samples when given;
    ``record_cost`` keeps the controller's and estimator's wall time per sample (s) in ``meta["cost"]``.
    The ``reference`` column is L*(t), ``u`` the command of the sample (what the port is written), and ``f_e``
    what the law fed forward (with a delay-compensated law, f_e at t + h).
    """
    if isinstance(controller, FlatnessController):
        controller = CertaintyEquivalence(controller, feedforward)
    h = float(sample_period)
    n = int(round(duration / h))
    rows = []
    append = rows.append
    cost = []
    clock = time.perf_counter
    read, write = port.read, port.write
    status = estimator.status() if estimator is not None else None
    ident = (0.0, 0.0, 0.0)
    lead = controller.lead if controller is not None else 0.0
    start = clock()
    for k in range(n + 1):
        t, meas, applied, x1t, f = read()
        c0 = clock() if record_cost else 0.0
        if controller is not None:
            reference = trajectory.evaluate(t + lead) if lead else trajectory.evaluate(t)
            u = controller.force(t, meas, reference, status, applied)
            ref = trajectory.evaluate(t)[0] if lead else reference[0]
            fe = controller.feedforward_used
        else:
            u, ref, fe = 0.0, 0.0, 0.0
        if estimator is not None:
            estimator.update(t, meas, applied)
            status = estimator.status()
            ident = (status.omega, status.amplitude, status.phase)
        if record_cost:
            cost.append(clock() - c0)
        append((t, *meas.with_velocities(), u, f, fe, *ident, ref, x1t))
        if progress is not None and k % 1000 == 0:
            progress(k, n + 1)
        if k < n:
            write(u)
    wall = clock() - start
    data = np.array(rows)
    series = {name: data[:, i] for i, name in enumerate(COLUMNS)}
    meta = {"cost": np.array(cost)} if record_cost else {}
    return SimulationResult(series, wall, n * h, estimator, controller, meta)
