"""The compiled per-sample kernels (avc_ros.core.compiled): the filter's step against the textbook equations computed
independently (the ODE solved by scipy, a finite-difference Jacobian of the plant's own model, the Kalman update in
numpy), and the compiled code against the same source interpreted, in the closed loop the bench times."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from avc_ros.core import compiled, observers, plant, refine, tracking
from avc_ros.core.plant import TwoDofParameters, TwoDofPlant
from avc_ros.core.refine import HarmonicPlantEKF

H = 0.000884
P = TwoDofParameters()
SIGMA = 1.0 / 226630.0 / math.sqrt(12.0)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

#: a state far from the origin (the cubic springs matter), moving, with a disturbance and constant forces
Z0 = np.array([0.01, 0.1, 0.06, -0.2, 1.5, -0.8, 12.0, 0.3, -0.2])


def _rates(z, u):
    """The filter's model written from the plant's own accelerations (TwoDofPlant, eq. 8): d1 on m1, d2 on m2."""
    x1, v1, x2, v2, p, q, w, d1, d2 = z
    a1, a2 = TwoDofPlant(P).accelerations(x1, v1, x2, v2, u, p + d1)
    return np.array([v1, a1, v2, a2 + d2 / P.m2, w * q, -w * p, 0.0, 0.0, 0.0])


def _filter():
    ekf = HarmonicPlantEKF(P, H, SIGMA, 1e-4, 1e-3, 1e-4, 3e-3, 0.1)
    rng = np.random.default_rng(5)
    g = rng.normal(size=(9, 9)) * 1e-3
    ekf.z = Z0.copy()
    ekf.p = g @ g.T + np.diag(np.full(9, 1e-8))
    return ekf


def test_kernels_are_compiled():
    """numba is a dependency: the loop runs compiled code (what bench/robustness_bench.py's cost measures)."""
    assert compiled.COMPILED
    ekf = _filter()
    ekf.predict(1.0)
    ekf.correct(0.01, 0.06)
    observers.CartObservers(P, H, {}).update(0.0, 0.0, 0.0)
    assert refine._ekf_predict.signatures and refine._ekf_correct.signatures and refine._ekf_step.signatures
    assert observers._carts_step.signatures
    TwoDofPlant(P).step(1.0, H)
    assert plant._rk4_step.signatures
    tracking.AlgebraicTrackingEstimator(P, H, {})
    assert tracking._window_equation.signatures and tracking._residual_power.signatures


def test_the_compiled_plant_step_is_the_interpreted_one_to_the_bit(monkeypatch):
    """The plant's RK4 (eq. 8) compiled and interpreted from the same source: the same numbers, bit for bit, with
    every term on (cubic springs, dampers, Coulomb friction, substeps, a time-varying disturbance)."""
    from avc_ros.core.plant import HarmonicDisturbance

    params = TwoDofParameters(c1=0.7, c2=0.4, coulomb1=0.9, coulomb2=0.3)

    def run():
        p = TwoDofPlant(params, HarmonicDisturbance(2.5, 13.0, 0.4), state=(0.02, -0.1, -0.03, 0.2), substeps=3)
        rng = np.random.default_rng(3)
        return np.array([p.step(u, H) for u in rng.normal(0.0, 5.0, 2000)])

    fast = run()
    monkeypatch.setattr(plant, "_rk4_step", plant._rk4_step.py_func)
    monkeypatch.setattr(plant, "_accelerations", plant._accelerations.py_func)
    slow = run()
    assert np.array_equal(fast, slow)


def test_the_tracker_kernels_are_the_numpy_expressions():
    """The tracker's frequency equation and residual (one pass each, compiled) against the numpy expressions of
    their definitions: P = px.x + pp.phi, Q = qx.x + qp.phi, and the residual's (d.d - p^T G^-1 p) / n."""
    est = tracking.AlgebraicTrackingEstimator(P, H, {})
    rng = np.random.default_rng(11)
    w = est.short
    x, phi = rng.normal(0.0, 1e-3, w.n), rng.normal(0.0, 2.0, w.n)
    big_p, big_q = w.equation(x, phi)
    assert big_p == pytest.approx(float(w.px @ x) + float(w.pp @ phi), rel=1e-12, abs=1e-300)
    assert big_q == pytest.approx(float(w.qx @ x) + float(w.qp @ phi), rel=1e-12, abs=1e-300)
    r = est.residual
    y = 0.3 * np.sin(12.0 * np.arange(r.n) * H) + rng.normal(0.0, 0.01, r.n)
    rms = r.rms(y, 12.0)
    d = y - y[-1]
    p = r.b @ d
    assert rms == pytest.approx(math.sqrt((float(d @ d) - float(p @ r.ginv @ p)) / r.n), rel=1e-9)
    assert 0.005 < rms < 0.015  # (the noise's 0.01 rms, beyond the harmonic, a constant and a ramp)


def test_prediction_is_the_ode_and_the_linearised_covariance():
    """The mean after one sample against the ODE solved to 1e-13 (RK4's own error at h = 0.884 ms is below 1e-10
    of the state); the covariance against F P F^T + Q with F = I + J h + (J h)^2 / 2, J by central differences of
    the plant's accelerations at the prior mean."""
    u, force_std = 2.0, 0.5
    ekf = _filter()
    p0 = ekf.p.copy()
    ekf.predict(u, force_std)
    exact = solve_ivp(lambda t, z: _rates(z, u), (0.0, H), Z0, method="DOP853", rtol=1e-13, atol=1e-16).y[:, -1]
    scale = np.maximum(np.abs(Z0), 1e-3)
    assert np.max(np.abs(ekf.z - exact) / scale) < 1e-10
    jac = np.empty((9, 9))
    for j in range(9):
        dz = np.zeros(9)
        dz[j] = 1e-6 * max(abs(Z0[j]), 1e-2)
        jac[:, j] = (_rates(Z0 + dz, u) - _rates(Z0 - dz, u)) / (2.0 * dz[j])
    f = np.eye(9) + jac * H + (jac * H) @ (jac * H) / 2.0
    g = np.zeros(9)
    g[2], g[3] = 0.5 * H * H / P.m2, H / P.m2
    expected = f @ p0 @ f.T + ekf.q + force_std**2 * np.outer(g, g)
    assert np.max(np.abs(ekf.p - expected)) < 1e-9 * np.max(np.abs(expected))


def test_update_is_the_kalman_update():
    """z + K nu, (I - K H) P and nu^T S^-1 nu, with K = P H^T S^-1 solved by numpy."""
    ekf = _filter()
    z0, p0 = ekf.z.copy(), ekf.p.copy()
    y = np.array([0.0101, 0.0598])
    nis = ekf.correct(*y)
    hm = np.zeros((2, 9))
    hm[0, 0] = hm[1, 2] = 1.0
    s = hm @ p0 @ hm.T + np.diag([ekf.r1, ekf.r])
    gain = np.linalg.solve(s, hm @ p0).T
    nu = y - hm @ z0
    assert np.allclose(ekf.z, z0 + gain @ nu, rtol=1e-12, atol=0.0)
    assert np.max(np.abs(ekf.p - (np.eye(9) - gain @ hm) @ p0)) < 1e-12 * np.max(np.abs(p0))
    assert nis == pytest.approx(float(nu @ np.linalg.solve(s, nu)), rel=1e-12)
    certain = HarmonicPlantEKF(P, H, 0.0, 1e-4, 1e-3, 1e-4, 3e-3, 0.1)
    certain.p[:] = 0.0
    assert math.isnan(certain.correct(0.0, 0.0)) and not certain.p.any()  # S singular: nothing changed


def _closed_loop(samples):
    """u and omega per sample of the bench's cost loop (encoders, the robust default, algebraic_ekf): acquisition,
    the latch's fit, the filter and both observers all run."""
    from robustness_bench import cost_loop

    rows, est = cost_loop(samples)
    assert est.counters["polishes"] == 1  # (the filter ran)
    return np.array([r[:2] for r in rows])


def test_compiled_loop_equals_the_interpreted_source(monkeypatch):
    """The same source, compiled and interpreted, gives the same loop to rounding (no fastmath: no reassociation)."""
    samples = 700  # the latch at 0.3 s, then 0.3 s of the filter
    fast = _closed_loop(samples)
    kernels = {refine: ("_ekf_rates", "_ekf_predict", "_ekf_correct", "_ekf_step"),
               observers: ("_observer_step", "_carts_step"), plant: ("_accelerations", "_rk4_step"),
               tracking: ("_window_equation", "_residual_power")}  # fmt: skip
    for module, names in kernels.items():
        for name in names:
            monkeypatch.setattr(module, name, getattr(module, name).py_func)
    slow = _closed_loop(samples)
    assert np.max(np.abs(fast[:, 0] - slow[:, 0])) <= 1e-12 * np.max(np.abs(slow[:, 0]))
    assert np.max(np.abs(fast[:, 1] - slow[:, 1])) <= 1e-12 * np.max(slow[:, 1])
