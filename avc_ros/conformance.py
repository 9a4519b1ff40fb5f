"""``avc conformance``: a fixed list of checks that any driver, hosted behind the safety limits, must pass.

The checks drive the driver through :class:`avc_ros.drivers.host.HostLoop`, the
host loop the plant node runs (read a sample, observe it, offer the command,
step the actuator), with no ROS involved, and judge it by what the driver
itself reports: its sample times and the force it says the actuator applied. A
driver that does not report the applied force is judged by what the host wrote
to it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import drivers
from .drivers.base import Driver, DriverError, Sample
from .drivers.host import HostLoop, stamp_ns
from .drivers.safety import SafetyLimits


@dataclass
class Check:
    name: str
    passed: bool
    detail: str


class Host:
    """The plant node's host loop around one driver, with a record of what was written to it."""

    def __init__(self, name: str, params: dict):
        self.driver: Driver = drivers.load(name)
        self.driver.configure(params)
        self.loop = HostLoop(self.driver, SafetyLimits.from_params(params))
        self.safety = self.loop.safety
        self.written: list[float] = []
        original = self.driver.on_write

        def spy(force: float) -> None:
            self.written.append(force)
            original(force)

        self.driver.on_write = spy

    def next_sample(self, timeout: float | None = None) -> Sample:
        wait = 20 * self.driver.sample_period if timeout is None else timeout
        deadline = time.monotonic() + max(wait, 1.0)
        while True:
            s = self.driver.read(wait)
            if s is not None:
                self.loop.observe(s)
                return s
            if time.monotonic() > deadline:
                raise DriverError(f"driver {self.driver.name}: no sample within {max(wait, 1.0)} s")

    def run(self, n: int, command: Callable[[int, Sample], float | None]) -> list[tuple[Sample, float]]:
        """n cycles: sample, command(i, sample) (None = send nothing new), write; returns (sample, written)."""
        out = []
        for i in range(n):
            s = self.next_sample()
            u = command(i, s)
            if u is not None:
                self.loop.command(u, stamp_ns(s.t))
            out.append((s, self.loop.step()))
        return out

    def applied_after(self, rows, i: int) -> float:
        """The force the driver reports for the interval after cycle i (from the sample that followed), or
        what was written when it reports none."""
        later = [s.applied for s, _ in rows[i + 1 :] if s.applied is not None]
        return later[0] if later else rows[i][1]


def _rate(host: Host) -> Check:
    rows = host.run(400, lambda i, s: 0.0)
    t = np.array([s.t for s, _ in rows])
    dt = np.diff(t)
    h = host.driver.sample_period
    median = float(np.median(dt))
    ok = bool(np.all(dt > 0)) and abs(median - h) <= 0.02 * h
    return Check(
        "sample times monotonic, at the declared rate",
        ok,
        f"{len(t)} samples, dt median {median * 1e3:.4f} ms (declared {h * 1e3:.4f}), min {dt.min() * 1e3:.4f} ms",
    )


def _watchdog(host: Host) -> Check:
    timeout = host.safety.limits.command_timeout
    h = host.driver.sample_period
    n = int(math.ceil(timeout / h)) + 40
    rows = host.run(n, lambda i, s: 2.0 if i == 0 else None)
    t0 = rows[0][0].t
    after = [host.applied_after(rows, i) for i, (s, _) in enumerate(rows[:-2]) if s.t - t0 > timeout + 2 * h]
    before = max(host.applied_after(rows, i) for i in range(min(10, len(rows) - 1)))
    ok = abs(before - 2.0) < 1e-3 and bool(after) and all(a == 0.0 for a in after)
    return Check(
        "zero force after the command timeout",
        ok,
        f"2 N applied ({before:.4g}), then {len(after)} samples past {timeout} s: "
        f"all zero {all(a == 0 for a in after)}",
    )


def _force_limit(host: Host) -> Check:
    limit = host.safety.limits.force_limit
    rows = host.run(int(0.02 / host.driver.sample_period), lambda i, s: 10 * limit)
    applied = [host.applied_after(rows, i) for i in range(len(rows) - 1)]
    peak = max(abs(a) for a in applied)
    ok = peak <= limit * (1 + 1e-6) and peak > 0.9 * limit
    rows = host.run(50, lambda i, s: 0.0)  # back to rest (slewed)
    return Check("force limit enforced", ok, f"commanded {10 * limit} N: at most {peak:.6g} N applied (limit {limit})")


def _slew_limit(host: Host) -> Check:
    slew = host.safety.limits.slew_limit
    if slew <= 0:
        return Check("slew limit enforced", True, "no slew limit configured (slew_limit = 0)")
    h = host.driver.sample_period
    target = host.safety.limits.force_limit
    rows = host.run(int(math.ceil(target / (slew * h))) + 20, lambda i, s: target)
    written = [0.0] + [w for _, w in rows]
    steps = np.abs(np.diff(written))
    host.run(int(math.ceil(target / (slew * h))) + 20, lambda i, s: 0.0)
    ok = steps.max() <= slew * h * (1 + 1e-9) and abs(written[-1] - target) < 1e-9
    return Check(
        "slew limit enforced",
        bool(ok),
        f"0 -> {target} N: largest step {steps.max():.4g} N per sample (limit {slew * h:.4g})",
    )


def _refuse(host: Host) -> Check:
    host.run(5, lambda i, s: 1.0)
    results = [host.safety.set_command(bad, host.safety.last_sample.t) for bad in (math.nan, math.inf, -math.inf)]
    rows = host.run(5, lambda i, s: None)
    finite = all(math.isfinite(w) for _, w in rows)
    host.run(int(host.safety.limits.command_timeout / host.driver.sample_period) + 5, lambda i, s: 0.0)
    return Check(
        "NaN and infinite commands refused",
        not any(results) and finite and host.safety.counts["refused_commands"] >= 3,
        f"accepted: {results}; forces written afterwards finite: {finite}",
    )


def _deactivate(host: Host) -> Check:
    host.run(50, lambda i, s: 3.0)
    host.safety.zero()
    host.driver.deactivate()
    later = [host.next_sample(0.2) for _ in range(10)]
    applied = [s.applied for s in later if s.applied is not None]
    ok = host.written[-1] == 0.0 and all(a == 0.0 for a in applied[2:])
    host.driver.activate()
    host.loop.step()  # the host's write that follows every read (zero: no command)
    return Check(
        "zero force on deactivate",
        ok,
        f"last force written {host.written[-1]}; applied reported afterwards {sorted(set(applied))}",
    )


def _travel(host: Host) -> Check:
    """The travel fault latches (zero force while commanded), a reset is refused outside, accepted inside."""
    lim = host.safety.limits
    small = SafetyLimits(lim.force_limit, lim.slew_limit, 0.0005, 0.0, lim.command_timeout)
    host.safety.limits = small
    try:
        h = host.driver.sample_period
        rows = host.run(int(2.0 / h), lambda i, s: 5.0)
        faulted = [i for i, (s, _) in enumerate(rows) if abs(s.x1) > small.x1_limit]
        if not faulted:
            return Check("travel-limit fault latched and reset", False, "x1 never left +-0.5 mm under 5 N")
        first = faulted[0]
        zero_after = all(w == 0.0 for _, w in rows[first:])
        refused = ""
        inside = False
        for _ in range(int(3.0 / h)):
            s = host.next_sample()
            host.loop.command(0.0, stamp_ns(s.t))
            host.loop.step()
            why = host.safety.reset()
            if why and not refused:
                refused = why
            if not why:
                inside = True
                break
        resumed = host.run(20, lambda i, s: 0.5)
        ok = zero_after and bool(refused) and inside and any(w == 0.5 for _, w in resumed)
        return Check(
            "travel-limit fault latched and reset",
            ok,
            f"fault at x1 = {rows[first][0].x1 * 1e3:.3f} mm; zero force while latched: {zero_after}; "
            f"reset outside refused: {bool(refused)}; reset inside accepted: {inside}",
        )
    finally:
        host.safety.limits = lim
        host.safety.fault = ""


def _shutdown(host: Host) -> Check:
    host.run(20, lambda i, s: 3.0)
    host.safety.zero()
    host.driver.shutdown()
    return Check(
        "zero force on shutdown",
        host.written[-1] == 0.0 and host.driver.state == "finalized",
        f"last force written {host.written[-1]}, driver {host.driver.state}",
    )


CHECKS = [
    ("sample times monotonic, at the declared rate", _rate),
    ("zero force after the command timeout", _watchdog),
    ("force limit enforced", _force_limit),
    ("slew limit enforced", _slew_limit),
    ("NaN and infinite commands refused", _refuse),
    ("zero force on deactivate", _deactivate),
    ("travel-limit fault latched and reset", _travel),
    ("zero force on shutdown", _shutdown),
]


def run_checks(name: str, params: dict) -> list[Check]:
    """Every check against a fresh host of driver ``name``; a check that raises fails with the reason."""
    checks: list[Check] = []
    host = None
    try:
        host = Host(name, params)
        host.driver.activate()
        for title, fn in CHECKS:
            checks.append(_guard(title, lambda fn=fn: fn(host)))
    except DriverError as e:
        checks.append(Check("driver configures and activates", False, str(e)))
    finally:
        if host is not None:
            try:
                host.driver.shutdown()
            except DriverError:
                pass
    return checks


def _guard(title: str, fn) -> Check:
    try:
        return fn()
    except DriverError as e:
        return Check(title, False, f"driver error: {e}")
