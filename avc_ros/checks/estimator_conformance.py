"""``avc conformance --estimator NAME``: the checks any disturbance estimator (a built-in or a plug-in of the
``avc_ros.estimators`` entry-point group) must pass before the identifier node hosts it.

Each check runs the estimator, as the identifier node does (``update`` per sample, ``status`` after it), on
the uncontrolled plant of section 6 (Table 1, f = 2 sin(12 t + 0.7) N, h = 0.000884 s) in this process, with
no ROS, and judges what the node would publish: the status's numbers must be finite and its stage one of
:data:`avc_ros.core.estimator.STAGES` at every sample (the estimate message could not be built otherwise),
and the latched estimate must be the disturbance to within loose tolerances (1 % in omega, 5 % in F0 by 2 s
with exact positions, which the algebraic estimators meet by 1e-6 or better): they tell an estimator that
works from one that does not, not a good one from a better one (bench/peers_bench.py does that). The peers of
bench/peers_bench.py are held to the same checks: test_estimator_conformance says which pass.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from ..core import estimator
from ..core.measurement import Sensor
from ..core.plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant
from ..core.state import CartState
from .conformance import Check, guarded

OMEGA, AMPLITUDE, PHASE = 12.0, 2.0, 0.7  # rad/s, N, rad: the section 6 disturbance, at a phase not 0
ECP_COUNTS = 226630.0  # counts/m of the ECP's encoders


class Run:
    """One estimator driven by the uncontrolled plant; ``statuses`` holds (t, status) of every sample."""

    def __init__(self, est: estimator.Estimator, model: TwoDofParameters, h: float, amplitude: float, counts=0.0):
        self.est, self.h = est, h
        self.plant = TwoDofPlant(model, HarmonicDisturbance(amplitude, OMEGA, PHASE))
        self.sensor = Sensor(h, counts_per_meter=counts)
        self.k = 0
        self.statuses: list[tuple[float, estimator.EstimatorStatus]] = []

    def advance(self, seconds: float, skip: Callable[[int], bool] = lambda k: False) -> None:
        for _ in range(int(round(seconds / self.h))):
            t = self.k * self.h
            if not skip(self.k):
                x1, v1, x2, v2 = self.sensor.measure(*self.plant.state)
                self.est.update(t, CartState(x1, v1, x2, v2), 0.0)
                self.statuses.append((t, self.est.status()))
            self.plant.step(0.0, self.h)
            self.k += 1


def _malformed(t: float, s) -> str:
    why = estimator.status_problem(s)
    return f"t = {t:.4f} s: {why}" if why else ""


def _accurate(run: Run, omega_tol: float, amplitude_tol: float) -> tuple[bool, str]:
    e = run.est.status().latched
    if e is None:
        return False, f"nothing latched by t = {run.k * run.h:.2f} s"
    d_omega, d_amp = abs(e.omega / OMEGA - 1.0), abs(e.amplitude / AMPLITUDE - 1.0)
    ok = d_omega <= omega_tol and d_amp <= amplitude_tol
    return ok, f"omega {e.omega:.6g} rad/s ({d_omega:.1e} off), F0 {e.amplitude:.4g} N ({d_amp:.1e} off)"


def run_estimator_checks(
    name: str, model: TwoDofParameters, sample_period: float, params: dict, factory=None
) -> list[Check]:
    """Every check against fresh instances of the estimator ``name`` (its parameters from ``params``, the
    identifier node's section; ``factory(model, h, params)`` in place of the registry's class, for a class
    not registered); a check that raises fails with the exception."""
    h = sample_period
    checks: list[Check] = []

    def new() -> estimator.Estimator:
        if factory is not None:
            return factory(model, h, params)
        return estimator.load(name, model, h, params)

    def guard(title: str, fn: Callable[[], tuple[bool, str]]) -> None:
        checks.append(guarded(title, fn))

    def builds():
        est = new()
        why = estimator.status_problem(est.status())
        if why:
            return False, f"its status before any sample: {why}"
        missing = [k for k in type(est).PARAMS if k not in params]
        return not missing, "PARAMS all in the section" if not missing else f"not in the section: {missing}"

    guard("constructs from the identifier section, its first status publishable", builds)
    if not checks[-1].passed:
        return checks

    exact = Run(new(), model, h, AMPLITUDE)

    def well_formed():
        exact.advance(1.0)
        bad = next((why for t, s in exact.statuses if (why := _malformed(t, s))), "")
        f = exact.est.feedforward(1.0)
        if not bad and not all(math.isfinite(v) for v in f):
            bad = f"feedforward(1.0) = {f}"
        return not bad, bad or f"{len(exact.statuses)} statuses publishable, feedforward finite"

    def by_two_seconds():
        exact.advance(1.0)
        bad = next((why for t, s in exact.statuses if (why := _malformed(t, s))), "")
        return (False, bad) if bad else _accurate(exact, 1e-2, 5e-2)

    guard("every status publishable (finite numbers, a known stage)", well_formed)
    guard("identifies omega within 1 % and F0 within 5 % by 2 s, exact positions", by_two_seconds)

    def gap():
        run = Run(new(), model, h, AMPLITUDE)
        lost = set(range(int(0.6 / h), int(0.6 / h) + 5))
        run.advance(2.5, skip=lambda k: k in lost)
        bad = next((why for t, s in run.statuses if (why := _malformed(t, s))), "")
        if bad:
            return False, bad
        return _accurate(run, 1e-2, 5e-2)

    guard("5 lost samples at 0.6 s: still publishable and accurate at 2.5 s", gap)

    def restart():
        exact.est.restart()
        exact.advance(2.0)
        bad = next((why for t, s in exact.statuses if (why := _malformed(t, s))), "")
        return (False, bad) if bad else _accurate(exact, 1e-2, 5e-2)

    guard("restart at 2 s: identifies again, accurate at 4 s", restart)

    def encoders():
        run = Run(new(), model, h, AMPLITUDE, counts=ECP_COUNTS)
        run.advance(2.0)
        bad = next((why for t, s in run.statuses if (why := _malformed(t, s))), "")
        return (False, bad) if bad else _accurate(run, 5e-2, 2e-1)

    guard("ECP encoders: omega within 5 %, F0 within 20 % by 2 s", encoders)

    def no_disturbance():
        run = Run(new(), model, h, 0.0, counts=ECP_COUNTS)
        run.advance(2.0)
        bad = next((why for t, s in run.statuses if (why := _malformed(t, s))), "")
        e = run.est.status().latched
        if bad:
            return False, bad
        if e is not None and e.amplitude > 0.1:
            return False, f"latched F0 {e.amplitude:.3g} N at omega {e.omega:.3g} rad/s with no disturbance"
        return True, "nothing latched" if e is None else f"latched F0 {e.amplitude:.2g} N only"

    guard("no disturbance, encoders at rest: publishable, no feed-forward above 0.1 N", no_disturbance)
    return checks
