"""Adaptive notch filter: Regalia's lattice notch with a Gauss-Newton (recursive prediction error) update.

Regalia, P. A., "An improved lattice-based adaptive IIR notch filter",
IEEE Trans. Signal Processing 39(9), 1991. The notch is H(z) = (1 + A(z)) / 2
with the second-order lattice all-pass
A(z) = (s2 + s1 (1 + s2) z^-1 + z^-2) / (1 + s1 (1 + s2) z^-1 + s2 z^-2),
s1 = -cos(omega h) the notch frequency and s2 = (1 - tan(B h / 2)) / (1 + tan(B h / 2))
its 3 dB bandwidth B, decoupled (the property Regalia's lattice is chosen for).
As in Regalia's and Nehorai's ANFs the bandwidth starts wide (fast capture,
``anf_bandwidth_initial``) and narrows exponentially (time constant
``anf_narrowing_time``) to ``anf_bandwidth`` (low noise, little bias).
The notch output e_k = H(z) s_k is the prediction error; c = cos(omega h) is
adapted to minimise sum lam^(k-i) e_i^2 by the recursive prediction-error
(Gauss-Newton) rule c <- c - psi e / R, R = lam R + psi^2, with the exact
gradient psi = de/dc obtained by differentiating the recursion (it is itself a
recursion of order 2). omega = arccos(c) / h.

Tuning (rule, then a development sweep): the bandwidth B sets the speed/noise
trade-off (the notch's transient lasts about 2 / B; its noise gain grows with
B), and the Gauss-Newton memory must be long against 2 / B (the gradient is
only right for slow adaptation, Ljung & Soderstrom's quasi-stationarity).
The development set (omega = 8 and 18 rad/s, F0 = 1 N, phase 0.7, ECP
encoders, seed 100, 3 s; bench/peers_tune.py; not the benchmark's data) picked
``anf_bandwidth`` = 16 rad/s, ``anf_bandwidth_initial`` = 20 rad/s and
``anf_memory`` = 1 s among B in {2, 4, 8, 16, 32}, initial B in {20, 40, 80} and
memory in {0.1, 0.3, 1, 2, 4} s by the median log error over 0.3-3 s (8 rad/s
with 40 -> 8 rad/s scored the same to 0.01 decades);
``peer_reconstruction_bandwidth`` 60 rad/s beat 30 and 120.
The capture range is global for a single sinusoid (the cost is unimodal in c
on (-1, 1)); c is kept inside [cos(omega_max h), cos(omega_min h)].
"""

from __future__ import annotations

import math

from ..params import Param
from .base import COMMON_PARAMS, PeerEstimator

PARAMS: dict[str, Param] = {
    **COMMON_PARAMS,
    "anf_bandwidth": Param(16.0, "final notch 3 dB bandwidth B (rad/s)", "positive"),
    "anf_bandwidth_initial": Param(20.0, "notch bandwidth at the start (rad/s), narrowed to anf_bandwidth", "positive"),
    "anf_narrowing_time": Param(0.5, "time constant of the bandwidth narrowing (s)", "positive"),
    "anf_memory": Param(1.0, "memory of the Gauss-Newton update, h / (1 - lam) (s)", "positive"),
}


class AdaptiveNotchEstimator(PeerEstimator):
    """Regalia lattice ANF on the reconstructed disturbance (method ``anf``)."""

    name = "anf"
    PARAMS = PARAMS

    def __init__(self, model, sample_period, params):
        self.bandwidth = float(params["anf_bandwidth"])
        self.lam = 1.0 - float(sample_period) / float(params["anf_memory"])
        self.bandwidth_initial = float(params["anf_bandwidth_initial"])
        self.narrow = math.exp(-float(sample_period) / float(params["anf_narrowing_time"]))
        super().__init__(model, sample_period, params)
        self.c_lo = math.cos(self.omega_max * self.h)
        self.c_hi = math.cos(self.omega_min * self.h)

    def _reset_method(self) -> None:
        self.c = math.cos(self.omega_initial * self.h)
        self.x1 = self.x2 = 0.0  # s_{k-1}, s_{k-2}
        self.e1 = self.e2 = 0.0
        self.p1 = self.p2 = 0.0  # psi_{k-1}, psi_{k-2}
        self.r = 0.0
        self.k = 0
        self.b = self.bandwidth_initial

    def _s2(self) -> float:
        tb = math.tan(0.5 * self.b * self.h)
        return (1.0 - tb) / (1.0 + tb)

    def _step(self, t, y, state, applied):
        self.b = self.bandwidth + (self.b - self.bandwidth) * self.narrow
        s2, c = self._s2(), self.c
        g = 0.5 * (1.0 + s2)
        # e_k = g (s_k - 2 c s_{k-1} + s_{k-2}) + c (1 + s2) e_{k-1} - s2 e_{k-2}
        e = g * (y - 2.0 * c * self.x1 + self.x2) + c * (1.0 + s2) * self.e1 - s2 * self.e2
        psi = -2.0 * g * self.x1 + (1.0 + s2) * self.e1 + c * (1.0 + s2) * self.p1 - s2 * self.p2
        self.k += 1
        if self.k > 2:
            self.r = self.lam * self.r + psi * psi
            if self.r > 0.0:
                c = c - psi * e / self.r
                self.c = min(max(c, self.c_lo), self.c_hi)
        self.x2, self.x1 = self.x1, y
        self.e2, self.e1 = self.e1, e
        self.p2, self.p1 = self.p1, psi
        valid = self.k > 3
        return math.acos(self.c) / self.h, valid
