"""Control laws: what the controller node calls once per sample, and what the offline loop calls.

A control law has one per-sample call::

    u = law.force(t, state, reference, status, applied)

with the measured :class:`~avc_ros.core.state.CartState`, L* and its four
derivatives at t (eq. 24), the estimator's :class:`~avc_ros.core.estimator.EstimatorStatus`
after the previous sample (or None), and the force (N) the plant applied since the previous
sample. It returns u (N), finite and within the force limit, and keeps
``feedforward_used`` (the f_e, N, it fed forward) and ``saturated`` for the record.

:class:`CertaintyEquivalence` is the chapter's controller, eq. (23): the flatness law of
eqs. (10)-(13) with the latched harmonic estimate fed forward.
:class:`~avc_ros.core.robust.RobustController` adds velocity estimation and disturbance
observers (issue 11).
:class:`DelayCompensated` wraps a law for a plant with a one-sample actuation delay (``actuation_delay: 1``).
"""

from __future__ import annotations

import math

from .estimator import EstimatorStatus, HarmonicEstimate
from .flatness import FlatnessController
from .params import ConfigError, Param
from .plant import TwoDofParameters, TwoDofPlant
from .state import CartState

_ZERO = (0.0, 0.0, 0.0)


class ControlLaw:
    """The interface (see the module docstring)."""

    feedforward_used = 0.0
    saturated = False
    force_limit = 0.0
    #: s after the sample at which the returned force starts to act; the caller evaluates ``reference`` at
    #: t + lead (0 here: the force acts from the sample on; :class:`DelayCompensated`: one sample period)
    lead = 0.0

    def force(self, t: float, state: CartState, reference, status: EstimatorStatus | None, applied: float) -> float:
        raise NotImplementedError

    def set_force_limit(self, limit: float) -> None:
        """A new |u| bound (N), at run time."""
        self.force_limit = float(limit)

    def set_poles(self, zeta: float, omega_n: float) -> None:
        """New tracking-error poles (``zeta``, ``omega_n`` in rad/s of section 6), at run time."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget what the law remembers of earlier samples (the state stream's time base moved)."""

    @property
    def counters(self) -> dict[str, int]:
        """Counts of the law's own events, for the controller's diagnostics (none here)."""
        return {}


class CertaintyEquivalence(ControlLaw):
    """Eq. (23): u from the flatness law with f_e, f_e', f_e'' of the latched estimate (zeros before there is
    one, or with ``feedforward`` off). Velocities are the measured ones."""

    def __init__(self, controller: FlatnessController, feedforward: bool = True):
        self.controller = controller
        self.feedforward = bool(feedforward)
        self.force_limit = controller.force_limit

    def set_force_limit(self, limit: float) -> None:
        self.force_limit = self.controller.force_limit = float(limit)

    def set_poles(self, zeta: float, omega_n: float) -> None:
        self.controller.set_poles(zeta, omega_n)

    def force(self, t: float, state: CartState, reference, status: EstimatorStatus | None, applied: float) -> float:
        latched = status.latched if (self.feedforward and status is not None) else None
        f, df, ddf = _ZERO if latched is None else latched.derivatives(t)
        self.feedforward_used = f
        x1, v1, x2, v2 = state
        u = self.controller.force(x1, v1, x2, v2, reference, f, df, ddf)
        self.saturated = self.controller.saturated
        return u


class _Feedforward:
    """The latched estimate as a disturbance f_e(t) (N) for the model's integrator; zero without one."""

    def __init__(self):
        self.estimate: HarmonicEstimate | None = None

    def force(self, t: float) -> float:
        e = self.estimate
        if e is None:
            return 0.0
        s = e.omega * (t - e.t_ref)
        return e.a * math.sin(s) + e.b * math.cos(s)


class DelayCompensated(ControlLaw):
    """A control law for a plant that applies the command of sample k over [t_{k+1}, t_{k+2}] (zero-order hold;
    ``actuation_delay: 1``), by one-step prediction.

    At sample k the plant is already committed to the force u_{k-1} over [t_k, t_{k+1}] (the command this
    wrapper returned at sample k-1; 0 at k = 0, as the plant applies zero force over [t_0, t_1]). The
    wrapper predicts the state at t_{k+1} from the measured x_k with the controller's model: one step of the
    plant's own integrator (:meth:`avc_ros.core.plant.TwoDofPlant.step`, classical RK4 with ``substeps``
    stages per sample, the cubic springs included, u_{k-1} held) under the disturbance the inner law feeds
    forward, f_e(t) of the latched estimate (zero before there is one or with ``feedforward`` off). It then
    evaluates the inner law at t_{k+1} on the predicted state: ``inner.force(t_{k+1}, x_pred, reference,
    status, u_{k-1})``, so that the feed-forward is f_e(t_{k+1}); the caller evaluates ``reference`` (L* and
    its four derivatives) at t + :attr:`lead` = t_{k+1}. The returned u_k is the force for [t_{k+1}, t_{k+2}].

    With the model, the integrator and the disturbance estimate exact, the prediction equals the plant's
    next state to rounding, and the loop computes what the undelayed loop would with the state at t_{k+1}.
    What the plant really applies over [t_k, t_{k+1}] is assumed to be the command returned at k-1: a command
    the plant received late, clipped or slew-limited differently makes the prediction off by that difference
    for one sample. ``applied`` (the force over [t_{k-1}, t_k] that the state reports) is not needed.

    Velocities missing from the measurement are taken as 0, as the inner law would. For the chapter's law
    (:class:`CertaintyEquivalence`); the robust law's observers take one measurement per sample and are not
    wrapped (the configuration refuses ``scheme: robust`` with the delay).
    """

    def __init__(self, law: ControlLaw, model: TwoDofParameters, sample_period: float, substeps: int = 1):
        self.law = law
        self.h = float(sample_period)
        self.lead = self.h
        self._disturbance = _Feedforward()
        self._model = TwoDofPlant(model, self._disturbance, substeps=substeps)
        self.force_limit = law.force_limit
        self.pending = 0.0  # u_{k-1}: the force the plant applies over [t_k, t_{k+1}] (N)
        self.predicted: CartState | None = None  # the newest prediction, x at t_{k+1}

    def set_force_limit(self, limit: float) -> None:
        self.law.set_force_limit(limit)
        self.force_limit = self.law.force_limit

    def set_poles(self, zeta: float, omega_n: float) -> None:
        self.law.set_poles(zeta, omega_n)

    @property
    def counters(self) -> dict[str, int]:
        return self.law.counters

    def reset(self) -> None:
        self.pending = 0.0
        self.predicted = None
        self.law.reset()

    def predict(self, t: float, state: CartState, force: float, estimate: HarmonicEstimate | None) -> CartState:
        """The state at t + h (m, m/s) from the state at t under ``force`` (N) held over [t, t + h] and the
        disturbance f_e(t) of ``estimate`` (None: zero)."""
        model = self._model
        self._disturbance.estimate = estimate
        model.state = state.with_velocities()
        model.t = t
        return model.step(force, self.h)

    def force(self, t: float, state: CartState, reference, status: EstimatorStatus | None, applied: float) -> float:
        feedforward = getattr(self.law, "feedforward", True)
        latched = status.latched if (feedforward and status is not None) else None
        u_prev = self.pending
        self.predicted = self.predict(t, state, u_prev, latched)
        u = self.law.force(t + self.h, self.predicted, reference, status, u_prev)
        self.feedforward_used = self.law.feedforward_used
        self.saturated = self.law.saturated
        if math.isfinite(u):  # a non-finite force is never sent, so the plant keeps the previous one
            self.pending = u
        return u


def _chapter(section: dict, h: float) -> ControlLaw:
    from .scenario import build_controller

    return CertaintyEquivalence(build_controller(section), section["feedforward"])


def _robust(section: dict, h: float) -> ControlLaw:
    from .robust import RobustController
    from .scenario import model_parameters

    return RobustController(
        model_parameters(section),
        h,
        section,
        zeta=section["zeta"],
        omega_n=section["omega_n"],
        force_limit=section["force_limit"],
    )


SCHEMES = ("chapter", "robust", "excitation")


def scheme_params(scheme: str) -> dict[str, Param]:
    """The parameters of the control law ``scheme`` (beyond the controller section's own)."""
    if scheme == "chapter":
        return {}
    if scheme == "robust":
        from .robust import PARAMS

        return dict(PARAMS)
    if scheme == "excitation":
        from .excitation import PARAMS as EXCITATION

        return dict(EXCITATION)
    raise ConfigError(f"scheme = {scheme!r}: no such control law (known: {', '.join(SCHEMES)})")


def build_law(section: dict, sample_period: float) -> ControlLaw:
    """The control law the controller section's ``scheme`` selects: ``chapter`` (eq. 23, certainty equivalence
    with the latched estimate), ``robust`` (:class:`~avc_ros.core.robust.RobustController`) or ``excitation``
    (:class:`~avc_ros.core.excitation.Excitation`, the signal of ``avc identify-plant``); with
    ``actuation_delay: 1`` the chapter's law wrapped in :class:`DelayCompensated`."""
    scheme = section["scheme"]
    delay = section.get("actuation_delay", 0)
    if delay and scheme != "chapter":
        raise ConfigError(f"scheme = {scheme!r}: actuation_delay = {delay} is compensated for scheme chapter only")
    if scheme == "chapter":
        law = _chapter(section, sample_period)
        if delay:
            from .scenario import model_parameters

            law = DelayCompensated(law, model_parameters(section), sample_period)
        return law
    if scheme == "robust":
        return _robust(section, sample_period)
    if scheme == "excitation":
        from .excitation import Excitation

        return Excitation(section, sample_period)
    raise ConfigError(f"scheme = {scheme!r}: no such control law (known: {', '.join(SCHEMES)})")
