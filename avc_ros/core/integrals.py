"""Streaming weighted iterated integrals, the building block of every algebraic identifier.

The identifiers of the chapter (eqs. 5, 17-18, 20-21) are linear combinations of
iterated integrals of weighted measured signals,

    I_j[tau^i y](t) = int_{t0}^{t} int_{t0}^{s1} ... (j times) (s - t0)^i y(s) ds ... ,

with tau = t - t0 and j = 0 meaning the weighted sample tau^i y(t) itself.

Cauchy's formula for repeated integration turns every such term into single
integrals of moments of y:

    I_j[tau^i y](t) = 1/(j-1)! * sum_q C(j-1, q) (-1)^q tau^(j-1-q) M_(i+q)(t),
    M_p(t) = int_{t0}^{t} (s - t0)^p y(s) ds,

so an identifier needs only the running moments M_0..M_P of each signal: O(1)
work and memory per sample, no growing arrays, and the repeated integration
itself is exact. Three causal rules on the uniform sample grid are offered:

``product`` (default, :class:`ProductIntegrator`)
    The moments M_p are computed by product integration: y is interpolated by
    the polynomial (degree 5 by default) through the newest samples and the
    weight (s - t0)^p is integrated against it exactly; the start-up samples
    are corrected as soon as enough of them exist. The polynomial weights,
    whose high derivatives dominate the error of the other rules just after
    t0, contribute no quadrature error at all, and the repeated integration is
    exact.
``trapezoidal`` (:class:`CascadeIntegrator`)
    Each iterated integral is a cascade of trapezoidal integrators, stage by
    stage, as in the chapter's DSP experiments.
``simpson`` (:class:`CascadeIntegrator`)
    The same cascade with the composite Simpson rule (the newest interval, at
    an odd sample count, by the three-point Adams-Moulton rule).

Moments are kept in sample units (s = k h) and scaled by powers of the sample
period h when a functional is evaluated, which keeps the numbers well inside
double range for runs of any practical length.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from fractions import Fraction
from math import comb, factorial

import numpy as np

RULES = ("product", "simpson", "trapezoidal")


@dataclass(frozen=True)
class Term:
    """``coef * I_order[tau^power * y_channel]``: one iterated-integral term."""

    coef: float
    channel: int
    power: int
    order: int


def weighted_derivative_terms(weight: int, derivative: int, order: int) -> list[tuple[float, int, int]]:
    """Expand ``I_order[tau^weight * y^(derivative)]`` into derivative-free terms.

    Repeated integration by parts (the identities listed under eq. 18) gives

        I_N[tau^n y^(k)] = sum_l (-1)^l C(n, l) k!/(k-l)! I_(N-k+l)[tau^(n-l) y],

    in which the unknown initial conditions y(t0), ..., y^(k-1)(t0) have
    cancelled. That requires ``weight >= derivative`` (the weight vanishes to
    high enough order at t0) and ``order >= derivative`` (no derivative is left).

    Returns a list of ``(coefficient, power, order)`` for terms ``I_order[tau^power y]``.
    """
    n, k, big_n = weight, derivative, order
    if min(n, k, big_n) < 0:
        raise ValueError("weight, derivative and order must be non-negative")
    if n < k:
        raise ValueError(f"weight tau^{n} cannot cancel the initial conditions of a derivative of order {k}")
    if big_n < k:
        raise ValueError(f"{big_n} integrations cannot remove a derivative of order {k}")
    terms = []
    for ell in range(min(n, k) + 1):
        coef = (-1) ** ell * comb(n, ell) * factorial(k) // factorial(k - ell)
        terms.append((float(coef), n - ell, big_n - k + ell))
    return terms


def derivative_terms(channel: int, weight: int, derivative: int, order: int, scale: float = 1.0) -> list[Term]:
    """``scale * I_order[tau^weight * y_channel^(derivative)]`` as a list of :class:`Term`."""
    return [Term(scale * c, channel, p, j) for c, p, j in weighted_derivative_terms(weight, derivative, order)]


def _lagrange_moments(nodes: list[int], lower: int, upper: int, max_power: int) -> np.ndarray:
    """``G[r, m] = int_lower^upper v^r l_m(v) dv`` for the Lagrange basis ``l_m`` on ``nodes`` (exact; read-only,
    computed once per argument set: in exact fractions it cost a receding-window tracker, which builds an
    integrator per window, about 2.5 us per sample of its update)."""
    return _lagrange_moments_cached(tuple(nodes), lower, upper, max_power)


@functools.lru_cache(maxsize=256)
def _lagrange_moments_cached(nodes: tuple[int, ...], lower: int, upper: int, max_power: int) -> np.ndarray:
    nodes = [Fraction(v) for v in nodes]
    lo, hi = Fraction(lower), Fraction(upper)
    g = np.zeros((max_power + 1, len(nodes)))
    for m, vm in enumerate(nodes):
        poly = [Fraction(1)]  # ascending coefficients of l_m
        for j, vj in enumerate(nodes):
            if j == m:
                continue
            new = [Fraction(0)] * (len(poly) + 1)
            for d, c in enumerate(poly):
                new[d + 1] += c / (vm - vj)
                new[d] -= c * vj / (vm - vj)
            poly = new
        for r in range(max_power + 1):
            g[r, m] = float(sum(c * (hi ** (r + d + 1) - lo ** (r + d + 1)) / (r + d + 1) for d, c in enumerate(poly)))
    g.flags.writeable = False
    return g


def _max_power(functionals: list[list[Term]]) -> int:
    """Highest moment needed: I_j[tau^i y] uses M_i .. M_(i+j-1)."""
    return max([t.power + t.order - 1 for terms in functionals for t in terms if t.order > 0] + [0])


class ProductIntegrator:
    """Linear combinations of iterated integrals from product-integrated moments (rule ``product``).

    Keeps the running moments ``M_p = int_{t0}^t (s - t0)^p y(s) ds`` of each
    channel for p = 0..P in sample units (``s = k h``). For the newest
    interval [k-1, k], y is interpolated through samples k-d..k and

        M_p += sum_m W_pm(k) y_(k-d+m),   W_pm(k) = int_{k-1}^{k} s^p l_m(s) ds,

    where W(k) is a polynomial in k, precomputed as a tensor. At k = d the
    provisional start-up moments are replaced by the exact integral over
    [0, d]. Each functional (a list of :class:`Term`) is compiled into a
    polynomial-in-k coefficient vector over (moments, newest samples), so one
    sample costs a handful of small matrix products.

    Parameters
    ----------
    functionals:
        The linear combinations to evaluate.
    n_channels:
        Number of signals pushed per sample.
    sample_period:
        h (s).
    degree:
        Degree d of the interpolating polynomial of y (1..7).
    """

    def __init__(self, functionals: list[list[Term]], n_channels: int, sample_period: float, degree: int = 5):
        if not 1 <= degree <= 7:
            raise ValueError(f"interpolation degree must be 1..7, got {degree}")
        h = float(sample_period)
        self.n_channels = c_n = int(n_channels)
        self.degree = d = int(degree)
        self.max_power = max_power = _max_power(functionals)
        n_p = max_power + 1
        max_k_degree = max([t.power if t.order == 0 else t.order - 1 for terms in functionals for t in terms] + [0])
        self._kpowers = np.arange(max(max_power, max_k_degree) + 1, dtype=float)

        # W(k)[p, m] = sum_r C(p, r) k^(p-r) G[r, m]  ->  tensor over (degree used, p, m, power of k)
        self._wpoly = {}
        for deg in range(1, d + 1):
            g = _lagrange_moments(list(range(-deg, 1)), -1, 0, max_power)
            w = np.zeros((n_p, deg + 1, len(self._kpowers)))
            for pp in range(n_p):
                for r in range(pp + 1):
                    w[pp, :, pp - r] += comb(pp, r) * g[r]
            self._wpoly[deg] = w
        self._start = _lagrange_moments(list(range(d + 1)), 0, d, max_power)

        # evaluation vector z = [moments (p, channel) flattened, newest samples]
        coef = np.zeros((len(functionals), n_p * c_n + c_n, len(self._kpowers)))
        for f, terms in enumerate(functionals):
            for t in terms:
                scale = t.coef * h ** (t.power + t.order)
                if t.order == 0:
                    coef[f, n_p * c_n + t.channel, t.power] += scale
                    continue
                j = t.order
                for q in range(j):
                    c = scale * comb(j - 1, q) * (-1) ** q / factorial(j - 1)
                    coef[f, (t.power + q) * c_n + t.channel, j - 1 - q] += c
        # both polynomial-in-k tensors stacked, so that one product per sample evaluates them
        self._n_eval = coef.shape[0] * coef.shape[1]
        self._n_w = n_p * (d + 1)
        self._stacked = np.concatenate([coef.reshape(self._n_eval, -1), self._wpoly[d].reshape(self._n_w, -1)])
        self._eval_shape = coef.shape[:2]
        self._w_shape = (n_p, d + 1)
        self._coef_k = np.zeros(self._eval_shape)
        self._z = np.zeros(n_p * c_n + c_n)
        self.moments = self._z[: n_p * c_n].reshape(n_p, c_n)  # views into _z
        self.latest = self._z[n_p * c_n :]
        self._hist = np.zeros((d + 1, c_n))  # y_(k-d) .. y_k
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next :meth:`push` is the sample at the new t0."""
        self.k = -1  # index of the newest sample, relative to t0
        self._z[:] = 0.0
        self._hist[:] = 0.0
        self._coef_k[:] = 0.0

    def push(self, y) -> None:
        """Add the next sample ``y`` (one value per channel)."""
        self.k += 1
        k = self.k
        hist = self._hist
        hist[:-1] = hist[1:]
        hist[-1] = y
        self.latest[:] = y
        kpow = float(k) ** self._kpowers
        d = self.degree
        if k > d:
            both = self._stacked @ kpow
            self._coef_k = both[: self._n_eval].reshape(self._eval_shape)
            self.moments += both[self._n_eval :].reshape(self._w_shape) @ hist
            return
        self._coef_k = self._stacked[: self._n_eval].reshape(self._eval_shape + (-1,)) @ kpow
        if k == d:
            self.moments[:] = self._start @ hist
        elif k > 0:
            self.moments += (self._wpoly[k] @ kpow) @ hist[d - k :]

    def evaluate(self) -> np.ndarray:
        """Values of all functionals at the newest sample."""
        return self._coef_k @ self._z


class CascadeIntegrator:
    """The same functionals from cascades of trapezoidal or Simpson integrators.

    ``I_j[tau^i y]`` is the output of j integrators in series fed with the
    sampled tau^i y(t), each stage integrating the sampled output of the one
    before: the scheme of a sampled-data (DSP) implementation.
    """

    def __init__(self, functionals: list[list[Term]], n_channels: int, sample_period: float, rule: str):
        if rule not in ("trapezoidal", "simpson"):
            raise ValueError(f"cascade rule must be trapezoidal or simpson, got {rule!r}")
        self.rule = rule
        self.h = float(sample_period)
        pairs = sorted({(t.channel, t.power) for terms in functionals for t in terms})
        self._pair_index = {pc: n for n, pc in enumerate(pairs)}
        self._channels = np.array([c for c, _ in pairs])
        self._powers = np.array([i for _, i in pairs], dtype=float)
        self.stages = max([t.order for terms in functionals for t in terms] + [0])
        coef = np.zeros((len(functionals), self.stages + 1, len(pairs)))
        for f, terms in enumerate(functionals):
            for t in terms:
                coef[f, t.order, self._pair_index[(t.channel, t.power)]] += t.coef
        self._coef = coef.reshape(len(functionals), -1)
        self.reset()

    def reset(self) -> None:
        self.k = -1
        n = len(self._channels)
        self._value = np.zeros((self.stages + 1, n))  # stage outputs at the newest sample
        self._hist = np.zeros((3, self.stages + 1, n))  # stage outputs at k-2, k-1, k
        self._even = np.zeros((self.stages + 1, n))  # simpson: stage outputs at the last even sample

    def push(self, y) -> None:
        self.k += 1
        k = self.k
        y = np.asarray(y, dtype=float)
        hist = self._hist
        hist[:-1] = hist[1:]
        cur = hist[-1]
        cur[0] = (k * self.h) ** self._powers * y[self._channels]
        if k == 0:
            cur[1:] = 0.0
            self._even[:] = cur
            return
        h = self.h
        prev, prev2 = hist[1], hist[0]
        for j in range(1, self.stages + 1):
            if self.rule == "trapezoidal":
                cur[j] = prev[j] + 0.5 * h * (prev[j - 1] + cur[j - 1])
            elif k % 2 == 0:
                cur[j] = self._even[j] + h / 3.0 * (prev2[j - 1] + 4.0 * prev[j - 1] + cur[j - 1])
            elif k == 1:
                cur[j] = self._even[j] + 0.5 * h * (prev[j - 1] + cur[j - 1])
            else:
                cur[j] = self._even[j] + h / 12.0 * (-prev2[j - 1] + 8.0 * prev[j - 1] + 5.0 * cur[j - 1])
        if self.rule == "simpson" and k % 2 == 0:
            self._even[:] = cur

    def evaluate(self) -> np.ndarray:
        return self._coef @ self._hist[-1].ravel()


def make_integrator(functionals: list[list[Term]], n_channels: int, sample_period: float, rule: str, degree: int = 5):
    """The integrator for ``rule`` (one of :data:`RULES`) evaluating ``functionals``."""
    if rule == "product":
        return ProductIntegrator(functionals, n_channels, sample_period, degree)
    if rule in ("trapezoidal", "simpson"):
        return CascadeIntegrator(functionals, n_channels, sample_period, rule)
    raise ValueError(f"unknown quadrature rule {rule!r}; choose one of {', '.join(RULES)}")


def iterated_integral(
    values, sample_period: float, power: int, order: int, rule: str = "product", degree: int = 5
) -> float:
    """``I_order[tau^power y]`` at the last sample of ``values``, for tests and offline use."""
    integ = make_integrator([[Term(1.0, 0, power, order)]], 1, sample_period, rule, degree)
    for v in np.asarray(values, dtype=float):
        integ.push([v])
    return float(integ.evaluate()[0])
