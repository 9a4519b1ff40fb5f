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

Control laws are plug-ins like drivers and estimators: the controller section's ``scheme`` names one
registered in the entry-point group ``avc_ros.control_laws`` (``chapter``, ``robust`` and
``excitation`` are avc_ros's own; a package of yours adds one without touching avc_ros). A law class
declares its own ``PARAMS``, may refuse a combination in :meth:`ControlLaw.validate`, and is built by
:meth:`ControlLaw.from_params` from its own parameters and a :class:`LawContext`; :func:`build_law`
does all three and wraps a law that says ``delay_compensated`` in :class:`DelayCompensated` when the
plant delays actuation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from .estimator import EstimatorStatus, HarmonicEstimate
from .flatness import FlatnessController
from .params import ConfigError, Param
from .plant import TwoDofParameters, TwoDofPlant
from .plugins import Context, Plugin, Registry
from .state import CartState

ENTRY_POINT_GROUP = "avc_ros.control_laws"

_ZERO = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LawContext(Context):
    """:class:`~avc_ros.core.plugins.Context` plus the controller section's own settings a law may use:
    the tracking-error poles ``zeta`` and ``omega_n`` (rad/s, section 6), the flatness law's ``form`` (eq. 10
    or the state form) and ``feedforward`` (whether the identified disturbance is fed forward, eq. 23)."""

    zeta: float = 0.7071
    omega_n: float = 10.0
    form: str = "state"
    feedforward: bool = True

    @classmethod
    def from_section(cls, section: dict, sample_period: float | None = None) -> LawContext:
        """The context of a controller section (``controller_node``'s parameters; the sample period its own
        unless given)."""
        from .scenario import model_parameters

        return cls(
            sample_period=float(section["sample_period"] if sample_period is None else sample_period),
            model=model_parameters(section),
            actuation_delay=int(section.get("actuation_delay", 0)),
            force_limit=float(section["force_limit"]),
            zeta=section["zeta"],
            omega_n=section["omega_n"],
            form=section["form"],
            feedforward=bool(section["feedforward"]),
        )


class ControlLaw(Plugin):
    """The interface (see the module docstring)."""

    name = "law"
    CONTEXT = LawContext
    #: the law's own parameters, declared on the controller node while it is selected
    PARAMS: ClassVar[dict[str, Param]] = {}
    #: True if :class:`DelayCompensated` may wrap the law (it takes one measurement per sample and its
    #: force acts from the sample on)
    delay_compensated: ClassVar[bool] = False
    #: True if the law takes ``actuation_delay`` as it is, unwrapped: it is told the force the plant applied
    #: (``applied``), so what it estimates from the force stays right, and its feedback holds with the command
    #: acting one sample later (measured by the law's author). A law that is neither refuses the delay.
    delay_tolerant: ClassVar[bool] = False

    feedforward_used = 0.0
    saturated = False
    force_limit = 0.0
    #: s after the sample at which the returned force starts to act; the caller evaluates ``reference`` at
    #: t + lead (0 here: the force acts from the sample on; :class:`DelayCompensated`: one sample period)
    lead = 0.0

    @classmethod
    def from_params(cls, params: dict, context: LawContext) -> ControlLaw:
        """A new law from its own parameters (every key of :attr:`PARAMS`) and the controller's context."""
        raise NotImplementedError(f"control law {cls.name!r} does not define from_params")

    @classmethod
    def validate(cls, params: dict, context: Context) -> None:
        """Refuses ``actuation_delay`` unless the law is :attr:`delay_compensated` or :attr:`delay_tolerant`; a
        subclass that overrides this calls it too."""
        if context.actuation_delay and not (cls.delay_compensated or cls.delay_tolerant):
            raise ConfigError(
                f"actuation_delay = {context.actuation_delay!r}: control law {cls.name!r} is neither delay-compensated "
                "nor delay-tolerant (scheme chapter is compensated, scheme robust tolerates it)"
            )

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

    name = "chapter"
    delay_compensated = True

    @classmethod
    def from_params(cls, params: dict, context: LawContext) -> CertaintyEquivalence:
        c = context
        law = FlatnessController(c.model, zeta=c.zeta, omega_n=c.omega_n, force_limit=c.force_limit, form=c.form)
        return cls(law, c.feedforward)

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
    (:class:`CertaintyEquivalence`). The robust law is not wrapped: it is delay-tolerant (its observers are told
    the force the plant applied, and its feedback holds with the delay: docs/robustness.md).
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


#: The control laws registered in ``avc_ros.control_laws``.
registry = Registry(ENTRY_POINT_GROUP, "control law", "scheme", ControlLaw, ConfigError)


def law_class(name: str) -> type[ControlLaw]:
    """The class registered as ``name``; raises ConfigError naming the registered ones."""
    return registry.get(name)


def law_params(cls: type[ControlLaw], section: dict) -> dict:
    """The law's own parameters out of a controller section (a key the section lacks takes its default)."""
    return {k: section.get(k, p.default) for k, p in cls.PARAMS.items()}


def build_law(section: dict, sample_period: float) -> ControlLaw:
    """The control law the controller section's ``scheme`` names (see the module docstring), validated and built
    from its own parameters and the section's :class:`LawContext`; with ``actuation_delay: 1`` wrapped in
    :class:`DelayCompensated` if the law is delay-compensated (a delay-tolerant one runs as it is). Raises ConfigError
    for an unknown law or a combination it refuses."""
    cls = law_class(section["scheme"])
    params, context = law_params(cls, section), LawContext.from_section(section, sample_period)
    try:
        cls.validate(params, context)
    except ConfigError as e:
        raise ConfigError(f"scheme = {section['scheme']!r}: {e}") from None
    law = cls.from_params(params, context)
    if context.actuation_delay and cls.delay_compensated:  # (a delay-tolerant law runs as it is)
        law = DelayCompensated(law, context.model, context.sample_period)
    return law
