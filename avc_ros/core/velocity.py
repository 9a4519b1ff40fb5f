"""Velocity (state) estimation from encoder positions, run in the controller just before the control law.

The ECP measures the two cart positions only. Three estimators, selected by name (:data:`METHODS`):

``difference``
    Backward difference of consecutive positions, v_k = (x_k - x_{k-1}) / h: what the sensor model's
    ``velocity_from_positions`` does today. With a 4.4 um encoder it is very noisy (one count per
    sample is 5 mm/s at h = 0.884 ms).
``algebraic``
    An algebraic derivative estimator (Mboup, Join and Fliess 2009: on a receding window it equals
    the least-squares fit of a polynomial of degree ``degree`` to the last ``window`` samples,
    differentiated at the newest sample). A fixed FIR filter; exact (to rounding) for polynomials of
    that degree. Defaults: 12 samples, degree 2 (issue 11).
``kalman``
    A fixed-gain (steady-state) Kalman filter on the known model of eq. (8), linearised at the origin,
    with the applied force u on m2 and a disturbance estimate f_e on m1 as known inputs, and the cubic
    spring forces of the model added as known accelerations evaluated at the estimate. Process noise:
    independent accelerations of standard deviation ``accel_std`` (m/s^2), held over each sample, on
    each mass (what the known inputs miss); measurement noise ``position_std`` (m) on each position
    (an encoder quantum q gives q / sqrt(12)).

Each estimator's ``update(x1, x2, applied, f)`` takes the positions (m) measured at this sample, the
force (N) held on m2 since the previous sample and the disturbance estimate (N) on m1 over it, and
returns (v1, v2) in m/s. No method returns NaN or inf for finite input.
"""

from __future__ import annotations

import math

import numpy as np

from .linsys import dare_filter, discretize
from .params import Param
from .plant import TwoDofParameters

METHODS = ("difference", "algebraic", "kalman")

#: Parameters of the velocity estimators (controller_node section).
PARAMS: dict[str, Param] = {
    "algebraic_window": Param(12, "samples in the algebraic derivative estimator's window", "positive", low=3),
    "algebraic_degree": Param(2, "polynomial degree of the algebraic derivative estimator", "positive", high=5),
    "kalman_accel_std": Param(
        0.05, "m/s^2, std of the unknown acceleration per mass (Kalman process noise)", "positive"
    ),
    "kalman_position_std": Param(1.3e-6, "m, position measurement noise (encoder q / sqrt(12))", "positive"),
}


class DifferenceVelocity:
    """v_k = (x_k - x_{k-1}) / h per cart; zero at the first sample."""

    def __init__(self, sample_period: float):
        self.h = float(sample_period)
        self._prev: tuple[float, float] | None = None

    def reset(self) -> None:
        self._prev = None

    def update(self, x1: float, x2: float, applied: float = 0.0, f: float = 0.0) -> tuple[float, float]:
        prev = self._prev
        self._prev = (x1, x2)
        if prev is None:
            return 0.0, 0.0
        return (x1 - prev[0]) / self.h, (x2 - prev[1]) / self.h


def algebraic_derivative_weights(window: int, degree: int, h: float) -> np.ndarray:
    """FIR weights w_j (oldest first, 1/s) with v_k = sum_j w_j x_{k-window+1+j}.

    Row of the least-squares polynomial fit on tau_j = (j - window + 1) h that gives p'(0): the algebraic
    derivative estimator of the given degree evaluated at the end of its window.
    """
    if window < degree + 1:
        raise ValueError(f"window {window} too short for degree {degree}")
    s = np.arange(window, dtype=float) - (window - 1)  # in samples, newest at 0
    v = np.vander(s, degree + 1, increasing=True)
    pinv = np.linalg.pinv(v)
    return pinv[1] / h


class AlgebraicVelocity:
    """Algebraic derivative estimator on a receding window (module docstring); a shorter fit while filling."""

    def __init__(self, sample_period: float, window: int = 12, degree: int = 2):
        self.h = float(sample_period)
        self.window = int(window)
        self.degree = int(degree)
        self._weights = {}
        for n in range(2, self.window + 1):
            self._weights[n] = tuple(algebraic_derivative_weights(n, min(self.degree, n - 1), self.h).tolist())
        self._x1: list[float] = []
        self._x2: list[float] = []

    def reset(self) -> None:
        self._x1.clear()
        self._x2.clear()

    def update(self, x1: float, x2: float, applied: float = 0.0, f: float = 0.0) -> tuple[float, float]:
        b1, b2 = self._x1, self._x2
        b1.append(x1)
        b2.append(x2)
        if len(b1) > self.window:
            del b1[0]
            del b2[0]
        n = len(b1)
        if n < 2:
            return 0.0, 0.0
        w = self._weights[n]
        v1 = v2 = 0.0
        for wj, a, b in zip(w, b1, b2, strict=True):
            v1 += wj * a
            v2 += wj * b
        return v1, v2


def linear_model(p: TwoDofParameters) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of eq. (8) linearised at the origin, state (x1, v1, x2, v2), inputs = accelerations (g1, g2)."""
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-(p.k1 + p.k2) / p.m1, -(p.c1 + p.c2) / p.m1, p.k2 / p.m1, p.c2 / p.m1],
            [0.0, 0.0, 0.0, 1.0],
            [p.k2 / p.m2, p.c2 / p.m2, -p.k2 / p.m2, -p.c2 / p.m2],
        ]
    )
    b = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    return a, b


class KalmanVelocity:
    """Fixed-gain Kalman filter on the known model (module docstring); the state estimate is ``x``."""

    def __init__(self, model: TwoDofParameters, sample_period: float, accel_std: float = 0.05, position_std=1.3e-6):
        self.p = model
        self.h = float(sample_period)
        a, b = linear_model(model)
        ad, bd, _ = discretize(a, b, self.h)
        c = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
        q = bd @ np.diag([accel_std**2, accel_std**2]) @ bd.T  # an unknown acceleration held over each sample
        r = np.eye(2) * position_std**2
        self.P = dare_filter(ad, c, q, r)
        self.K = self.P @ c.T @ np.linalg.inv(c @ self.P @ c.T + r)
        self.Ad, self.Bd = ad, bd
        self._ad = tuple(tuple(row) for row in ad.tolist())
        self._bd = tuple(tuple(row) for row in bd.tolist())
        self._k = tuple(tuple(row) for row in self.K.tolist())
        self.x = [0.0, 0.0, 0.0, 0.0]
        self._started = False

    def reset(self) -> None:
        self.x = [0.0, 0.0, 0.0, 0.0]
        self._started = False

    def update(self, x1: float, x2: float, applied: float = 0.0, f: float = 0.0) -> tuple[float, float]:
        if not self._started:
            self.x = [x1, 0.0, x2, 0.0]
            self._started = True
            return 0.0, 0.0
        p = self.p
        e1, _, e2, _ = self.x
        r = e2 - e1
        cubic = p.k2p * r * r * r
        g1 = (f + cubic - p.k1p * e1 * e1 * e1) / p.m1
        g2 = (applied - cubic) / p.m2
        ad, bd, k = self._ad, self._bd, self._k
        x = self.x
        pred = [
            ad[i][0] * x[0] + ad[i][1] * x[1] + ad[i][2] * x[2] + ad[i][3] * x[3] + bd[i][0] * g1 + bd[i][1] * g2
            for i in range(4)
        ]
        y1 = x1 - pred[0]
        y2 = x2 - pred[2]
        new = [pred[i] + k[i][0] * y1 + k[i][1] * y2 for i in range(4)]
        if all(math.isfinite(v) for v in new):
            self.x = new
        return self.x[1], self.x[3]


def make_velocity_estimator(method: str, model: TwoDofParameters, sample_period: float, params: dict):
    """The estimator ``method`` of :data:`METHODS` with its parameters from ``params`` (defaults: :data:`PARAMS`)."""

    def get(key):
        return params.get(key, PARAMS[key].default)

    if method == "difference":
        return DifferenceVelocity(sample_period)
    if method == "algebraic":
        return AlgebraicVelocity(sample_period, get("algebraic_window"), get("algebraic_degree"))
    if method == "kalman":
        return KalmanVelocity(model, sample_period, get("kalman_accel_std"), get("kalman_position_std"))
    raise ValueError(f"unknown velocity method {method!r}; choose one of {', '.join(METHODS)}")
