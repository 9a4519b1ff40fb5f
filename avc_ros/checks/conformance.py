"""``avc conformance``: a fixed list of checks that any driver, hosted behind the safety limits, must pass.

The checks drive the driver through :class:`avc_ros.drivers.host.HostLoop`, the
host loop the plant node runs (read a sample, observe it, offer the command,
step the actuator), with no ROS involved, and judge it by what the driver
itself reports: its sample times and the force it says the actuator applied. A
driver that does not report the applied force is judged by what the host wrote
to it.

A check judges the driver, not the host's scheduling: before each check the
samples queued while the previous one was judged are drained (observed, not
answered), and every criterion is measured in the driver's own sample time and
printed with its value, so that a FAIL row shows the condition that failed.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import drivers
from ..drivers.base import Driver, DriverError, Sample
from ..drivers.host import HostLoop
from ..drivers.safety import SafetyLimits
from ..stamps import ns_of_time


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

    def drain(self) -> int:
        """Take the samples already waiting (observed, not answered); returns how many. A sample-synchronous
        driver has none waiting: its next sample comes only after a write."""
        n = 0
        if self.driver.synchronous:
            return 0
        while (s := self.driver.read(0.0)) is not None:
            self.loop.observe(s)
            n += 1
        return n

    def run(self, n: int, command: Callable[[int, Sample], float | None]) -> list[tuple[Sample, float]]:
        """n cycles: sample, command(i, sample) (None = send nothing new), write; returns (sample, written)."""
        out = []
        for i in range(n):
            s = self.next_sample()
            u = command(i, s)
            if u is not None:
                self.loop.command(u, ns_of_time(s.t))
            out.append((s, self.loop.step()))
        return out

    def applied_after(self, rows, i: int) -> float:
        """The force the driver reports for the interval after cycle i (from the sample that followed), or
        what was written when it reports none."""
        later = [s.applied for s, _ in rows[i + 1 :] if s.applied is not None]
        return later[0] if later else rows[i][1]


def _criteria(**criteria: bool) -> tuple[bool, str]:
    """(all of them hold, every criterion with its value), for a Check's verdict and detail."""
    return all(criteria.values()), "; ".join(f"{k.replace('_', ' ')}: {bool(v)}" for k, v in criteria.items())


def _rate(host: Host) -> Check:
    rows = host.run(400, lambda i, s: 0.0)
    t = np.array([s.t for s, _ in rows])
    dt = np.diff(t)
    h = host.driver.sample_period
    median = statistics.median(dt.tolist())  # (np.median imports numpy.ma: a pause of its own, mid-check)
    ok, detail = _criteria(monotonic=bool(np.all(dt > 0)), median_within_2_percent=abs(median - h) <= 0.02 * h)
    return Check(
        "sample times monotonic, at the declared rate",
        ok,
        f"{len(t)} samples, dt median {median * 1e3:.4f} ms (declared {h * 1e3:.4f}), min {dt.min() * 1e3:.4f} ms; "
        + detail,
    )


def _watchdog(host: Host) -> Check:
    """2 N is commanded until the driver reports applying it; then no command: in sample time, the host
    writes 2 N while the last command is at most command_timeout old and zero after, and the driver reports
    zero from then on."""
    timeout = host.safety.limits.command_timeout
    h = host.driver.sample_period
    confirm = max(int(math.ceil(0.2 / h)), 10)  # commanding 2 N until it is reported applied (at most 0.2 s)
    last = None
    for _ in range(confirm):
        rows = host.run(1, lambda i, s: 2.0)
        last = rows[0][0].t
        if rows[0][0].applied is None or abs(rows[0][0].applied - 2.0) < 1e-3:
            break
    applied_before = any(s.applied is None or abs(s.applied - 2.0) < 1e-3 for s, _ in rows)
    n = int(math.ceil(timeout / h)) + 40
    rows = host.run(n, lambda i, s: None)
    fresh = [w for s, w in rows if s.t - last <= timeout + 1e-12]
    stale = [w for s, w in rows if s.t - last > timeout + 1e-12]
    reported = [s.applied for s, _ in rows if s.applied is not None]
    last_two = max((i for i, a in enumerate(reported) if a != 0.0), default=-1)
    tail = reported[last_two + 1 :]
    ok, detail = _criteria(
        driver_applied_2_N=applied_before,
        host_wrote_2_N_while_fresh=bool(fresh) and all(abs(w - 2.0) < 1e-9 for w in fresh),
        host_wrote_0_once_stale=bool(stale) and all(w == 0.0 for w in stale),
        driver_reports_0_at_the_end=not reported or len(tail) >= 20,
    )
    return Check(
        "zero force after the command timeout",
        ok,
        f"{len(fresh)} samples within {timeout} s of the last command, {len(stale)} after; "
        f"driver reported zero on its last {len(tail)} samples; " + detail,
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
    host.drain()  # sampled before the target heard of the deactivation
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
        resumed = None
        # per sample: observe, try the reset, answer; a reset accepted on a sample inside the band must let
        # that very sample's command through (the next delivered sample may be outside again: the undamped
        # plant crosses the band in about two samples, and a lost packet must not fail the check)
        for _ in range(int(3.0 / h)):
            s = host.next_sample()
            why = host.safety.reset()
            if why and not refused:
                refused = why
            host.loop.command(0.5 if not why else 0.0, ns_of_time(s.t))
            written = host.loop.step()
            if not why:
                inside, resumed = True, written
                break
        ok, detail = _criteria(
            fault_latched=True,
            zero_force_while_latched=zero_after,
            reset_outside_refused=bool(refused),
            reset_inside_accepted=inside,
            force_resumed_after_reset=resumed == 0.5,
        )
        return Check(
            "travel-limit fault latched and reset", ok, f"fault at x1 = {rows[first][0].x1 * 1e3:.3f} mm; " + detail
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
            checks.append(_guard(title, lambda fn=fn: _drained(fn, host)))
    except DriverError as e:
        checks.append(Check("driver configures and activates", False, str(e)))
    finally:
        if host is not None:
            try:
                host.driver.shutdown()
            except DriverError:
                pass
    return checks


def _drained(fn, host: Host) -> Check:
    host.drain()  # what queued while the previous check was judged is not this check's
    return fn(host)


def guarded(title: str, fn) -> Check:
    """The check ``title`` of ``fn() -> (passed, detail)``; a plug-in's exception, whatever it is, fails the check
    with the exception's type and message (the estimator and control-law checks)."""
    try:
        ok, detail = fn()
    except Exception as e:  # noqa: BLE001 -- a plug-in's failure, whatever it is, fails its check
        ok, detail = False, f"{type(e).__name__}: {e}"
    return Check(title, ok, detail)


def _guard(title: str, fn) -> Check:
    try:
        return fn()
    except DriverError as e:
        return Check(title, False, f"driver error: {e}")
