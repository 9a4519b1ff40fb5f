"""Declaring a node's parameters from the schema (:data:`avc_ros.config.SCHEMA`), its plug-in's included."""

from __future__ import annotations

from ..config import PLUGINS, SCHEMA, ConfigError, plugin_params
from ..core.params import Param, check_value


def descriptor(spec: Param):
    """The ParameterDescriptor of one parameter: its description (with the unit) and its rule."""
    from rcl_interfaces.msg import ParameterDescriptor

    rule = spec.rule()
    text = spec.description + (f"; {rule}" if rule else "")
    # dynamic typing, so that a wrong type in a parameter file reaches check_value, whose message names the
    # parameter and the value
    return ParameterDescriptor(description=text, dynamic_typing=True)


def declare_section(node, section: str) -> dict:
    """Declare every parameter of ``section`` (and of the plug-in it selects) on ``node``; return the checked
    values. Raises ConfigError naming the node, the parameter and the value."""
    where = f"node {node.get_name()}"
    values = {}

    def declare(table: dict[str, Param]) -> None:
        for key, spec in table.items():
            value = node.declare_parameter(key, spec.default, descriptor(spec)).value
            values[key] = check_value(spec, f"{section}.{key}", value, where)

    declare(SCHEMA[section])
    selector = PLUGINS.get(section)
    if selector:
        try:
            extra = plugin_params(section, values[selector])
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None
        declare({k: v for k, v in extra.items() if k not in SCHEMA[section]})
    return values
