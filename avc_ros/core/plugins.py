"""Plug-ins found by name: the classes registered in an entry-point group, one group per role.

Plant drivers (``avc_ros.drivers``), disturbance estimators (``avc_ros.estimators``) and control
laws (``avc_ros.control_laws``) are all found this way; a third-party package adds one without
touching avc_ros::

    [project.entry-points."avc_ros.control_laws"]
    my_law = "my_package.law:MyLaw"

:data:`BUILTINS` is the one table of the plug-ins avc_ros ships: ``setup.py`` registers exactly
these entry points (it reads this file without importing the package), and a registry falls back
on it only when avc_ros runs from a source tree that was never installed.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, fields
from typing import Any, ClassVar

#: entry-point group -> plug-in name -> "module:Class": the built-ins (see the module docstring)
BUILTINS: dict[str, dict[str, str]] = {
    "avc_ros.drivers": {
        "sim": "avc_ros.drivers.sim:SimDriver",
        "udp": "avc_ros.drivers.udp:UdpDriver",
    },
    "avc_ros.estimators": {
        "algebraic": "avc_ros.core.harmonic:AlgebraicEstimator",
        "algebraic_tracking": "avc_ros.core.tracking:AlgebraicTrackingEstimator",
        "algebraic_ekf": "avc_ros.core.refine:ModelTrackingEstimator",
        "anf": "avc_ros.core.peers.anf:AdaptiveNotchEstimator",
        "rls_ar": "avc_ros.core.peers.rls_ar:RlsArEstimator",
        "sdft": "avc_ros.core.peers.sdft:SlidingDftEstimator",
        "ekf": "avc_ros.core.peers.ekf:ExtendedKalmanEstimator",
    },
    "avc_ros.control_laws": {
        "chapter": "avc_ros.core.control:CertaintyEquivalence",
        "robust": "avc_ros.core.robust:RobustController",
        "excitation": "avc_ros.core.excitation:Excitation",
    },
}


def load_target(target: str):
    """The object a ``"module:attribute"`` string names (an entry point's value), imported."""
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class Context:
    """What a plug-in is told about the loop besides its own parameters (SI units).

    ``sample_period``: h (s); ``model``: the node's plant model (a
    :class:`~avc_ros.core.plant.TwoDofParameters`, Table 1 values); ``actuation_delay``: samples
    between a command and the force it sets (0 or 1, the plant's ``actuation_delay``);
    ``force_limit``: the |u| bound (N) of the node's section, ``inf`` where it has none.
    """

    sample_period: float
    model: Any
    actuation_delay: int = 0
    force_limit: float = float("inf")

    @classmethod
    def from_section(cls, section: dict) -> Context:
        """The context of a node section (its ``sample_period``, model, ``actuation_delay`` and ``force_limit``,
        the last two at 0 and ``inf`` where the section has none)."""
        from .scenario import model_parameters

        return cls(
            sample_period=float(section["sample_period"]),
            model=model_parameters(section),
            actuation_delay=int(section.get("actuation_delay", 0)),
            force_limit=float(section.get("force_limit", float("inf"))),
        )


@dataclass(frozen=True)
class DriverContext(Context):
    """:class:`~avc_ros.core.plugins.Context` plus what the plant node tells its driver besides the driver's own
    parameters: ``travel_limits`` (m): the plant node's ``x1_limit`` and ``x2_limit`` (0 = none), which the host
    enforces; a simulation may act on them too (the ``sim`` driver's travel brake)."""

    travel_limits: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_section(cls, section: dict) -> DriverContext:
        """The context of a ``plant_node`` section: its sample period, model, actuation delay, force limit and
        travel limits."""
        base = Context.from_section(section)
        return cls(
            **{f.name: getattr(base, f.name) for f in fields(Context)},
            travel_limits=(float(section.get("x1_limit", 0.0)), float(section.get("x2_limit", 0.0))),
        )


class Plugin:
    """What every plug-in class has, whatever its role: a ``name``, its own ``PARAMS`` (name ->
    :class:`~avc_ros.core.params.Param`, declared on the hosting node next to the node's schema) and
    :meth:`validate`."""

    name: ClassVar[str] = "plugin"
    PARAMS: ClassVar[dict] = {}
    #: the type of the context :meth:`validate` and the plug-in are given, built by its ``from_section``
    CONTEXT: ClassVar[type] = Context

    @classmethod
    def validate(cls, params: dict, context: Context) -> None:
        """Refuse a combination of ``params`` (every key of :attr:`PARAMS`, checked one by one already) and
        ``context`` that cannot run: raise :class:`~avc_ros.core.params.ConfigError` with a message that starts
        with the offending key (``"weight_power = 2: ..."``); the caller prefixes the file and the section.
        The default accepts everything."""


def own_params(cls: type[Plugin], params: dict) -> dict:
    """The plug-in's own parameters out of ``params`` (a node section, or any mapping): every key of its
    ``PARAMS``, at its default where ``params`` lacks it, and nothing else (as ros2_control hands a plug-in only its
    own ``<param>`` map)."""
    return {k: params.get(k, spec.default) for k, spec in cls.PARAMS.items()}


_ENTRY_POINTS: dict[tuple, object] = {}  # sys.path -> importlib.metadata.entry_points() found on it


class Registry:
    """The classes of one entry-point ``group`` that subclass ``base``.

    Its built-ins are :data:`BUILTINS` ``[group]`` (found also in a source tree that is not
    installed); ``selector`` is the parameter that names a plug-in (for messages); ``error`` the
    exception type raised for an unknown or broken one.
    """

    def __init__(self, group: str, kind: str, selector: str, base: type, error: type):
        self.group, self.kind, self.selector, self.base = group, kind, selector, base
        self.builtins, self.error = BUILTINS[group], error

    def available(self) -> dict[str, object]:
        """name -> entry point (or "module:Class") of every registered plug-in.

        Remembered per ``sys.path`` (a look-up scans every installed distribution, 20 ms; a command asks about
        ten times): a package installed into a directory already on the path while the process runs is seen by
        the next process."""
        import sys

        path = tuple(sys.path)
        if path not in _ENTRY_POINTS:  # one scan for every group
            from importlib.metadata import entry_points  # 20 ms to import: not before a plug-in is looked up

            _ENTRY_POINTS.clear()
            _ENTRY_POINTS[path] = entry_points()
        found: dict[str, object] = {ep.name: ep for ep in _ENTRY_POINTS[path].select(group=self.group)}
        for name, target in self.builtins.items():
            found.setdefault(name, target)
        return found

    def get(self, name: str) -> type:
        """The class registered as ``name``; raises ``error`` naming the registered ones."""
        known = self.available()
        if name not in known:
            raise self.error(
                f"{self.selector} = {name!r}: no such {self.kind} (registered: {', '.join(sorted(known))})"
            )
        ep = known[name]
        try:
            if isinstance(ep, str):
                cls = load_target(ep)
            else:
                cls = ep.load()
        except Exception as e:  # a broken third-party package: say which and why
            raise self.error(f"{self.selector} = {name!r}: cannot load {ep}: {e}") from None
        if not (isinstance(cls, type) and issubclass(cls, self.base)):
            where = f"{self.base.__module__}.{self.base.__name__}"
            raise self.error(f"{self.selector} = {name!r}: {cls} is not an {where}")
        return cls

    def params(self, name: str) -> dict:
        """The parameters the plug-in ``name`` declares (its ``PARAMS``); raises ``error`` for an unknown one."""
        return dict(self.get(name).PARAMS)
