"""Vibration cancellers for the closed-loop comparison, all feeding the flatness controller of eq. (23).

Every canceller hands the controller a disturbance estimate (f_e, f_e', f_e'')
per sample, exactly where the chapter's certainty-equivalence law takes the
algebraic estimate; only how f_e is formed differs:

:class:`FeedbackOnly`
    f_e = 0 (the lower bracket: the flatness loop alone).
:class:`Oracle`
    the true disturbance and its derivatives (the upper bracket).
:class:`CertaintyEquivalence`
    any :class:`~avc_ros.core.estimator.Estimator`'s feed-forward (the chapter's scheme
    with the algebraic identifier, or with a peer frequency estimator).
:class:`AdaptiveFeedforward`
    Bodson's adaptive feed-forward cancellation (M. Bodson, A. Sacks, P. Khosla,
    "Harmonic generation in adaptive feedforward cancellation schemes",
    IEEE TAC 39(9), 1994; Bodson & Douglas, Automatica 33(12), 1997): f_e =
    a sin(theta) + b cos(theta), theta' = omega (given, or the current value of
    a frequency estimator), with a' = g e sin(theta + arg G), b' = g e cos(theta + arg G),
    e = x1 - L* the measured tracking error and G the secondary path from the
    feed-forward error to e at omega (:func:`secondary_path`). This is a
    resonant internal model 1/(s^2 + omega^2) in the loop. Averaging gives
    a' = (g |G| / 2) (a* - a): the rule g = 2 / (tau |G(j omega)|) sets the
    convergence time constant tau (``time_constant``). The averaging (slow
    adaptation) assumption of the papers needs tau long against the feedback
    loop's 1 / (zeta omega_n) = 0.14 s; a development sweep (bench/peers_tune.py
    ``cancellers``: closed loop, omega = 8 and 18 rad/s, F0 = 1 N, encoders, not
    the benchmark's data) over tau in {0.5, 1, 2, 4} s picked tau = 1 s for both
    AFC and FxLMS (0.5 s goes unstable at 18 rad/s; 2 s is slower).
:class:`FilteredXLms`
    narrowband filtered-x LMS (Kuo & Morgan, "Active noise control systems",
    1996, ch. 3 and 4): weights w on the quadrature reference x = (sin theta, cos theta),
    the filtered reference x' = G_hat(z) x through the secondary path
    identified from the model (:func:`secondary_path`, discretised by Tustin),
    w <- w + mu e x', normalised mu = 2 h / (tau P), P the running power of x'
    (about |G|^2): the same tau as the AFC, so the two differ only in G_hat
    being the path's whole dynamics instead of its value at omega.

The secondary path. With the linearised plant, the state-form flatness law
(``core.flatness``, beta from (s^2 + 2 zeta wn s + wn^2)^2) and a feed-forward
error delta = f - f_e entering with consistent derivatives, the tracking error
e = x1 - L* obeys
e'''' + b3 e''' + b2 e'' + b1 e' + b0 e = [delta'' + b3 delta' + (b2 - (k1 + k2) / m1) delta] / m1,
so G(s) = (s^2 + b3 s + b2 - (k1 + k2)/m1) / (m1 (s^4 + b3 s^3 + b2 s^2 + b1 s + b0)).
(Derived from the controller's equations; test_peers checks it against the nonlinear closed loop.)
"""

from __future__ import annotations

import math

import numpy as np

from ..core.estimator import Estimator
from ..core.flatness import beta_coefficients
from ..core.plant import TwoDofParameters
from ..core.state import CartState


def secondary_path(model: TwoDofParameters, zeta: float, omega_n: float) -> tuple[np.ndarray, np.ndarray]:
    """(numerator, denominator) of G(s) = e / delta, highest power first (module docstring)."""
    b0, b1, b2, b3 = beta_coefficients(zeta, omega_n)
    num = np.array([1.0, b3, b2 - (model.k1 + model.k2) / model.m1]) / model.m1
    den = np.array([1.0, b3, b2, b1, b0])
    return num, den


def frequency_response(num, den, omega: float) -> complex:
    s = 1j * omega
    return complex(np.polyval(num, s) / np.polyval(den, s))


class Canceller:
    """Per sample: ``feedforward(t)`` for the controller, then ``update(t, state, applied, error)``."""

    name = "canceller"

    def feedforward(self, t: float) -> tuple[float, float, float]:
        return 0.0, 0.0, 0.0

    def update(self, t: float, state: CartState, applied: float, error: float) -> None:
        pass

    def omega(self) -> float | None:
        return None


class FeedbackOnly(Canceller):
    name = "feedback_only"


class Oracle(Canceller):
    name = "oracle"

    def __init__(self, disturbance):
        self.disturbance = disturbance

    def feedforward(self, t):
        return tuple(self.disturbance.derivatives(t))


class CertaintyEquivalence(Canceller):
    """The estimator's latched estimate fed forward (eq. 23)."""

    def __init__(self, estimator: Estimator, name: str | None = None):
        self.estimator = estimator
        self.name = name or estimator.name

    def feedforward(self, t):
        return self.estimator.feedforward(t)

    def update(self, t, state, applied, error):
        self.estimator.update(t, state, applied)

    def omega(self):
        return self.estimator.status().omega


class _HarmonicCanceller(Canceller):
    """f_e = a sin(theta) + b cos(theta) with theta' = omega from a given value or a frequency estimator."""

    def __init__(self, sample_period: float, omega: float | None = None, estimator: Estimator | None = None):
        if (omega is None) == (estimator is None):
            raise ValueError("give the frequency (rad/s) or a frequency estimator, not both")
        self.h = float(sample_period)
        self.fixed = omega
        self.estimator = estimator
        self.w = float(omega) if omega is not None else float(estimator.status().omega)
        self.theta = 0.0
        self.a = self.b = 0.0
        self._t = None

    def _advance(self, t, state, applied):
        if self.estimator is not None:
            self.estimator.update(t, state, applied)
            st = self.estimator.status()
            if st.latched is not None and math.isfinite(st.omega) and st.omega > 0.0:
                self.w = st.omega
        if self._t is not None:
            self.theta = math.remainder(self.theta + self.w * (t - self._t), 2.0 * math.pi)
        self._t = t

    def feedforward(self, t):
        th = self.theta if self._t is None else self.theta + self.w * (t - self._t)
        s, c = math.sin(th), math.cos(th)
        f = self.a * s + self.b * c
        return f, self.w * (self.a * c - self.b * s), -self.w * self.w * f

    def omega(self):
        return self.w


class AdaptiveFeedforward(_HarmonicCanceller):
    """Bodson's AFC with the phase of the secondary path at the current omega (module docstring)."""

    name = "afc"

    def __init__(self, model, sample_period, zeta=0.7071, omega_n=10.0, time_constant=1.0, omega=None, estimator=None):
        super().__init__(sample_period, omega, estimator)
        self.num, self.den = secondary_path(model, zeta, omega_n)
        self.tau = float(time_constant)

    def update(self, t, state, applied, error):
        self._advance(t, state, applied)
        g = frequency_response(self.num, self.den, self.w)
        mag, ph = abs(g), math.atan2(g.imag, g.real)
        if not (mag > 0.0 and math.isfinite(error)):
            return
        gain = 2.0 / (self.tau * mag)
        self.a += self.h * gain * error * math.sin(self.theta + ph)
        self.b += self.h * gain * error * math.cos(self.theta + ph)


def tustin(num, den, h: float) -> tuple[list[float], list[float]]:
    """Bilinear discretisation of num(s)/den(s) (highest power first): (b, a) in z^-1, a[0] = 1."""
    n = len(den) - 1
    num = np.concatenate((np.zeros(n + 1 - len(num)), num))
    k = 2.0 / h
    b = np.zeros(n + 1)
    a = np.zeros(n + 1)
    # s = k (1 - z^-1) / (1 + z^-1): multiply through by (1 + z^-1)^n
    for i in range(n + 1):  # coefficient of s^(n - i)
        p = np.polynomial.polynomial
        term = p.polymul(p.polypow([1.0, -1.0], n - i), p.polypow([1.0, 1.0], i)) * k ** (n - i)
        b[: len(term)] += num[i] * term
        a[: len(term)] += den[i] * term
    return (b / a[0]).tolist(), (a / a[0]).tolist()


class _Iir:
    def __init__(self, b, a):
        self.b, self.a = b, a
        self.x = [0.0] * len(b)
        self.y = [0.0] * len(a)

    def step(self, u: float) -> float:
        self.x = [u] + self.x[:-1]
        y = sum(bi * xi for bi, xi in zip(self.b, self.x, strict=True)) - sum(
            ai * yi for ai, yi in zip(self.a[1:], self.y[:-1], strict=True)
        )
        self.y = [y] + self.y[:-1]
        return y


class FilteredXLms(_HarmonicCanceller):
    """Narrowband normalised FxLMS with the secondary path from the model (module docstring)."""

    name = "fxlms"

    def __init__(self, model, sample_period, zeta=0.7071, omega_n=10.0, time_constant=1.0, omega=None, estimator=None):
        super().__init__(sample_period, omega, estimator)
        b, a = tustin(*secondary_path(model, zeta, omega_n), self.h)
        self.fs, self.fc = _Iir(b, a), _Iir(b, a)
        self.tau = float(time_constant)
        g = frequency_response(*secondary_path(model, zeta, omega_n), self.w)
        self.power = abs(g) ** 2  # prior of the running power of x'
        self.lam = 1.0 - self.h / self.tau

    def update(self, t, state, applied, error):
        self._advance(t, state, applied)
        xs = self.fs.step(math.sin(self.theta))
        xc = self.fc.step(math.cos(self.theta))
        self.power = self.lam * self.power + (1.0 - self.lam) * (xs * xs + xc * xc)
        if not (self.power > 0.0 and math.isfinite(error)):
            return
        mu = 2.0 * self.h / (self.tau * self.power)
        self.a += mu * error * xs
        self.b += mu * error * xc
