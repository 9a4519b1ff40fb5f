"""Disturbance observers on each mass: GPI / extended-state observers from positions only.

For either cart, Newton's law with the model's known forces reads

    x'' = a_known + d(t),

where a_known is the acceleration the model explains (primary: -phi(x1, x2) / m1 of eq. 14; absorber:
(u - k2 (x2 - x1) - k2p (x2 - x1)^3) / m2) and d is the *lumped* unknown acceleration: the
disturbance plus every model error (wrong mass, stiffness, unmodelled damping). The observer models d
with a constant plus a harmonic at omega_e (the internal model):

    d = c + p,   c' = 0,   p' = q,   q' = -omega_e^2 p,

so the observer's state is xi = (x, v, c, p, q) (m, m/s, m/s^2, m/s^2, m/s^3) and its output the
measured position x. The plant model is discretised exactly for a known acceleration varying linearly
over each sample (first-order hold: the spring forces change within a sample, the held u does not
matter), the disturbance states evolving continuously inside each sample, and the observer runs in
predictor-corrector form:

    xi- = A_d xi + B_d a_prev + G_1 (a_now - a_prev),     xi = xi- + L (x_measured - xi-[0]),

with every estimation-error pole at z = exp(-bandwidth h) (:func:`~avc_ros.core.linsys.current_observer_gain`).
A sinusoidal lumped acceleration at omega_e, plus a constant, is estimated with zero steady-state error
(the discrete internal-model principle); one at another frequency comes out at *its own* frequency, with
an error that grows with the mismatch -- which is why a frequency tracker refreshes omega_e.

The lumped force on the cart is m (c + p), with derivatives m q and -m omega_e^2 p: what the flatness law
of eq. (23) takes as f, f', f''.

**Boost.** The bandwidth trades noise for how fast the estimate follows a lumped force its internal model
does not hold (a frequency step before omega_e has followed it). The primary observer therefore runs a second
gain, designed for ``observer_boost_bandwidth``, while its innovations stand far above their own level: the
innovation power (a 20 ms mean) is compared with a level learnt in the log domain that rises in 0.2 s and
falls in 5 s, so that it rides the top of the sensor's own noise. More than ``observer_boost_ratio`` (in rms)
above it, and not in the first 2 s, the boost runs for ``observer_boost_hold``, extended while the internal
model's omega still moves by more than 1e-3 (relative) since the last extension. Encoder quantization keeps the
innovations within a count, so there the boost never fires (measured on every encoder case of the benchmark);
with clean positions it fires at a change within a few samples. Both gains put the error poles inside the unit
circle, and the state carries over between them.
"""

from __future__ import annotations

import math

import numpy as np

from .linsys import current_observer_gain, discretize, foh_input_matrix
from .params import Param
from .plant import TwoDofParameters, spring_force_phi

#: Parameters of the observers (controller_node section; the tracking estimator uses the primary one too).
PARAMS: dict[str, Param] = {
    "observer_bandwidth_primary": Param(60.0, "rad/s, pole (5-fold) of the primary-mass observer's error", "positive"),
    "observer_bandwidth_absorber": Param(
        60.0, "rad/s, pole (5-fold) of the absorber-mass observer's error", "positive"
    ),
    "observer_boost_bandwidth": Param(
        180.0,
        "rad/s, pole (5-fold) of the primary observer's error while its innovations stand far above their own "
        "learnt level (a change its internal model does not hold); 0 = never boosted",
        "nonnegative",
    ),
    "observer_boost_ratio": Param(
        10.0, "rms innovation over its learnt level above which the primary observer is boosted", "positive"
    ),
    "observer_boost_hold": Param(
        0.5, "s the boost lasts once triggered (extended while the internal model's omega still moves)", "nonnegative"
    ),
    "observer_omega_initial": Param(
        10.0, "rad/s, internal-model frequency before an estimate of omega is available", "positive"
    ),
    "observer_refresh_samples": Param(
        20, "samples between refreshes of the internal model from the estimated omega", "positive"
    ),
    "observer_refresh_tolerance": Param(
        1e-4, "relative omega change below which a refresh keeps the current design", "nonnegative"
    ),
    "observer_table_min": Param(
        4.0,
        "rad/s, lowest omega of the precomputed observer designs (outside the table: designed on the spot)",
        "positive",
    ),
    "observer_table_max": Param(40.0, "rad/s, highest omega of the precomputed observer designs", "positive"),
    "observer_table_step": Param(
        0.1, "rad/s, spacing of the precomputed designs (cubic interpolation in between)", "positive"
    ),
}


def exact_design(omega: float, h: float, bandwidth: float) -> tuple[float, ...] | None:
    """The 29 numbers update() needs: rows 0 and 1 of A_d, its (p, q) block, B_d, Gamma_1 and L (or None)."""
    a, b = extended_model(float(omega))
    try:
        ad, bd, _ = discretize(a, b, h)
        gain = current_observer_gain(a, np.array([1.0, 0.0, 0.0, 0.0, 0.0]), h, bandwidth)
        g1 = foh_input_matrix(a, b, h)
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not (np.all(np.isfinite(ad)) and np.all(np.isfinite(gain)) and np.all(np.isfinite(g1))):
        return None
    # the structure update() relies on: c constant, (p, q) driven by nothing else, no input into c, p, q
    assert np.all(ad[2] == np.eye(5)[2]) and not ad[3:, :3].any() and not bd[2:].any()
    return (
        *ad[0].tolist(),
        *ad[1].tolist(),
        ad[3, 3],
        ad[3, 4],
        ad[4, 3],
        ad[4, 4],
        *bd[:, 0].tolist(),
        *g1[:, 0].tolist(),
        *gain[:, 0].tolist(),
    )


_TABLES: dict[tuple, DesignTable] = {}

#: The boost's innovation statistics (module docstring), in s: the time constant of the innovation power's mean,
#: the rise and fall time constants of its learnt level (log domain), and how long the level is learnt before
#: the boost may fire
BOOST_FAST_TIME = 0.02
BOOST_LEVEL_RISE = 0.2
BOOST_LEVEL_FALL = 5.0
BOOST_LEARN_TIME = 2.0
#: the smallest innovation (m) that counts: below a tenth of a nanometre it is rounding, not measurement
BOOST_FLOOR = 1e-10
#: relative step of the internal model's omega that extends a running boost (the estimate has not settled)
BOOST_SETTLE = 1e-3


class DesignTable:
    """Observer designs on an omega grid, interpolated with a cubic (4-point Lagrange) rule in plain floats.

    The designs are smooth in omega, so the interpolation error is O(step^4): at 0.1 rad/s it is far below
    what the internal model needs (test_robust checks it against the exact design). Tables are built once
    per process for each (h, bandwidth, grid) and shared.
    """

    def __init__(self, h: float, bandwidth: float, low: float, high: float, step: float):
        self.low, self.step = float(low), float(step)
        count = max(4, int(math.ceil((high - low) / step)) + 1)
        self.high = self.low + (count - 1) * self.step
        rows = [exact_design(self.low + k * self.step, h, bandwidth) for k in range(count)]
        if any(r is None for r in rows):
            raise ValueError("observer design failed on the table's grid")
        self.rows = rows

    @classmethod
    def get(cls, h: float, bandwidth: float, low: float, high: float, step: float) -> DesignTable:
        key = (float(h), float(bandwidth), float(low), float(high), float(step))
        table = _TABLES.get(key)
        if table is None:
            table = _TABLES[key] = cls(*key)
        return table

    def design(self, omega: float) -> tuple[float, ...] | None:
        """The interpolated design at omega, or None outside [low + step, high - step]."""
        u = (omega - self.low) / self.step
        k = int(u) - 1  # the four points k .. k + 3 bracket omega in their middle interval
        if k < 0 or k + 3 >= len(self.rows):
            return None
        x = u - (k + 1)  # in [0, 1)
        c0 = -x * (x - 1.0) * (x - 2.0) / 6.0
        c1 = (x + 1.0) * (x - 1.0) * (x - 2.0) / 2.0
        c2 = -(x + 1.0) * x * (x - 2.0) / 2.0
        c3 = (x + 1.0) * x * (x - 1.0) / 6.0
        r0, r1, r2, r3 = self.rows[k], self.rows[k + 1], self.rows[k + 2], self.rows[k + 3]
        return tuple(c0 * a + c1 * b + c2 * c + c3 * d for a, b, c, d in zip(r0, r1, r2, r3, strict=True))


def extended_model(omega: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the extended state (x, v, c, p, q) with internal model at omega (rad/s); input a_known."""
    a = np.zeros((5, 5))
    a[0, 1] = 1.0
    a[1, 2] = 1.0
    a[1, 3] = 1.0
    a[3, 4] = 1.0
    a[4, 3] = -omega * omega
    b = np.zeros((5, 1))
    b[1, 0] = 1.0
    return a, b


class LumpedForceObserver:
    """The extended-state observer of one cart (module docstring).

    Parameters
    ----------
    mass:
        The model's mass of this cart (kg): scales the lumped acceleration to a force.
    sample_period:
        h (s).
    bandwidth:
        rad/s, the observer's (5-fold) error pole.
    omega:
        rad/s, initial internal-model frequency.
    """

    def __init__(
        self,
        mass: float,
        sample_period: float,
        bandwidth: float,
        omega: float,
        table=None,
        boost_bandwidth: float = 0.0,
        boost_table=None,
        boost_ratio: float = 10.0,
        boost_hold: float = 0.5,
    ):
        self.mass = float(mass)
        self.h = float(sample_period)
        self.bandwidth = float(bandwidth)
        self.table: DesignTable | None = table
        self.boost_bandwidth = float(boost_bandwidth)
        self.boost_table: DesignTable | None = boost_table
        self._boost_log_ratio = 2.0 * math.log(boost_ratio)  # on the squared innovation
        self._fast = 1.0 - math.exp(-self.h / BOOST_FAST_TIME)
        self._rise = 1.0 - math.exp(-self.h / BOOST_LEVEL_RISE)
        self._fall = 1.0 - math.exp(-self.h / BOOST_LEVEL_FALL)
        self._hold = max(1, int(round(boost_hold / self.h)))
        self.omega = 0.0
        self.xi = [0.0] * 5
        self._started = False
        self._resolution = math.inf
        self._held = 0  # samples the running boost has left (0: not boosted)
        self.boosts = 0  # times the boost fired
        self.boosted_samples = 0  # samples run with the boosted gain
        self.exact_designs = 0  # designs computed on the spot (omega outside the table)
        self.set_omega(omega)

    def set_omega(self, omega: float) -> None:
        """Re-design for the internal model at omega (rad/s); the estimate carries over (amplitude-preserving).

        From the precomputed table when omega lies in it (plain floats), else designed on the spot."""
        if not (math.isfinite(omega) and omega > 0.0) or omega == self.omega:
            return
        d = self.table.design(omega) if self.table is not None else None
        if d is None:
            d = exact_design(omega, self.h, self.bandwidth)
            self.exact_designs += 1
            if d is None:
                return  # keep the current design (never a NaN in the loop)
        if self.omega > 0.0:  # keep the harmonic's amplitude and phase: q scales with omega
            self.xi[4] *= omega / self.omega
        self.omega = float(omega)
        self._ad = (d[0:5], d[5:10], None, (0.0, 0.0, 0.0, d[10], d[11]), (0.0, 0.0, 0.0, d[12], d[13]))
        self._bd = d[14:19]
        self._g1 = d[19:24]
        self._l = d[24:29]
        self._l_boost = self._l
        if self.boost_bandwidth > 0.0:
            b = self.boost_table.design(omega) if self.boost_table is not None else None
            if b is None:
                b = exact_design(omega, self.h, self.boost_bandwidth)
                self.exact_designs += 1
            if b is not None:
                self._l_boost = b[24:29]

    @property
    def boosted(self) -> bool:
        """The boosted gain is running."""
        return self._held > 0

    def extend_boost(self) -> None:
        """Keep a running boost for another hold time (the internal model has not settled)."""
        if self.boosted:
            self._held = self._hold

    def reset(self) -> None:
        self.xi = [0.0] * 5
        self._started = False
        self._resolution = math.inf
        self._held = 0

    def update(self, x: float, a_prev: float, a_now: float) -> None:
        """One sample: the position x (m) measured now; the known acceleration (m/s^2) at the previous sample
        and now (linear in between)."""
        if not self._started:
            self.xi = [x, 0.0, 0.0, 0.0, 0.0]
            self._started = True
            self._e2 = self._floor2 = BOOST_FLOOR * BOOST_FLOOR
            self._level = math.log(self._e2)
            self._learning = int(round(BOOST_LEARN_TIME / self.h))
            self._x_last = x
            return
        xi = self.xi
        x0, x1, x2, x3, x4 = xi
        da = a_now - a_prev
        # rows of A_d: x and v couple to everything; c is constant; (p, q) rotate among themselves
        (a00, a01, a02, a03, a04), (a10, a11, a12, a13, a14), _, (_, _, _, a33, a34), (_, _, _, a43, a44) = self._ad
        bd, g1, gl = self._bd, self._g1, self._l
        p0 = a00 * x0 + a01 * x1 + a02 * x2 + a03 * x3 + a04 * x4 + bd[0] * a_prev + g1[0] * da
        p1 = a10 * x0 + a11 * x1 + a12 * x2 + a13 * x3 + a14 * x4 + bd[1] * a_prev + g1[1] * da
        p3 = a33 * x3 + a34 * x4
        p4 = a43 * x3 + a44 * x4
        e = x - p0
        if self.boost_bandwidth > 0.0 and math.isfinite(e):
            # the innovation power (a 20 ms mean) against its own level, learnt in the log domain: rising in 0.2 s,
            # falling in 5 s, so the level rides the top of the sensor's noise; far above it is a change the
            # internal model does not hold
            # the sensor's resolution, seen in its output: the smallest change between samples; an innovation within
            # it (q / sqrt(12) rms) is quantization, not a change (else, after x1 sat still inside one encoder
            # count for seconds, the first count it moved fired the boost: one count at 180 rad/s saturated u)
            step = abs(x - self._x_last)
            self._x_last = x
            if 0.0 < step < self._resolution:
                self._resolution = step
                self._floor2 = max(BOOST_FLOOR * BOOST_FLOOR, step * step / 12.0)
            e2 = self._e2 = self._e2 + self._fast * (max(e * e, self._floor2) - self._e2)
            log_e2 = math.log(e2)
            d = log_e2 - self._level
            self._level += (self._rise if d > 0.0 else self._fall) * d
            if self._learning > 0:  # no level learnt yet: nothing to stand above
                self._learning -= 1
            elif log_e2 - self._level > self._boost_log_ratio:
                self.boosts += not self._held
                self._held = self._hold
            elif self._held > 0:
                self._held -= 1
            if self._held:
                gl = self._l_boost
                self.boosted_samples += 1
        new = [p0 + gl[0] * e, p1 + gl[1] * e, x2 + gl[2] * e, p3 + gl[3] * e, p4 + gl[4] * e]
        if math.isfinite(new[0] + new[1] + new[2] + new[3] + new[4]):
            self.xi = new

    @property
    def resolution(self) -> float:
        """The sensor's resolution as seen in its output (m): the smallest nonzero step between samples so far
        (inf before one; tracked while the boost is on)."""
        return self._resolution

    @property
    def velocity(self) -> float:
        """Estimated velocity (m/s)."""
        return self.xi[1]

    def lumped_force(self) -> tuple[float, float, float]:
        """m d, m d', m d'' (N, N/s, N/s^2) of the lumped unknown acceleration d = c + p."""
        m, xi = self.mass, self.xi
        return m * (xi[2] + xi[3]), m * xi[4], -m * self.omega * self.omega * xi[3]

    def harmonic_force(self) -> tuple[float, float]:
        """(F_s, F_c) (N) with the harmonic part m p = F_s at this sample and m q / omega = F_c."""
        return self.mass * self.xi[3], self.mass * self.xi[4] / self.omega


def primary_known_acceleration(p: TwoDofParameters, x1: float, x2: float) -> float:
    """-phi(x1, x2) / m1 (m/s^2): what the model explains of the primary cart's acceleration (eq. 14)."""
    return -spring_force_phi(p, x1, x2) / p.m1


def absorber_known_acceleration(p: TwoDofParameters, x1: float, x2: float, u: float) -> float:
    """(u - k2 r - k2p r^3) / m2 with r = x2 - x1 (m/s^2): the absorber cart's modelled acceleration (eq. 8)."""
    r = x2 - x1
    return (u - p.k2 * r - p.k2p * r * r * r) / p.m2


class CartObservers:
    """The two observers together, fed in the order the controller sees its samples.

    ``update(x1, x2, applied)``: positions (m) measured now and the force (N) held on m2 since the last
    sample. The known accelerations are evaluated at the previous and at this sample's positions
    (first-order hold), with the held force.
    """

    def __init__(self, model: TwoDofParameters, sample_period: float, params: dict, absorber: bool = True):
        def get(key):
            return params.get(key, PARAMS[key].default)

        self.p = model
        w0 = get("observer_omega_initial")
        grid = (get("observer_table_min"), get("observer_table_max"), get("observer_table_step"))

        def make(mass, bandwidth, boost=0.0):
            table = DesignTable.get(sample_period, bandwidth, *grid)
            boost_table = DesignTable.get(sample_period, boost, *grid) if boost > 0.0 else None
            return LumpedForceObserver(
                mass,
                sample_period,
                bandwidth,
                w0,
                table,
                boost,
                boost_table,
                get("observer_boost_ratio"),
                get("observer_boost_hold"),
            )

        self.primary = make(model.m1, get("observer_bandwidth_primary"), get("observer_boost_bandwidth"))
        self.absorber = make(model.m2, get("observer_bandwidth_absorber")) if absorber else None
        self.refresh = int(get("observer_refresh_samples"))
        self.tolerance = get("observer_refresh_tolerance")
        self._count = 0
        self._prev: tuple[float, float] | None = None
        self.omega_model = w0
        self._boost_ref = w0  # the internal model's omega when the running boost was last extended

    def set_omega(self, omega: float | None) -> None:
        """Offer the current omega estimate (rad/s); the internal models follow it every ``refresh`` samples."""
        self._count += 1
        if omega is None or not (math.isfinite(omega) and omega > 0.0):
            return
        if self._count >= self.refresh:
            self._count = 0
            if abs(omega - self.omega_model) <= self.tolerance * self.omega_model:
                return
            ref = self._boost_ref
            if not self.primary.boosted:
                self._boost_ref = omega
            elif abs(omega - ref) > BOOST_SETTLE * ref:
                self.primary.extend_boost()  # the internal model is still moving: keep the observer fast
                self._boost_ref = omega
            self.omega_model = omega
            self.primary.set_omega(omega)
            if self.absorber is not None:
                self.absorber.set_omega(omega)

    def update(self, x1: float, x2: float, applied: float) -> None:
        prev = self._prev if self._prev is not None else (x1, x2)
        p = self.p
        self.primary.update(x1, primary_known_acceleration(p, prev[0], prev[1]), primary_known_acceleration(p, x1, x2))
        if self.absorber is not None:
            self.absorber.update(
                x2,
                absorber_known_acceleration(p, prev[0], prev[1], applied),
                absorber_known_acceleration(p, x1, x2, applied),
            )
        self._prev = (x1, x2)
