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
"""

from __future__ import annotations

from .estimator import EstimatorStatus
from .flatness import FlatnessController
from .params import ConfigError, Param
from .state import CartState

_ZERO = (0.0, 0.0, 0.0)


class ControlLaw:
    """The interface (see the module docstring)."""

    feedforward_used = 0.0
    saturated = False
    force_limit = 0.0

    def force(self, t: float, state: CartState, reference, status: EstimatorStatus | None, applied: float) -> float:
        raise NotImplementedError

    def set_force_limit(self, limit: float) -> None:
        """A new |u| bound (N), at run time."""
        self.force_limit = float(limit)


class CertaintyEquivalence(ControlLaw):
    """Eq. (23): u from the flatness law with f_e, f_e', f_e'' of the latched estimate (zeros before there is
    one, or with ``feedforward`` off). Velocities are the measured ones."""

    def __init__(self, controller: FlatnessController, feedforward: bool = True):
        self.controller = controller
        self.feedforward = bool(feedforward)
        self.force_limit = controller.force_limit

    def set_force_limit(self, limit: float) -> None:
        self.force_limit = self.controller.force_limit = float(limit)

    def force(self, t: float, state: CartState, reference, status: EstimatorStatus | None, applied: float) -> float:
        latched = status.latched if (self.feedforward and status is not None) else None
        f, df, ddf = _ZERO if latched is None else latched.derivatives(t)
        self.feedforward_used = f
        x1, v1, x2, v2 = state
        u = self.controller.force(x1, v1, x2, v2, reference, f, df, ddf)
        self.saturated = self.controller.saturated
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


SCHEMES = ("chapter", "robust")


def scheme_params(scheme: str) -> dict[str, Param]:
    """The parameters of the control law ``scheme`` (beyond the controller section's own)."""
    if scheme == "chapter":
        return {}
    if scheme == "robust":
        from .robust import PARAMS

        return dict(PARAMS)
    raise ConfigError(f"scheme = {scheme!r}: no such control law (known: {', '.join(SCHEMES)})")


def build_law(section: dict, sample_period: float) -> ControlLaw:
    """The control law the controller section's ``scheme`` selects: ``chapter`` (eq. 23, certainty equivalence
    with the latched estimate) or ``robust`` (:class:`~avc_ros.core.robust.RobustController`)."""
    scheme = section["scheme"]
    if scheme == "chapter":
        return _chapter(section, sample_period)
    if scheme == "robust":
        return _robust(section, sample_period)
    raise ConfigError(f"scheme = {scheme!r}: no such control law (known: {', '.join(SCHEMES)})")
