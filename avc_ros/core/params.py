"""Parameter declarations: a default (which fixes the type), a description with the unit, and a rule.

Plain Python, no rclpy, so that the core's estimators, the drivers and the node
schema (:mod:`avc_ros.config`) declare their parameters with one type and one
validator. The ROS nodes turn a :class:`Param` into a ``ParameterDescriptor``;
the offline tools check parameter files with :func:`check_value`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

#: characters of an error line shown at most: a 10 MB value in a parameter file is not echoed whole
ERROR_LINE_LIMIT = 1000


def error_line(text: str, limit: int = ERROR_LINE_LIMIT) -> str:
    """``text`` (an error message that may quote a user's value) cut to about ``limit`` characters: its start
    (the file, key and value) and its end (what was expected) are kept, the middle is left out and counted."""
    text = str(text)
    if len(text) <= limit:
        return text
    head, tail = text[: limit * 3 // 5], text[-(limit // 4) :]
    return f"{head} ... [{len(text) - len(head) - len(tail)} characters left out] ... {tail}"


class ConfigError(Exception):
    """A user mistake in a parameter file or an override; the message names file, key and value."""


@dataclass(frozen=True)
class Param:
    """One parameter: its default (which fixes its type), description with unit, and constraint.

    ``check`` is ``"positive"``, ``"nonnegative"`` or ``""`` (any finite value);
    ``choices`` lists the allowed strings; ``low`` and ``high`` bound a number
    (inclusive) where physics bounds it.
    """

    default: Any
    description: str
    check: str = ""
    choices: tuple = ()
    low: float | None = None
    high: float | None = None

    @property
    def kind(self) -> type:
        return type(self.default)

    def rule(self) -> str:
        """The constraint in words (for error messages and parameter descriptors)."""
        parts = []
        if self.choices:
            parts.append("one of " + ", ".join(self.choices))
        if self.check == "positive":
            parts.append("> 0")
        elif self.check == "nonnegative":
            parts.append(">= 0")
        if self.low is not None:
            parts.append(f">= {self.low:g}")
        if self.high is not None:
            parts.append(f"<= {self.high:g}")
        return " and ".join(parts)


def check_value(spec: Param, name: str, value: Any, where: str) -> Any:
    """Validate ``value`` of the parameter ``name`` against ``spec``; return it converted (int -> float
    where a float is expected). Raises ConfigError naming ``where``, the parameter and the value."""
    kind = spec.kind
    label = f"{where}: {name} = {value!r}"
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{label}: expected true or false")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{label}: expected a string")
        if spec.choices and value not in spec.choices:
            raise ConfigError(f"{label}: expected one of {', '.join(spec.choices)}")
        return value
    if isinstance(value, str):  # ROS reads 1e-3 as a double; PyYAML leaves it a string
        try:
            value = float(value) if kind is float else int(value)
        except ValueError:
            raise ConfigError(f"{label}: expected a number") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{label}: expected a number")
    if kind is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise ConfigError(f"{label}: expected an integer")
            value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{label}: must be finite")
    if spec.check == "positive" and not value > 0:
        raise ConfigError(f"{label}: must be > 0")
    if spec.check == "nonnegative" and not value >= 0:
        raise ConfigError(f"{label}: must be >= 0")
    if spec.low is not None and not value >= spec.low:
        raise ConfigError(f"{label}: must be >= {spec.low:g}")
    if spec.high is not None and not value <= spec.high:
        raise ConfigError(f"{label}: must be <= {spec.high:g}")
    return value


def defaults(params: dict[str, Param]) -> dict[str, Any]:
    """name -> default of a parameter table."""
    return {k: p.default for k, p in params.items()}
