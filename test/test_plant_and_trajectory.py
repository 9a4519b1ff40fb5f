"""Plant integration, sensor, and the reference trajectory against independent expectations."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from avc_ros.core.measurement import Sensor
from avc_ros.core.plant import (
    HarmonicDisturbance,
    MassSpringDamper,
    MassSpringDamperParameters,
    TwoDofParameters,
    TwoDofPlant,
)
from avc_ros.core.trajectory import BezierTrajectory

H = 0.000884


def total_energy(p, s):
    x1, v1, x2, v2 = s
    r = x2 - x1
    return (
        0.5 * p.m1 * v1**2
        + 0.5 * p.m2 * v2**2
        + 0.5 * p.k1 * x1**2
        + 0.25 * p.k1p * x1**4
        + 0.5 * p.k2 * r**2
        + 0.25 * p.k2p * r**4
    )


def test_undamped_unforced_plant_conserves_energy():
    p = TwoDofParameters()
    plant = TwoDofPlant(p, state=(0.02, 0.0, -0.03, 0.1))
    e0 = total_energy(p, plant.state)
    for _ in range(int(5.0 / H)):
        plant.step(0.0, H)
    assert total_energy(p, plant.state) == pytest.approx(e0, rel=1e-9)


def test_forced_plant_matches_an_adaptive_solver_at_fourth_order():
    p = TwoDofParameters(c1=0.5, c2=0.2)
    d = HarmonicDisturbance(2.0, 12.0, 0.4)
    u = 1.5
    errors = []
    for substeps in (1, 2):
        plant = TwoDofPlant(p, d, substeps=substeps)
        for _ in range(int(round(2.0 / H))):
            plant.step(u, H)

        def rhs(t, s, plant=plant):
            a1, a2 = plant.accelerations(s[0], s[1], s[2], s[3], u, d.force(t))
            return [s[1], a1, s[3], a2]

        ref = solve_ivp(rhs, (0, plant.t), [0, 0, 0, 0], method="DOP853", rtol=1e-13, atol=1e-15)
        errors.append(np.max(np.abs(np.array(plant.state) - ref.y[:, -1])))
    assert errors[0] < 1e-9
    assert 10 < errors[0] / errors[1] < 24  # RK4: 16x per halved step


def test_msd_step_response_matches_the_analytic_solution():
    p = MassSpringDamperParameters()
    plant = MassSpringDamper(p)
    u = 4.0
    n = int(round(1.0 / H))
    for _ in range(n):
        plant.step(u, H)
    t = n * H
    wn = math.sqrt(p.k / p.m)
    zeta = p.c / (2 * math.sqrt(p.k * p.m))
    wd = wn * math.sqrt(1 - zeta**2)
    x = u / p.k * (1 - math.exp(-zeta * wn * t) * (math.cos(wd * t) + zeta * wn / wd * math.sin(wd * t)))
    assert plant.state[0] == pytest.approx(x, rel=1e-8)


def test_encoder_quantization_and_differenced_velocity():
    s = Sensor(H, counts_per_meter=226630.0, velocity_from_positions=True)
    q = 1 / 226630.0
    x1, _, x2, _ = s.measure(1.3e-6, 9.0, 10.2 * q, 9.0)
    assert x1 == 0.0 and x2 == pytest.approx(10 * q)
    x1b, v1, _, v2 = s.measure(3.1 * q, 9.0, 12.4 * q, 9.0)  # true velocities are ignored
    assert x1b == pytest.approx(3 * q)
    assert v1 == pytest.approx(3 * q / H) and v2 == pytest.approx(2 * q / H)


@pytest.mark.parametrize("offset", [-0.5, -0.3, 0.0, 0.2, 0.49])
def test_an_encoder_reset_at_rest_reads_zero_there_and_is_offset_by_its_grid_on_average(offset):
    """x reads round(x c + offset) / c: zero at rest for any offset within half a count, and over a motion that
    spans many counts the reading is offset / c too high on average (the rounding error itself averages to
    zero: a uniform residual over a slow ramp), to within 1 % of a count."""
    c = 226630.0
    s = Sensor(H, counts_per_meter=c, grid_offset=offset)
    assert s.position(0.0) == 0.0
    x = np.linspace(-0.01, 0.01, 200_001) + 1e-9 * math.pi  # 4,533 counts, about 44 samples per count
    err = np.array([s.position(v) for v in x]) - x
    assert np.mean(err) * c == pytest.approx(offset, abs=0.01)
    assert np.max(np.abs(err - offset / c)) * c <= 0.5 + 1e-9
    with pytest.raises(ValueError, match="grid_offset = 0.7"):
        Sensor(H, counts_per_meter=c, grid_offset=0.7)


def test_bezier_boundary_conditions():
    traj = BezierTrajectory(0.01, 5.0, 10.0)
    assert traj.evaluate(5.0 + 1e-12)[0] == pytest.approx(0.0, abs=1e-15)
    end = traj.evaluate(10.0 - 1e-12)
    assert end[0] == pytest.approx(0.01, rel=1e-9)
    for derivs in (traj.evaluate(5.0 + 1e-9)[1:], end[1:]):
        assert np.allclose(derivs, 0.0, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(tau=st.floats(0.0, 1.0))
def test_bezier_slope_is_the_bernstein_term(tau):
    """psi'(tau) = 1260 tau^4 (1 - tau)^5: the r_i of eq. (24) integrate this Bernstein polynomial."""
    traj = BezierTrajectory(0.01, 5.0, 10.0)
    t = 5.0 + 5.0 * tau
    expected = 0.01 / 5.0 * 1260 * tau**4 * (1 - tau) ** 5
    assert traj.evaluate(min(max(t, 5.0 + 1e-12), 10.0 - 1e-12))[1] == pytest.approx(expected, rel=1e-9, abs=1e-13)


@settings(max_examples=40, deadline=None)
@given(t=st.floats(5.01, 9.99))
def test_bezier_derivatives_match_finite_differences(t):
    traj = BezierTrajectory(0.01, 5.0, 10.0)
    dt = 1e-4
    for order in range(4):
        g = [traj.evaluate(t + m * dt)[order] for m in (-2, -1, 1, 2)]
        fd = (g[0] - 8 * g[1] + 8 * g[2] - g[3]) / (12 * dt)  # fourth-order central difference
        scale = 0.01 / 5.0 ** (order + 1) * 1e3  # size of the (order+1)-th derivative over the move
        assert fd == pytest.approx(traj.evaluate(t)[order + 1], abs=1e-7 * scale)


def test_bezier_rejects_inverted_times():
    with pytest.raises(ValueError, match="after its start"):
        BezierTrajectory(0.01, 10.0, 5.0)
