"""Flatness controller: coefficients, eq. (10), the two forms, and the error dynamics of eq. (13)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from avc_ros.core.flatness import FlatnessController, absorber_deflection_eq10, beta_coefficients
from avc_ros.core.plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant
from avc_ros.core.simulation import control_step
from avc_ros.core.trajectory import BezierTrajectory

P = TwoDofParameters()
H = 0.000884


def test_beta_is_the_expanded_double_quadratic():
    zeta, wn = 0.7071, 10.0
    quad = [1.0, 2 * zeta * wn, wn**2]
    expected = np.polymul(quad, quad)  # s^4 + b3 s^3 + b2 s^2 + b1 s + b0
    b0, b1, b2, b3 = beta_coefficients(zeta, wn)
    assert np.allclose([1.0, b3, b2, b1, b0], expected, rtol=1e-14)
    assert (b3, b2, b1, b0) == pytest.approx((28.284, 399.98, 2828.4, 10000.0), rel=1e-4)  # notes' values


@settings(max_examples=200, deadline=None)
@given(d=st.floats(-500, 500), k2=st.floats(1, 1000), k2p=st.floats(0.1, 500))
def test_eq10_root_solves_the_cubic(d, k2, k2p):
    p = TwoDofParameters(k2=k2, k2p=k2p)
    r = absorber_deflection_eq10(p, d)
    assert k2p * r**3 + k2 * r == pytest.approx(d, rel=1e-11, abs=1e-11 * k2)
    assert absorber_deflection_eq10(p, -d) == -r


state = st.tuples(st.floats(-0.05, 0.05), st.floats(-1, 1), st.floats(-0.1, 0.1), st.floats(-2, 2))


@settings(max_examples=200, deadline=None)
@given(
    s=state,
    ref=st.tuples(*[st.floats(-1, 1)] * 5),
    f=st.tuples(st.floats(-5, 5), st.floats(-60, 60), st.floats(-700, 700)),
)
def test_state_and_flat_forms_agree_to_rounding(s, ref, f):
    a = FlatnessController(P, force_limit=math.inf, form="state").force(*s, ref, *f)
    b = FlatnessController(P, force_limit=math.inf, form="flat").force(*s, ref, *f)
    assert a == pytest.approx(b, rel=1e-9, abs=1e-9)


def test_force_is_clipped_and_saturation_reported():
    c = FlatnessController(P, force_limit=5.0)
    u = c.force(0.05, 0.0, 0.0, 0.0, (0, 0, 0, 0, 0))
    assert abs(u) == 5.0 and c.saturated and abs(c.unclipped) > 5.0


def test_tracking_error_decays_as_eq13_predicts():
    """With the true disturbance fed forward, e = L - L* obeys e'''' + b3 e''' + ... + b0 e = 0."""
    d = HarmonicDisturbance(2.0, 12.0, 0.3)
    plant = TwoDofPlant(P, d, state=(0.004, 0.0, 0.004, 0.0))
    ctrl = FlatnessController(P, force_limit=math.inf)
    traj = BezierTrajectory(0.01, 5.0, 10.0)
    # initial error state (e, e', e'', e''') from the flat outputs at t = 0
    e_init = np.array(ctrl.flat_output_derivatives(*plant.state, *d.derivatives(0.0)[:2]))
    b0, b1, b2, b3 = ctrl.beta
    a = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [-b0, -b1, -b2, -b3]])
    errs, preds = [], []
    for k in range(int(round(1.5 / H)) + 1):
        t = k * H
        if k % 100 == 0:
            errs.append(plant.state[0] - traj.evaluate(t)[0])
            preds.append((expm(a * t) @ e_init)[0])
        u = control_step(ctrl, traj.evaluate(t), d.derivatives(t), plant.state)
        plant.step(u, H)
    errs, preds = np.array(errs), np.array(preds)
    # the sampled (zero-order-hold) loop follows the continuous prediction to a small fraction of e(0)
    assert np.max(np.abs(errs - preds)) < 2e-3 * abs(e_init[0])
    assert abs(errs[-1]) < 1e-3 * abs(e_init[0])
