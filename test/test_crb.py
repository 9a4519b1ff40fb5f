"""The Cramer-Rao bound code (avc_ros.evaluation.crb) against independent closed forms (issue 11)."""

import math

import numpy as np
import pytest

from avc_ros.core.plant import TwoDofParameters
from avc_ros.evaluation.crb import (
    covariance_bound,
    cumulative_fisher,
    disturbance_crb,
    omega_crb,
    relative_bounds,
    single_tone_omega_crb,
)

H = 0.000884


def _tone_fisher(amplitude, omega, phase, sigma, n):
    t = np.arange(n) * H
    arg = omega * t + phase
    # d/d(omega, A, phase) of A cos(omega t + phase), analytic
    jac = np.stack((-amplitude * t * np.sin(arg), np.cos(arg), -amplitude * np.sin(arg)), axis=-1)
    return cumulative_fisher(jac, sigma)[-1]


@pytest.mark.parametrize("omega,n", [(60.0, 4000), (200.0, 1500)])
def test_single_tone_fisher_matches_rife_boorstyn(omega, n):
    f = _tone_fisher(1.5, omega, 0.3, 1e-3, n)
    numeric = math.sqrt(covariance_bound(f)[0, 0])
    closed = single_tone_omega_crb(1.5, 1e-3, n, H)
    assert numeric == pytest.approx(closed, rel=0.02)
    # and the amplitude: var(A) >= 2 sigma^2 / n
    assert math.sqrt(covariance_bound(f)[1, 1]) == pytest.approx(math.sqrt(2.0 / n) * 1e-3, rel=0.02)


def test_two_channels_of_one_tone_add_their_information():
    """The same tone seen twice with independent noise: variance halves (the per-channel sigma is honoured)."""
    n, omega, sigma = 3000, 50.0, 2e-3
    t = np.arange(n) * H
    arg = omega * t
    j = np.stack((-t * np.sin(arg), np.cos(arg), -np.sin(arg)), axis=-1)
    both = cumulative_fisher(np.stack((j, j), axis=1), [sigma, sigma])[-1]
    one = cumulative_fisher(j, sigma)[-1]
    assert covariance_bound(both)[0, 0] == pytest.approx(0.5 * covariance_bound(one)[0, 0], rel=1e-9)


def _linear_plant():
    return TwoDofParameters(m1=10.0, m2=2.0, k1=1000.0, k2=200.0, k1p=0.0, k2p=0.0)


def test_plant_bound_approaches_the_steady_state_tone_bound():
    """For a long record the disturbance's steady-state response dominates: x_i = |G_i(j omega)| F0 sin(...), so
    the bound tends to the single-tone one with A^2 = A1^2 + A2^2 (the free modes, 8.0 and 12.5 rad/s, decouple
    from a tone far from them)."""
    p = _linear_plant()
    omega, f0, sigma, dur = 30.0, 2.0, 1.27e-6, 5.0
    d = (p.k1 + p.k2 - p.m1 * omega**2) * (p.k2 - p.m2 * omega**2) - p.k2**2
    a1, a2 = f0 * abs(p.k2 - p.m2 * omega**2) / abs(d), f0 * p.k2 / abs(d)
    n = int(round(dur / H)) + 1
    closed_omega = single_tone_omega_crb(math.hypot(a1, a2), sigma, n, H) / omega
    closed_f0 = math.sqrt(2.0 / n) * sigma / math.hypot(a1, a2)
    bo, ba = disturbance_crb(p, omega, f0, 0.4, sigma, H, dur, [dur])[dur]
    assert bo == pytest.approx(closed_omega, rel=0.02)
    assert ba == pytest.approx(closed_f0, rel=0.01)
    # and omega_crb (the peers bench's) is the omega part of the same computation
    assert omega_crb(p, omega, f0, 0.4, sigma, H, dur, [dur])[dur] == pytest.approx(bo, rel=1e-12)


def test_known_force_leaves_the_bound_unchanged():
    """u known: the sensitivities of the (linear) plant do not depend on it, so neither does the bound (the
    closed loop's bound is the open loop's)."""
    p = _linear_plant()
    n = int(round(0.5 / H))
    u = np.random.default_rng(1).normal(0.0, 10.0, n + 1)
    free = disturbance_crb(p, 8.0, 2.0, 1.0, 1e-6, H, 0.5, [0.3, 0.5])
    forced = disturbance_crb(p, 8.0, 2.0, 1.0, 1e-6, H, 0.5, [0.3, 0.5], forces=u, state=(1e-3, 0.0, -2e-3, 0.1))
    for t in (0.3, 0.5):
        assert forced[t][0] == pytest.approx(free[t][0], rel=1e-5)
        assert forced[t][1] == pytest.approx(free[t][1], rel=1e-5)


def test_channels_and_singular_information():
    p = _linear_plant()
    both = disturbance_crb(p, 12.0, 2.0, 0.0, 1e-6, H, 0.3, [0.3])[0.3]
    x1 = disturbance_crb(p, 12.0, 2.0, 0.0, 1e-6, H, 0.3, [0.3], channels=(0,))[0.3]
    assert both[0] < x1[0] and both[1] < x1[1]  # more data: a lower bound
    # three samples cannot determine seven parameters
    assert relative_bounds(np.zeros((7, 7)), 12.0, 2.0, 0.0) == (math.inf, math.inf)
