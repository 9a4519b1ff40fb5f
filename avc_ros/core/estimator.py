"""The estimator interface: what the identifier node hosts, whichever method estimates the disturbance.

In the manner of the plant drivers (:mod:`avc_ros.drivers.base`), a disturbance
estimator is a small class with a fixed interface, its own parameters and a
name under which it is registered::

    est = load("algebraic")(model, sample_period, params)
    for t, state, applied in samples:
        est.update(t, state, applied)     # one sample: positions (m), velocities (m/s), force (N)
        f, df, ddf = est.feedforward(t)   # certainty-equivalence feed-forward of eq. (23)
        status = est.status()             # omega, F0, phase now; valid; stage; the latched estimate
    est.restart()                         # identify afresh from the next sample

``latched`` (in the status) is what a controller feeds forward: an estimate the
method stands behind. ``omega``, ``amplitude`` and ``phase`` are its current
best values, which may be running values that are not (yet) trusted; ``valid``
says whether this sample's running value was valid. No method may return NaN or
inf in either.

Estimators are found by name: the built-ins ``algebraic`` (the chapter's
section 4 identifier, the default), ``algebraic_tracking`` (that identifier for
acquisition, then a receding-window algebraic tracker on the lumped primary force:
:mod:`avc_ros.core.tracking`), ``algebraic_ekf`` (the same acquisition polished by an
output-error fit with the applied force known, then an extended Kalman filter, and the
tracker wherever the positions refute the model: :mod:`avc_ros.core.refine`), the peers of
docs/peers.md, and any installed package that registers a class in the entry-point group
``avc_ros.estimators``::

    [project.entry-points."avc_ros.estimators"]
    my_anf = "my_package.anf:AdaptiveNotch"

A class declares its parameters in ``PARAMS`` (name -> :class:`~avc_ros.core.params.Param`);
the identifier node declares them next to its own, and parameter files set them
in the ``identifier_node`` section like any other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

from .params import ConfigError, Param
from .plant import TwoDofParameters
from .plugins import Context, Plugin, Registry, own_params
from .state import CartState

ENTRY_POINT_GROUP = "avc_ros.estimators"

#: Stages an estimator reports, in the order of their codes on the wire (``stage`` field of the estimate).
STAGES = ("waiting", "frequency", "amplitude", "locked", "tracking")
WAITING, FREQUENCY, AMPLITUDE, LOCKED, TRACKING = STAGES


def wrap_angle(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@dataclass(frozen=True)
class HarmonicEstimate:
    """f_e(t) = a sin(omega (t - t_ref)) + b cos(omega (t - t_ref)), in N, rad/s and s."""

    omega: float
    a: float
    b: float
    t_ref: float

    @property
    def amplitude(self) -> float:
        """F0_e (N)."""
        return math.hypot(self.a, self.b)

    @property
    def phase(self) -> float:
        """Phase (rad) at t = 0, so that f_e(t) = F0_e sin(omega_e t + phase)."""
        return wrap_angle(math.atan2(self.b, self.a) - self.omega * self.t_ref)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        """f_e, f_e', f_e'' at time t (certainty-equivalence feed-forward of eq. 23)."""
        w = self.omega
        arg = w * (t - self.t_ref)
        s, c = math.sin(arg), math.cos(arg)
        f = self.a * s + self.b * c
        return f, w * (self.a * c - self.b * s), -w * w * f


class EstimatorStatus(NamedTuple):
    """What an estimator reports after a sample (the fields of the estimate message).

    omega (rad/s), amplitude (N), phase (rad, at t = 0): current best values;
    valid: this sample's running estimate was valid; stage: one of :data:`STAGES`;
    latched: the estimate a controller feeds forward, or None; restarts: how
    often identification started afresh.

    Immutable, made at every sample: a named tuple (0.4 us to make, where a frozen dataclass took 2.7).
    """

    omega: float = 0.0
    amplitude: float = 0.0
    phase: float = 0.0
    valid: bool = False
    stage: str = WAITING
    latched: HarmonicEstimate | None = None
    restarts: int = 0


def status_problem(status: EstimatorStatus) -> str:
    """'' if ``status`` can be published as the estimate message (its numbers finite, its stage one of
    :data:`STAGES`, its restarts a count, a latched estimate finite), else what is wrong with it. The identifier
    node checks every status with it, and ``avc conformance --estimator`` each status of its runs."""
    if status.stage not in STAGES:
        return f"stage {status.stage!r} is not one of {', '.join(STAGES)}"
    for name in ("omega", "amplitude", "phase"):
        v = getattr(status, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return f"{name} = {v!r}"
    if isinstance(status.restarts, bool) or not isinstance(status.restarts, int) or status.restarts < 0:
        return f"restarts = {status.restarts!r}"
    e = status.latched
    if e is not None and not all(math.isfinite(v) for v in (e.omega, e.a, e.b, e.t_ref)):
        return f"latched estimate {e}"
    return ""


class Estimator(Plugin):
    """Base class of the disturbance estimators; subclasses implement ``update`` and ``status``.

    Parameters
    ----------
    model:
        The plant model the method may use (Table 1 values).
    sample_period:
        h (s); samples arrive on the grid t0 + k h, with possible gaps.
    params:
        The identifier node's parameters: at least every key of ``PARAMS``.
    """

    name: ClassVar[str] = "estimator"
    #: The method's own parameters (declared on the identifier node).
    PARAMS: ClassVar[dict[str, Param]] = {}

    def __init__(self, model: TwoDofParameters, sample_period: float, params: dict):
        self.model = model
        self.h = float(sample_period)

    @classmethod
    def validate(cls, params: dict, context: Context) -> None:
        """Refuses ``omega_max <= omega_min`` where the method has both; a subclass that overrides this calls
        it too."""
        if "omega_max" in params and not params["omega_max"] > params.get("omega_min", 0.0):
            raise ConfigError(f"omega_max = {params['omega_max']!r}: must exceed omega_min")

    def update(self, t: float, state: CartState, applied: float | None = None) -> None:
        """Feed the measurement at time t (s) and the force (N) the actuator applied since the last one."""
        raise NotImplementedError

    def status(self) -> EstimatorStatus:
        """The estimate after the last sample."""
        raise NotImplementedError

    def restart(self) -> None:
        """Identify afresh from the next sample on (the latched estimate may be kept meanwhile)."""

    @property
    def counters(self) -> dict[str, int]:
        """Event counts for the node's diagnostics (gaps, fills, latches, ...)."""
        return {}

    def feedforward(self, t: float) -> tuple[float, float, float]:
        """f_e, f_e', f_e'' (N, N/s, N/s^2) at time t from the latched estimate; zeros before there is one."""
        est = self.status().latched
        return (0.0, 0.0, 0.0) if est is None else est.derivatives(t)


#: The estimators registered in ``avc_ros.estimators``: the chapter's, its tracking refinement
#: (:mod:`avc_ros.core.tracking`) and the peers of docs/peers.md, plus any installed.
registry = Registry(ENTRY_POINT_GROUP, "estimator", "method", Estimator, ConfigError)
#: The built-in estimators (``method`` -> "module:Class"), :data:`avc_ros.core.plugins.BUILTINS`' entry.
BUILTINS = registry.builtins


def available() -> dict[str, object]:
    """name -> entry point (or "module:Class") of every registered estimator."""
    return registry.available()


def estimator_class(name: str) -> type[Estimator]:
    """The class registered as ``name``; raises ConfigError naming the registered ones."""
    return registry.get(name)


def load(name: str, model: TwoDofParameters, sample_period: float, params: dict) -> Estimator:
    """A new estimator of the method ``name``: the model and the sample period (s) are its context, and it receives
    only its own parameters out of ``params`` (:func:`own_params`)."""
    cls = estimator_class(name)
    return cls(model, sample_period, own_params(cls, params))
