"""The robust control path of issue 11: velocity estimation, disturbance observers and the flatness law.

Per sample, in the controller's own process (it needs the force of the current sample's predecessor):

1. velocities from the measured positions (:mod:`~avc_ros.core.velocity`, or the observers' own, or the
   measured ones), ``velocity``;
2. the lumped-force observers on both carts (:mod:`~avc_ros.core.observers`), their internal model at
   the estimator's published omega (refreshed every ``observer_refresh_samples``);
3. the flatness law of eq. (23) (:class:`~avc_ros.core.flatness.FlatnessController`, state form) with
   the primary observer's lumped force m1 (c + p) and its derivatives as f, f', f'' (``feedforward =
   observer``), or the estimator's harmonic estimate (``estimate``, certainty equivalence as in the
   chapter), or none; the absorber observer's lumped force is subtracted from u (it cancels absorber-side
   model error, which identification cannot fix);
4. optionally (``resonant_gain`` > 0) a resonant refinement on the tracking error e = x1 - L*: a
   harmonic force at the tracked omega whose two coefficients integrate e demodulated, only while
   |e| < ``resonant_gate`` and gain-scheduled as gain / omega^2... see :class:`ResonantRefinement`.

The chapter's scheme (flatness law with the latched estimate, measured velocities) is not this class:
it stays :class:`~avc_ros.core.flatness.FlatnessController` driven as in :mod:`~avc_ros.core.simulation`.
"""

from __future__ import annotations

import math

from .control import ControlLaw
from .estimator import EstimatorStatus
from .flatness import FlatnessController
from .observers import PARAMS as OBSERVER_PARAMS
from .observers import CartObservers
from .params import Param
from .plant import TwoDofParameters
from .state import CartState
from .velocity import METHODS as VELOCITY_METHODS
from .velocity import PARAMS as VELOCITY_PARAMS
from .velocity import make_velocity_estimator

VELOCITY_SOURCES = ("observer", *VELOCITY_METHODS, "measured")
FEEDFORWARD_SOURCES = ("observer", "estimate", "none")

#: Parameters of the robust control path (controller_node section).
PARAMS: dict[str, Param] = {
    "velocity": Param("observer", "velocity source of the control law", "", VELOCITY_SOURCES),
    "disturbance_feedforward": Param(
        "observer",
        "f, f', f'' of eq. (23): the observer's lumped force, the estimate, or none",
        "",
        FEEDFORWARD_SOURCES,
    ),
    "feedforward_after_acquisition": Param(
        True,
        "no disturbance feed-forward until the estimator has an estimate (the primary cart then still moves "
        "with the disturbance for the identifier's 0.3 s, as in the chapter; cancelling it at once leaves "
        "the identifier only encoder quantization to work with)",
    ),
    "absorber_observer": Param(True, "subtract the absorber observer's lumped force from u"),
    "resonant_gain": Param(0.0, "N/m, gain of the gated resonant refinement at omega_e; 0 = off", "nonnegative"),
    "resonant_gate": Param(2e-5, "m, the resonant term adapts only while |x1 - L*| is below this", "positive"),
    **OBSERVER_PARAMS,
    **VELOCITY_PARAMS,
}


class ResonantRefinement:
    """u_r = a sin(omega t) + b cos(omega t), with a' = -g e sin(omega t), b' = -g e cos(omega t) (N/s).

    A slowly adapting internal model of the residual harmonic on the tracking error e (m), adapting
    only while |e| < gate (so it does not wind up during transients) and with g = gain * (12 / omega)^2
    (gain-scheduled so that its loop gain stays about the same across omega).
    """

    def __init__(self, gain: float, gate: float, sample_period: float):
        self.gain, self.gate, self.h = float(gain), float(gate), float(sample_period)
        self.a = self.b = 0.0

    def force(self, t: float, e: float, omega: float) -> float:
        if not (omega > 0.0 and math.isfinite(e)):
            return 0.0
        s, c = math.sin(omega * t), math.cos(omega * t)
        if abs(e) < self.gate:
            g = self.gain * (12.0 / omega) ** 2 * self.h
            self.a -= g * e * s
            self.b -= g * e * c
        return self.a * s + self.b * c


class RobustController(ControlLaw):
    """Velocity estimation + lumped-force observers + the flatness law (module docstring).

    ``force(t, state, reference, estimate, applied)``: the measured state (positions in m; velocities
    used only with ``velocity = measured``), L* and its four derivatives, the estimator's last
    :class:`~avc_ros.core.estimator.EstimatorStatus` (or None), and the force (N) actually applied on m2
    since the previous sample. Returns u (N), clipped to ``force_limit``.
    """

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

        self.p = model
        self.h = float(sample_period)
        self.law = FlatnessController(model, zeta=zeta, omega_n=omega_n, force_limit=force_limit, form="state")
        self.force_limit = float(force_limit)
        self.velocity_source = get("velocity")
        self.feedforward_source = get("disturbance_feedforward")
        self.use_absorber = bool(get("absorber_observer"))
        self.wait_for_estimate = bool(get("feedforward_after_acquisition"))
        self.observers = CartObservers(model, sample_period, params, absorber=True)
        self.velocity = (
            make_velocity_estimator(self.velocity_source, model, sample_period, params)
            if self.velocity_source in VELOCITY_METHODS
            else None
        )
        gain = get("resonant_gain")
        self.resonant = ResonantRefinement(gain, get("resonant_gate"), sample_period) if gain > 0.0 else None
        self._f_prev = 0.0
        self.saturated = False

    def force(self, t: float, state: CartState, reference, estimate: EstimatorStatus | None, applied: float) -> float:
        x1, x2 = state.x1, state.x2
        obs = self.observers
        omega = None
        if estimate is not None and estimate.latched is not None:
            omega = estimate.omega
        obs.set_omega(omega)
        obs.update(x1, x2, applied)
        src = self.velocity_source
        if src == "observer":
            v1, v2 = obs.primary.velocity, obs.absorber.velocity
        elif src == "measured":
            m = state.with_velocities()
            v1, v2 = m.v1, m.v2
        else:
            v1, v2 = self.velocity.update(x1, x2, applied, self._f_prev)
        acquired = estimate is not None and estimate.latched is not None
        if self.wait_for_estimate and not acquired:
            f = df = ddf = 0.0
        elif self.feedforward_source == "observer":
            f, df, ddf = obs.primary.lumped_force()
        elif self.feedforward_source == "estimate" and estimate is not None and estimate.latched is not None:
            f, df, ddf = estimate.latched.derivatives(t)
        else:
            f = df = ddf = 0.0
        self._f_prev = self.feedforward_used = f
        self.law.force(x1, v1, x2, v2, reference, f, df, ddf)
        u = self.law.unclipped
        if self.use_absorber and (acquired or not self.wait_for_estimate):
            u -= obs.absorber.lumped_force()[0]
        if self.resonant is not None and omega is not None:
            u += self.resonant.force(t, x1 - reference[0], omega)
        if not math.isfinite(u):
            u = applied if math.isfinite(applied) else 0.0
        lim = self.force_limit
        self.saturated = abs(u) > lim
        return max(-lim, min(lim, u))
