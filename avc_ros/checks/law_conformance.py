"""``avc conformance --law NAME``: the checks any control law (a built-in or a plug-in of the
``avc_ros.control_laws`` entry-point group) must pass before the controller node hosts it.

Each check runs the law as the controller node does (``force`` once per sample with the measured state, L*
and its four derivatives of eq. (24), the estimator's status and the force applied since the previous
sample) in the offline closed loop (:func:`avc_ros.core.simulation.simulate_closed_loop`) on the plant of
the controller section's model, with no ROS. To judge the law and not an estimator, the status is an
oracle's: from :data:`LATCH` s on it holds the true section 6 disturbance (f = 2 sin(12 t + 0.7) N) as the
latched estimate, before that nothing. The tolerances tell a law that works from one that does not (the
chapter's law meets them by orders of magnitude), not a good law from a better one (bench/ does that):

- every command finite and within the force limit, and within a limit tightened at run time;
- L* followed without a disturbance, and the disturbance cancelled with the true estimate fed forward
  (:data:`TRACKING_TOLERANCE` on |x1 - L*| over the second after T2 + 0.5 s);
- ``reset()`` forgets: a reset law gives a fresh law's commands to rounding;
- with the ECP's encoders (quantized positions) every command is still finite and within the limit.

The identification excitation (``scheme: excitation``) is not a tracking law and fails the two tracking
checks by design.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..core import control, scenario
from ..core.estimator import LOCKED, Estimator, EstimatorStatus, HarmonicEstimate
from ..core.measurement import Sensor
from ..core.plant import HarmonicDisturbance, TwoDofPlant
from ..core.simulation import SimulationResult, simulate_closed_loop
from .conformance import Check, guarded

OMEGA, AMPLITUDE, PHASE = 12.0, 2.0, 0.7  # rad/s, N, rad: the section 6 disturbance
LATCH = 0.3  # s: the oracle's latch time (the chapter's identifier latches F0 by about 0.3 s)
TRACKING_TOLERANCE = 20e-6  # m
ECP_COUNTS = 226630.0  # counts/m of the ECP's encoders
TIGHTENED = 0.5  # the run-time limit as a share of the configured one


class Oracle(Estimator):
    """The true disturbance as the latched estimate from ``latch`` s on (nothing before)."""

    name = "oracle"

    def __init__(self, amplitude: float, latch: float = LATCH):
        self.t = -math.inf
        self.latch = latch
        self.truth = HarmonicEstimate(OMEGA, amplitude * math.cos(PHASE), amplitude * math.sin(PHASE), 0.0)
        self.amplitude = amplitude

    def update(self, t, state, applied=None) -> None:
        self.t = t

    def status(self) -> EstimatorStatus:
        if self.t < self.latch or self.amplitude == 0.0:
            return EstimatorStatus()
        return EstimatorStatus(OMEGA, self.amplitude, PHASE, True, LOCKED, self.truth, 0)


def _run(law, section: dict, h: float, duration: float, amplitude: float, counts: float = 0.0) -> SimulationResult:
    plant = TwoDofPlant(scenario.model_parameters(section), HarmonicDisturbance(amplitude, OMEGA, PHASE))
    sensor = Sensor(h, counts_per_meter=counts)
    return simulate_closed_loop(plant, sensor, Oracle(amplitude), law, scenario.build_trajectory(section), h, duration)


def _bounded(result: SimulationResult, limit: float) -> tuple[bool, str]:
    u = result.series["u"]
    bad = np.flatnonzero(~np.isfinite(u) | (np.abs(u) > limit))
    if bad.size:
        k = bad[0]
        return False, f"u = {u[k]!r} N at t = {result.series['t'][k]:.4f} s (limit {limit:g} N; {bad.size} samples)"
    return True, f"{u.size} commands, max |u| {np.max(np.abs(u)):.3g} N <= {limit:g} N"


def _tracking(result: SimulationResult, t2: float) -> tuple[bool, str]:
    s = result.series
    window = (s["t"] >= t2 + 0.5) & (s["t"] <= t2 + 1.5)
    err = float(np.max(np.abs(s["x1_true"][window] - s["reference"][window])))
    ok = math.isfinite(err) and err <= TRACKING_TOLERANCE
    return ok, f"max |x1 - L*| {err * 1e6:.3g} um over [T2 + 0.5, T2 + 1.5] s (tolerance {TRACKING_TOLERANCE * 1e6:g})"


def run_law_checks(name: str, section: dict, sample_period: float) -> list[Check]:
    """Every check against fresh instances of the control law ``name`` built from the controller ``section`` (its
    parameters and :class:`~avc_ros.core.control.LawContext`), as :func:`avc_ros.core.control.build_law` builds
    it; a check that raises fails with the exception."""
    h = sample_period
    checks: list[Check] = []
    section = {**section, "scheme": name}
    t2 = section["reference_end"]
    duration = t2 + 1.5

    def guard(title: str, fn: Callable[[], tuple[bool, str]]) -> None:
        checks.append(guarded(title, fn))

    def new():
        return control.build_law(section, h)

    def builds():
        law = new()
        cls = control.law_class(name)
        missing = [k for k in cls.PARAMS if k not in section]
        if missing:
            return False, f"not in the section: {missing}"
        return True, f"{type(law).__name__}, force limit {law.force_limit:g} N"

    guard("builds from the controller section (its PARAMS and the context)", builds)
    if not checks[-1].passed:
        return checks
    limit = new().force_limit

    disturbed: list[SimulationResult] = []

    def bounded():
        disturbed.append(_run(new(), section, h, duration, AMPLITUDE))
        return _bounded(disturbed[0], limit)

    guard("section 6 with the true estimate fed: every command finite, within the force limit", bounded)

    def tightened():
        law = new()
        law.set_force_limit(TIGHTENED * limit)
        return _bounded(_run(law, section, h, 3.0, AMPLITUDE), TIGHTENED * limit)

    guard(f"a force limit tightened at run time to {TIGHTENED:g} x holds", tightened)

    def follows():
        return _tracking(_run(new(), section, h, duration, 0.0), t2)

    guard("follows L* (eq. 24) with no disturbance", follows)

    def cancels():
        return _tracking(disturbed[0] if disturbed else _run(new(), section, h, duration, AMPLITUDE), t2)

    guard("cancels the section 6 disturbance with the true estimate fed forward", cancels)

    def forgets():
        law = new()
        _run(law, section, h, 1.0, AMPLITUDE)
        law.reset()
        again = _run(law, section, h, 1.0, AMPLITUDE).series["u"]
        fresh = _run(new(), section, h, 1.0, AMPLITUDE).series["u"]
        diff = float(np.max(np.abs(again - fresh)))
        return diff <= 1e-9 * max(1.0, float(np.max(np.abs(fresh)))), f"reset law vs fresh law: max |du| {diff:.3g} N"

    guard("reset() forgets: a reset law commands what a fresh one does", forgets)

    def encoders():
        return _bounded(_run(new(), section, h, duration, AMPLITUDE, counts=ECP_COUNTS), limit)

    guard("ECP encoders: every command finite, within the force limit", encoders)
    return checks
