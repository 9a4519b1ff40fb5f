"""Sliding DFT over N periods with three-bin spectral-peak interpolation (Jacobsen, bias-corrected by Candan).

The window is M = round(N T / h) samples, T = 2 pi / ``peer_omega_initial`` (N
periods of the expected frequency; ``sdft_periods`` = N). Bins k = 1 .. K of the
rectangular-window DFT of the last M samples are updated per sample by the
sliding DFT (Jacobsen & Lyons, "The sliding DFT", IEEE Signal Processing
Magazine 20(2), 2003): S_k += (s_n - s_(n-M)) W^(k n mod M), with a table of the
exact twiddles W^i = exp(-j 2 pi i / M), so no rounding accumulates in a
recursion (the usual stability issue of the SDFT). The peak bin k has the
largest |S_k| (k >= 1); the fractional offset is Jacobsen's estimator
delta = Re[(S_(k-1) - S_(k+1)) / (2 S_k - S_(k-1) - S_(k+1))] (E. Jacobsen,
"On local interpolation of DFT outputs", 1994), multiplied by Candan's
correction tan(pi / M) / (pi / M) (C. Candan, "A method for fine resolution
frequency estimation from three DFT samples", IEEE Signal Processing Letters
18(6), 2011), which makes it unbiased for a complex exponential up to terms
of order (pi / M)^2 ... negligible here (M > 1000). omega = 2 pi (k + delta) / (M h).

A real sinusoid has a mirror image at -omega whose leakage into bins k-1..k+1
biases the estimate by a fraction of a bin of order 1 / (4 pi k) (k ~ N):
percent-level for N = 4. It is removed (``sdft_image_correction``, default on):
from the first estimate the complex amplitudes of +omega and -omega are
fitted to the three bins by least squares with the exact rectangular-window
kernel, the image's share is subtracted, and Jacobsen-Candan is applied again
(six passes; each shrinks the residual about sevenfold). For an integer number of periods in the window the three-bin
estimate is exact either way (the image is then zero in every other bin).

Tuning: N trades resolution and noise (the estimate's variance falls like
N^-3) against delay: nothing is valid before the first full window, N T
seconds, and after a change the estimate lags by about half a window. The
development sweep (bench/peers_tune.py: omega = 8 and 18 rad/s, F0 = 1 N,
ECP encoders, 3 s; not the benchmark's data) over N in {1, 2, 3, 4, 8} picked
``sdft_periods`` = 2 by the median log error over 0.3-3 s (which charges the
dead time of the first window, so longer windows lose on a 3 s horizon).
"""

from __future__ import annotations

import cmath
import math

from ..params import Param
from .base import COMMON_PARAMS, PeerEstimator

PARAMS: dict[str, Param] = {
    **COMMON_PARAMS,
    "sdft_periods": Param(2.0, "window length in periods of peer_omega_initial", "positive"),
    "sdft_image_correction": Param(True, "remove the negative-frequency image from the three bins"),
}


def kernel(nu: float, m: int) -> complex:
    """sum_{n=0}^{M-1} exp(j 2 pi nu n / M): the rectangular window's DTFT at nu bins."""
    x = 2.0 * math.pi * nu / m
    den = 1.0 - cmath.exp(1j * x)
    if abs(den) < 1e-14:
        return complex(m, 0.0)
    return (1.0 - cmath.exp(1j * 2.0 * math.pi * nu)) / den


def jacobsen_candan(xm: complex, x0: complex, xp: complex, m: int) -> float:
    """Fractional bin offset from three DFT samples (Jacobsen's estimator, Candan's correction)."""
    den = 2.0 * x0 - xm - xp
    if den == 0:
        return 0.0
    d = ((xm - xp) / den).real
    c = math.pi / m
    return max(-0.5, min(0.5, d * math.tan(c) / c))


def peak_frequency(bins: list[complex], m: int, image_correction: bool = True, passes: int = 6) -> float | None:
    """The interpolated peak (in bins) of a real signal's DFT; ``bins[k]`` = X_k for k = 0 .. K."""
    mags = [abs(b) for b in bins]
    k = max(range(1, len(bins) - 1), key=lambda i: mags[i]) if len(bins) > 2 else None
    if k is None or mags[k] == 0.0:
        return None
    xm, x0, xp = bins[k - 1], bins[k], bins[k + 1]
    nu = k + jacobsen_candan(xm, x0, xp, m)
    if not image_correction:
        return nu
    for _ in range(passes):
        # X_j = cp D(nu - j) + cn D(-nu - j), j = k-1, k, k+1: least squares for cp, cn
        rows = [(kernel(nu - j, m), kernel(-nu - j, m)) for j in (k - 1, k, k + 1)]
        obs = (xm, x0, xp)
        g11 = sum(abs(r[0]) ** 2 for r in rows)
        g22 = sum(abs(r[1]) ** 2 for r in rows)
        g12 = sum(r[0].conjugate() * r[1] for r in rows)
        b1 = sum(r[0].conjugate() * o for r, o in zip(rows, obs, strict=True))
        b2 = sum(r[1].conjugate() * o for r, o in zip(rows, obs, strict=True))
        det = g11 * g22 - abs(g12) ** 2
        if abs(det) < 1e-300:
            break
        cn = (g11 * b2 - g12.conjugate() * b1) / det
        ym, y0, yp = (o - cn * r[1] for r, o in zip(rows, obs, strict=True))
        nu = k + jacobsen_candan(ym, y0, yp, m)
    return nu


class SlidingDftEstimator(PeerEstimator):
    """Sliding DFT + Jacobsen/Candan interpolation (method ``sdft``)."""

    name = "sdft"
    PARAMS = PARAMS

    def __init__(self, model, sample_period, params):
        h = float(sample_period)
        period = 2.0 * math.pi / float(params["peer_omega_initial"])
        self.m = max(8, int(round(float(params["sdft_periods"]) * period / h)))
        self.image_correction = bool(params["sdft_image_correction"])
        omega_max = float(params["peer_omega_max"])
        self.kmax = min(self.m // 2 - 1, int(math.ceil(omega_max * self.m * h / (2.0 * math.pi))) + 1)
        self.twiddle = [cmath.exp(-2j * math.pi * i / self.m) for i in range(self.m)]
        super().__init__(model, sample_period, params)

    def _reset_method(self) -> None:
        self.buf = [0.0] * self.m
        self.bins = [0j] * (self.kmax + 1)
        self.n = 0

    def _step(self, t, y, state, applied):
        m = self.m
        i = self.n % m
        d = y - self.buf[i]
        self.buf[i] = y
        tw = self.twiddle
        bins = self.bins
        for k in range(self.kmax + 1):
            bins[k] += d * tw[(k * self.n) % m]
        self.n += 1
        if self.n < m:
            return self.omega, False
        start = self.n - m  # absolute index of the window's first sample: bins in window-local time
        local = [b * tw[(k * start) % m].conjugate() for k, b in enumerate(bins)]
        nu = peak_frequency(local, m, self.image_correction)
        if nu is None:
            return self.omega, False
        return 2.0 * math.pi * nu / (m * self.h), True
