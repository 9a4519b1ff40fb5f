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

from .compiled import kernel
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
    "observer_resolution_reference": Param(
        3.4e-6,
        "m; with a quantized position sensor coarser than this (the smallest step between samples, learnt over "
        "the first 2 s), the primary observer's bandwidth is scaled by (reference / resolution)^0.4, which holds "
        "the lumped force's noise at that of this resolution (the ECP's 4.4 um count: 60 -> 54 rad/s); 0 = never",
        "nonnegative",
    ),
}

#: The exponent of the bandwidth's scaling with a quantized sensor's resolution (``observer_resolution_reference``):
#: for white measurement noise of std sigma the lumped force's error std is about sigma * bandwidth^2.5 (the
#: discrete Lyapunov equation of the error dynamics, 40-80 rad/s at omega 8-16 rad/s), so bandwidth ~
#: resolution^-0.4 keeps it constant.
RESOLUTION_EXPONENT = 0.4
#: The quantized bandwidth is rounded to this (rad/s), so that runs share design tables.
RESOLUTION_BANDWIDTH_STEP = 0.5


def quantized_bandwidth(bandwidth: float, resolution: float, reference: float) -> float:
    """The primary observer's bandwidth (rad/s) for a sensor of ``resolution`` (m): ``bandwidth`` scaled by
    (reference / resolution)^0.4 when the resolution is coarser than ``reference`` (m; 0 = never scaled),
    rounded to :data:`RESOLUTION_BANDWIDTH_STEP`."""
    if not (reference > 0.0 and math.isfinite(resolution) and resolution > reference):
        return bandwidth
    scaled = bandwidth * (reference / resolution) ** RESOLUTION_EXPONENT
    return max(RESOLUTION_BANDWIDTH_STEP, round(scaled / RESOLUTION_BANDWIDTH_STEP) * RESOLUTION_BANDWIDTH_STEP)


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
    what the internal model needs (test_robust checks it against the exact design). Tables are made once
    per process for each (h, bandwidth, grid) and shared; a grid point is designed the first time an omega
    near it asks (a run visits a few of the 361 points; designing them all took 0.37 s of every process's
    start).
    """

    def __init__(self, h: float, bandwidth: float, low: float, high: float, step: float):
        self.low, self.step = float(low), float(step)
        self.h, self.bandwidth = float(h), float(bandwidth)
        count = max(4, int(math.ceil((high - low) / step)) + 1)
        self.high = self.low + (count - 1) * self.step
        self.rows: list[tuple[float, ...] | None] = [None] * count

    def _row(self, k: int) -> tuple[float, ...]:
        row = self.rows[k]
        if row is None:
            row = exact_design(self.low + k * self.step, self.h, self.bandwidth)
            if row is None:
                raise ValueError(f"observer design failed at omega = {self.low + k * self.step} rad/s of the grid")
            self.rows[k] = row
        return row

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
        r0, r1, r2, r3 = self._row(k), self._row(k + 1), self._row(k + 2), self._row(k + 3)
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


#: Layout of an observer's arrays (:class:`LumpedForceObserver`; the kernel :func:`_observer_step` works on them).
#: The design (34 numbers): rows 0 and 1 of A_d, its (p, q) block, B_d, Gamma_1, L, then the boosted L.
D_AD0, D_AD1, D_PQ, D_BD, D_G1, D_L, D_LBOOST, D_SIZE = 0, 5, 10, 14, 19, 24, 29, 34
#: The boost's running state (floats; the counts are whole numbers): started, the innovation power, its floor,
#: the learnt level (log), the samples left to learn, the last position, the resolution seen, the boosted samples
#: left, the boosts fired, the samples run boosted.
S_STARTED, S_E2, S_FLOOR2, S_LEVEL, S_LEARNING, S_X_LAST, S_RESOLUTION, S_HELD, S_BOOSTS, S_BOOSTED, S_SIZE = range(11)
#: Constants: boost on (1 / 0), the log of the squared ratio, the mean's, rise's and fall's gains, the hold (samples),
#: the squared floor, the learning samples.
C_BOOST, C_LOG_RATIO, C_FAST, C_RISE, C_FALL, C_HOLD, C_FLOOR2, C_LEARN, C_SIZE = range(9)


@kernel
def _observer_step(xi, d, s, c, x, a_prev, a_now):
    """One sample of :meth:`LumpedForceObserver.update` in place on its arrays ``xi`` (5), ``d`` (the design), ``s``
    (the boost's state) and ``c`` (its constants): the predictor-corrector of the module docstring and the boost."""
    if s[S_STARTED] == 0.0:
        xi[0], xi[1], xi[2], xi[3], xi[4] = x, 0.0, 0.0, 0.0, 0.0
        s[S_STARTED] = 1.0
        s[S_E2] = s[S_FLOOR2] = c[C_FLOOR2]
        s[S_LEVEL] = math.log(s[S_E2])
        s[S_LEARNING] = c[C_LEARN]
        s[S_X_LAST] = x
        return
    x0, x1, x2, x3, x4 = xi[0], xi[1], xi[2], xi[3], xi[4]
    da = a_now - a_prev
    # rows of A_d: x and v couple to everything; c is constant; (p, q) rotate among themselves
    r0, r1, bd, g1 = D_AD0, D_AD1, D_BD, D_G1
    p0 = d[r0] * x0 + d[r0 + 1] * x1 + d[r0 + 2] * x2 + d[r0 + 3] * x3 + d[r0 + 4] * x4 + d[bd] * a_prev + d[g1] * da
    p1 = (
        d[r1] * x0 + d[r1 + 1] * x1 + d[r1 + 2] * x2 + d[r1 + 3] * x3 + d[r1 + 4] * x4
        + d[bd + 1] * a_prev + d[g1 + 1] * da
    )  # fmt: skip
    p3 = d[D_PQ] * x3 + d[D_PQ + 1] * x4
    p4 = d[D_PQ + 2] * x3 + d[D_PQ + 3] * x4
    e = x - p0
    gl = D_L
    # the sensor's resolution, seen in its output: the smallest change between samples; an innovation within it
    # (q / sqrt(12) rms) is quantization, not a change (else, after x1 sat still inside one encoder count for
    # seconds, the first count it moved fired the boost: one count at 180 rad/s saturated u)
    step = abs(x - s[S_X_LAST])
    s[S_X_LAST] = x
    if 0.0 < step < s[S_RESOLUTION]:
        s[S_RESOLUTION] = step
        s[S_FLOOR2] = max(c[C_FLOOR2], step * step / 12.0)
    if c[C_BOOST] != 0.0 and math.isfinite(e):
        # the innovation power (a 20 ms mean) against its own level, learnt in the log domain: rising in 0.2 s,
        # falling in 5 s, so the level rides the top of the sensor's noise; far above it is a change the
        # internal model does not hold.
        e2 = s[S_E2] = s[S_E2] + c[C_FAST] * (max(e * e, s[S_FLOOR2]) - s[S_E2])
        log_e2 = math.log(e2)
        dl = log_e2 - s[S_LEVEL]
        s[S_LEVEL] += (c[C_RISE] if dl > 0.0 else c[C_FALL]) * dl
        if s[S_LEARNING] > 0.0:  # no level learnt yet: nothing to stand above
            s[S_LEARNING] -= 1.0
        elif log_e2 - s[S_LEVEL] > c[C_LOG_RATIO]:
            if s[S_HELD] == 0.0:
                s[S_BOOSTS] += 1.0
            s[S_HELD] = c[C_HOLD]
        elif s[S_HELD] > 0.0:
            s[S_HELD] -= 1.0
        if s[S_HELD] != 0.0:
            gl = D_LBOOST
            s[S_BOOSTED] += 1.0
    n0, n1, n2 = p0 + d[gl] * e, p1 + d[gl + 1] * e, x2 + d[gl + 2] * e
    n3, n4 = p3 + d[gl + 3] * e, p4 + d[gl + 4] * e
    if math.isfinite(n0 + n1 + n2 + n3 + n4):
        xi[0], xi[1], xi[2], xi[3], xi[4] = n0, n1, n2, n3, n4


@kernel
def _carts_step(xi, d, s, c, x1, x2, a1_prev, a1_now, a2_prev, a2_now, absorber):
    """:meth:`CartObservers.update`'s two observers in one call: row 0 of each array the primary, row 1 the absorber
    (only with ``absorber``)."""
    _observer_step(xi[0], d[0], s[0], c[0], x1, a1_prev, a1_now)
    if absorber:
        _observer_step(xi[1], d[1], s[1], c[1], x2, a2_prev, a2_now)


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
    storage:
        Optional ``(xi, design, state, constants)`` arrays of sizes (5, ``D_SIZE``, ``S_SIZE``, ``C_SIZE``) to keep
        the observer in (:class:`CartObservers` stacks its two observers' so one kernel call updates both).

    ``xi`` (numpy, 5) is the state (x, v, c, p, q) in m, m/s, m/s^2, m/s^2, m/s^3; the per-sample update is the
    compiled kernel :func:`_observer_step`.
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
        storage=None,
    ):
        self.mass = float(mass)
        self.h = float(sample_period)
        self.bandwidth = float(bandwidth)
        self.table: DesignTable | None = table
        self.boost_bandwidth = float(boost_bandwidth)
        self.boost_table: DesignTable | None = boost_table
        if storage is None:
            storage = (np.zeros(5), np.zeros(D_SIZE), np.zeros(S_SIZE), np.zeros(C_SIZE))
        self.xi, self._d, self._s, self._c = storage
        c = self._c
        c[C_BOOST] = 1.0 if self.boost_bandwidth > 0.0 else 0.0
        c[C_LOG_RATIO] = 2.0 * math.log(boost_ratio)  # on the squared innovation
        c[C_FAST] = 1.0 - math.exp(-self.h / BOOST_FAST_TIME)
        c[C_RISE] = 1.0 - math.exp(-self.h / BOOST_LEVEL_RISE)
        c[C_FALL] = 1.0 - math.exp(-self.h / BOOST_LEVEL_FALL)
        c[C_HOLD] = max(1, int(round(boost_hold / self.h)))
        c[C_FLOOR2] = BOOST_FLOOR * BOOST_FLOOR
        c[C_LEARN] = int(round(BOOST_LEARN_TIME / self.h))
        self.omega = 0.0
        self.exact_designs = 0  # designs computed on the spot (omega outside the table)
        self.reset()
        self.set_omega(omega)

    def _design(self, table, omega: float, bandwidth: float) -> tuple[float, ...] | None:
        """The design at omega for ``bandwidth``: from ``table`` where it holds omega, else designed on the spot
        (counted in ``exact_designs``); None if that fails."""
        d = table.design(omega) if table is not None else None
        if d is None:
            d = exact_design(omega, self.h, bandwidth)
            self.exact_designs += 1
        return d

    def set_bandwidth(self, bandwidth: float, table=None) -> None:
        """Re-design the (unboosted) gain for ``bandwidth`` (rad/s) at the current omega, from ``table`` (a
        :class:`DesignTable` of that bandwidth) where it holds omega; the state and the boosted gain carry over."""
        if bandwidth == self.bandwidth:
            return
        d = self._design(table, self.omega, bandwidth)
        if d is None:
            return  # keep the current design (never a NaN in the loop)
        self.bandwidth, self.table = float(bandwidth), table
        self._d[D_L:D_LBOOST] = d[D_L:D_LBOOST]

    def set_omega(self, omega: float) -> None:
        """Re-design for the internal model at omega (rad/s); the estimate carries over (amplitude-preserving).

        From the precomputed table when omega lies in it (plain floats), else designed on the spot."""
        if not (math.isfinite(omega) and omega > 0.0) or omega == self.omega:
            return
        d = self._design(self.table, omega, self.bandwidth)
        if d is None:
            return  # keep the current design (never a NaN in the loop)
        if self.omega > 0.0:  # keep the harmonic's amplitude and phase: q scales with omega
            self.xi[4] *= omega / self.omega
        self.omega = float(omega)
        self._d[:D_LBOOST] = d
        self._d[D_LBOOST:] = d[D_L:D_LBOOST]
        if self.boost_bandwidth > 0.0:
            b = self._design(self.boost_table, omega, self.boost_bandwidth)
            if b is not None:
                self._d[D_LBOOST:] = b[D_L:D_LBOOST]

    @property
    def boosted(self) -> bool:
        """The boosted gain is running."""
        return self._s[S_HELD] > 0.0

    @property
    def boosts(self) -> int:
        """Times the boost fired."""
        return int(self._s[S_BOOSTS])

    @property
    def boosted_samples(self) -> int:
        """Samples run with the boosted gain."""
        return int(self._s[S_BOOSTED])

    def extend_boost(self) -> None:
        """Keep a running boost for another hold time (the internal model has not settled)."""
        if self.boosted:
            self._s[S_HELD] = self._c[C_HOLD]

    def reset(self) -> None:
        """Start afresh at the next sample (the counts of boosts stay)."""
        self.xi[:] = 0.0
        s = self._s
        s[S_STARTED] = 0.0
        s[S_RESOLUTION] = math.inf
        s[S_HELD] = 0.0

    def update(self, x: float, a_prev: float, a_now: float) -> None:
        """One sample: the position x (m) measured now; the known acceleration (m/s^2) at the previous sample
        and now (linear in between)."""
        _observer_step(self.xi, self._d, self._s, self._c, float(x), float(a_prev), float(a_now))

    @property
    def resolution(self) -> float:
        """The sensor's resolution as seen in its output (m): the smallest nonzero step between samples so far
        (inf before one)."""
        return float(self._s[S_RESOLUTION])

    @property
    def velocity(self) -> float:
        """Estimated velocity (m/s)."""
        return float(self.xi[1])

    def lumped_force(self) -> tuple[float, float, float]:
        """m d, m d', m d'' (N, N/s, N/s^2) of the lumped unknown acceleration d = c + p."""
        m = self.mass
        _, _, c, p, q = self.xi.tolist()
        return m * (c + p), m * q, -m * self.omega * self.omega * p

    def harmonic_force(self) -> tuple[float, float]:
        """(F_s, F_c) (N) with the harmonic part m p = F_s at this sample and m q / omega = F_c."""
        return self.mass * float(self.xi[3]), self.mass * float(self.xi[4]) / self.omega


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
    (first-order hold), with the held force; the primary's at the previous positions is the one evaluated there a
    sample ago. Both observers live in stacked arrays (row 0 the primary, row 1 the absorber), updated by one call
    of the compiled kernel :func:`_carts_step`.
    """

    def __init__(self, model: TwoDofParameters, sample_period: float, params: dict, absorber: bool = True):
        def get(key):
            return params.get(key, PARAMS[key].default)

        self.p = model
        w0 = get("observer_omega_initial")
        grid = (get("observer_table_min"), get("observer_table_max"), get("observer_table_step"))

        self._xi, self._d = np.zeros((2, 5)), np.zeros((2, D_SIZE))
        self._s, self._c = np.zeros((2, S_SIZE)), np.zeros((2, C_SIZE))

        def make(row, mass, bandwidth, boost=0.0):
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
                (self._xi[row], self._d[row], self._s[row], self._c[row]),
            )

        self.primary = make(0, model.m1, get("observer_bandwidth_primary"), get("observer_boost_bandwidth"))
        # the primary's bandwidth with a quantized sensor (observer_resolution_reference): decided from the
        # resolution seen once it has been learnt, then again whenever a finer step shows
        self._bandwidth_primary = get("observer_bandwidth_primary")
        self._resolution_reference = get("observer_resolution_reference")
        self._grid = grid
        self._learn = int(round(BOOST_LEARN_TIME / sample_period))
        self._samples = 0
        self._resolution = math.inf
        self.absorber = make(1, model.m2, get("observer_bandwidth_absorber")) if absorber else None
        self.refresh = int(get("observer_refresh_samples"))
        self.tolerance = get("observer_refresh_tolerance")
        self._count = 0
        self._prev: tuple[float, float] | None = None
        self._a1_prev = 0.0  # the primary's known acceleration at the previous sample
        # compile (or load) the kernel now, on copies, not at the first sample
        _carts_step(self._xi.copy(), self._d.copy(), self._s.copy(), self._c.copy(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True)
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

    def update(self, x1: float, x2: float, applied: float, known2: float = 0.0) -> None:
        """One sample: the positions x1, x2 (m) measured now, the force ``applied`` (N) held on m2 since the last
        sample, and ``known2`` (N): a further force on m2 over that sample that the model knows (the robust law's
        model of the absorber's friction), so that it stays out of the absorber's lumped force."""
        p = self.p
        x1, x2, applied = float(x1), float(x2), float(applied)
        a1_now = primary_known_acceleration(p, x1, x2)
        if self._prev is None:
            prev, a1_prev = (x1, x2), a1_now
        else:
            prev, a1_prev = self._prev, self._a1_prev
        absorber = self.absorber is not None
        on_m2 = applied + known2
        a2_prev = absorber_known_acceleration(p, prev[0], prev[1], on_m2) if absorber else 0.0
        a2_now = absorber_known_acceleration(p, x1, x2, on_m2) if absorber else 0.0
        _carts_step(self._xi, self._d, self._s, self._c, x1, x2, a1_prev, a1_now, a2_prev, a2_now, absorber)
        self._a1_prev = a1_now
        self._prev = (x1, x2)
        self._samples += 1
        if self._resolution_reference > 0.0 and self._samples >= self._learn and self._samples % self.refresh == 0:
            self._follow_resolution()

    def _follow_resolution(self) -> None:
        """Scale the primary's bandwidth to the resolution seen (:func:`quantized_bandwidth`)."""
        resolution = self.primary.resolution
        if resolution == self._resolution:
            return
        self._resolution = resolution
        bandwidth = quantized_bandwidth(self._bandwidth_primary, resolution, self._resolution_reference)
        if bandwidth != self.primary.bandwidth:
            table = DesignTable.get(self.primary.h, bandwidth, *self._grid)
            self.primary.set_bandwidth(bandwidth, table)
