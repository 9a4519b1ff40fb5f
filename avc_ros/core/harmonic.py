"""On-line algebraic identification of a harmonic disturbance, section 4 (eqs. 14-22).

The disturbance f(t) = F0 sin(omega t + phase) acts on the primary mass:
m1 z2' + phi = f, eq. (14), with phi = :func:`~avc_ros.core.plant.spring_force_phi`.
Because f'' + omega^2 f = 0, eq. (16),

    omega^2 (m1 z1'' + phi) + (m1 z1'''' + phi'') = 0 ,

and weighting by tau^n = (t - t0)^n and integrating N times removes every
unknown initial condition (eqs. 17-18), leaving the linear relation
omega^2 D1(t) + N1(t) = 0, so omega_e^2 = -N1/D1, eq. (19).

Two forms are implemented:

``velocity``
    The chapter's eq. (18)-(19): n = N = 3 (or ``weight_power``), integrating
    z2 (the primary velocity) and dphi/dt (which needs both velocities).
``position`` (default)
    One more weighting power and integration (n = N >= 4): every derivative is
    moved onto the weight by integration by parts, so only the measured
    positions x1 and phi(x1, x2) are integrated. This is what a real ECP can
    feed, since it measures positions only.

Amplitude and phase, eqs. (20)-(22) generalised: once omega is latched at t1,
f = a sin(omega (t - t1)) + b cos(omega (t - t1)) has two unknowns, found from
two weightings (tau^n integrated n times, tau = t - t1, for two values of n):
a 2x2 linear system. F0 = hypot(a, b). With a zero phase and one weighting this
is the chapter's eq. (22).

A constant force on m1 besides f (a static model error at a set-point away from zero) biases eq. (16),
which annihilates the harmonic only. ``annihilate_constant`` applies it to y' instead of y (the annihilator
s (s^2 + omega^2): every derivative, the weight power's minimum and the amplitude's weightings one order
higher), and a known constant can be taken off phi instead (``force_offset``, N: what a re-acquisition
after a change knows from before it).

Estimator
---------
``least_squares`` (default) solves omega^2 D1(t_k) + N1(t_k) = 0 for all samples
since t0 in the least-squares sense, omega^2 = -sum D1 N1 / sum D1^2, with two
running sums (O(1)); the amplitude's two equations are accumulated into 2x2
normal equations the same way. Samples near a zero of D1 carry no weight, and
encoder quantization no longer makes the estimate jitter from sample to
sample. ``pointwise`` is eq. (19) itself, evaluated at the newest sample.

Validity, latch and hold policy
-------------------------------
* A running estimate is *valid* at a sample when its denominator (D1, or the
  2x2 determinant; for ``least_squares`` the accumulated sum of D1^2, or the
  determinant of the accumulated normal equations) is at least ``validity_threshold`` times the largest
  magnitude it has had since the identifier (re)started, omega^2 > 0, and at
  least six samples have been integrated. An invalid sample leaves the
  previous running value in place (hold), so no NaN or inf is ever produced.
* omega is latched ``frequency_window`` seconds after t0 and amplitude/phase
  ``amplitude_window`` seconds after that; an invalid or implausible value
  (outside [omega_min, omega_max]) at a latch time restarts identification.
* A latch needs a minimum excitation: an amplitude below ``min_amplitude`` (N)
  at the amplitude latch is "no disturbance", a valid outcome: nothing is
  latched (a previously latched estimate is dropped, so the controller runs with
  no feed-forward), it is counted (``no_disturbance``) and identification
  restarts from the next sample. Without it, position noise alone latches a
  spurious omega when F0 = 0 (measured: noise of std s fakes amplitudes up to
  about 3e4 N/m * s, 0.09 N at 3 um; an ECP encoder count is 4.4 um).
* The latched :class:`HarmonicEstimate` is what a controller uses. It is kept
  while a restart (``restart()``, every ``restart_period`` seconds, or after a
  gap in the samples) identifies afresh, and replaced when the new one latches.
"""

from __future__ import annotations

import math

from .estimator import AMPLITUDE, FREQUENCY, LOCKED, WAITING, Estimator, EstimatorStatus, HarmonicEstimate
from .estimator import wrap_angle as wrap_angle
from .integrals import RULES, derivative_terms, make_integrator
from .params import ConfigError, Param
from .plant import TwoDofParameters, spring_force_phi, spring_force_phi_rate
from .state import CartState

FORMS = ("position", "velocity")
ESTIMATORS = ("least_squares", "pointwise")
_MIN_SAMPLES = 6

#: The algebraic identifier's parameters (identifier_node section), the one source of their defaults.
PARAMS: dict[str, Param] = {
    "form": Param("position", "eq. (19) from positions only, or the chapter's velocity form", "", FORMS),
    "estimator": Param(
        "least_squares", "omega and F0 from all samples so far, or eq. (19) at the newest", "", ESTIMATORS
    ),
    "weight_power": Param(5, "n = N of eq. (17); 0 = the form's minimum", "nonnegative"),
    "quadrature": Param("product", "integration rule", "", tuple(RULES)),
    "interpolation_degree": Param(5, "degree of the product rule's interpolation (1..7)", "positive", low=1, high=7),
    "start_time": Param(0.0, "time of the first sample used (s)", "nonnegative"),
    "frequency_window": Param(0.2, "omega is latched this long after start (s), delta_0", "positive"),
    "amplitude_window": Param(0.1, "F0 and phase are latched this long after omega (s)", "positive"),
    "validity_threshold": Param(1e-3, "relative denominator size below which a sample is invalid", "positive"),
    "restart_period": Param(0.0, "re-identify every this many seconds (s); 0 = never", "nonnegative"),
    "omega_min": Param(0.1, "smallest plausible omega (rad/s)", "positive"),
    "omega_max": Param(1000.0, "largest plausible omega (rad/s)", "positive"),
    "min_amplitude": Param(
        0.1,
        "an amplitude below this (N) at the latch is no disturbance: nothing latched, no feed-forward "
        "(position noise of std s fakes up to about 3e4 N/m * s when F0 = 0)",
        "nonnegative",
    ),
    "gap_fill": Param(
        10, "missing samples (lost packets) filled by linear interpolation; longer gaps restart", "nonnegative"
    ),
    "annihilate_constant": Param(
        False,
        "also annihilate an unknown constant force on m1 (s (s^2 + omega^2): a static model error at a set-point "
        "away from zero); needs weight_power >= 5 (position form) or 4 (velocity form)",
    ),
}


def minimum_weight_power(form: str, constant: bool = False) -> int:
    """The smallest n = N of eq. (17) for which ``form`` removes every initial condition (one more with
    ``constant``: the relation is differentiated once more)."""
    return (4 if form == "position" else 3) + int(constant)


def _default(name: str):
    return PARAMS[name].default


def _frequency_functionals(form: str, n: int, m1: float, constant: bool = False):
    """[D1, N1] of eq. (19) as iterated-integral terms.

    With ``constant`` the lumped force y = m1 z2' + phi is taken as a harmonic plus an unknown constant (a
    stiffness error at a set-point away from zero), and eq. (16) is applied to y' instead: the annihilator
    s (s^2 + omega^2), every derivative one order higher."""
    c = int(constant)
    if form == "position":  # channels: x1, phi
        d1 = derivative_terms(0, n, 2 + c, n, m1) + derivative_terms(1, n, c, n)
        n1 = derivative_terms(0, n, 4 + c, n, m1) + derivative_terms(1, n, 2 + c, n)
    elif constant:  # channels: z2 (= x1'), phi, dphi/dt
        d1 = derivative_terms(0, n, 2, n, m1) + derivative_terms(2, n, 0, n)
        n1 = derivative_terms(0, n, 4, n, m1) + derivative_terms(2, n, 2, n)
    else:  # eq. (18)
        d1 = derivative_terms(0, n, 1, n, m1) + derivative_terms(1, n, 0, n)
        n1 = derivative_terms(0, n, 3, n, m1) + derivative_terms(2, n, 1, n)
    return [d1, n1]


def _amplitude_functionals(form: str, m1: float, constant: bool = False):
    """[L, S, C] for two weightings: L = a S + b C (eqs. 20-21 with the phase); with ``constant``, the same
    relation differentiated once (the constant drops out, a and b are the same unknowns)."""
    out = []
    c = int(constant)
    base = (2 if form == "position" else 1) + c
    for n in (base, base + 1):
        if form == "position":  # channels: x1, phi, sin, cos
            lhs = derivative_terms(0, n, 2 + c, n, m1) + derivative_terms(1, n, c, n)
        else:  # channels: z2, phi, sin, cos -- eq. (21) for n = 1
            lhs = derivative_terms(0, n, 1 + c, n, m1) + derivative_terms(1, n, c, n)
        out += [lhs, derivative_terms(2, n, c, n), derivative_terms(3, n, c, n)]
    return out


class HarmonicIdentifier:
    """Algebraic identifier of omega, F0 and the phase; O(1) work and memory per sample.

    Parameters
    ----------
    params:
        Plant model (m1, k1, k1p, k2, k2p are used).
    sample_period:
        Sample period h (s) of the measurements; samples must arrive on that grid.
    form:
        ``"position"`` or ``"velocity"`` (module docstring).
    weight_power:
        n = N of eq. (17); 0 picks the form's minimum (4 for position, 3 for velocity).
    rule, degree:
        Quadrature rule of :mod:`avc_ros.core.integrals` and its interpolation degree.
    frequency_window, amplitude_window:
        Latch times (s) after the start of each stage.
    validity_threshold:
        Relative size of the denominators below which a sample is invalid.
    restart_period:
        Re-identify every this many seconds (0 = never).
    start_time:
        Time (s) of the first sample used.
    omega_min, omega_max:
        Plausible range (rad/s) for a latched omega.
    estimator:
        ``"least_squares"`` or ``"pointwise"`` (module docstring).
    gap_fill:
        A gap of at most this many missing samples (lost packets of a real
        transport) is filled by linear interpolation between the samples on
        either side; a longer gap restarts identification. 0 = restart on any gap.
    annihilate_constant:
        Also annihilate an unknown constant force on m1 (module docstring).

    The attribute ``force_offset`` (N, default 0) is a known constant force on m1 taken off phi.
    """

    def __init__(
        self,
        params: TwoDofParameters,
        sample_period: float,
        *,
        form: str = _default("form"),
        weight_power: int = _default("weight_power"),
        rule: str = _default("quadrature"),
        degree: int = _default("interpolation_degree"),
        frequency_window: float = _default("frequency_window"),
        amplitude_window: float = _default("amplitude_window"),
        validity_threshold: float = _default("validity_threshold"),
        restart_period: float = _default("restart_period"),
        start_time: float = _default("start_time"),
        omega_min: float = _default("omega_min"),
        omega_max: float = _default("omega_max"),
        estimator: str = _default("estimator"),
        gap_fill: int = _default("gap_fill"),
        min_amplitude: float = _default("min_amplitude"),
        annihilate_constant: bool = _default("annihilate_constant"),
    ):
        if estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r}; choose one of {', '.join(ESTIMATORS)}")
        self.least_squares = estimator == "least_squares"
        if form not in FORMS:
            raise ValueError(f"unknown identifier form {form!r}; choose one of {', '.join(FORMS)}")
        if rule not in RULES:
            raise ValueError(f"unknown quadrature rule {rule!r}; choose one of {', '.join(RULES)}")
        constant = bool(annihilate_constant)
        minimum = minimum_weight_power(form, constant)
        n = weight_power or minimum
        if n < minimum:
            extra = " with annihilate_constant" if constant else ""
            raise ValueError(f"weight_power {n} is below the {form} form's minimum of {minimum}{extra}")
        self.p = params
        self.h = float(sample_period)
        self.form = form
        self.weight_power = n
        self.frequency_window = float(frequency_window)
        self.amplitude_window = float(amplitude_window)
        self.validity_threshold = float(validity_threshold)
        self.restart_period = float(restart_period)
        self.start_time = float(start_time)
        self.omega_min = float(omega_min)
        self.omega_max = float(omega_max)
        self.min_amplitude = float(min_amplitude)
        self.no_disturbance = 0  # amplitude latches below min_amplitude
        # N, a known constant force on m1 besides f (taken off phi): a static model error measured before a restart
        self.force_offset = 0.0

        n_freq_channels = 2 if form == "position" else 3
        self.constant = constant
        ffun = _frequency_functionals(form, n, params.m1, self.constant)
        afun = _amplitude_functionals(form, params.m1, self.constant)
        self._fbank = make_integrator(ffun, n_freq_channels, self.h, rule, degree)
        self._abank = make_integrator(afun, 4, self.h, rule, degree)

        self.estimate: HarmonicEstimate | None = None
        self.stage = WAITING
        self.restarts = 0
        self.gaps = 0
        self.filled = 0  # samples interpolated into gaps
        self.gap_fill = int(gap_fill)
        self._last: tuple | None = None  # the last sample integrated (t, x1, v1, x2, v2)
        self.latches = 0
        self.omega_running = 0.0
        self.amplitude_running = 0.0
        self.phase_running = 0.0
        self.running_valid = False
        self.omega_e = 0.0
        self.amplitude_e = 0.0
        self.phase_e = 0.0
        self._restart_requested = False
        self._cycle_start = 0.0
        self._t0 = 0.0
        self._t1 = 0.0
        self._omega_latched = 0.0
        self._scale = 0.0
        self._sums = [0.0] * 5

    # -- control ---------------------------------------------------------------------------
    def restart(self) -> None:
        """Identify afresh from the next sample on; the latched estimate is kept meanwhile."""
        self._restart_requested = True

    def feedforward(self, t: float) -> tuple[float, float, float]:
        """f_e, f_e', f_e'' from the latched estimate (zeros before the first latch)."""
        if self.estimate is None:
            return 0.0, 0.0, 0.0
        return self.estimate.derivatives(t)

    # -- per sample ------------------------------------------------------------------------
    def update(self, t: float, x1: float, v1: float, x2: float, v2: float) -> None:
        """Feed the measurement at time t (s): positions (m) and velocities (m/s).

        A gap of at most ``gap_fill`` missing samples is first filled with samples
        interpolated between the last one and this one; a longer gap restarts.
        """
        sample = (t, x1, v1, x2, v2)
        for s in self._with_filled_gap(sample):
            self._take(*s)

    def _with_filled_gap(self, new: tuple) -> list[tuple]:
        """``new``, preceded by the samples interpolated into the gap before it (if it is short enough)."""
        if self.stage not in (FREQUENCY, AMPLITUDE) or self._restart_requested or self._last is None:
            return [new]
        t = new[0]
        bank = self._fbank if self.stage == FREQUENCY else self._abank
        origin = self._t0 if self.stage == FREQUENCY else self._t1
        expected = origin + (bank.k + 1) * self.h
        missing = round((t - expected) / self.h)
        if not (1 <= missing <= self.gap_fill and abs(t - expected - missing * self.h) < 0.25 * self.h):
            return [new]
        last = self._last
        out = []
        for j in range(1, missing + 1):
            w = j / (missing + 1)
            out.append((last[0] + j * self.h, *(a + w * (b - a) for a, b in zip(last[1:], new[1:], strict=True))))
        self.filled += missing
        return out + [new]

    def _take(self, t: float, x1: float, v1: float, x2: float, v2: float) -> None:
        """One sample on the grid (measured or interpolated)."""
        if self.stage == WAITING:
            if t < self.start_time - 0.5 * self.h:
                return
            self._cycle_start = t
            self._begin_frequency(t)
        elif self._restart_requested:
            self.restarts += 1
            self._cycle_start = t
            self._begin_frequency(t)
        elif self.stage == LOCKED:
            if not (self.restart_period > 0.0 and t - self._cycle_start >= self.restart_period - 0.5 * self.h):
                return
            self.restarts += 1
            self._cycle_start = t
            self._begin_frequency(t)
        else:
            bank = self._fbank if self.stage == FREQUENCY else self._abank
            origin = self._t0 if self.stage == FREQUENCY else self._t1
            if abs(t - (origin + (bank.k + 1) * self.h)) > 0.25 * self.h:
                self.gaps += 1
                self._cycle_start = t
                self._begin_frequency(t)
        self._last = (t, x1, v1, x2, v2)
        if self.stage == FREQUENCY:
            self._frequency_sample(t, x1, v1, x2, v2)
        else:
            self._amplitude_sample(t, x1, v1, x2, v2)

    def _current(self, omega: float, amplitude: float, phase: float) -> None:
        """Set the current best values: this cycle's, or the latched estimate's while re-identifying."""
        e = self.estimate
        if e is not None and self.stage != LOCKED:
            omega, amplitude, phase = e.omega, e.amplitude, e.phase
        self.omega_e, self.amplitude_e, self.phase_e = omega, amplitude, phase

    def _begin_frequency(self, t: float) -> None:
        """A new frequency stage whose first sample is the one at t."""
        self._restart_requested = False
        self.stage = FREQUENCY
        self._t0 = t
        self._fbank.reset()
        self._scale = 0.0
        self._sums = [0.0] * 5
        self.running_valid = False

    def _frequency_sample(self, t, x1, v1, x2, v2) -> None:
        p = self.p
        phi = spring_force_phi(p, x1, x2) - self.force_offset
        if self.form == "position":
            self._fbank.push((x1, phi))
        else:
            self._fbank.push((v1, phi, spring_force_phi_rate(p, x1, x2, v1, v2)))
        d1, n1 = self._fbank.evaluate().tolist()
        sums = self._sums
        sums[0] += d1 * d1
        sums[1] += d1 * n1
        num, den = (sums[1], sums[0]) if self.least_squares else (n1, d1)
        # the estimate's own denominator: sum D1^2 for least squares, which a zero of D1 does not make small (the
        # pointwise D1 did: a latch that fell on a zero of D1 restarted the stage, 0.2 s lost with a running
        # estimate accurate to 2e-10; omega 29.09 rad/s, phase -0.039, in 1 of about 3000 random cases)
        mag = abs(den)
        if mag > self._scale:
            self._scale = mag
        valid = (
            self._fbank.k >= _MIN_SAMPLES
            and mag > self.validity_threshold * self._scale
            and math.isfinite(num)
            and math.isfinite(den)
            and den != 0.0
            and -num / den > 0.0
        )
        self.running_valid = valid
        if valid:
            self.omega_running = math.sqrt(-num / den)
        self._current(self.omega_running, self.amplitude_e, self.phase_e)
        if t - self._t0 >= self.frequency_window - 0.5 * self.h:
            if valid and self.omega_min <= self.omega_running <= self.omega_max:
                self._omega_latched = self.omega_running
                self.stage = AMPLITUDE
                self._t1 = t
                self._abank.reset()
                self._scale = 0.0
                self._sums = [0.0] * 5
                self._amplitude_sample(t, x1, v1, x2, v2)
            else:  # this sample is spent: the new cycle starts with the next one
                self.restarts += 1
                self._begin_frequency(t + self.h)

    def _amplitude_sample(self, t, x1, v1, x2, v2) -> None:
        p = self.p
        w = self._omega_latched
        arg = w * (self._abank.k + 1) * self.h
        first = x1 if self.form == "position" else v1
        self._abank.push((first, spring_force_phi(p, x1, x2) - self.force_offset, math.sin(arg), math.cos(arg)))
        l1, s1, c1, l2, s2, c2 = self._abank.evaluate().tolist()
        if self.least_squares:
            # normal equations of [s1 c1; s2 c2] [a b]^T = [l1 l2]^T accumulated over the window
            q = self._sums
            q[0] += s1 * s1 + s2 * s2
            q[1] += s1 * c1 + s2 * c2
            q[2] += c1 * c1 + c2 * c2
            q[3] += s1 * l1 + s2 * l2
            q[4] += c1 * l1 + c2 * l2
            m11, m12, m21, m22, r1, r2 = q[0], q[1], q[1], q[2], q[3], q[4]
        else:
            m11, m12, m21, m22, r1, r2 = s1, c1, s2, c2, l1, l2
        det = m11 * m22 - m12 * m21
        mag = abs(det)
        if mag > self._scale:
            self._scale = mag
        valid = self._abank.k >= _MIN_SAMPLES and mag > self.validity_threshold * self._scale and math.isfinite(det)
        if valid:
            a = (r1 * m22 - m12 * r2) / det
            b = (m11 * r2 - m21 * r1) / det
            valid = math.isfinite(a) and math.isfinite(b)
        self.running_valid = valid
        if valid:
            trial = HarmonicEstimate(w, a, b, self._t1)
            self.amplitude_running = trial.amplitude
            self.phase_running = trial.phase
        self._current(w, self.amplitude_running, self.phase_running)
        if t - self._t1 >= self.amplitude_window - 0.5 * self.h:
            if valid and trial.amplitude < self.min_amplitude:  # no disturbance: no feed-forward
                self.no_disturbance += 1
                self.estimate = None
                self.restarts += 1
                self._begin_frequency(t + self.h)
            elif valid:
                self.estimate = trial
                self.latches += 1
                self.stage = LOCKED
                self._current(w, trial.amplitude, trial.phase)
            else:
                self.restarts += 1
                self._begin_frequency(t + self.h)


def identifier_from_params(model: TwoDofParameters, sample_period: float, params: dict) -> HarmonicIdentifier:
    """The identifier configured by an ``identifier_node`` section (the keys of :data:`PARAMS`)."""
    return HarmonicIdentifier(
        model,
        sample_period,
        form=params["form"],
        weight_power=params["weight_power"],
        rule=params["quadrature"],
        degree=params["interpolation_degree"],
        frequency_window=params["frequency_window"],
        amplitude_window=params["amplitude_window"],
        validity_threshold=params["validity_threshold"],
        restart_period=params["restart_period"],
        start_time=params["start_time"],
        omega_min=params["omega_min"],
        omega_max=params["omega_max"],
        estimator=params["estimator"],
        gap_fill=params["gap_fill"],
        min_amplitude=params["min_amplitude"],
        annihilate_constant=params.get("annihilate_constant", _default("annihilate_constant")),
    )


class AlgebraicEstimator(Estimator):
    """The chapter's section 4 identifier behind the estimator interface (method ``algebraic``, the default).

    Parameters are :data:`PARAMS`; the velocity form needs measured (or estimated) velocities.
    """

    name = "algebraic"
    PARAMS = PARAMS

    @classmethod
    def validate(cls, params: dict, context) -> None:
        """Also refuses a ``weight_power`` below the minimum of its ``form`` (eq. 17's N; 0 takes the minimum)."""
        super().validate(params, context)
        minimum = minimum_weight_power(params["form"])
        if params["weight_power"] and params["weight_power"] < minimum:
            raise ConfigError(
                f"weight_power = {params['weight_power']!r}: the {params['form']} form needs at least {minimum} "
                "(or 0 for that minimum)"
            )

    def __init__(self, model: TwoDofParameters, sample_period: float, params: dict):
        super().__init__(model, sample_period, params)
        self.identifier = identifier_from_params(model, sample_period, params)

    def update(self, t: float, state: CartState, applied: float | None = None) -> None:
        x1, v1, x2, v2 = state.with_velocities()
        self.identifier.update(t, x1, v1, x2, v2)

    def status(self) -> EstimatorStatus:
        i = self.identifier
        return EstimatorStatus(i.omega_e, i.amplitude_e, i.phase_e, i.running_valid, i.stage, i.estimate, i.restarts)

    def restart(self) -> None:
        self.identifier.restart()

    def feedforward(self, t: float) -> tuple[float, float, float]:
        return self.identifier.feedforward(t)

    @property
    def counters(self) -> dict[str, int]:
        i = self.identifier
        return {
            "latches": i.latches,
            "restarts": i.restarts,
            "gaps": i.gaps,
            "filled_samples": i.filled,
            "no_disturbance": i.no_disturbance,
        }
