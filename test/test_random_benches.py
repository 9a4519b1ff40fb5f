"""Issue 26's mechanisms for random benches: the switch-on ramp of the feed-forward, the phi residual, the
confidence gate of a re-acquisition and the change test whose thresholds follow the measured noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avc_ros.core import scenario as sc
from avc_ros.core.estimator import estimator_class
from avc_ros.core.params import defaults
from avc_ros.core.plant import TwoDofParameters
from avc_ros.core.robust import RobustController, switch_on_ramp
from avc_ros.core.tracking import harmonic_residual
from avc_ros.core.trajectory import BezierTrajectory

H = 0.000884
ECP = 226630.0
NOMINAL = dict(m1=10.0, m2=2.0, k1=1000.0, k2=200.0, k1p=100.0, k2p=50.0)
PLANT = dict(
    disturbance_amplitude=2.0,
    disturbance_frequency=12.0,
    disturbance_phase=0.0,
    integration_substeps=1,
    encoder_counts_per_meter=0.0,
    position_noise_std=0.0,
    velocity_from_positions=False,
    velocity_filter_cutoff=0.0,
    noise_seed=0,
    sample_period=H,
    **NOMINAL,
)
ENCODERS = dict(encoder_counts_per_meter=ECP, velocity_from_positions=True)


def closed_loop(plant_overrides: dict, duration: float, controller: dict | None = None, estimator: dict | None = None):
    """The robust path (algebraic_ekf + the robust law, their defaults, or with ``estimator``'s and ``controller``'s
    parameters) on the nominal plant's model (the true plant: ``plant_overrides``); yields (t, u, estimator) per
    sample."""
    ps = {**PLANT, **plant_overrides}
    model = TwoDofParameters(**NOMINAL)
    plant, sensor = sc.build_plant(ps), sc.build_sensor(ps)
    cls = estimator_class("algebraic_ekf")
    est = cls(model, H, {**defaults(cls.PARAMS), **(estimator or {})})
    ctrl = RobustController(model, H, controller or {})
    traj = BezierTrajectory(0.01, 5.0, 10.0)
    applied, status = 0.0, est.status()
    for k in range(int(round(duration / H))):
        t = k * H
        meas = sensor.measure(*plant.state)
        u = ctrl.force(t, meas, traj.evaluate(t), status, applied)
        est.update(t, meas, applied)
        status = est.status()
        yield t, u, est
        plant.step(u, H)
        applied = u


def test_switch_on_ramp_is_c2_and_its_derivatives_are_the_ramps():
    """r rises from 0 to 1 with r' and r'' zero at both ends; r' and r'' equal central differences of r."""
    d = 0.3
    assert switch_on_ramp(0.0, d) == (0.0, 0.0, 0.0)
    assert switch_on_ramp(1.0, d) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    assert switch_on_ramp(2.0, d) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    eps = 1e-5
    for s in np.linspace(0.05, 0.95, 19):
        r, dr, ddr = switch_on_ramp(s, d)
        rp, rm = switch_on_ramp(s + eps, d)[0], switch_on_ramp(s - eps, d)[0]
        assert dr == pytest.approx((rp - rm) / (2 * eps * d), rel=1e-6)
        assert ddr == pytest.approx((rp - 2 * r + rm) / (eps * d) ** 2, rel=1e-4, abs=1e-3)
        assert 0.0 < r < 1.0


def test_harmonic_residual_removes_the_model_and_keeps_white_noise():
    """Constant + ramp + harmonic at omega leave nothing; white noise of std sigma leaves sigma sqrt((n - 4) / n)
    in expectation (4 fitted coefficients), within 3 % on 20,000 samples."""
    n = 20000
    tau = np.arange(n) * H
    y = 0.3 - 2.0 * tau + 1.7 * np.sin(12.0 * tau + 0.4)
    assert harmonic_residual(y, H, 12.0) < 1e-10
    assert harmonic_residual(y, H, 15.0) > 0.05  # the wrong frequency does not explain it
    sigma = 0.01
    noise = np.random.default_rng(3).normal(0.0, sigma, n)
    assert harmonic_residual(y + noise, H, 12.0) == pytest.approx(sigma * math.sqrt((n - 4) / n), rel=0.03)


def test_reacquisition_cannot_latch_an_implausible_omega():
    """Nominal plant, ECP encoders, F0 = 0.5 N at a constant 12 rad/s: the quantized loop's early transients are
    taken for changes, and on main a 0.15 s re-acquisition latched 231 rad/s (and 65 rad/s later), which the
    feed-forward then followed. With the confidence gate every latched estimate after the first stays within
    2 % of the true 12 rad/s over 5 s."""
    worst, gated = 0.0, 0
    for t, _, est in closed_loop(dict(ENCODERS, disturbance_amplitude=0.5), 5.0):
        latched = est.status().latched
        if t > 0.35 and latched is not None:
            worst = max(worst, abs(latched.omega / 12.0 - 1.0))
        gated = est.counters["gated_reacquisitions"]
    assert worst < 0.02, worst
    assert gated >= 1  # (the case does exercise the gate)


@pytest.mark.parametrize("encoders", [False, True], ids=["exact", "encoders"])
def test_a_real_step_is_detected_within_0_2_s(encoders):
    """F0 = 2 N, 12 -> 15 rad/s at 3 s: the change test fires within 0.2 s of the step (and not before), and the
    re-acquired omega is within 1 % of 15 rad/s 0.5 s after the step."""
    over = dict(disturbance_profile="step", disturbance_change_time=3.0, disturbance_frequency_final=15.0)
    if encoders:
        over.update(ENCODERS)
    detected = None
    for t, _, est in closed_loop(over, 3.5):
        if est.changes and detected is None:
            detected = t
    assert detected is not None and 3.0 <= detected <= 3.2, detected
    assert abs(est.omega / 15.0 - 1.0) < 0.01, est.omega


def test_switch_on_ramp_bounds_the_force_at_the_latch():
    """Exact sensing, F0 = 3 N at 12 rad/s: holding x1 still needs |u| = F0 |m2 omega^2 / k2 - 1| = 1.32 N; at the
    latch (0.3 s) the feed-forward switched on at once and u peaked at 15.6 N on main; with the 0.3 s ramp the first
    second stays within that force + 4 N (and the ramp set to 0 reproduces the jump)."""
    need = 3.0 * abs(2.0 * 144.0 / 200.0 - 1.0)
    peak = max(abs(u) for t, u, _ in closed_loop(dict(disturbance_amplitude=3.0), 1.0))
    jump = max(abs(u) for t, u, _ in closed_loop(dict(disturbance_amplitude=3.0), 1.0, {"feedforward_ramp": 0.0}))
    assert peak <= need + 4.0, peak
    assert jump > need + 4.0, jump


#: a plant the model misses by about 12 % (m1, m2, k2: a bench of the Monte-Carlo benchmark's development seed 1)
MISSED = dict(m1=11.161, m2=1.7613, k1=967.80, k2=178.80, k1p=103.36, k2p=44.558, c1=0.1368, c2=0.0799)


def _offset_step_run(offset_change: float, duration: float = 14.0):
    """That plant with encoders, F0 1.94 N, 9.99 -> 11.61 rad/s (+16 %) at 12 s (after the set-point move of 5-10 s),
    the robust path with the nominal model, the phi residual's change test off: (the time of the first change detected
    after 11 s or None, the estimator at the end)."""
    over = dict(ENCODERS, disturbance_profile="step", disturbance_change_time=12.0, disturbance_frequency=9.9896)
    over.update(disturbance_frequency_final=11.610, disturbance_amplitude=1.9409, disturbance_phase=5.0608, **MISSED)
    params = {"offset_change": offset_change, "change_residual": math.inf}
    detected, changes_before = None, 0
    for t, _, est in closed_loop(over, duration, estimator=params):
        if t <= 11.0:
            changes_before = est.changes
        elif est.changes > changes_before and detected is None:
            detected = t
    return detected, est


def test_a_frequency_step_is_found_by_the_short_windows_frequency_alone():
    """The absorber, still cancelling the old harmonic, keeps most of a frequency step out of phi, and with encoders
    the phi residual's noise floor can hide the rest (the residual test never fired on 18 of the 52 encoder steps of
    the Monte-Carlo benchmark's development seed 1). With that test off, a +16 % step is never detected, and omega
    follows at its rate limit (0.5 rad/s per s: still more than 3 % off 2 s after the step). The short window's own
    frequency moves within about 0.4 s; held off the published omega for offset_change_time, it is a change, and the
    re-acquired omega is within 1 % of 11.61 rad/s 2 s after the step."""
    detected, est = _offset_step_run(0.0)
    assert detected is None, detected
    assert abs(est.omega / 11.61 - 1.0) > 0.03, est.omega
    detected, est = _offset_step_run(defaults(estimator_class("algebraic_ekf").PARAMS)["offset_change"])
    assert detected is not None and 12.0 < detected <= 12.0 + 0.5 + est.offset_change_time, detected
    assert est.offset_changes >= 1
    assert abs(est.omega / 11.61 - 1.0) < 0.01, est.omega


def test_the_offset_test_does_not_fire_on_quantization_noise_alone():
    """Nominal plant, ECP encoders, F0 = 0.5 N at a constant 12 rad/s (the set-point move included) for 30 s: the
    short window's frequency is noisy at this amplitude, but never 4 % off the published omega for 0.3 s."""
    *_, (_, _, est) = closed_loop(dict(ENCODERS, disturbance_amplitude=0.5), 30.0)
    assert est.offset_changes == 0
    assert abs(est.omega / 12.0 - 1.0) < 1e-3, est.omega
