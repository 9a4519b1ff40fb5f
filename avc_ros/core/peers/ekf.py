"""Extended Kalman filter with omega as a state: plant states, harmonic disturbance states and omega; u known.

State z = (x1, v1, x2, v2, p, q, omega): the plant of eq. (8) (the model's
m1, m2, k1, k2, k1p, k2p, c1, c2) driven by the applied force u on m2 and the
disturbance f = p on m1, with the harmonic oscillator p' = omega q,
q' = -omega p, and omega' = 0 (a random walk in the filter): the classical
frequency-tracking EKF (e.g. La Scala & Bitmead, "Design of an extended
Kalman filter frequency tracker", IEEE Trans. Signal Processing 44(3), 1996),
here with the plant in the loop rather than the sinusoid measured directly.
Measured: x1 and x2 with white noise of standard deviation ``ekf_position_noise``.

Discretisation: the mean is propagated by one RK4 step per sample under the
force held over the sample (the plant's own zero-order hold); the covariance by
F = I + A h + (A h)^2 / 2 with A the Jacobian at the prior mean.

Tuning: R is the sensor's (rule: q / sqrt(12) = 1.27e-6 m for the ECP encoder;
set it to the noise level when there is more). Q: a random walk of omega
with intensity ``ekf_omega_walk`` (rad/s per sqrt(s)), of p and q with
``ekf_force_walk`` (N per sqrt(s)), and of the accelerations with
``ekf_accel_noise`` (m/s^2 per sqrt(s), model error). The initial covariance
says the initial state is unknown: positions from the first measurement with
1 mm, velocities 0.1 m/s, p and q 5 N, omega ``ekf_omega_std`` (rad/s) about
``peer_omega_initial``. The development sweep (bench/peers_tune.py: omega = 8
and 18 rad/s, F0 = 1 N, ECP encoders, 3 s; not the benchmark's data) picked
``ekf_omega_walk`` = 0.1 and ``ekf_force_walk`` = 0.1 among {0.01, 0.1, 1} each.
"""

from __future__ import annotations

import math

import numpy as np

from ..estimator import HarmonicEstimate
from ..params import Param
from .base import COMMON_PARAMS, PeerEstimator

PARAMS: dict[str, Param] = {
    **COMMON_PARAMS,
    "ekf_position_noise": Param(1.0 / 226630.0 / math.sqrt(12.0), "measurement noise std of x1, x2 (m)", "positive"),
    "ekf_omega_walk": Param(0.1, "random-walk intensity of omega (rad/s per sqrt(s))", "positive"),
    "ekf_force_walk": Param(0.1, "random-walk intensity of p, q (N per sqrt(s))", "positive"),
    "ekf_accel_noise": Param(1e-3, "process noise on the accelerations (m/s^2 per sqrt(s))", "positive"),
    "ekf_omega_std": Param(5.0, "initial standard deviation of omega (rad/s)", "positive"),
}


class ExtendedKalmanEstimator(PeerEstimator):
    """EKF on (plant, disturbance oscillator, omega) from the positions and the applied force (method ``ekf``)."""

    name = "ekf"
    PARAMS = PARAMS
    uses_fit = False

    def __init__(self, model, sample_period, params):
        self.r = float(params["ekf_position_noise"]) ** 2
        h = float(sample_period)
        qa = float(params["ekf_accel_noise"]) ** 2 * h
        qf = float(params["ekf_force_walk"]) ** 2 * h
        qw = float(params["ekf_omega_walk"]) ** 2 * h
        self.q = np.diag([0.0, qa, 0.0, qa, qf, qf, qw])
        self.omega_std = float(params["ekf_omega_std"])
        super().__init__(model, sample_period, params)

    def _reset_method(self) -> None:
        self.z = None
        self.p = None

    def _f(self, z, u):
        m = self.model
        x1, v1, x2, v2, p, q, w = z
        r = x2 - x1
        coupling = m.k2 * r + m.k2p * r * r * r + m.c2 * (v2 - v1)
        a1 = (coupling - m.k1 * x1 - m.k1p * x1 * x1 * x1 - m.c1 * v1 + p) / m.m1
        a2 = (u - coupling) / m.m2
        return [v1, a1, v2, a2, w * q, -w * p, 0.0]

    def _jacobian(self, z) -> np.ndarray:
        m = self.model
        x1, v1, x2, v2, p, q, w = z
        r = x2 - x1
        kr = m.k2 + 3.0 * m.k2p * r * r
        a = np.zeros((7, 7))
        a[0, 1] = a[2, 3] = 1.0
        a[1, 0] = (-kr - m.k1 - 3.0 * m.k1p * x1 * x1) / m.m1
        a[1, 1] = -(m.c1 + m.c2) / m.m1
        a[1, 2] = kr / m.m1
        a[1, 3] = m.c2 / m.m1
        a[1, 4] = 1.0 / m.m1
        a[3, 0] = kr / m.m2
        a[3, 1] = m.c2 / m.m2
        a[3, 2] = -kr / m.m2
        a[3, 3] = -m.c2 / m.m2
        a[4, 5] = w
        a[4, 6] = q
        a[5, 4] = -w
        a[5, 6] = -p
        return a

    def _predict(self, u: float) -> None:
        h, z, f = self.h, self.z, self._f
        k1 = f(z, u)
        k2 = f([a + 0.5 * h * b for a, b in zip(z, k1, strict=True)], u)
        k3 = f([a + 0.5 * h * b for a, b in zip(z, k2, strict=True)], u)
        k4 = f([a + h * b for a, b in zip(z, k3, strict=True)], u)
        ah = self._jacobian(z) * h
        fm = np.eye(7) + ah + 0.5 * (ah @ ah)
        self.z = [a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(z, k1, k2, k3, k4, strict=True)]
        self.p = fm @ self.p @ fm.T + self.q

    def _correct(self, y1: float, y2: float) -> None:
        p = self.p
        s11, s12, s22 = p[0, 0] + self.r, p[0, 2], p[2, 2] + self.r
        det = s11 * s22 - s12 * s12
        if not det > 0.0:
            return
        pht = p[:, (0, 2)]  # P H^T
        sinv = np.array([[s22, -s12], [-s12, s11]]) / det
        k = pht @ sinv
        innov = np.array([y1 - self.z[0], y2 - self.z[2]])
        dz = k @ innov
        self.z = [a + float(b) for a, b in zip(self.z, dz, strict=True)]
        p = p - k @ pht.T
        self.p = 0.5 * (p + p.T)

    def _step(self, t, y, state, applied):
        if self.z is None:
            self.z = [state.x1, 0.0, state.x2, 0.0, 0.0, 0.0, self.omega_initial]
            self.p = np.diag([1e-6, 1e-2, 1e-6, 1e-2, 25.0, 25.0, self.omega_std**2])
            self._n = 0
            return self.omega_initial, False
        self._predict(0.0 if applied is None else float(applied))
        self._correct(state.x1, state.x2)
        self._n += 1
        w = self.z[6]
        if not (all(math.isfinite(v) for v in self.z) and np.all(np.isfinite(self.p))):
            return math.nan, False
        return abs(w), self._n > 2

    def _harmonic(self, t: float) -> HarmonicEstimate:
        # f = p, f' = omega q: f(t') = q sin(omega (t' - t)) + p cos(omega (t' - t))
        return HarmonicEstimate(self.omega, self.z[5], self.z[4], t)
