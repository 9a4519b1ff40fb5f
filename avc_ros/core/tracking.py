"""A continuously refining, change-following harmonic estimator (method ``algebraic_tracking``).

Stages:

1. **Acquisition** (``frequency``, ``amplitude``): the chapter's algebraic identifier of section 4
   (:class:`~avc_ros.core.harmonic.HarmonicIdentifier`, position form, its own parameters) gives the
   first omega, F0 and phase ``frequency_window + amplitude_window`` (0.3 s) after the start. An
   estimate whose F0 is below ``min_amplitude`` is not latched (no disturbance: nothing spurious is fed
   forward, ``valid`` stays false); the identifier starts afresh instead.
2. **Tracking** (``tracking``): on receding windows of length T the annihilator s (s^2 + omega^2) of
   "constant + harmonic" is applied to the lumped primary force y = m1 x1'' + phi(x1, x2) of the model
   (eq. 14): the disturbance plus every model error, all at the disturbance's frequency once the loop is
   periodic, so omega is unbiased with a wrong model. In the chapter's position form the derivatives
   are moved onto the weight w(s) = s^n (1 - s)^n, s = (tau - t + T) / T, n = ``tracker_weight_power``
   (w and its first n - 1 derivatives vanish at both ends: no boundary terms, and the plain sample sum
   is an accurate quadrature), so only measured positions enter; one linear equation per window

       omega^2 P + Q = 0,   P = [m1 / T^2 int w(3) x1 ds + int w(1) phi ds] / T,
                            Q = [m1 / T^2 int w(5) x1 ds + int w(3) phi ds] / T^3

   (w(k) the k-th derivative), solved in the least-squares sense over successive windows with
   exponential forgetting (``tracker_forgetting``). The x1'' term amplifies encoder quantization steeply
   as T shrinks (about T^-8), hence two lengths: ``tracker_short_window`` (0.5 s) until a
   ``tracker_window`` (1 s) holds only samples of the current disturbance, then the long one; after a
   detected change a third, ``tracker_change_window`` (0.3 s), refines (and gives the residual below its
   frequency) until the short one holds only new samples, following the transient freely. The first refined
   value may step by at most ``first_jump_limit`` from the latch (after a change: freely); afterwards omega
   moves at most ``omega_rate_limit`` rad/s per s, and the published omega is extrapolated over the
   windows' delay at its filtered rate of change (``omega_prediction``: chirps). Amplitude and phase come
   from the weighted least-squares fit y ~ c + a sin(omega (tau - t_s)) + b cos(omega (tau - t_s)) on the
   current window (t_s its start; the test functions' second derivatives carry m1 x1'' onto x1).
   ``latched`` is the newest fit, ``valid`` the quality flag.
3. **Periodic or not**: a transient of the loop under model error (the feed-forward starting, the
   set-point moving) makes y aperiodic and biases every window. The rms of phi beyond a constant, a
   ramp and the harmonic at the short window's own frequency, on ``quiet_window`` (uniform weights),
   relative to F0, tells: omega is refined only while it is below ``quiet_residual`` (or from every
   window once it has been above for ``quiet_timeout``, so that a wrong latch cannot freeze omega). The
   residual's own floor is measured too (``noise_floor``, N: its lower envelope, falling at once and rising
   with ``noise_rise_time``): with encoders the loop's noise in phi is absolute (2-20 mN, larger once x1 is
   held still), so the loop also counts as periodic below ``noise_quiet_factor`` times the floor, and a
   change needs the residual above ``noise_change_factor`` times it as well as above ``change_residual`` F0.
   That residual misses much of a frequency step: the absorber, still cancelling the old harmonic, keeps
   the new one out of phi (it shows in x1), and on a 0.3 s window at 7-18 rad/s a sinusoid of the new
   frequency is largely absorbed by the fit at the old one. The short window's own frequency follows a step
   within about 0.4 s, so a second test (``offset_change``): that frequency more than ``offset_change`` off
   the published omega for ``offset_change_time`` is a change too (counted in ``offset_changes``).
4. **Re-acquisition** after a change: once the loop has been periodic for ``arm_time``, a residual
   above ``change_residual`` for ``change_samples`` evaluations (a new frequency or amplitude), or the offset
   test, withdraws
   the estimate (``latched`` = None: a controller feeds nothing forward rather than a harmonic at the
   old frequency), counts a restart and lets a second instance of the chapter's identifier, with the
   short windows ``reacquire_frequency_window`` + ``reacquire_amplitude_window``, identify afresh from
   that sample; only samples from then on enter the windows. A re-acquired omega must earn its place
   (``reacquire_gate``): phi's residual beyond a harmonic at it, on the samples since the detection, must
   be at most ``reacquire_gate_ratio`` of that at the withdrawn omega. Otherwise there was no change after
   all: the withdrawn estimate is published again and the windows keep their samples (on quantized data a
   0.15 s re-acquisition at F0 = 0.5 N latched 231 rad/s where the truth was 12). Eq. (16)
   annihilates the harmonic only, and
   once the set-point has moved, a static model error is a constant in y (a stiffness error of 10 % at
   10 mm: 1 N, against F0 = 2 N; a re-acquired omega was 2.1 times the new frequency). The constant does not
   change with the disturbance, so the re-acquirer takes the one of the last fit before the change (c
   above; the filter's d1 with ``algebraic_ekf``) off phi (``reacquire_offset``). Annihilating it instead
   (``annihilate_constant``: s (s^2 + omega^2), one more derivative on the positions) is exact on clean
   positions but too noisy with encoders on these short windows.

The windows assume one sample per h: a gap of at most ``gap_fill`` lost samples is filled by linear
interpolation of x1 and phi, and a longer one starts the windows afresh after it (counted as ``window_gaps``).
No value is ever NaN or inf: invalid evaluations hold the previous values. Per sample: a ring-buffer
write (and the identifier while it acquires); every ``tracker_stride`` samples a dozen dot products over
the windows, and a new fit or residual basis only when omega moved by more than ``fit_tolerance``.
This runs in the identifier node, off the controller's critical path.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import kernel
from .estimator import AMPLITUDE, FREQUENCY, TRACKING, WAITING, Estimator, EstimatorStatus, HarmonicEstimate
from .harmonic import PARAMS as ALGEBRAIC_PARAMS
from .harmonic import HarmonicIdentifier
from .params import Param
from .plant import TwoDofParameters, spring_force_phi
from .state import CartState

TRACKER_PARAMS: dict[str, Param] = {
    "tracker_window": Param(1.0, "s, long receding window: omega refinement and the amplitude/phase fit", "positive"),
    "tracker_short_window": Param(
        0.5, "s, short receding window: change detection, and refinement until a long window is clean", "positive"
    ),
    "tracker_change_window": Param(
        0.3,
        "s, receding window after a detected change, until a short window holds only samples of the new "
        "disturbance (0, or not shorter than tracker_short_window: none)",
        "nonnegative",
    ),
    "tracker_weight_power": Param(
        7, "n of the window weight s^n (1 - s)^n (>= 6, so that w^(5) vanishes at the ends)", "positive", low=6
    ),
    "tracker_forgetting": Param(0.5, "s, time constant of the least-squares forgetting over windows", "positive"),
    "tracker_stride": Param(4, "samples between tracker evaluations", "positive"),
    "omega_rate_limit": Param(
        0.5, "rad/s per s, fastest the refined omega moves (the first window after an acquisition may jump)", "positive"
    ),
    "first_jump_limit": Param(
        0.03,
        "relative step the first refined omega may take from the acquisition's latch (after a change: no limit)",
        "positive",
    ),
    "omega_prediction": Param(
        True, "publish omega extrapolated over the windows' delay at its filtered rate of change (chirps)"
    ),
    "omega_rate_filter": Param(1.0, "s, time constant of the filter on omega's rate of change", "positive"),
    "fit_tolerance": Param(
        1e-4, "relative omega change before the amplitude/phase fit matrix is recomputed", "nonnegative"
    ),
    "quiet_window": Param(0.3, "s, window of the phi residual that tells a periodic loop from a transient", "positive"),
    "quiet_residual": Param(
        0.012,
        "rms of phi(x1, x2) beyond a constant, a ramp and the harmonic at omega, relative to F0, below which the "
        "loop is periodic (omega is refined only then)",
        "positive",
    ),
    "change_residual": Param(
        0.015,
        "the same phi residual (relative to F0) above which, once the loop was periodic, the disturbance has changed",
        "positive",
    ),
    "change_samples": Param(6, "consecutive evaluations beyond change_residual that confirm a change", "positive"),
    "noise_quiet_factor": Param(
        2.0,
        "the loop is also periodic while the phi residual (N) is below this many times its measured floor (the "
        "residual's lower envelope: the loop's own noise, as the encoder's quantization drives it)",
        "positive",
    ),
    "noise_change_factor": Param(
        4.0,
        "a change needs the phi residual (N) above this many times its measured floor too, not only above "
        "change_residual F0",
        "positive",
    ),
    "offset_change": Param(
        0.04,
        "relative distance of the short window's own frequency from the published omega that, held for "
        "offset_change_time, is a change too (0 = off): a frequency step that the absorber, still cancelling the "
        "old harmonic, keeps out of the phi residual (with encoders the residual's noise floor hides it, and the "
        "rate-limited refinement then took 2-6 s to follow a 10-25 % step)",
        "nonnegative",
    ),
    "offset_change_time": Param(0.3, "s the offset_change must hold", "positive"),
    "noise_rise_time": Param(
        2.0,
        "s, time constant with which the residual's floor rises (it falls with the residual at once: a lower "
        "envelope); a change raises the residual far faster",
        "positive",
    ),
    "quiet_timeout": Param(
        1.5, "s after which omega is refined from every clean window even if the loop never became periodic", "positive"
    ),
    "arm_time": Param(0.2, "s the loop must stay periodic after a latch before a change can be detected", "positive"),
    "reacquire_frequency_window": Param(
        0.1, "s, the re-acquiring identifier latches omega this long after a detected change", "positive"
    ),
    "reacquire_amplitude_window": Param(0.05, "s, and F0 and phase this long after that", "positive"),
    "reacquire_gate": Param(
        True,
        "a re-acquired omega stands only if a harmonic at it explains phi on the samples since the change clearly "
        "better than one at the withdrawn estimate's omega (reacquire_gate_ratio); otherwise the withdrawn estimate "
        "is kept",
    ),
    "reacquire_gate_ratio": Param(
        0.8,
        "the gate's largest ratio of phi's rms beyond a harmonic at the re-acquired omega to that at the withdrawn "
        "one (measured: 0.05-0.46 after real steps of 8-25 %, 0.97-1.06 after false detections with encoders)",
        "positive",
    ),
    "reacquire_gate_tolerance": Param(
        0.02,
        "relative distance from the withdrawn omega within which a re-acquired omega stands without the gate (an "
        "amplitude step re-latches there; refused, the 2 -> 3 N step of the benchmark took 1.36 s instead of 0.54 s)",
        "nonnegative",
    ),
    "reacquire_offset": Param(
        True,
        "the re-acquiring identifier takes the lumped force's constant of the last fit before the change (a "
        "static model error at the set-point) off phi",
    ),
}

#: Parameters of ``algebraic_tracking`` (identifier_node section): the chapter identifier's (``min_amplitude``
#: among them: the smallest F0, N, it latches and reports valid) plus the tracker's.
PARAMS: dict[str, Param] = {**ALGEBRAIC_PARAMS, **TRACKER_PARAMS}


def _weight(power: int):
    return np.polynomial.Polynomial([0.0, 1.0]) ** power * np.polynomial.Polynomial([1.0, -1.0]) ** power


def position_window_weights(n: int, power: int, window: float, m1: float):
    """FIR rows (each on n samples, oldest first) of P and Q of the position form (module docstring).

    Returns (px, pp, qx, qp) with P = px . x1 + pp . phi and Q = qx . x1 + qp . phi.
    """
    if power < 6:
        raise ValueError(f"tracker_weight_power {power} is below the position form's minimum of 6")
    s = np.linspace(0.0, 1.0, n)
    poly = _weight(power)
    ds = 1.0 / (n - 1)
    t = float(window)
    d1, d3, d5 = (poly.deriv(k)(s) * ds for k in (1, 3, 5))
    return (m1 / t**2 * d3 / t, d1 / t, m1 / t**2 * d5 / t**3, d3 / t**3)


def position_fit_matrices(n: int, power: int, window: float, h: float, m1: float, omega: float):
    """(Mx, Mp), each 3 x n: (c, a, b) = Mx . x1 + Mp . phi, the weighted fit of y = m1 x1'' + phi on
    (1, sin(omega tau), cos(omega tau)), tau = 0 .. window, with the test functions w(s) (1, sin, cos) whose
    second derivatives carry m1 x1'' onto the positions (w and w' vanish at the window ends)."""
    tau = np.arange(n) * h
    s = tau / window
    poly = _weight(power)
    w0, w1, w2 = poly(s), poly.deriv(1)(s) / window, poly.deriv(2)(s) / window**2
    sn, cs = np.sin(omega * tau), np.cos(omega * tau)
    basis = np.vstack((np.ones(n), sn, cs))
    g = basis * w0
    g2 = np.vstack(
        (
            w2,
            w2 * sn + 2.0 * omega * w1 * cs - omega * omega * w0 * sn,  # (w sin)'' in tau
            w2 * cs - 2.0 * omega * w1 * sn - omega * omega * w0 * cs,
        )
    )
    inv = np.linalg.inv(g @ basis.T)
    return inv @ (m1 * g2), inv @ g


class _Window:
    """The frequency equation and the fit of one receding window length (n samples, oldest first)."""

    def __init__(self, n: int, power: int, h: float, m1: float):
        self.n = n
        self.length = (n - 1) * h
        self.px, self.pp, self.qx, self.qp = position_window_weights(n, power, self.length, m1)
        self.power, self.h, self.m1 = power, h, m1
        self.fit_omega = 0.0

    def equation(self, x: np.ndarray, phi: np.ndarray) -> tuple[float, float]:
        """(P, Q) of the frequency equation on the window's x1 and phi (oldest first)."""
        return _window_equation(self.px, self.pp, self.qx, self.qp, x, phi)

    def fit(self, x: np.ndarray, phi: np.ndarray, omega: float, tolerance: float):
        """(c, a, b) in N of the weighted fit at omega (see :func:`position_fit_matrices`), or None."""
        if abs(omega - self.fit_omega) > tolerance * omega:
            try:
                mx, mp = position_fit_matrices(self.n, self.power, self.length, self.h, self.m1, omega)
            except np.linalg.LinAlgError:
                return None
            if not (np.all(np.isfinite(mx)) and np.all(np.isfinite(mp))):
                return None
            self.mx, self.mp = mx, mp
            self.fit_omega = omega
        c, a, b = (self.mx @ x + self.mp @ phi).tolist()
        return (c, a, b) if math.isfinite(c) and math.isfinite(a) and math.isfinite(b) else None


def harmonic_residual(y: np.ndarray, h: float, omega: float) -> float:
    """rms of ``y`` (samples h s apart) beyond its least-squares projection on (1, tau, sin(omega tau),
    cos(omega tau)), in y's unit."""
    tau = np.arange(len(y)) * h
    basis = np.column_stack((np.ones(len(y)), tau - tau[-1] / 2, np.sin(omega * tau), np.cos(omega * tau)))
    coef, *_ = np.linalg.lstsq(basis, y - y[-1], rcond=None)
    r = y - y[-1] - basis @ coef
    return float(np.sqrt(np.mean(r * r)))


class _Residual:
    """rms (m) of x1 on a uniformly weighted window beyond its projection on (1, r, sin(omega tau), cos(omega tau))."""

    def __init__(self, n: int, h: float):
        self.n, self.h = n, h
        self.omega = 0.0

    def rms(self, x: np.ndarray, omega: float) -> float:
        if abs(omega - self.omega) > 3e-4 * omega:
            tau = np.arange(self.n) * self.h
            b = np.vstack((np.ones(self.n), tau - tau[-1] / 2, np.sin(omega * tau), np.cos(omega * tau)))
            self.b, self.ginv, self.omega = b, np.linalg.inv(b @ b.T), omega
        r2 = _residual_power(self.b, self.ginv, x)
        return math.sqrt(r2) if r2 > 0.0 else 0.0


@kernel
def _window_equation(px, pp, qx, qp, x, phi):
    """(px . x + pp . phi, qx . x + qp . phi): P and Q of :class:`_Window`, in one pass over the window."""
    a = b = c = d = 0.0
    for i in range(x.shape[0]):
        xi, fi = x[i], phi[i]
        a += px[i] * xi
        b += pp[i] * fi
        c += qx[i] * xi
        d += qp[i] * fi
    return a + b, c + d


@kernel
def _residual_power(basis, ginv, x):
    """Mean square of d = x - x[-1] beyond its least-squares projection on the rows of ``basis`` (k x n, Gram
    inverse ``ginv``): (d . d - p^T ginv p) / n with p = basis d, in one pass over the window."""
    n, k = x.shape[0], basis.shape[0]
    last = x[n - 1]
    p = np.zeros(k)
    dd = 0.0
    for i in range(n):
        di = x[i] - last
        dd += di * di
        for j in range(k):
            p[j] += basis[j, i] * di
    q = 0.0
    for j in range(k):
        s = 0.0
        for m in range(k):
            s += p[m] * ginv[m, j]
        q += s * p[j]
    return (dd - q) / n


class AlgebraicTrackingEstimator(Estimator):
    """Acquisition by the chapter's identifier, then receding-window algebraic tracking (module docstring)."""

    name = "algebraic_tracking"
    PARAMS = PARAMS

    def __init__(self, model: TwoDofParameters, sample_period: float, params: dict):
        super().__init__(model, sample_period, params)

        def get(key):
            return params.get(key, PARAMS[key].default)

        def identifier(frequency_window, amplitude_window, start_time, constant):
            return HarmonicIdentifier(
                model,
                sample_period,
                form=get("form"),
                weight_power=get("weight_power"),
                rule=get("quadrature"),
                degree=get("interpolation_degree"),
                frequency_window=frequency_window,
                amplitude_window=amplitude_window,
                validity_threshold=get("validity_threshold"),
                restart_period=0.0,
                start_time=start_time,
                omega_min=get("omega_min"),
                omega_max=get("omega_max"),
                estimator=get("estimator"),
                gap_fill=get("gap_fill"),
                min_amplitude=get("min_amplitude"),
                annihilate_constant=constant,
            )

        self._acquirer = identifier(
            get("frequency_window"), get("amplitude_window"), get("start_time"), get("annihilate_constant")
        )
        self._reacquirer = identifier(
            get("reacquire_frequency_window"), get("reacquire_amplitude_window"), 0.0, get("annihilate_constant")
        )
        self.identifier = self._acquirer
        self.omega_min, self.omega_max = get("omega_min"), get("omega_max")
        self.power = int(get("tracker_weight_power"))
        n_long = max(16, int(round(get("tracker_window") / self.h)) + 1)
        n_short = min(n_long, max(16, int(round(get("tracker_short_window") / self.h)) + 1))
        self.long = _Window(n_long, self.power, self.h, model.m1)
        self.short = _Window(n_short, self.power, self.h, model.m1)
        n_change = max(16, int(round(get("tracker_change_window") / self.h)) + 1)
        self.after_change = (
            _Window(n_change, self.power, self.h, model.m1)
            if get("tracker_change_window") > 0.0 and n_change < n_short
            else None
        )
        # refinement windows, longest first (after_change only after a detected change)
        self._ladder = tuple(w for w in (self.long, self.short, self.after_change) if w is not None)
        self.n = n_long
        self.stride = int(get("tracker_stride"))
        self.forget = math.exp(-self.stride * self.h / get("tracker_forgetting"))
        self.forget_time = get("tracker_forgetting")
        self.predict = bool(get("omega_prediction"))
        self.first_jump = get("first_jump_limit")
        self._rho_gain = 1.0 - math.exp(-self.stride * self.h / get("omega_rate_filter"))
        self.rate = get("omega_rate_limit") * self.stride * self.h  # rad/s per evaluation
        self.fit_tolerance = get("fit_tolerance")
        n_quiet = min(n_long, max(16, int(round(get("quiet_window") / self.h)) + 1))
        self.residual = _Residual(n_quiet, self.h)
        self.change_test = _Residual(n_quiet, self.h)  # the same residual at the published omega
        self.quiet_residual = get("quiet_residual")
        self.change_residual = get("change_residual")
        self.change_samples = int(get("change_samples"))
        self.noise_quiet_factor = get("noise_quiet_factor")
        self.noise_change_factor = get("noise_change_factor")
        self._floor_rise = 1.0 - math.exp(-self.stride * self.h / get("noise_rise_time"))
        self.arm_time = get("arm_time")
        self.offset_change = get("offset_change")
        self.offset_change_time = get("offset_change_time")
        self.quiet_timeout = get("quiet_timeout")
        self.min_amplitude = get("min_amplitude")
        self.gap_fill = int(get("gap_fill"))
        self.reacquire_offset = bool(get("reacquire_offset"))
        self.reacquire_gate = bool(get("reacquire_gate"))
        self.gate_ratio = get("reacquire_gate_ratio")
        self.gate_tolerance = get("reacquire_gate_tolerance")
        self._x = np.zeros(2 * n_long)  # x1, doubled ring (a contiguous view of the last n at any position)
        self._phi = np.zeros(2 * n_long)
        # the per-evaluation kernels compiled (or loaded) now, not at the first evaluation in the loop
        self.short.equation(self._x[: self.short.n], self._phi[: self.short.n])
        self.residual.rms(self._phi[: self.residual.n], 1.0)
        self.reset_state()

    def reset_state(self) -> None:
        self._filled = 0
        self._pos = 0
        self._k = 0
        self._last = None  # (t, x1, phi) of the newest sample, for filling gaps
        self.gaps = 0
        self._spp = self._spq = self._prms = 0.0
        self._acquiring = True
        self._data_from = -math.inf  # samples from this time on belong to the current disturbance
        self._quiet_since = math.inf  # the x1 residual has been below quiet_residual since this time
        self._armed = False
        self._loud_since = math.inf
        self._latched_at = 0.0
        self._current: _Window | None = None
        self._changed = False  # a change was detected: after_change may refine until a short window is clean
        self._jump = True
        self._jump_limit = math.inf
        self._omega_ls = 0.0
        self._rho = 0.0
        self._lead = 0.0
        self._beyond = 0
        self.omega = 0.0
        self.amplitude = 0.0
        self.phase = 0.0
        self.valid = False
        self.stage = WAITING
        self.estimate: HarmonicEstimate | None = None
        self.restarts = 0
        self.changes = 0
        self.evaluations = 0
        self.rejected = 0
        self.gated = 0  # re-acquisitions the confidence gate refused
        self._withdrawn = None  # (estimate, omega, F0, phase) withdrawn at the last change
        self._change_k = 0
        self._gated_now = False  # the latch of this sample was refused by the gate
        self.point = None
        self.residual_rms = 0.0
        self.phi_residual = 0.0
        self.noise_floor = math.inf  # N, the lower envelope of the phi residual (inf: none measured yet)
        self._off_since = math.inf  # since when the short window's frequency is off the published omega
        self.offset_changes = 0  # changes found by that offset (also in changes)
        self.constant = 0.0  # N, the lumped force's constant in the newest fit (a static model error)

    # -- interface ---------------------------------------------------------------------------
    def update(self, t: float, state: CartState, applied: float | None = None) -> None:
        x1, x2 = state.x1, state.x2
        if self._acquiring:
            self._acquire(t, *state.with_velocities())
        phi = spring_force_phi(self.model, x1, x2)
        last = self._last
        if last is not None:
            missing = self._missing(t)
            if 0 < missing <= self.gap_fill:  # lost samples: the windows need the grid, so they are interpolated
                for j in range(1, missing + 1):
                    w = j / (missing + 1)
                    self._push(last[1] + w * (x1 - last[1]), last[2] + w * (phi - last[2]))
            elif missing > self.gap_fill:  # a long gap: the windows start afresh after it
                self._data_from = max(self._data_from, t)
                self.gaps += 1
        self._last = (t, x1, phi)
        self._push(x1, phi)
        if not self._acquiring and self._k % self.stride == 0:
            self._evaluate(t)

    def _missing(self, t: float) -> int:
        """Samples lost between the newest one and t (0 before the first)."""
        return 0 if self._last is None else int(round((t - self._last[0]) / self.h)) - 1

    def _push(self, x1: float, phi: float) -> None:
        n, pos = self.n, self._pos
        self._x[pos] = self._x[pos + n] = x1
        self._phi[pos] = self._phi[pos + n] = phi
        self._pos = (pos + 1) % n
        if self._filled < n:
            self._filled += 1
        self._k += 1

    def _acquire(self, t, x1, v1, x2, v2) -> None:
        idf = self.identifier
        latches = idf.latches
        idf.update(t, x1, v1, x2, v2)
        self._gated_now = False
        if idf.latches > latches and idf.estimate is not None:
            e = idf.estimate
            if e.amplitude < self.min_amplitude:  # nothing to cancel: do not latch, look again
                self.rejected += 1
                idf.restart()
                return
            if not self._supported(e.omega):  # the old harmonic explains the new samples better: keep it
                self._keep_withdrawn(t)
                return
            self.estimate = e
            self.omega, self.amplitude, self.phase = e.omega, e.amplitude, e.phase
            self._start_tracking(t, self.first_jump if self.changes == 0 else math.inf)
            return
        if self.estimate is None:
            self.stage = idf.stage if idf.stage in (FREQUENCY, AMPLITUDE) else FREQUENCY
            self.valid = False  # a running value of the identifier: nothing the estimator stands behind yet
            self.omega, self.amplitude, self.phase = idf.omega_e, idf.amplitude_e, idf.phase_e

    def _supported(self, omega: float) -> bool:
        """The confidence gate of a re-acquisition: a re-latched ``omega`` (rad/s) stands only if the samples
        since the change are clearly better explained by a harmonic at it than by one at the withdrawn
        estimate's omega (:func:`harmonic_residual` of phi at each, their ratio at most ``reacquire_gate_ratio``),
        or better at all where the withdrawn one leaves more than ``noise_change_factor`` times the measured
        floor (with exact sensing, any real change); a first acquisition, and one within
        ``reacquire_gate_tolerance`` of the withdrawn omega, always stands."""
        old = self._withdrawn
        m = min(self._k - self._change_k, self.n)
        if not self.reacquire_gate or old is None or m < 16 or abs(omega - old[1]) <= self.gate_tolerance * old[1]:
            return True  # (near the withdrawn omega the latch is plausible: an amplitude step re-latches there)
        b = self._pos + self.n
        phi = self._phi[b - m : b]
        r_new, r_old = harmonic_residual(phi, self.h, omega), harmonic_residual(phi, self.h, old[1])
        # clearly better, or better where the withdrawn harmonic leaves far more than the loop's noise
        return r_new <= self.gate_ratio * r_old or r_new < r_old > self.noise_change_factor * self.noise_floor

    def _keep_withdrawn(self, t: float) -> None:
        """An unsupported re-acquisition: no change after all. The withdrawn estimate is published again and refined
        from here on, on windows that keep their samples from before the detection; the next change needs the loop
        quiet again."""
        self.gated += 1
        self._gated_now = True
        self.estimate, self.omega, self.amplitude, self.phase, self._data_from = self._withdrawn
        self._withdrawn = None
        self._changed = False  # (no change after all: the windows keep their samples from before the detection)
        self._start_tracking(t, math.inf)

    def _start_tracking(self, t: float, jump_limit: float) -> None:
        """Tracking from the published estimate (``self.omega``) on, from sample time t: after a latch, or after a
        re-acquisition the gate refused. ``jump_limit``: the first step's bound on omega's moves (rad/s)."""
        self._acquiring = False
        self._omega_ls, self._rho = self.omega, 0.0
        self._jump_limit = jump_limit
        self.valid, self.stage = True, TRACKING
        self._latched_at = t
        self._armed = False
        self._quiet_since = math.inf
        self._loud_since = t
        self._current = None
        self._beyond = 0
        self._off_since = math.inf

    def _view(self, w: _Window) -> tuple[np.ndarray, np.ndarray]:
        b = self._pos + self.n
        return self._x[b - w.n : b], self._phi[b - w.n : b]

    def _clean(self, w: _Window, t: float, since: float) -> bool:
        """The window ending at t holds only samples from ``since`` on (and the ring has them)."""
        return self._filled >= w.n and t - w.length >= since - 0.5 * self.h

    def _evaluate(self, t: float) -> None:
        self.evaluations += 1
        # is the loop periodic? (x1 beyond a constant, a ramp and the harmonic at omega)
        rq = self.residual
        local_eq = None  # (window, (P, Q)) of the residual's own frequency, reused by the refinement
        if self._filled >= rq.n and t - rq.n * self.h >= self._data_from:
            b = self._pos + self.n
            local = self.omega
            w = self.short if self._clean(self.short, t, self._data_from) else None
            if w is not None:
                self._changed = False  # (the short window holds only samples since the change)
            elif self._changed and self.after_change is not None:
                w = self.after_change if self._clean(self.after_change, t, self._data_from) else None
            if w is not None:  # the residual beyond the window's own frequency
                sp, sq = eq = w.equation(*self._view(w))
                local_eq = (w, eq)
                if sp != 0.0 and -sq / sp > 0.0:
                    local = math.sqrt(-sq / sp)
                    if not self.omega_min <= local <= self.omega_max:
                        local = self.omega
            scale = max(self.amplitude, self.min_amplitude)
            r = rq.rms(self._phi[b - rq.n : b], local)  # N
            self.phi_residual = r / scale
            floor = self.noise_floor  # the lower envelope: down at once, up slowly
            self.noise_floor = floor = r if r <= floor else floor + self._floor_rise * (r - floor)
            quiet = max(self.quiet_residual * scale, self.noise_quiet_factor * floor)
            loud = max(self.change_residual * scale, self.noise_change_factor * floor)
            if r <= quiet:
                if self._quiet_since == math.inf:
                    self._quiet_since = t
                if t - self._quiet_since >= self.arm_time:
                    self._armed = True
            else:
                self._quiet_since = math.inf
                if self._loud_since == math.inf:
                    self._loud_since = t
            if self._quiet_since < math.inf:
                self._loud_since = math.inf
            # the short window's own frequency held off the published omega for offset_change_time: a change
            if self.offset_change > 0.0 and abs(local - self.omega) > self.offset_change * self.omega:
                if self._off_since == math.inf:
                    self._off_since = t
                elif self._armed and t - self._off_since >= self.offset_change_time:
                    self.offset_changes += 1
                    self._change(t)
                    return
            else:
                self._off_since = math.inf
            # the change test asks whether the published harmonic still explains phi: at the estimate's omega (the
            # local frequency follows a step within the short window, and its residual fell back below the
            # threshold before a 16 % step was confirmed)
            r_change = self.change_test.rms(self._phi[b - rq.n : b], self.omega) if self.omega > 0.0 else r
            if self._armed and r_change > loud:
                self._beyond += 1
                if self._beyond >= self.change_samples:
                    self._change(t)
                    return
            else:
                self._beyond = 0
        self._refine(t, local_eq)

    def _refine(self, t: float, local_eq) -> None:
        """Refinement on the longest clean window while the loop is periodic (or on every clean window once it has
        been aperiodic for quiet_timeout: never stuck at a wrong omega). ``local_eq``: the residual's (window,
        equation), or None."""
        if not (self._quiet_since < math.inf or t - self._loud_since >= self.quiet_timeout):
            # no refinement: the extrapolation fades with the rate filter instead of holding a stale slope
            self._rho -= self._rho_gain * self._rho
            self.omega = self._omega_ls + self._rho * self._lead
            return
        w = None
        for cand in self._ladder:  # the longest clean window, never a shorter one than in use (until a change)
            if self._current is not None and cand.n < self._current.n:
                break
            if (cand is not self.after_change or self._changed) and self._clean(cand, t, self._data_from):
                w = cand
                break
        if w is None:
            return
        x, phi = self._view(w)
        big_p, big_q = local_eq[1] if local_eq is not None and local_eq[0] is w else w.equation(x, phi)
        if not (math.isfinite(big_p) and math.isfinite(big_q)):
            return
        fresh = w is not self._current
        if fresh:  # a longer (or the first) window: fresh sums; the first one may step freely
            self._jump = self._current is None
            self._current = w
            self._spp = self._spq = 0.0
        lam = self.forget
        self._spp = lam * self._spp + big_p * big_p
        self._spq = lam * self._spq + big_p * big_q
        ok = self._spp > 0.0 and -self._spq / self._spp > 0.0
        if ok:
            ls = math.sqrt(-self._spq / self._spp)
            ok = self.omega_min <= ls <= self.omega_max
            if ok:
                self.point = ls
                prev = self._omega_ls
                step = ls - prev
                if self._jump:
                    r = self._jump_limit * prev
                else:  # (the change window follows the transient freely; the longer ones are rate-limited)
                    r = math.inf if w is self.after_change else self.rate
                self._omega_ls = prev + (r if step > r else (-r if step < -r else step))
                if self._jump or w is not self.long or fresh:
                    self._rho = 0.0  # (extrapolated only from the long window's steady, low-noise refinement)
                else:  # the filtered rate of change (rad/s^2) and the windows' delay it is extrapolated over
                    self._rho += self._rho_gain * ((self._omega_ls - prev) / (self.stride * self.h) - self._rho)
                self._jump = False
                self._lead = 0.5 * w.length + self.forget_time if self.predict else 0.0
                self.omega = self._omega_ls + self._rho * self._lead
        cab = w.fit(x, phi, self.omega, self.fit_tolerance)
        if cab is not None:
            if ok:
                self.constant = cab[0]
            fit = HarmonicEstimate(w.fit_omega, cab[1], cab[2], t - w.length)
            self.amplitude, self.phase = fit.amplitude, fit.phase
            if fit.amplitude >= self.min_amplitude:
                self.estimate = fit
        self.stage = TRACKING
        self.valid = bool(ok and cab is not None and self.amplitude >= self.min_amplitude)

    def _change(self, t: float) -> None:
        """A change of the disturbance: withdraw the estimate and identify afresh with short windows."""
        self._beyond = 0
        self.changes += 1
        self.restarts += 1
        est = self.estimate
        self._withdrawn = (est, self.omega, self.amplitude, self.phase, self._data_from) if est is not None else None
        self._change_k = self._k
        self.estimate = None
        self.valid = False
        self.stage = FREQUENCY
        self._acquiring = True
        self._data_from = t
        self._quiet_since = math.inf
        self._loud_since = math.inf
        self._armed = False
        self._current = None
        self._changed = True
        self.identifier = self._reacquirer
        self.identifier.force_offset = self.constant if self.reacquire_offset else 0.0
        self.identifier.restart()

    def status(self) -> EstimatorStatus:
        return EstimatorStatus(
            self.omega, self.amplitude, self.phase, self.valid, self.stage, self.estimate, self.restarts
        )

    def restart(self) -> None:
        """Acquire afresh with the chapter's identifier (the published estimate is kept meanwhile)."""
        self.restarts += 1
        self._acquiring = True
        self._armed = False
        self.identifier = self._acquirer
        self.identifier.restart()

    @property
    def counters(self) -> dict[str, int]:
        return {
            "latches": self._acquirer.latches + self._reacquirer.latches,
            "restarts": self.restarts,
            "changes": self.changes,
            "offset_changes": self.offset_changes,
            "evaluations": self.evaluations,
            "rejected_latches": self.rejected,
            "gated_reacquisitions": self.gated,
            "window_gaps": self.gaps,
        }
