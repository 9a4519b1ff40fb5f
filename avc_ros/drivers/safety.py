"""Safety limits applied by the hosting node to every driver: no driver can forget them.

* Force limit: commands beyond +-force_limit (N) are clipped.
* Slew limit: the commanded force changes by at most slew_limit (N/s) per sample
  period (0 = no limit). Going to zero on a fault or a timeout is never slewed.
* Travel limits: |x1| > x1_limit or |x2| > x2_limit (m) latches a fault; the force
  is zero until an explicit :meth:`SafeActuator.reset` with both carts back inside.
* Command watchdog: a command older than command_timeout (s of sample time) is
  stale and zero force is applied. Its age is the plant's current sample time
  minus the sample time it answers; a command that claims to answer a sample
  after the newest one observed is refused (it would never grow old).
* A command that is not a finite number is refused (counted, never applied).

Pure Python, no rclpy: the plant node and ``avc conformance`` use the same class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .base import Driver, Sample


@dataclass(frozen=True)
class SafetyLimits:
    force_limit: float  # N
    slew_limit: float  # N/s; 0 = none
    x1_limit: float  # m; 0 = none
    x2_limit: float  # m; 0 = none
    command_timeout: float  # s of sample time

    @classmethod
    def from_params(cls, p: dict) -> SafetyLimits:
        return cls(p["force_limit"], p["slew_limit"], p["x1_limit"], p["x2_limit"], p["command_timeout"])


#: the limits for which 0 means none at all: the loosest value they take
NO_LIMIT_AT_ZERO = frozenset(("slew_limit", "x1_limit", "x2_limit"))


def looser(name: str, value: float, bound: float) -> bool:
    """True when ``value`` of the safety limit ``name`` (a :class:`SafetyLimits` field) allows more than
    ``bound`` does: a larger force, slew, travel or command age, or 0 (none) where 0 means no limit. At run time
    a limit may be tightened, never loosened past what the operator set at start-up (as ros2_control reads its
    joint limits at initialisation): the plant checks every set against its start-up value with this."""

    def reach(v: float) -> float:
        return math.inf if name in NO_LIMIT_AT_ZERO and v == 0 else v

    return reach(value) > reach(bound)


class SafeActuator:
    """The force path between the controller's commands and a driver's ``write``."""

    def __init__(self, driver: Driver, limits: SafetyLimits):
        self.driver = driver
        self.limits = limits
        self.fault = ""  # the latched travel fault, "" if none
        self.applied = 0.0  # the force last written (N)
        self.command: tuple[float, float] | None = None  # (sample time it answers, force N)
        self.last_sample: Sample | None = None
        self.counts = dict(refused_commands=0, clipped_commands=0, slewed_commands=0, watchdog_zero=0, travel_faults=0)

    def observe(self, sample: Sample) -> None:
        """Check a new sample against the travel limits (latching a fault)."""
        self.last_sample = sample
        why = self._travel(sample)
        if why and not self.fault:
            self.fault = why
            self.counts["travel_faults"] += 1

    def _travel(self, s: Sample) -> str:
        lim = self.limits
        x1, _, x2, _ = s.state
        if abs(x1) <= lim.x1_limit and abs(x2) <= lim.x2_limit:  # inside both (False for NaN): the common case
            return ""
        for name, x, bound in (("x1", s.x1, lim.x1_limit), ("x2", s.x2, lim.x2_limit)):
            if not math.isfinite(x):
                return f"{name} = {x}: not a finite position"
            if bound > 0 and abs(x) > bound:
                return f"{name} = {x:.6f} m beyond the travel limit +-{bound} m"
        return ""

    def set_command(self, force: float, answers_t: float) -> bool:
        """Take the controller's force for the sample at ``answers_t``; False (and counted) if refused."""
        if not (isinstance(force, (int, float)) and math.isfinite(force)):
            self.counts["refused_commands"] += 1
            return False
        if not math.isfinite(answers_t) or (self.last_sample is not None and answers_t > self.last_sample.t):
            self.counts["refused_commands"] += 1  # from the future: the watchdog could never age it
            return False
        limit = self.limits.force_limit
        if abs(force) > limit:
            self.counts["clipped_commands"] += 1
            force = math.copysign(limit, force)
        self.command = (answers_t, float(force))
        return True

    def output(self, t: float) -> float:
        """The force to apply from the sample at time ``t`` on, all limits applied."""
        if self.fault:
            return 0.0
        cmd = self.command
        age = t - cmd[0] if cmd is not None else math.inf
        if not (0.0 <= age <= self.limits.command_timeout + 1e-12):
            if cmd is not None:
                self.counts["watchdog_zero"] += 1
            return 0.0
        u = cmd[1]
        step = self.limits.slew_limit * self.driver.sample_period
        if step > 0 and abs(u - self.applied) > step:
            self.counts["slewed_commands"] += 1
            u = self.applied + math.copysign(step, u - self.applied)
        return u

    def step(self, t: float) -> float:
        """Write the limited force for the sample at ``t`` to the driver; returns it."""
        u = self.output(t)
        self.driver.write(u)
        self.applied = u
        return u

    def zero(self) -> None:
        """Command zero force now (before deactivating, on errors)."""
        self.command = None
        if self.driver.state == "active":
            self.driver.write(0.0)
        self.applied = 0.0

    def reset(self) -> str:
        """Clear a latched travel fault; returns "" on success, else why not."""
        if not self.fault:
            return ""
        if self.last_sample is None:
            return "no sample yet to check the carts' positions"
        why = self._travel(self.last_sample)
        if why:
            return f"still outside: {why}"
        self.fault = ""
        self.command = None
        return ""
