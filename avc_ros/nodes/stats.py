"""Per-node bookkeeping: throttled logging, latency and rate statistics, the diagnostics message."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


def _emit(log: Callable[[str], None], text: str) -> None:
    """``log(text)`` from a line of its own per severity: rclpy keeps per-call-site state and raises ValueError
    ("Logger severity cannot be changed between calls") when one line logs at a second severity, as a shared
    throttle does when a node warns and later errs (the plant: a rejected command, then a travel fault)."""
    kind = getattr(log, "__name__", "")
    if kind == "error":
        log(text)
    elif kind in ("warning", "warn"):
        log(text)
    elif kind == "fatal":
        log(text)
    elif kind == "info":
        log(text)
    else:
        log(text)


class Throttle:
    """At most one message per ``period`` s (wall clock), counting what was suppressed."""

    def __init__(self, period: float = 1.0):
        self.period = period
        self._last = -math.inf
        self.suppressed = 0

    def __call__(self, log: Callable[[str], None], text: str) -> None:
        now = time.monotonic()
        if now - self._last >= self.period:
            extra = f" ({self.suppressed} more since the last report)" if self.suppressed else ""
            _emit(log, text + extra)
            self._last = now
            self.suppressed = 0
        else:
            self.suppressed += 1


@dataclass
class LatencyStats:
    """Latencies (s) of every sample, for a run's distribution; cheap per sample (a list append)."""

    values: list = field(default_factory=list)

    def add(self, seconds_: float) -> None:
        self.values.append(seconds_)

    def summary(self) -> dict:
        if not self.values:
            return {"count": 0, "p50": None, "p99": None, "max": None}
        a = np.asarray(self.values)
        p50, p99 = np.percentile(a, [50.0, 99.0])
        return {"count": int(a.size), "p50": float(p50), "p99": float(p99), "max": float(a.max())}


class RateMeter:
    """Achieved rate (Hz) of an event stream on the wall clock, over the last report interval and overall."""

    def __init__(self):
        self.count = 0
        self._first = None
        self._last_report = (time.monotonic(), 0)

    def tick(self) -> None:
        if self._first is None:
            self._first = time.monotonic()
        self.count += 1

    def recent(self) -> float:
        now = time.monotonic()
        t0, c0 = self._last_report
        self._last_report = (now, self.count)
        return (self.count - c0) / (now - t0) if now > t0 else 0.0

    def overall(self) -> float | None:
        if self._first is None or self.count < 2:
            return None
        span = time.monotonic() - self._first
        return (self.count - 1) / span if span > 0 else None


def diagnostic_array(node, name: str, level: int, message: str, values: dict):
    """A DiagnosticArray with one status; values become KeyValue strings (None -> "")."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="avc_ros")
    status.values = [KeyValue(key=k, value="" if v is None else _fmt(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    arr.status = [status]
    return arr


def _fmt(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)
