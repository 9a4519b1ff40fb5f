"""The robust control path of issue 11 (control law ``scheme: robust``): disturbance observers, velocity
estimation and the flatness law, with the estimator's refined omega as the observers' internal model.

Per sample, in the controller's own process (it needs the force held since the previous sample):

1. the lumped-force observers on both carts (:mod:`~avc_ros.core.observers`, positions only, internal
   model constant + harmonic at the estimator's published omega, refreshed every
   ``observer_refresh_samples`` from a precomputed design table: plain floats);
2. velocities, ``velocity``: ``observer`` (default: the observers' own), ``kalman`` (a fixed-gain Kalman
   filter on the model with u and the fed-forward disturbance as known inputs,
   :mod:`~avc_ros.core.velocity`), ``algebraic`` (a receding-window algebraic differentiator),
   ``difference`` or ``measured`` (the sensor's);
3. the feed-forward f, f', f'' of eq. (23), ``disturbance_feedforward``: ``observer`` (default: the
   primary observer's lumped force m1 (c + p), i.e. the disturbance plus the primary-side model error,
   what the model-based law must cancel), ``estimate`` (the estimator's published harmonic: the chapter's
   certainty equivalence with a refined estimate), ``adaptive`` (a resonant harmonic seeded by each new
   estimate and adapted on the tracking error) or ``none``; nothing before the first estimate with
   ``feedforward_after_acquisition``; at that switch-on the feed-forward (and the absorber compensation) rise
   along a C2 ramp over ``feedforward_ramp`` (:func:`switch_on_ramp`, its derivatives in f' and f''): at once,
   u peaked at the latch (15.6 N where holding x1 needs 1.3 N, F0 = 3 N);
4. the resonant refinement :class:`ResonantRefinement` (``resonant``, default on) added to the
   feed-forward: a harmonic at omega whose two coefficients integrate the tracking error e = x1 - L*
   demodulated with the phase of the closed loop's path from a feed-forward error to e (Bodson's
   adaptive feed-forward cancellation; gain 2 / (tau |G(j omega)|), i.e. gain-scheduled by omega), and
   optionally an integral action on e (``integral_time``: off with the observer feed-forward, whose constant
   state already integrates); it adapts only while |e| < ``resonant_gate``, not during
   ``resonant_holdoff`` after a new estimate, not while u saturates, and restarts from zero after a
   change or ``saturation_reset_time`` of saturation. The observer feed-forward cancels the lumped force
   the observer sees; what it cannot see, the flatness law's own discretisation error at omega (about 1 um
   at 12 rad/s, 2 um at 16 with exact sensing) and the encoder's sub-count limit cycle, the resonant term
   integrates away on e itself;
5. the flatness law (:class:`~avc_ros.core.flatness.FlatnessController`, state form), minus the absorber
   observer's lumped force with ``absorber_observer`` (default: it cancels absorber-side model error,
   which identification cannot fix), plus the model's Coulomb friction on the absorber F2(v2) at the
   velocity estimate (``coulomb2``, :func:`~avc_ros.core.plant.coulomb_force`; the absorber's observer is
   told of it, so that its lumped force holds only what the model does not know: 1.5 N of it left 4.9 um to
   the lumped observer alone, whose internal model misses the square wave's harmonics, and 54 nm
   compensated); u clipped to the force limit. The primary's friction (``coulomb1``) is left to the primary
   observer's lumped force: near rest its smooth model is a damping of coulomb1 / 1 mm/s (1500 N s/m for 1.5
   N), and inverting it in eq. (23) through the absorber needs a gain on the velocity estimate that the loop
   cannot carry (tried: the loop went unstable at 0.5 N).

The chapter's scheme (flatness law with the latched estimate and the measured velocities) is
:class:`~avc_ros.core.control.CertaintyEquivalence`, unchanged.
"""

from __future__ import annotations

import math

from .control import ControlLaw
from .estimator import EstimatorStatus
from .flatness import FlatnessController, beta_coefficients
from .observers import PARAMS as OBSERVER_PARAMS
from .observers import CartObservers
from .params import Param
from .plant import TwoDofParameters, coulomb_force
from .state import CartState
from .velocity import METHODS as VELOCITY_METHODS
from .velocity import PARAMS as VELOCITY_PARAMS
from .velocity import make_velocity_estimator

VELOCITY_SOURCES = (*VELOCITY_METHODS, "observer", "measured")
FEEDFORWARD_SOURCES = ("adaptive", "estimate", "observer", "none")

#: Parameters of the robust control path (controller_node section).
PARAMS: dict[str, Param] = {
    "velocity": Param("observer", "velocity source of the control law", "", VELOCITY_SOURCES),
    "disturbance_feedforward": Param(
        "observer",
        "f, f', f'' of eq. (23): the primary observer's lumped force, the estimator's harmonic, a resonant (AFC) "
        "harmonic seeded by each new estimate, or none (the resonant term, if on, is added to any of them)",
        "",
        FEEDFORWARD_SOURCES,
    ),
    "feedforward_after_acquisition": Param(
        True,
        "no disturbance feed-forward (nor absorber compensation) until the estimator has an estimate",
    ),
    "feedforward_ramp": Param(
        0.3,
        "s over which the disturbance feed-forward and the absorber compensation rise from 0 to full at switch-on "
        "(the first estimate), along a C2 ramp whose derivatives enter f' and f''; 0 = at once",
        "nonnegative",
    ),
    "absorber_observer": Param(True, "subtract the absorber observer's lumped force from u"),
    "resonant": Param(True, "the resonant (AFC) refinement at the estimated omega on the tracking error"),
    "resonant_time_constant": Param(
        1.0, "s, convergence time constant of the resonant refinement (at every omega)", "positive"
    ),
    "resonant_gate": Param(1e-3, "m, the resonant term adapts only while |x1 - L*| is below this", "positive"),
    "integral_time": Param(
        0.0,
        "s, time constant of an integral action on the tracking error in the resonant term (static model error "
        "at the set-point); 0 = off, as with the observer feed-forward, whose constant state is that integral "
        "already (both together left 0.85 um at 8 rad/s, against 1 nm); about 0.3 with disturbance_feedforward "
        "estimate",
        "nonnegative",
    ),
    "resonant_holdoff": Param(
        1.5,
        "s after each new estimate (a change re-acquired) before the resonant term and the integral adapt: the "
        "observers re-converge first",
        "nonnegative",
    ),
    "saturation_reset_time": Param(
        0.05, "s of continuous saturation after which the resonant term restarts from zero", "positive"
    ),
    **OBSERVER_PARAMS,
    **VELOCITY_PARAMS,
}


#: Relative change of omega before the resonant term's gain and phase are designed again (1e-4 moves the phase
#: of the path by about 1e-4 rad; designing at every sample cost the controller about 5 us).
DESIGN_TOLERANCE = 1e-4


def feedforward_error_path(model: TwoDofParameters, zeta: float, omega_n: float, omega: float) -> complex:
    """G(j omega) = e / delta of the linearised flatness loop for a feed-forward error delta = f - f_e.

    e'''' + b3 e''' + b2 e'' + b1 e' + b0 e = [delta'' + b3 delta' + (b2 - (k1 + k2) / m1) delta] / m1
    (the derivation and a check against the nonlinear loop: :func:`avc_ros.evaluation.cancellers.secondary_path`).
    """
    b0, b1, b2, b3 = beta_coefficients(zeta, omega_n)
    s = 1j * omega
    num = (s * s + b3 * s + b2 - (model.k1 + model.k2) / model.m1) / model.m1
    den = s**4 + b3 * s**3 + b2 * s * s + b1 * s + b0
    return num / den


def switch_on_ramp(s: float, duration: float) -> tuple[float, float, float]:
    """The quintic smoothstep r = 10 s^3 - 15 s^4 + 6 s^5 at s = t / ``duration`` (0..1, clipped) and its first two
    time derivatives (1/s, 1/s^2): r, r' and r'' are 0 at s = 0, and r = 1 with r' = r'' = 0 at s = 1."""
    s = min(max(s, 0.0), 1.0)
    r = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
    dr = 30.0 * s * s * (1.0 - s) ** 2 / duration
    ddr = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / duration**2
    return r, dr, ddr


class ResonantRefinement:
    """f_r = a sin(theta) + b cos(theta), theta' = omega, with Bodson's AFC update (module docstring).

    ``force(e, omega, adapt)`` advances theta by omega h, adapts (a, b) from the tracking error e (m) when
    ``adapt``, and returns (f_r, f_r', f_r'') in N, N/s, N/s^2.
    """

    def __init__(
        self, model: TwoDofParameters, sample_period: float, time_constant: float, zeta, omega_n, integral_time=0.0
    ):
        self.model, self.h, self.tau = model, float(sample_period), float(time_constant)
        self.integral_time = integral_time
        self.a = self.b = self.c = 0.0
        self.set_poles(zeta, omega_n)
        self.theta = 0.0

    def set_poles(self, zeta: float, omega_n: float) -> None:
        """The tracking-error poles the design of the resonant gains assumes; redesigned at the next sample."""
        self.zeta, self.omega_n = zeta, omega_n
        g0 = feedforward_error_path(self.model, zeta, omega_n, 0.0).real
        it = self.integral_time
        self._gain0 = 1.0 / (it * g0) if it > 0.0 and g0 > 0.0 else 0.0
        self._omega = 0.0
        self._gain = self._phase = 0.0

    def reset(self) -> None:
        self.a = self.b = 0.0

    def reset_all(self) -> None:
        self.a = self.b = self.c = 0.0

    def seed(self, estimate, t: float) -> None:
        """Start the harmonic from an estimate f_e(t) (a :class:`~avc_ros.core.estimator.HarmonicEstimate`)."""
        amp = estimate.amplitude
        psi = estimate.omega * (t - estimate.t_ref) + math.atan2(estimate.b, estimate.a) - self.theta
        self.a, self.b = amp * math.cos(psi), amp * math.sin(psi)

    def _design(self, omega: float) -> None:
        g = feedforward_error_path(self.model, self.zeta, self.omega_n, omega)
        mag = abs(g)
        self._gain = 2.0 / (self.tau * mag) if mag > 0.0 else 0.0
        self._phase = math.atan2(g.imag, g.real)
        self._omega = omega

    def force(self, e: float, omega: float, adapt: bool, integrate: bool = True) -> tuple[float, float, float]:
        if abs(omega - self._omega) > DESIGN_TOLERANCE * omega:  # (the estimate moves a little every sample)
            self._design(omega)
        th = self.theta + omega * self.h
        if th > math.pi:
            th -= 2.0 * math.pi
        self.theta = th
        if not math.isfinite(e):
            adapt = integrate = False
        if adapt:
            k = self.h * self._gain * e
            self.a += k * math.sin(th + self._phase)
            self.b += k * math.cos(th + self._phase)
        if integrate:
            self.c += self.h * self._gain0 * e
        s, c = math.sin(th), math.cos(th)
        f = self.a * s + self.b * c
        return f + self.c, omega * (self.a * c - self.b * s), -omega * omega * f


class RobustController(ControlLaw):
    """Velocity estimation + refined feed-forward + resonant refinement + the flatness law (module docstring).

    ``force(t, state, reference, estimate, applied)``: the measured state (positions in m; velocities
    used only with ``velocity = measured``), L* and its four derivatives, the estimator's last
    :class:`~avc_ros.core.estimator.EstimatorStatus` (or None), and the force (N) actually applied on m2
    since the previous sample. Returns u (N), clipped to ``force_limit``.
    """

    name = "robust"
    PARAMS = PARAMS
    #: the one-sample actuation delay as it is: the observers are told the force applied over each sample
    #: (docs/robustness.md, "The actuation delay")
    delay_tolerant = True

    @classmethod
    def from_params(cls, params: dict, context) -> RobustController:
        c = context
        return cls(c.model, c.sample_period, params, zeta=c.zeta, omega_n=c.omega_n, force_limit=c.force_limit)

    def __init__(
        self,
        model: TwoDofParameters,
        sample_period: float,
        params: dict,
        *,
        zeta: float = 0.7071,
        omega_n: float = 10.0,
        force_limit: float = 50.0,
    ):
        def get(key):
            return params.get(key, PARAMS[key].default)

        for key in ("velocity", "disturbance_feedforward"):
            choices = PARAMS[key].choices
            if get(key) not in choices:
                raise ValueError(f"{key} = {get(key)!r}: choose one of {', '.join(choices)}")
        self.p = model
        self.h = float(sample_period)
        self._params, self._poles = params, (zeta, omega_n)
        self._counts_before: dict[str, int] = {}  # the diagnostics' counts of the laws before the last reset
        self.law = FlatnessController(model, zeta=zeta, omega_n=omega_n, force_limit=force_limit, form="state")
        self.force_limit = float(force_limit)
        self.velocity_source = get("velocity")
        self.feedforward_source = get("disturbance_feedforward")
        self.use_absorber = bool(get("absorber_observer"))
        self.wait_for_estimate = bool(get("feedforward_after_acquisition"))
        need_observers = self.use_absorber or "observer" in (self.velocity_source, self.feedforward_source)
        self.observers = CartObservers(model, sample_period, params, absorber=True) if need_observers else None
        self.velocity = (
            make_velocity_estimator(self.velocity_source, model, sample_period, params)
            if self.velocity_source in VELOCITY_METHODS
            else None
        )
        if self.feedforward_source == "adaptive" and not get("resonant"):
            raise ValueError("disturbance_feedforward = adaptive needs resonant = true")
        self.resonant = (
            ResonantRefinement(model, sample_period, get("resonant_time_constant"), zeta, omega_n, get("integral_time"))
            if get("resonant")
            else None
        )
        self.gate = get("resonant_gate")
        self._reset_samples = max(1, int(round(get("saturation_reset_time") / self.h)))
        self._saturated_for = 0
        self._restarts = 0
        self._had_estimate = False
        self._ever_acquired = False
        self._since = 0
        self._holdoff = int(round(get("resonant_holdoff") / self.h))
        self._f_prev = 0.0
        self._ramp_samples = int(round(get("feedforward_ramp") / self.h))
        self._active_for = 0  # samples since the feed-forward switched on
        self.saturated = False
        self.resonant_force = 0.0
        self._friction2 = 0.0  # N: the model's friction on the absorber over the sample just ended

    def set_force_limit(self, limit: float) -> None:
        self.force_limit = self.law.force_limit = float(limit)

    def set_poles(self, zeta: float, omega_n: float) -> None:
        self._poles = (zeta, omega_n)
        self.law.set_poles(zeta, omega_n)
        if self.resonant is not None:
            self.resonant.set_poles(zeta, omega_n)

    def reset(self) -> None:
        """Forget every sample so far (the observers, the velocity estimator, the resonant refinement, the gates and
        ramps): the law then commands what a new one would. The run-time settings (force limit, poles) stay, and
        the diagnostics' counts go on from where they were."""
        counts = self.counters
        zeta, omega_n = self._poles
        self.__init__(self.p, self.h, self._params, zeta=zeta, omega_n=omega_n, force_limit=self.force_limit)
        self._counts_before = counts

    @property
    def counters(self) -> dict[str, int]:
        """How often the primary observer's boost fired, and the samples it ran boosted."""
        primary = self.observers.primary if self.observers is not None else None
        if primary is None:
            return {}
        before = self._counts_before
        return {
            "observer_boosts": primary.boosts + before.get("observer_boosts", 0),
            "observer_boosted_samples": primary.boosted_samples + before.get("observer_boosted_samples", 0),
        }

    def force(self, t: float, state: CartState, reference, estimate: EstimatorStatus | None, applied: float) -> float:
        x1, x2 = state.x1, state.x2
        acquired = estimate is not None and estimate.latched is not None
        omega = estimate.latched.omega if acquired else None
        obs = self.observers
        if obs is not None:
            obs.set_omega(omega)
            obs.update(x1, x2, applied, known2=-self._friction2)
        src = self.velocity_source
        if src == "observer":
            v1, v2 = obs.primary.velocity, obs.absorber.velocity
        elif src == "measured":
            m = state.with_velocities()
            v1, v2 = m.v1, m.v2
        else:
            v1, v2 = self.velocity.update(x1, x2, applied, self._f_prev)
        # the observers keep working while a withdrawn estimate is re-acquired (their internal model stays at
        # the last omega); only before the very first estimate is nothing fed forward
        self._ever_acquired = self._ever_acquired or acquired
        active = self._ever_acquired or not self.wait_for_estimate
        source = self.feedforward_source
        if not active or source in ("none", "adaptive"):
            f = df = ddf = 0.0
        elif source == "estimate":
            f, df, ddf = estimate.latched.derivatives(t) if acquired else (0.0, 0.0, 0.0)  # none while re-acquiring
        else:
            f, df, ddf = obs.primary.lumped_force()
        ramp = 1.0
        if active:
            self._active_for += 1
            if self._active_for <= self._ramp_samples:
                ramp, dr, ddr = switch_on_ramp(self._active_for / self._ramp_samples, self._ramp_samples * self.h)
                f, df, ddf = ramp * f, ramp * df + dr * f, ramp * ddf + 2.0 * dr * df + ddr * f
        res = self.resonant
        if res is not None:
            if not acquired:
                if self._had_estimate:  # the estimate was withdrawn (a change): nothing adapted at the old omega
                    res.reset()
                    self._had_estimate = False
            else:
                fresh = not self._had_estimate or estimate.restarts != self._restarts
                self._had_estimate = True
                self._restarts = estimate.restarts
                if fresh:
                    self._since = 0
                    if source == "adaptive":
                        res.seed(estimate.latched, t)
                    else:
                        res.reset()
                self._since += 1
                if self._saturated_for >= self._reset_samples:
                    res.reset_all()
                    if source == "adaptive":
                        res.seed(estimate.latched, t)
                e = x1 - reference[0]
                free = self._saturated_for == 0 and self._since > self._holdoff
                w = estimate.omega if estimate.omega > 0.0 else estimate.latched.omega
                fr, dfr, ddfr = res.force(e, w, free and abs(e) < self.gate, free)
                f, df, ddf = f + fr, df + dfr, ddf + ddfr
                self.resonant_force = fr
        self._f_prev = self.feedforward_used = f
        self.law.force(x1, v1, x2, v2, reference, f, df, ddf)
        u = self.law.unclipped
        if self.p.coulomb2:  # the absorber's friction in the model, compensated (the observer is told of it)
            self._friction2 = coulomb_force(self.p.coulomb2, v2)
            u += self._friction2
        if self.use_absorber and active:
            u -= ramp * obs.absorber.lumped_force()[0]
        if not math.isfinite(u):
            u = applied if math.isfinite(applied) else 0.0
        lim = self.force_limit
        self.saturated = abs(u) > lim
        self._saturated_for = self._saturated_for + 1 if self.saturated else 0
        return max(-lim, min(lim, u))
