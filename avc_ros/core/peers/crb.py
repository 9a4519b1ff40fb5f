"""Cramer-Rao bound on omega for the 2-DOF plant observed through its two positions.

The data are x1(t_k), x2(t_k), k = 0..n, each with white noise of standard
deviation sigma (encoder quantization is modelled as white noise q / sqrt(12),
q = 1 / counts_per_meter). The unknowns are the disturbance
f = a sin(omega t) + b cos(omega t) (omega, a, b) and the initial state
(x1, v1, x2, v2 at t = 0): seven parameters, nothing about them known a priori.
The Fisher information is J^T J / sigma^2 with J the sensitivities of the
noise-free positions to the parameters, here by central differences of the
same RK4 plant (:class:`~avc_ros.core.plant.TwoDofPlant`) the benchmark
simulates; it accumulates sample by sample, so one pass gives the bound at
every time. The bound is on the relative standard deviation of an unbiased
estimator: sqrt([F^-1]_omega,omega) / omega.
"""

from __future__ import annotations

import math

import numpy as np

from ..plant import TwoDofParameters, TwoDofPlant


class _SinCos:
    def __init__(self, omega: float, a: float, b: float):
        self.omega, self.a, self.b = omega, a, b

    def force(self, t: float) -> float:
        return self.a * math.sin(self.omega * t) + self.b * math.cos(self.omega * t)


def _positions(params, omega, a, b, state, h, n) -> np.ndarray:
    plant = TwoDofPlant(params, _SinCos(omega, a, b), state=state)
    out = np.empty((n + 1, 2))
    for k in range(n + 1):
        s = plant.state
        out[k, 0], out[k, 1] = s.x1, s.x2
        if k < n:
            plant.step(0.0, h)
    return out


def omega_crb(
    params: TwoDofParameters,
    omega: float,
    amplitude: float,
    phase: float,
    sigma: float,
    sample_period: float,
    duration: float,
    times,
) -> dict[float, float]:
    """Relative CRB of omega at each of ``times`` (s) for the uncontrolled plant started at rest (u = 0)."""
    h = float(sample_period)
    n = int(round(duration / h))
    a0, b0 = amplitude * math.cos(phase), amplitude * math.sin(phase)
    theta = np.array([omega, a0, b0, 0.0, 0.0, 0.0, 0.0])
    steps = np.array([1e-4 * omega, 1e-3 * amplitude, 1e-3 * amplitude, 1e-5, 1e-4, 1e-5, 1e-4])
    cols = []
    for i in range(7):
        tp, tm = theta.copy(), theta.copy()
        tp[i] += steps[i]
        tm[i] -= steps[i]
        yp = _positions(params, tp[0], tp[1], tp[2], tuple(tp[3:]), h, n)
        ym = _positions(params, tm[0], tm[1], tm[2], tuple(tm[3:]), h, n)
        cols.append((yp - ym) / (2.0 * steps[i]))
    jac = np.stack(cols, axis=-1)  # (n+1, 2, 7)
    per_sample = np.einsum("kip,kiq->kpq", jac, jac)
    fisher = np.cumsum(per_sample, axis=0) / sigma**2
    out = {}
    for t in times:
        k = min(n, int(round(t / h)))
        f = fisher[k]
        d = np.sqrt(np.diag(f))
        if not np.all(d > 0):
            out[float(t)] = math.inf
            continue
        fs = f / np.outer(d, d)  # scaled for conditioning
        try:
            inv = np.linalg.inv(fs)
        except np.linalg.LinAlgError:
            out[float(t)] = math.inf
            continue
        var = inv[0, 0] / d[0] ** 2
        out[float(t)] = math.sqrt(var) / omega if var > 0 else math.inf
    return out
