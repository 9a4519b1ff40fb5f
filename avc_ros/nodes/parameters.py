"""A node's parameters from the schema (:data:`avc_ros.config.SCHEMA`), its plug-in's included.

Each parameter is declared with a full ``ParameterDescriptor``: its type (fixed
by the schema's default), the description with its unit, the rule in words
(``additional_constraints``), a floating-point or integer range where the schema
bounds the value, and ``read_only`` unless the node applies a change at run
time (the node's ``RUNTIME`` keys).

One validator, :func:`avc_ros.core.params.check_value`, checks the start-up
values (parameter files, ``-p``) and every run-time set: :class:`SchemaParameters`
answers a bad ``set_parameters`` request (what ``ros2 param set`` sends) with
``successful=false`` and a reason naming the node, the parameter, the value and
the rule, before rclpy's own descriptor checks (whose messages name neither the
value nor the rule); it converts an integer to a double where the schema wants
one (``ros2 param set /plant_node force_limit 5`` sends an integer), and the same
check runs again in an on-set callback for sets that do not come through the
services. An accepted set updates ``node.p`` and calls
``node.apply_parameters(changed)``. A safety limit in the node's ``TIGHTEN_ONLY`` may be
set tighter than its start-up value, never looser (refused, naming the start-up limit).
Every accepted set is published on ``/parameter_events`` (rclpy), which the recorder records.
"""

from __future__ import annotations

import math

from ..config import PLUGINS, SCHEMA, ConfigError, section_schema
from ..core.params import Param, check_value
from ..drivers.safety import NO_LIMIT_AT_ZERO, looser

_INT64_MAX = 2**63 - 1


def descriptor(spec: Param, name: str = "", read_only: bool = True):
    """The ParameterDescriptor of one parameter: type, description (with the unit), rule, range, read_only."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

    types = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER}
    types.update({float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING})
    rule = spec.rule()
    d = ParameterDescriptor(
        name=name,
        type=types[spec.kind],
        description=spec.description + (f"; {rule}" if rule else ""),
        additional_constraints=rule,
        read_only=read_only,
    )
    low, high = bounds(spec)
    if spec.kind is float and (low is not None or high is not None):
        d.floating_point_range = [
            FloatingPointRange(
                from_value=-math.inf if low is None else float(low),
                to_value=math.inf if high is None else float(high),
                step=0.0,
            )
        ]
    elif spec.kind is int and (low is not None or high is not None):
        d.integer_range = [
            IntegerRange(
                from_value=-_INT64_MAX - 1 if low is None else math.ceil(low),
                to_value=_INT64_MAX if high is None else math.floor(high),
                step=0,
            )
        ]
    return d


def bounds(spec: Param) -> tuple[float | None, float | None]:
    """The inclusive range of a number the schema constrains (``positive`` is ``> 0``: an integer's range
    starts at 1, a double's at 0, whose exclusion the validator and the rule text state)."""
    low = spec.low
    if spec.check in ("positive", "nonnegative"):
        floor = 1 if (spec.check == "positive" and spec.kind is int) else 0
        low = floor if low is None else max(low, floor)
    return low, spec.high


def section_params(node, section: str, values: dict | None = None) -> dict[str, Param]:
    """The parameters of ``section`` with those of the plug-in its selector names (from ``values``; without,
    the schema's alone), merged as :func:`avc_ros.config.section_schema` merges them for ``load_config``: a
    plug-in that re-declares a key of the schema gets its own declaration, offline and in the node alike."""
    selector = PLUGINS.get(section)
    if not selector or values is None:
        return dict(SCHEMA[section])
    try:
        return section_schema(section, values[selector])
    except ConfigError as e:
        raise ConfigError(f"node {node.get_name()}: {e}") from None


def declare_section(node, section: str, runtime=frozenset()) -> dict:
    """Declare every parameter of ``section`` (and of the plug-in it selects) on ``node``; return the checked
    values. Raises ConfigError naming the node, the parameter and the value. ``runtime``: the keys the node
    applies at run time (the others are read-only).

    The start-up value (parameter file, ``-p``) is checked by the schema before it is typed, so that an integer
    where a double is wanted is taken and a wrong type is reported naming the parameter and the value: each
    parameter is first declared with dynamic typing (rclpy hands it the override), checked, and then given its
    typed descriptor (``set_descriptor``) with the checked value. The plug-in selector comes first, so that the
    selected plug-in's declarations are the ones declared."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.parameter import Parameter

    where = f"node {node.get_name()}"
    values = {}

    def declare(table: dict[str, Param]) -> None:
        for key, spec in table.items():
            raw = node.declare_parameter(key, spec.default, ParameterDescriptor(dynamic_typing=True)).value
            value = check_value(spec, f"{section}.{key}", raw, where)
            d = descriptor(spec, key, read_only=key not in runtime)
            node.set_descriptor(key, d, Parameter(key, value=value).get_parameter_value())
            values[key] = value

    selector = PLUGINS.get(section)
    if selector:
        declare({selector: SCHEMA[section][selector]})
    declare({k: v for k, v in section_params(node, section, values if selector else None).items() if k not in values})
    return values


class SchemaParameters:
    """Mix-in for an rclpy Node whose parameters were declared by :func:`declare_section`: run-time sets are
    checked by the schema, converted to its types and applied (see the module docstring).

    Call :meth:`watch_parameters` after ``declare_section``; override :meth:`apply_parameters`.
    """

    #: safety limits (:class:`avc_ros.drivers.safety.SafetyLimits` fields) a run-time set may only tighten:
    #: never looser than the start-up value (:func:`avc_ros.drivers.safety.looser`)
    TIGHTEN_ONLY: frozenset = frozenset()

    def watch_parameters(self, section: str, values: dict) -> None:
        self._section = section
        self._start = dict(values)  # the start-up values: what a tighten-only limit may not exceed
        self._specs = section_params(self, section, values)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)

    def check_parameter(self, name: str, value):
        """(checked value, "") or (None, reason) for a run-time set of ``name``."""
        spec = self._specs.get(name)
        if spec is None:
            return value, ""  # not the schema's (use_sim_time): rclpy's rules
        where = f"node {self.get_name()}"
        try:
            value = check_value(spec, f"{self._section}.{name}", value, where)
        except ConfigError as e:
            return None, str(e)
        if self.describe_parameter(name).read_only and value != self.get_parameter(name).value:
            return None, f"{where}: {self._section}.{name} = {value!r}: read-only (takes effect at start-up only)"
        if name in self.TIGHTEN_ONLY and looser(name, value, self._start[name]):
            none = " (no limit)" if value == 0 and name in NO_LIMIT_AT_ZERO else ""
            return None, (
                f"{where}: {self._section}.{name} = {value!r}{none}: looser than the start-up limit "
                f"{self._start[name]!r} (a safety limit may be tightened at run time, never loosened)"
            )
        return value, ""

    def set_parameters_atomically(self, parameter_list):
        """What the ``set_parameters`` and ``set_parameters_atomically`` services call."""
        from rcl_interfaces.msg import SetParametersResult
        from rclpy.parameter import Parameter

        checked = []
        for p in parameter_list:
            if p.type_ == Parameter.Type.NOT_SET or not self.has_parameter(p.name):
                checked.append(p)  # rclpy answers these (undeclared, cannot be undeclared)
                continue
            value, why = self.check_parameter(p.name, p.value)
            if why:
                self.get_logger().warning(f"refused: {why}")
                return SetParametersResult(successful=False, reason=why)
            checked.append(Parameter(p.name, value=value) if value is not p.value else p)
        return super().set_parameters_atomically(checked)

    def set_parameters(self, parameter_list):
        return [self.set_parameters_atomically([p]) for p in parameter_list]

    def _on_set(self, parameter_list):
        from rcl_interfaces.msg import SetParametersResult

        for p in parameter_list:
            if p.name in self._specs:
                _, why = self.check_parameter(p.name, p.value)
                if why:
                    return SetParametersResult(successful=False, reason=why)
        return SetParametersResult(successful=True)

    def _post_set(self, parameter_list) -> None:
        changed = {p.name: p.value for p in parameter_list if p.name in self._specs and p.value != self.p.get(p.name)}
        if not changed:
            return
        self.p.update(changed)
        self.get_logger().info("parameters set: " + ", ".join(f"{k} = {v!r}" for k, v in changed.items()))
        self.apply_parameters(changed)

    def apply_parameters(self, changed: dict) -> None:
        """Make the changed run-time parameters (already in ``self.p``) take effect."""
