"""A continuously refining, change-following harmonic estimator (method ``algebraic_tracking``).

Stages:

1. **Acquisition** (``frequency``, ``amplitude``): the chapter's algebraic identifier of section 4
   (:class:`~avc_ros.core.harmonic.HarmonicIdentifier`, position form, its own parameters) gives the
   first omega, F0 and phase ``frequency_window + amplitude_window`` (0.3 s) after the start.
2. **Tracking** (``tracking``): a primary-mass disturbance observer
   (:class:`~avc_ros.core.observers.LumpedForceObserver`, positions only) estimates the lumped
   acceleration y(t) = d on the primary cart (the disturbance plus every model error). The observer
   does not change the frequency of the signal it tracks, so the frequency estimated from y is unbiased
   even when the model is wrong (the identifier's own f = m1 x1'' + phi is not). On a receding window
   of length T = ``tracker_window`` the annihilator s (s^2 + omega^2) of "constant + harmonic",
   weighted by w(s) = s^5 (1 - s)^5, s = (tau - t + T) / T (w and its first four derivatives vanish at
   both window ends, so integration by parts leaves no boundary terms and the plain sample sum is an
   accurate quadrature), gives one linear equation per window

       omega^2 P + Q = 0,   P = int w'(s) y ds / T,  Q = int w'''(s) y ds / T^3,

   solved in the least-squares sense over past windows with exponential forgetting (time constant
   ``tracker_forgetting``): omega^2 = -S_PQ / S_PP. Amplitude and phase come from the weighted
   least-squares fit y ~ c + a sin(omega (t - t_s)) + b cos(omega (t - t_s)) on the window (t_s its
   start), times m1. The estimate is published continuously, with ``valid`` the quality flag.
3. **Re-acquisition** after a detected change: when the single-window estimate differs from the
   tracked omega by more than ``change_threshold`` (relative) for ``change_samples`` consecutive
   evaluations, the least-squares sums are dropped, the stage becomes ``frequency`` (valid = False)
   and the single-window estimate is published (so that observers follow at once) until one full
   window of data after the change is in; then tracking resumes from fresh sums.

No value is ever NaN or inf: invalid evaluations hold the previous values.
"""

from __future__ import annotations

import math

import numpy as np

from .estimator import FREQUENCY, LOCKED, TRACKING, WAITING, Estimator, EstimatorStatus, HarmonicEstimate
from .harmonic import PARAMS as ALGEBRAIC_PARAMS
from .harmonic import HarmonicIdentifier
from .observers import PARAMS as OBSERVER_PARAMS
from .observers import LumpedForceObserver, primary_known_acceleration
from .params import Param
from .plant import TwoDofParameters
from .state import CartState

TRACKER_PARAMS: dict[str, Param] = {
    "tracker_window": Param(0.3, "s, receding window of the algebraic frequency tracker", "positive"),
    "tracker_forgetting": Param(0.2, "s, time constant of the least-squares forgetting", "positive"),
    "tracker_stride": Param(4, "samples between tracker evaluations", "positive"),
    "tracker_settle": Param(
        0.1,
        "s for the tracker's observer to settle after a re-design; only windows starting later are used",
        "nonnegative",
    ),
    "change_threshold": Param(
        0.01, "relative omega jump of the single-window estimate that signals a change", "positive"
    ),
    "change_samples": Param(8, "consecutive evaluations beyond change_threshold that confirm a change", "positive"),
    "min_amplitude": Param(0.02, "N, smallest harmonic amplitude the tracker reports as valid", "positive"),
    "tracker_observer_bandwidth": Param(
        80.0, "rad/s, pole (5-fold) of the tracker's own primary-mass observer (settled by the latch)", "positive"
    ),
    "tracker_refresh_tolerance": Param(
        0.02,
        "relative omega change before the tracker's observer is re-designed (each re-design is a transient)",
        "nonnegative",
    ),
    "observer_omega_initial": OBSERVER_PARAMS["observer_omega_initial"],
    "observer_refresh_samples": OBSERVER_PARAMS["observer_refresh_samples"],
}

#: Parameters of ``algebraic_tracking`` (identifier_node section): the chapter identifier's plus the tracker's.
PARAMS: dict[str, Param] = {**ALGEBRAIC_PARAMS, **TRACKER_PARAMS}

_WEIGHT_POWER = 5


def window_weights(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(w, w', w''') of w(s) = s^5 (1 - s)^5 on n samples s_j = j / (n - 1), each times ds = 1 / (n - 1)."""
    s = np.linspace(0.0, 1.0, n)
    poly = (
        np.polynomial.Polynomial([0.0, 1.0]) ** _WEIGHT_POWER * np.polynomial.Polynomial([1.0, -1.0]) ** _WEIGHT_POWER
    )
    ds = 1.0 / (n - 1)
    return poly(s) * ds, poly.deriv(1)(s) * ds, poly.deriv(3)(s) * ds


class AlgebraicTrackingEstimator(Estimator):
    """Acquisition by the chapter's identifier, then receding-window algebraic tracking (module docstring)."""

    name = "algebraic_tracking"
    PARAMS = PARAMS

    def __init__(self, model: TwoDofParameters, sample_period: float, params: dict):
        super().__init__(model, sample_period, params)

        def get(key):
            return params.get(key, PARAMS[key].default)

        self.identifier = HarmonicIdentifier(
            model,
            sample_period,
            form=get("form"),
            weight_power=get("weight_power"),
            rule=get("quadrature"),
            degree=get("interpolation_degree"),
            frequency_window=get("frequency_window"),
            amplitude_window=get("amplitude_window"),
            validity_threshold=get("validity_threshold"),
            restart_period=0.0,
            start_time=get("start_time"),
            omega_min=get("omega_min"),
            omega_max=get("omega_max"),
            estimator=get("estimator"),
            gap_fill=get("gap_fill"),
        )
        self.omega_min, self.omega_max = get("omega_min"), get("omega_max")
        self.observer = LumpedForceObserver(
            model.m1, self.h, get("tracker_observer_bandwidth"), get("observer_omega_initial")
        )
        self.refresh = int(get("observer_refresh_samples"))
        self.refresh_tolerance = get("tracker_refresh_tolerance")
        self.n = max(16, int(round(get("tracker_window") / self.h)) + 1)
        self.window = (self.n - 1) * self.h
        self.stride = int(get("tracker_stride"))
        self.forget = math.exp(-self.stride * self.h / get("tracker_forgetting"))
        self.settle = get("tracker_settle")
        self.change_threshold = get("change_threshold")
        self.change_samples = int(get("change_samples"))
        self.min_amplitude = get("min_amplitude")
        self._w, self._w1, self._w3 = window_weights(self.n)
        self._buf = np.zeros(2 * self.n)
        self._fit_omega = 0.0
        self.reset_state()

    def reset_state(self) -> None:
        self._filled = 0
        self._pos = 0
        self._k = 0
        self._prev: tuple[float, float] | None = None
        self._spp = 0.0
        self._spq = 0.0
        self._prms = 0.0
        self._tracking_from: float | None = None
        self._acquiring = True
        self._reacquire_until: float | None = None
        self._ignore_until = self.settle + self.window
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

    # -- interface ---------------------------------------------------------------------------
    def update(self, t: float, state: CartState, applied: float | None = None) -> None:
        x1, v1, x2, v2 = state.with_velocities()
        idf = self.identifier
        if self._acquiring:
            latches = idf.latches
            idf.update(t, x1, v1, x2, v2)
            if idf.latches > latches and idf.estimate is not None:
                e = idf.estimate
                self._acquiring = False
                self.estimate = e
                self.omega, self.amplitude, self.phase = e.omega, e.amplitude, e.phase
                self.valid, self.stage = True, TRACKING
                self._tracking_from = t
                self._reacquire_until = None
                self._redesign(t, e.omega)
            elif self._tracking_from is None:
                self.stage = idf.stage if idf.stage != LOCKED else FREQUENCY
                self.valid = idf.running_valid
                self.omega, self.amplitude, self.phase = idf.omega_e, idf.amplitude_e, idf.phase_e
        # the primary observer, positions only (first-order hold on the spring forces)
        prev = self._prev if self._prev is not None else (x1, x2)
        p = self.model
        self.observer.update(x1, primary_known_acceleration(p, prev[0], prev[1]), primary_known_acceleration(p, x1, x2))
        self._prev = (x1, x2)
        xi = self.observer.xi
        y = xi[2] + xi[3]
        n, pos = self.n, self._pos
        self._buf[pos] = y
        self._buf[pos + n] = y
        self._pos = (pos + 1) % n
        self._filled = min(self._filled + 1, n)
        self._k += 1
        if (
            self._k % self.refresh == 0
            and self.omega > 0.0
            and self._tracking_from is not None
            and abs(self.omega - self.observer.omega) > self.refresh_tolerance * self.observer.omega
        ):
            self._redesign(t, self.omega)
        if self._tracking_from is not None and self._filled == n and self._k % self.stride == 0:
            self._evaluate(t)

    def _redesign(self, t: float, omega: float) -> None:
        """Move the observer's internal model to omega; windows holding its transient are not used."""
        self.observer.set_omega(omega)
        self._spp = self._spq = 0.0
        self._ignore_until = t + self.settle + self.window

    def _evaluate(self, t: float) -> None:
        self.evaluations += 1
        view = self._buf[self._pos : self._pos + self.n]  # oldest first
        big_p = float(np.dot(self._w1, view)) / self.window
        big_q = float(np.dot(self._w3, view)) / self.window**3
        if not (math.isfinite(big_p) and math.isfinite(big_q)):
            return
        lam = self.forget
        self._prms = lam * self._prms + (1.0 - lam) * big_p * big_p
        # the single-window estimate (change detection, re-acquisition)
        point = None
        if big_p * big_p > 0.25 * self._prms and -big_q / big_p > 0.0:
            point = math.sqrt(-big_q / big_p)
            if not self.omega_min <= point <= self.omega_max:
                point = None
        if self._reacquire_until is not None:
            if point is not None:
                self.omega = point
            if t >= self._reacquire_until and t >= self._ignore_until:  # a clean window after the change
                self._reacquire_until = None
                self._spp, self._spq = big_p * big_p, big_p * big_q
            self._publish(t, FREQUENCY, False)
            return
        if t < self._ignore_until:  # the window holds an observer transient: keep the published values
            return
        self._spp = lam * self._spp + big_p * big_p
        self._spq = lam * self._spq + big_p * big_q
        if point is not None and self.omega > 0.0 and abs(point - self.omega) > self.change_threshold * self.omega:
            self._beyond += 1
        else:
            self._beyond = 0
        if self._beyond >= self.change_samples:  # a change: re-acquire from single windows
            self._beyond = 0
            self.changes += 1
            self.restarts += 1
            self._reacquire_until = t + self.window
            self._spp = self._spq = 0.0
            self.omega = point
            self._publish(t, FREQUENCY, False)
            return
        ok = self._spp > 0.0 and -self._spq / self._spp > 0.0
        if ok:
            ls = math.sqrt(-self._spq / self._spp)
            ok = self.omega_min <= ls <= self.omega_max
            if ok:
                self.omega = ls
        self._publish(t, TRACKING, ok)

    def _publish(self, t: float, stage: str, ok: bool) -> None:
        fit = self._fit(t, self.omega) if self.omega > 0.0 else None
        if fit is not None:
            self.estimate = fit
            self.amplitude, self.phase = fit.amplitude, fit.phase
        self.stage = stage
        self.valid = bool(ok and fit is not None and fit.amplitude >= self.min_amplitude)

    def _fit(self, t: float, omega: float) -> HarmonicEstimate | None:
        """Weighted least squares of y on (1, sin, cos) at omega over the window; forces in N."""
        if omega != self._fit_omega:
            tau = np.arange(self.n) * self.h
            s, c = np.sin(omega * tau), np.cos(omega * tau)
            basis = np.vstack((np.ones(self.n), s, c)) * self._w
            gram = basis @ np.vstack((np.ones(self.n), s, c)).T
            try:
                self._solve = np.linalg.solve(gram, basis)  # 3 x n: coefficients = solve @ y
            except np.linalg.LinAlgError:
                return None
            self._fit_omega = omega
        view = self._buf[self._pos : self._pos + self.n]
        coef = self._solve @ view
        a, b = float(coef[1]) * self.model.m1, float(coef[2]) * self.model.m1
        if not (math.isfinite(a) and math.isfinite(b)):
            return None
        return HarmonicEstimate(omega, a, b, t - (self.n - 1) * self.h)

    def status(self) -> EstimatorStatus:
        return EstimatorStatus(
            self.omega, self.amplitude, self.phase, self.valid, self.stage, self.estimate, self.restarts
        )

    def restart(self) -> None:
        """Acquire afresh with the chapter's identifier (the published estimate is kept meanwhile)."""
        self.identifier.restart()
        self._acquiring = True
        self.restarts += 1

    @property
    def counters(self) -> dict[str, int]:
        return {
            "latches": self.identifier.latches,
            "restarts": self.restarts,
            "changes": self.changes,
            "evaluations": self.evaluations,
        }
