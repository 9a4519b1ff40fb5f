"""Recursive least squares on a second-order linear-prediction (AR) model, with exponential forgetting.

A sinusoid obeys s_k = a1 s_(k-D) + a2 s_(k-2D) with a1 = 2 cos(omega D h), a2 = -1
(the AR(2) model of Kay & Marple, "Spectrum analysis - a modern perspective",
Proc. IEEE 69(11), 1981, section on linear prediction of sinusoids). a1, a2 are
estimated by RLS with forgetting factor lam (Ljung & Soderstrom, "Theory and
practice of recursive identification", 1983) and omega is the angle of the
model's poles: omega = arccos(a1 / (2 sqrt(-a2))) / (D h), valid when the poles
are complex (a2 < 0, |a1| < 2 sqrt(-a2)).

The prediction lag D (``rls_lag``, in s; D = round(lag / h)) is the one
departure from the textbook D = 1: at h = 0.884 ms a 12 rad/s sinusoid turns
0.01 rad per sample, the two regressors are collinear to 1e-4 and the
noise gain of arccos explodes. Rule: the pole angle omega D h should sit well
inside (0, pi) for every plausible omega (unambiguous up to pi / (D h)); the
development sweep (bench/peers_tune.py: omega = 8 and 18 rad/s, F0 = 1 N, ECP
encoders, seed 100, 3 s; not the benchmark's data) picked ``rls_lag`` = 0.1 s
(unambiguous up to pi / 0.1 = 31 rad/s: the method needs a prior on the range)
and ``rls_memory`` = 0.2 s among lag in {0.01, 0.02, 0.05, 0.1, 0.15} s and
memory in {0.1, 0.2, 0.5, 1, 2} s, by the median log error over 0.3-3 s.
Least squares on an AR model of a noisy sinusoid is biased (errors in variables), which shows in the noise conditions.
"""

from __future__ import annotations

import math

from ..params import Param
from .base import COMMON_PARAMS, PeerEstimator

PARAMS: dict[str, Param] = {
    **COMMON_PARAMS,
    "rls_lag": Param(0.1, "prediction lag D h (s)", "positive"),
    "rls_memory": Param(0.2, "forgetting memory h / (1 - lam) (s)", "positive"),
}


class RlsArEstimator(PeerEstimator):
    """RLS on the AR(2) linear predictor of the reconstructed disturbance (method ``rls_ar``)."""

    name = "rls_ar"
    PARAMS = PARAMS

    def __init__(self, model, sample_period, params):
        self.lag = max(1, int(round(float(params["rls_lag"]) / float(sample_period))))
        self.lam = 1.0 - float(sample_period) / float(params["rls_memory"])
        super().__init__(model, sample_period, params)

    def _reset_method(self) -> None:
        self.buf = [0.0] * (2 * self.lag)
        self.i = 0
        self.n = 0
        c = math.cos(self.omega_initial * self.lag * self.h)
        self.a1, self.a2 = 2.0 * c, -1.0
        self.p11, self.p12, self.p22 = 1e2, 0.0, 1e2

    def _step(self, t, y, state, applied):
        m = 2 * self.lag
        y1 = self.buf[(self.i - self.lag) % m]
        y2 = self.buf[self.i % m]  # s_(k-2D)
        self.buf[self.i % m] = y
        self.i += 1
        self.n += 1
        if self.n > m:
            lam, p11, p12, p22 = self.lam, self.p11, self.p12, self.p22
            k1 = p11 * y1 + p12 * y2
            k2 = p12 * y1 + p22 * y2
            den = lam + y1 * k1 + y2 * k2
            k1 /= den
            k2 /= den
            e = y - self.a1 * y1 - self.a2 * y2
            self.a1 += k1 * e
            self.a2 += k2 * e
            self.p11 = (p11 - k1 * (y1 * p11 + y2 * p12)) / lam
            self.p12 = (p12 - k1 * (y1 * p12 + y2 * p22)) / lam
            self.p22 = (p22 - k2 * (y1 * p12 + y2 * p22)) / lam
            if not (math.isfinite(self.p11) and math.isfinite(self.p22)) or self.p11 > 1e12 or self.p22 > 1e12:
                self.p11, self.p12, self.p22 = 1e2, 0.0, 1e2  # covariance wind-up without excitation
        a1, a2 = self.a1, self.a2
        if a2 < 0.0:
            r = a1 / (2.0 * math.sqrt(-a2))
            if -1.0 < r < 1.0:
                return math.acos(r) / (self.lag * self.h), self.n > m + 2
        return self.omega, False
