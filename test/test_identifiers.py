"""Algebraic identifiers on plant signals with known omega, amplitude, phase, and known m, c, k."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from avc_ros.core.harmonic import LOCKED, HarmonicIdentifier
from avc_ros.core.measurement import Sensor
from avc_ros.core.msd import MassSpringDamperIdentifier
from avc_ros.core.plant import (
    HarmonicDisturbance,
    MassSpringDamper,
    MassSpringDamperParameters,
    TwoDofParameters,
    TwoDofPlant,
)

H = 0.000884
P = TwoDofParameters()
ECP_COUNTS = 226630.0


def drive(identifier, disturbance, duration, sensor=None, u=lambda t: 0.0, every=None):
    """Run the uncontrolled (or open-loop forced) plant into the identifier; returns samples of omega_e."""
    plant = TwoDofPlant(P, disturbance)
    sensor = sensor or Sensor(H)
    trace = {}
    for k in range(int(round(duration / H)) + 1):
        t = k * H
        identifier.update(t, *sensor.measure(*plant.state))
        if every and k % every == 0:
            trace[round(t, 6)] = identifier.omega_e
        plant.step(u(t), H)
    return trace


@settings(max_examples=15, deadline=None)
@given(omega=st.floats(6.0, 30.0), amplitude=st.floats(0.5, 5.0), phase=st.floats(-3.1, 3.1))
# the one failure seen (1 in about 3000 random cases, so about 1 run in 200): the omega latch at 0.2 s fell on a
# zero of D1, and the pointwise validity rule restarted the least-squares stage (not locked at 0.32 s)
@example(omega=29.093682541134115, amplitude=3.092612329942541, phase=-0.03923939474481841)
def test_identifies_frequency_amplitude_and_phase(omega, amplitude, phase):
    ident = HarmonicIdentifier(P, H)
    drive(ident, HarmonicDisturbance(amplitude, omega, phase), 0.32)
    e = ident.estimate
    assert ident.stage == LOCKED
    assert e.omega == pytest.approx(omega, rel=1e-6)
    assert e.amplitude == pytest.approx(amplitude, rel=1e-6)
    assert abs(math.remainder(e.phase - phase, 2 * math.pi)) < 1e-6
    # the reconstructed signal is the disturbance (and its derivatives)
    true = HarmonicDisturbance(amplitude, omega, phase)
    for t in (0.5, 3.0):
        assert np.allclose(e.derivatives(t), true.derivatives(t), rtol=0, atol=1e-5 * amplitude * omega**2)


@pytest.mark.parametrize("estimator", ["least_squares", "pointwise"])
@pytest.mark.parametrize("form", ["position", "velocity"])
def test_both_forms_meet_the_section6_accuracy(form, estimator):
    ident = HarmonicIdentifier(P, H, form=form, weight_power=0, frequency_window=0.25, estimator=estimator)
    trace = drive(ident, HarmonicDisturbance(2.0, 12.0), 0.11, every=1)
    t50, t100 = round(round(0.05 / H) * H, 6), round(round(0.1 / H) * H, 6)
    assert abs(trace[t50] - 12.0) / 12.0 < 1e-4
    assert abs(trace[t100] - 12.0) / 12.0 < 1e-6


class _WithConstant:
    """f(t) = F0 sin(omega t + phase) + c: a harmonic plus a constant force on m1 (N)."""

    def __init__(self, harmonic, constant):
        self.harmonic, self.constant = harmonic, constant

    def force(self, t):
        return self.harmonic.force(t) + self.constant


@pytest.mark.parametrize("form", ["position", "velocity"])
def test_a_constant_force_is_annihilated_or_taken_off_as_a_known_offset(form):
    """A constant force on m1 (what a static model error is at a set-point) biases eq. (16), which annihilates
    the harmonic only; s (s^2 + omega^2) annihilates both, and a known offset taken off phi removes it too."""
    true = HarmonicDisturbance(2.0, 12.0, 0.7)
    dist = _WithConstant(true, 1.0)  # 1 N: a 10 % stiffness error at 10 mm
    kw = dict(form=form, weight_power=0)
    plain = HarmonicIdentifier(P, H, **kw)
    drive(plain, dist, 0.32)
    assert abs(plain.estimate.omega / 12.0 - 1.0) > 0.1  # (measured: 20 % off in either form)
    both = HarmonicIdentifier(P, H, annihilate_constant=True, **kw)
    assert both.weight_power == (5 if form == "position" else 4)  # one more derivative than the chapter's
    drive(both, dist, 0.32)
    offset = HarmonicIdentifier(P, H, **kw)
    offset.force_offset = 1.0
    drive(offset, dist, 0.32)
    for ident in (both, offset):
        e = ident.estimate
        assert e.omega == pytest.approx(12.0, rel=1e-6) and e.amplitude == pytest.approx(2.0, rel=1e-5)
        assert abs(math.remainder(e.phase - 0.7, 2 * math.pi)) < 1e-5
    with pytest.raises(ValueError, match="annihilate_constant"):
        HarmonicIdentifier(P, H, form=form, weight_power=3 if form == "velocity" else 4, annihilate_constant=True)


def test_trapezoidal_cascade_reproduces_the_notes_table():
    """The chapter's trapezoidal scheme: 6e-1, 2e-2, 4e-4 relative error at 20, 50, 100 ms (reading notes)."""
    ident = HarmonicIdentifier(
        P, H, form="velocity", weight_power=0, rule="trapezoidal", frequency_window=0.25, estimator="pointwise"
    )
    trace = drive(ident, HarmonicDisturbance(2.0, 12.0), 0.11, every=1)
    errs = [abs(trace[round(round(s / H) * H, 6)] - 12.0) / 12.0 for s in (0.02, 0.05, 0.1)]
    for got, expected in zip(errs, (6e-1, 2e-2, 4e-4), strict=True):
        assert expected / 2 < got < expected * 2


def test_positions_only_with_encoder_quantization():
    """ECP encoder and differenced velocities: within 1 % by 0.2 s and held without spikes afterwards."""
    ident = HarmonicIdentifier(P, H)
    sensor = Sensor(H, counts_per_meter=ECP_COUNTS, velocity_from_positions=True)
    trace = drive(ident, HarmonicDisturbance(2.0, 12.0), 3.0, sensor=sensor, every=1)
    after = np.array([w for t, w in trace.items() if t >= 0.2])
    assert np.all(np.abs(after - 12.0) / 12.0 < 0.01)
    assert np.ptp(after) == 0.0  # latched: not a single spike


def test_no_excitation_never_produces_nan_or_a_latch():
    ident = HarmonicIdentifier(P, H)
    drive(ident, HarmonicDisturbance(0.0, 0.0), 1.0)
    assert ident.estimate is None and ident.restarts > 0
    assert all(math.isfinite(v) for v in (ident.omega_e, ident.amplitude_e, ident.phase_e))
    assert ident.feedforward(1.0) == (0.0, 0.0, 0.0)


class SwitchingDisturbance:
    def __init__(self, before, after, at):
        self.before, self.after, self.at = before, after, at

    def force(self, t):
        return (self.before if t < self.at else self.after).force(t)


def test_periodic_restart_follows_a_frequency_change():
    ident = HarmonicIdentifier(P, H, restart_period=1.0)
    change = SwitchingDisturbance(HarmonicDisturbance(2.0, 12.0), HarmonicDisturbance(1.0, 15.0, 0.5), at=0.9)
    first = {}

    plant = TwoDofPlant(P, change)
    sensor = Sensor(H)
    for k in range(int(round(1.4 / H)) + 1):
        t = k * H
        ident.update(t, *sensor.measure(*plant.state))
        if abs(t - 1.1) < H / 2:
            first = ident.estimate  # still the old one while re-identifying
        plant.step(0.0, H)
    assert first.omega == pytest.approx(12.0, rel=1e-6)
    assert ident.estimate.omega == pytest.approx(15.0, rel=1e-6)
    assert ident.estimate.amplitude == pytest.approx(1.0, rel=1e-5)
    assert ident.latches == 2


def test_a_missing_sample_restarts_identification():
    ident = HarmonicIdentifier(P, H, gap_fill=0)
    plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 12.0))
    for k in range(int(round(0.5 / H))):
        if k != 50:  # sample 50 is lost
            ident.update(k * H, *plant.state)
        plant.step(0.0, H)
    assert ident.gaps == 1
    assert ident.estimate.omega == pytest.approx(12.0, rel=1e-6)


def cramer_eq7(a, b):
    """The printed cofactors Delta_1..3 and det A of eq. (7), term by term."""
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = a
    b1, b2, b3 = b
    d1 = b1 * a22 * a33 - b1 * a23 * a32 - b2 * a12 * a33 + b2 * a13 * a32 + b3 * a12 * a23 - b3 * a13 * a22
    d2 = -b1 * a21 * a33 + b1 * a31 * a23 + b2 * a11 * a33 - b2 * a13 * a31 - b3 * a11 * a23 + b3 * a21 * a13
    d3 = b1 * a21 * a32 - b1 * a22 * a31 - b2 * a11 * a32 + b2 * a12 * a31 + b3 * a11 * a22 - b3 * a12 * a21
    det = a11 * a22 * a33 - a11 * a23 * a32 - a12 * a21 * a33 + a12 * a31 * a23 + a21 * a13 * a32 - a13 * a22 * a31
    return np.array([d1, d2, d3]) / det, det


def run_msd(counts=0.0, duration=1.2, rule="product"):
    p = MassSpringDamperParameters()
    plant = MassSpringDamper(p)
    sensor = Sensor(H, counts_per_meter=counts)
    ident = MassSpringDamperIdentifier(H, rule)
    det = []
    for k in range(int(round(duration / H)) + 1):
        t = k * H
        ident.update(t, sensor.position(plant.state[0]), 4.0)
        det.append((t, ident.det))
        plant.step(4.0, H)
    return p, ident, np.array(det)


def test_msd_identification_section2():
    p, ident, det = run_msd()
    assert np.allclose(ident.latched, (p.m, p.c, p.k), rtol=1e-6)
    # Fig. 1: the first singularity of det A after identification is at about t = 1.02 s
    t, d = det[:, 0], det[:, 1]
    crossings = t[1:][(t[1:] > 0.05) & (np.sign(d[1:]) != np.sign(d[:-1]))]
    assert crossings[0] == pytest.approx(1.02, abs=0.02)


def test_msd_with_encoder_quantization_within_one_percent():
    p, ident, _ = run_msd(counts=ECP_COUNTS, duration=0.35)
    assert np.allclose(ident.latched, (p.m, p.c, p.k), rtol=0.01)


def test_msd_solve_agrees_with_the_printed_cramer_rule():
    _, ident, _ = run_msd(duration=0.3)
    a = np.array(ident._integ.evaluate().tolist()).reshape(3, 4)
    theta, det = cramer_eq7(a[:, :3], a[:, 3])
    assert np.allclose(theta, ident.theta, rtol=1e-9)
    assert det == pytest.approx(ident.det, rel=1e-9)


@pytest.mark.parametrize("loss", [0.01, 0.05])
def test_lost_samples_are_interpolated_instead_of_restarting(loss):
    """A transport that loses 1 % or 5 % of the samples: filled gaps keep the identification, restarts lose it."""
    rng = np.random.default_rng(7)
    plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 12.0, 0.4))
    sensor = Sensor(H)  # exact positions: what is measured here is the loss alone
    filling = HarmonicIdentifier(P, H, gap_fill=10)
    restarting = HarmonicIdentifier(P, H, gap_fill=0)
    for k in range(int(round(0.6 / H)) + 1):
        meas = sensor.measure(*plant.state)
        if k == 0 or rng.random() >= loss:
            for ident in (filling, restarting):
                ident.update(k * H, *meas)
        plant.step(0.0, H)
    assert filling.filled > 0 and filling.gaps == 0 and filling.stage == LOCKED
    # (1e-10 with no loss; measured: 5e-5 at 1 %, 4e-3 at 5 %)
    assert filling.estimate.omega == pytest.approx(12.0, rel=1e-3 if loss < 0.05 else 1e-2)
    assert filling.estimate.amplitude == pytest.approx(2.0, rel=1e-3 if loss < 0.05 else 1e-2)
    # without filling, every gap restarts the 0.3 s identification: at these loss rates it hardly ever latches
    assert restarting.gaps > 0 and restarting.filled == 0
    assert restarting.estimate is None or loss < 0.05
