"""On-line algebraic identification of m, c, k of a mass-spring-damper, section 2 (eqs. 2-7).

m x'' + c x' + k x = u, eq. (1) with f = 0. Weighting by tau^2 = (t - t0)^2 and
integrating twice removes the initial conditions, eq. (5):

    m I_2[tau^2 x''] + c I_2[tau^2 x'] + k I_2[tau^2 x] = I_2[tau^2 u],

whose terms expand (integration by parts) into the a_1j and b_1 of eq. (6).
Rows 2 and 3 of A(t) theta = b(t) are the same relation integrated once and
twice more. theta = [m, c, k] is solved from the 3x3 system at each sample
(Cramer's rule of eq. (7) gives the same result; a linear solver is used).

Validity and latching follow the harmonic identifier: a sample is valid when
|det A| is at least ``validity_threshold`` times its largest value since t0;
invalid samples hold the previous estimate; the estimate is latched
``window`` seconds after t0.
"""

from __future__ import annotations

import math

import numpy as np

from .integrals import derivative_terms, make_integrator

_MIN_SAMPLES = 6


def _rows():
    """[a_r1, a_r2, a_r3, b_r] for r = 1..3 as iterated-integral terms; channels 0 = x, 1 = u."""
    out = []
    for order in (2, 3, 4):
        out += [
            derivative_terms(0, 2, 2, order),  # m column
            derivative_terms(0, 2, 1, order),  # c column
            derivative_terms(0, 2, 0, order),  # k column
            derivative_terms(1, 2, 0, order),  # right-hand side
        ]
    return out


class MassSpringDamperIdentifier:
    """Algebraic identifier of theta = [m, c, k] from x and u; O(1) work and memory per sample."""

    def __init__(
        self,
        sample_period: float,
        rule: str = "product",
        degree: int = 5,
        window: float = 0.3,
        validity_threshold: float = 1e-3,
        start_time: float = 0.0,
    ):
        self.h = float(sample_period)
        self.window = float(window)
        self.validity_threshold = float(validity_threshold)
        self.start_time = float(start_time)
        self._integ = make_integrator(_rows(), 2, self.h, rule, degree)
        self.theta = (0.0, 0.0, 0.0)  # running estimate, held across invalid samples
        self.det = 0.0
        self.valid = False
        self.latched: tuple[float, float, float] | None = None
        self._scale = 0.0
        self._t0 = None

    def update(self, t: float, x: float, u: float) -> None:
        """Feed the measured position x (m) and applied force u (N) at time t (s)."""
        if self._t0 is None:
            if t < self.start_time - 0.5 * self.h:
                return
            self._t0 = t
        self._integ.push((x, u))
        a = np.array(self._integ.evaluate().tolist()).reshape(3, 4)
        mat, rhs = a[:, :3], a[:, 3]
        det = float(np.linalg.det(mat))
        self.det = det
        mag = abs(det)
        if mag > self._scale:
            self._scale = mag
        valid = self._integ.k >= _MIN_SAMPLES and math.isfinite(det) and mag > self.validity_threshold * self._scale
        if valid:
            theta = np.linalg.solve(mat, rhs)
            valid = bool(np.all(np.isfinite(theta)))
            if valid:
                self.theta = tuple(float(v) for v in theta)
        self.valid = valid
        if self.latched is None and t - self._t0 >= self.window - 0.5 * self.h and valid:
            self.latched = self.theta
