"""Cramer-Rao bound on omega and F0 for the 2-DOF plant observed through its positions.

The data are x1(t_k), x2(t_k), k = 0..n (or one of them), each with white noise of standard
deviation sigma (encoder quantization is modelled as white noise q / sqrt(12),
q = 1 / counts_per_meter). The unknowns are the disturbance
f = a sin(omega t) + b cos(omega t) (omega, a, b) and the initial state
(x1, v1, x2, v2 at t = 0): seven parameters, nothing about them known a priori.
The force u on the absorber is known (the estimator is given the applied force):
the plant is linear in (initial state, f, u) up to the cubic springs, so the
sensitivities of the positions to the parameters do not depend on u, and in
closed loop, where u_k is a function of the past data, the likelihood still
factorises sample by sample with the same sensitivities: the white-noise bound is
the same with control as without. ``forces`` (the applied u, one per sample)
and ``state`` (the true initial state) make the cubic springs' small
dependence on the operating point exact.
The Fisher information is J^T J / sigma^2 with J the sensitivities of the
noise-free positions to the parameters, here by central differences of the
same RK4 plant (:class:`~avc_ros.core.plant.TwoDofPlant`) the benchmark
simulates; it accumulates sample by sample, so one pass gives the bound at
every time. The bounds are on the relative standard deviation of an unbiased
estimator: sqrt([F^-1]_omega,omega) / omega and, for F0 = sqrt(a^2 + b^2), the
delta-method sqrt(g^T F^-1 g) / F0 with g = (0, a, b, 0, ...) / F0.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.plant import TwoDofParameters, TwoDofPlant

#: Parameter order of the sensitivities: omega, a, b, x1(0), v1(0), x2(0), v2(0).
PARAMETERS = ("omega", "a", "b", "x1", "v1", "x2", "v2")


class _SinCos:
    def __init__(self, omega: float, a: float, b: float):
        self.omega, self.a, self.b = omega, a, b

    def force(self, t: float) -> float:
        return self.a * math.sin(self.omega * t) + self.b * math.cos(self.omega * t)


def _positions(params, omega, a, b, state, h, n, forces=None) -> np.ndarray:
    plant = TwoDofPlant(params, _SinCos(omega, a, b), state=state)
    out = np.empty((n + 1, 2))
    for k in range(n + 1):
        s = plant.state
        out[k, 0], out[k, 1] = s.x1, s.x2
        if k < n:
            plant.step(0.0 if forces is None else float(forces[k]), h)
    return out


def position_sensitivities(
    params: TwoDofParameters,
    omega: float,
    amplitude: float,
    phase: float,
    sample_period: float,
    n: int,
    forces=None,
    state=(0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    """d(x1_k, x2_k)/d(:data:`PARAMETERS`), shape (n + 1, 2, 7), for f = amplitude sin(omega t + phase)."""
    h = float(sample_period)
    a0, b0 = amplitude * math.cos(phase), amplitude * math.sin(phase)
    theta = np.array([omega, a0, b0, *map(float, state)])
    steps = np.array([1e-4 * omega, 1e-3 * amplitude, 1e-3 * amplitude, 1e-5, 1e-4, 1e-5, 1e-4])
    cols = []
    for i in range(7):
        tp, tm = theta.copy(), theta.copy()
        tp[i] += steps[i]
        tm[i] -= steps[i]
        yp = _positions(params, tp[0], tp[1], tp[2], tuple(tp[3:]), h, n, forces)
        ym = _positions(params, tm[0], tm[1], tm[2], tuple(tm[3:]), h, n, forces)
        cols.append((yp - ym) / (2.0 * steps[i]))
    return np.stack(cols, axis=-1)


def cumulative_fisher(jac: np.ndarray, sigma) -> np.ndarray:
    """Fisher information of the samples 0..k for every k, from sensitivities ``jac`` (n, channels, p) and the
    noise standard deviation ``sigma`` (one value, or one per channel; white, independent)."""
    jac = np.asarray(jac, dtype=float)
    if jac.ndim == 2:
        jac = jac[:, None, :]
    s = np.broadcast_to(np.asarray(sigma, dtype=float), (jac.shape[1],))
    w = jac / s[None, :, None]
    return np.cumsum(np.einsum("kip,kiq->kpq", w, w), axis=0)


def covariance_bound(fisher: np.ndarray) -> np.ndarray | None:
    """F^-1 (scaled for conditioning), or None when F is singular."""
    d = np.sqrt(np.diag(fisher))
    if not np.all(d > 0):
        return None
    try:
        inv = np.linalg.inv(fisher / np.outer(d, d))
    except np.linalg.LinAlgError:
        return None
    return inv / np.outer(d, d)


def relative_bounds(fisher: np.ndarray, omega: float, a: float, b: float) -> tuple[float, float]:
    """(rel. omega, rel. F0) standard deviations of an unbiased estimator, parameters ordered as
    :data:`PARAMETERS` (omega, a, b first); inf where the information is singular."""
    cov = covariance_bound(fisher)
    if cov is None:
        return math.inf, math.inf
    f0 = math.hypot(a, b)
    g = np.zeros(fisher.shape[0])
    g[1], g[2] = a / f0, b / f0
    vo, va = cov[0, 0], float(g @ cov @ g)
    return (math.sqrt(vo) / omega if vo > 0 else math.inf, math.sqrt(va) / f0 if va > 0 else math.inf)


def disturbance_crb(
    params: TwoDofParameters,
    omega: float,
    amplitude: float,
    phase: float,
    sigma,
    sample_period: float,
    duration: float,
    times,
    channels=(0, 1),
    forces=None,
    state=(0.0, 0.0, 0.0, 0.0),
) -> dict[float, tuple[float, float]]:
    """{t: (rel. omega bound, rel. F0 bound)} from the samples in [0, t] of the positions ``channels`` (0 = x1,
    1 = x2; ``sigma`` one value or one per channel), each t of ``times``."""
    h = float(sample_period)
    n = int(round(duration / h))
    jac = position_sensitivities(params, omega, amplitude, phase, h, n, forces, state)[:, list(channels), :]
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (2,))[list(channels)]
    fisher = cumulative_fisher(jac, sig)
    a0, b0 = amplitude * math.cos(phase), amplitude * math.sin(phase)
    return {float(t): relative_bounds(fisher[min(n, int(round(t / h)))], omega, a0, b0) for t in times}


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
    """Relative CRB of omega at each of ``times`` (s) for the uncontrolled plant started at rest (u = 0), both
    positions observed."""
    out = disturbance_crb(params, omega, amplitude, phase, sigma, sample_period, duration, times)
    return {t: v[0] for t, v in out.items()}


def single_tone_omega_crb(amplitude: float, sigma: float, n: int, sample_period: float) -> float:
    """Closed form (Rife & Boorstyn 1974, real tone A cos(omega t + phi), A, omega, phi unknown, white noise of
    standard deviation sigma, n samples, omega far from 0 and Nyquist): var(omega) >= 24 sigma^2 / (A^2 h^2 n (n^2-1))
    (rad/s)^2. Returns the standard deviation."""
    return math.sqrt(24.0 * sigma**2 / (amplitude**2 * sample_period**2 * n * (n * n - 1)))
