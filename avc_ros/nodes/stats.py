"""Per-node bookkeeping: throttled logging, latency and rate statistics, the diagnostics message."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from ..stamps import parts_of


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


class LatencyStats:
    """Latencies (s) of a run's samples in fixed memory: count, max and quantiles from a histogram.

    The bins are logarithmic, ``RATIO`` wide (0.5 %) from 1 us up, so a reported quantile is within 0.25 % of
    the exact one (clamped to the exact min and max). Adding a value is a few hundred nanoseconds and
    summarising a few tens of microseconds however long the run: the 1 Hz diagnostics of the loop's thread
    stay cheap (sorting every latency of a minute at 1131 Hz took 4-11 ms there, long enough to make the next
    samples late). The exact distribution is the one on ``avc/loop_latency``, in the recording.
    """

    FLOOR = 1e-6  # s: the first bin's lower edge; shorter latencies fall in it
    RATIO = 1.005
    BINS = 4000  # up to FLOOR * RATIO**BINS, about 480 s

    def __init__(self):
        self.counts = np.zeros(self.BINS, dtype=np.int64)
        self.count = 0
        self.min = math.inf
        self.max = -math.inf
        self._scale = 1.0 / math.log(self.RATIO)

    def add(self, seconds_: float) -> None:
        i = int(math.log(seconds_ / self.FLOOR) * self._scale) if seconds_ > self.FLOOR else 0
        self.counts[min(i, self.BINS - 1)] += 1
        self.count += 1
        if seconds_ > self.max:
            self.max = seconds_
        if seconds_ < self.min:
            self.min = seconds_

    def quantile(self, q: float) -> float | None:
        """The q-quantile (0..1): the centre of the bin holding it, clamped to [min, max]; None if empty."""
        if not self.count:
            return None
        rank = max(1, math.ceil(q * self.count))
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        centre = self.FLOOR * self.RATIO ** (i + 0.5)
        return float(min(max(centre, self.min), self.max))

    def summary(self) -> dict:
        if not self.count:
            return {"count": 0, "p50": None, "p99": None, "max": None}
        return {"count": self.count, "p50": self.quantile(0.5), "p99": self.quantile(0.99), "max": float(self.max)}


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
    """A DiagnosticArray with one status; values become KeyValue strings (None -> "").

    Stamped with the system (wall) clock, whatever the node's clock: one rule for every node's diagnostics
    (a 1 Hz wall-clock report), also in lockstep, where the controller and the identifier run on the sample
    time (use_sim_time): their stamps were seconds since the run began among the others' seconds since 1970."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="avc_ros")
    status.values = [KeyValue(key=k, value="" if v is None else _fmt(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    sec, nsec = parts_of(time.time_ns())
    arr.header.stamp.sec, arr.header.stamp.nanosec = sec, nsec
    arr.status = [status]
    return arr


def _fmt(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


#: environment variable naming a directory where each node writes its final per-topic sent counts at exit
#: (``avc run`` sets it): what the recording must hold, known even when a node's final diagnostics, which carry
#: the same counts, never reached the recorder (a recorder stalled until the node had exited)
SENT_COUNTS_ENV = "AVC_SENT_COUNTS_DIR"


def write_sent_counts(node: str, counts: dict[str, int]) -> None:
    """``counts`` (topic -> messages sent) of the node named ``node`` (fully qualified) as JSON in the directory
    ``$AVC_SENT_COUNTS_DIR``, when that is set; a file that cannot be written is left out (the diagnostics
    still carry the counts)."""
    import contextlib
    import json
    import os
    from pathlib import Path

    where = os.environ.get(SENT_COUNTS_ENV)
    if not where:
        return
    with contextlib.suppress(OSError):
        (Path(where) / (node.strip("/").replace("/", ".") + ".json")).write_text(json.dumps(counts))


def read_sent_counts(where) -> dict[str, int]:
    """The nodes' final sent counts in the directory ``where`` (see :func:`write_sent_counts`), summed per topic."""
    import json
    from pathlib import Path

    total: dict[str, int] = {}
    for f in sorted(Path(where).glob("*.json")):
        try:
            counts = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        for topic, n in counts.items() if isinstance(counts, dict) else ():
            if isinstance(topic, str) and isinstance(n, int):
                total[topic] = total.get(topic, 0) + n
    return total
