"""The host loop of a plant driver, without ROS: samples observed, commands accepted or refused, the actuator
stepped, every event counted.

The plant node (:mod:`avc_ros.nodes.plant_node`) and the conformance checks
(:mod:`avc_ros.checks.conformance`) both drive a driver through this class, so that a
driver is checked exactly as it is run. Per sample::

    host.observe(driver.read(timeout))      # the new sample: travel limits checked
    verdict = host.command(u, stamp_ns)     # a controller's force for the sample stamped stamp_ns
    host.step()                             # write the limited force for the interval from this sample

A command is accepted only for the current sample (its stamp equals the current
sample's) or for the previous one (a late command) when that is not yet
answered. Every other stamp is refused and counted: one for a sample that has
not been published (a stamp from the future, or one between samples) is
``ahead``, one for a sample older than the previous is ``old``, one for a sample
already answered is a ``duplicate``, and a non-finite force is ``refused`` by the
safety layer. The safety layer's watchdog then ages the accepted command from
the plant's own sample time it answers, never from a time the command claims.

``delay = 1`` (the ``actuation_delay`` parameter): the command for sample k acts over [t_{k+1}, t_{k+2}]
instead of [t_k, t_{k+1}], and zero force over [t_0, t_1]. A command for the current sample is accepted (and
checked) when it arrives but handed to the safety layer only when the next sample is observed, so that
``step`` at sample k writes the command of sample k-1; one for the previous sample (it arrived after the
current sample was published) goes to the safety layer at once, since it is for the interval that starts at
the current sample. Late is then a command for sample k that has not arrived when the interval from t_{k+1}
is written: at the realtime tick k+2, two sample periods after its sample (``count_late``). The
watchdog still ages a command from the sample it answers, so it is held one sample less than undelayed.
"""

from __future__ import annotations

import math

from ..core.params import ConfigError
from ..stamps import ns_of_time
from .base import Driver, Sample
from .safety import SafeActuator, SafetyLimits

ACCEPTED, DUPLICATE, AHEAD, OLD, REFUSED = "accepted", "duplicate", "ahead", "old", "refused"


class HostLoop:
    """One driver behind the safety limits, with the sample and command bookkeeping of the plant."""

    def __init__(self, driver: Driver, limits: SafetyLimits, delay: int = 0):
        if delay not in (0, 1):
            raise ConfigError(f"node plant_node: actuation_delay = {delay!r}: 0 or 1 samples")
        if delay and not driver.synchronous:
            raise ConfigError(
                f"node plant_node: actuation_delay = {delay}: driver {driver.name!r} runs on its own clock, where "
                "the target decides when a force acts; the delay mode needs a sample-synchronous driver (sim)"
            )
        self.delay = delay
        self.queued: tuple[float, float] | None = None  # delay 1: (force N, its sample's time s), current sample
        self.previous_answered = False  # whether a command for the sample before the current one was accepted
        self.driver = driver
        self.safety = SafeActuator(driver, limits)
        self.k = -1  # index of the newest sample
        self.sample: Sample | None = None  # the newest sample
        self.sample_ns = -1  # its stamp
        self.previous: tuple[int, float] | None = None  # (stamp ns, sample time s) of the sample before it
        self.answered_ns = -1  # stamp of the newest sample whose command was accepted
        self.counts = dict(
            samples=0, late_commands=0, rejected_commands=0, duplicate_commands=0, commands_received=0, overruns=0
        )
        # refused for their stamp (also in rejected_commands): a sample not published; one older than the previous
        self.counts.update(ahead_commands=0, old_commands=0)

    def observe(self, sample: Sample) -> None:
        """A new sample from the driver: it becomes the current one; the travel limits are checked."""
        self.k += 1
        if self.sample is not None:
            self.previous = (self.sample_ns, self.sample.t)
            self.previous_answered = self.answered
        self.sample = sample
        self.sample_ns = ns_of_time(sample.t)
        self.safety.observe(sample)
        if self.queued is not None:  # delay 1: the previous sample's command acts from this sample on
            force, answers_t = self.queued
            self.queued = None
            self.safety.set_command(force, answers_t)

    @property
    def answered(self) -> bool:
        """Whether a command for the current sample has been accepted."""
        return self.answered_ns == self.sample_ns

    def command(self, force: float, answers_ns: int) -> str:
        """Offer the controller's force (N) for the sample stamped ``answers_ns``; returns the verdict."""
        if answers_ns == self.sample_ns:
            answers_t = self.sample.t
        elif self.previous is not None and answers_ns == self.previous[0]:
            answers_t = self.previous[1]
        elif answers_ns > self.sample_ns or self.previous is None or answers_ns > self.previous[0]:
            self.counts["rejected_commands"] += 1
            self.counts["ahead_commands"] += 1
            return AHEAD
        elif answers_ns <= self.answered_ns:
            self.counts["duplicate_commands"] += 1
            return DUPLICATE
        else:
            self.counts["old_commands"] += 1
            return OLD
        if answers_ns <= self.answered_ns:
            self.counts["duplicate_commands"] += 1
            return DUPLICATE
        if self.delay and answers_ns == self.sample_ns:
            # for the interval from the next sample: held back until that sample is observed
            if not math.isfinite(force):  # refused now, as the safety layer would (it sees it only later)
                self.safety.counts["refused_commands"] += 1
                self.counts["rejected_commands"] += 1
                return REFUSED
            self.queued = (force, answers_t)
            self.counts["commands_received"] += 1
            self.answered_ns = answers_ns
            return ACCEPTED
        # the sample's own time, not the command's: the watchdog ages it in the plant's clock
        if not self.safety.set_command(force, answers_t):
            self.counts["rejected_commands"] += 1
            return REFUSED
        self.counts["commands_received"] += 1
        self.answered_ns = answers_ns
        if answers_ns != self.sample_ns:
            self.previous_answered = True
        return ACCEPTED

    def count_late(self) -> None:
        """Before a new sample: the command for the interval about to be written did not arrive in time (if
        it did not): the current sample's, or with ``delay`` 1 the previous sample's (none for [t_0, t_1])."""
        if self.delay:
            if self.k >= 1 and not self.previous_answered:
                self.counts["late_commands"] += 1
        elif self.k >= 0 and not self.answered:
            self.counts["late_commands"] += 1

    def step(self, count: bool = True) -> float:
        """Write the limited force for the interval that starts at the current sample; returns it (N).

        ``count``: this step advances a sample (False for a re-write within the same sample, which keeps a
        target's watchdog fed or applies a command that arrived after the sample's first write)."""
        u = self.safety.step(self.sample.t)
        if count:
            self.counts["samples"] += 1
        return u

    def zero(self) -> None:
        """Zero force now (on errors, before deactivating); a command held back by the delay is dropped too."""
        self.queued = None
        self.safety.zero()

    def statistics(self, extra_counts: dict | None = None) -> dict:
        """The host's counts and state for diagnostics (``extra_counts``: the caller's own, merged in)."""
        counts = {**self.counts, **(extra_counts or {})}
        samples = counts["samples"]
        safety = self.safety
        return {
            "driver": self.driver.name,
            "driver_state": self.driver.state,
            "sample_time": self.sample.t if self.sample is not None else 0.0,
            "actuation_delay": self.delay,
            "late_command_fraction": counts["late_commands"] / samples if samples else None,
            "states_published": self.k + 1,
            **counts,
            "stale_zero_force": safety.counts["watchdog_zero"],
            **{k: v for k, v in safety.counts.items() if k != "watchdog_zero"},
            **{f"driver_{k}": v for k, v in self.driver.counters.items()},
            "travel_fault": safety.fault,
        }


class SampleClock:
    """When the plant takes its samples and when it stops waiting: the timing state of the plant node's loop,
    without ROS (the node's timers call it with the monotonic wall time, s).

    * the run's length: ``finished(k)`` once sample k reaches ``duration`` (s of sample time; 0 = never);
    * realtime, a sample-synchronous driver: ``start_ticks(k, now)`` puts sample k at ``now`` and ``due(now)`` is
      the index of the sample the wall clock has reached (a delayed tick catches up: every sample up to it is
      taken, none dropped);
    * lockstep: ``published(now)`` at each new sample, ``republished(now)`` at each retry; ``lockstep_watch(now,
      timeout)`` is ``"timeout"`` when no command came within ``timeout`` s of the sample's publication,
      ``"retry"`` when the sample was last sent more than :data:`RETRY` s ago, else ``""``.
    """

    #: s of wall time after which a lockstep sample whose command has not come is sent again
    RETRY = 0.2

    def __init__(self, sample_period: float, duration: float = 0.0):
        self.h = float(sample_period)
        self.n_last = int(round(duration / self.h)) if duration > 0 else None
        self.tick_base = 0.0  # wall time (s) of sample 0 on the realtime tick
        self.wait_since: float | None = None  # wall time the current lockstep sample was first published
        self.last_sent = 0.0  # wall time the current lockstep sample was last sent

    def finished(self, k: int) -> bool:
        return self.n_last is not None and k >= self.n_last

    def start_ticks(self, k: int, now: float) -> None:
        """Realtime: sample k is at ``now``; the ticks continue the sample count (a resumed run keeps its rate)."""
        self.tick_base = now - k * self.h

    def due(self, now: float) -> int:
        return int((now - self.tick_base) / self.h)

    def published(self, now: float) -> None:
        self.last_sent = self.wait_since = now

    def republished(self, now: float) -> None:
        self.last_sent = now

    def lockstep_watch(self, now: float, timeout: float) -> str:
        if self.wait_since is not None and now - self.wait_since > timeout:
            return "timeout"
        if now - self.last_sent > self.RETRY:
            return "retry"
        return ""


#: What the plant's final diagnostics count that makes a run a faulted one: (fault, statistic, what it counts).
FAULT_COUNTS = (
    ("travel_limit", "travel_faults", "travel faults latched (zero force until ~/reset_fault)"),
    ("command_watchdog", "stale_zero_force", "samples at zero force because the last command was stale"),
    ("refused_commands", "refused_commands", "non-finite force commands refused"),
    ("rejected_commands", "rejected_commands", "commands rejected: malformed, wrong frame_id or misstamped"),
    ("second_command_publisher", "command_publishers_max", "publishers on the command topic (one expected)"),
    ("second_state_publisher", "state_publishers_max", "publishers on the state topic (one expected)"),
    ("second_estimate_publisher", "estimate_publishers_max", "publishers on the estimate topic (one expected)"),
    (
        "second_disturbance_estimate_publisher",
        "disturbance_estimate_publishers_max",
        "publishers on the disturbance estimate topic (one expected)",
    ),
    ("foreign_transition", "foreign_transitions", "lifecycle transitions requested from outside the run"),
    ("second_plant_diagnostics", "diagnostics_sources", "sources of the plant's diagnostics (one expected)"),
    ("foreign_states", "driver_foreign", "udp datagrams from another sender than the target"),
    ("implausible_states", "driver_implausible", "udp states refused as implausible (spoofed or corrupted)"),
    ("unauthenticated_states", "driver_unauthenticated", "udp states refused without a valid tag (udp_key_file)"),
)


def faults_of(stats: dict) -> list[dict]:
    """The faults of a run from the plant's final diagnostics (or an offline run's
    :meth:`HostLoop.statistics`): ``{"fault", "count", "detail"}`` each, in
    :data:`FAULT_COUNTS` order, then the plant's own fault (a lost target) if it ended on one."""
    out = []
    for name, key, what in FAULT_COUNTS:
        n = stats.get(key)
        if isinstance(n, bool) or not isinstance(n, (int, float)) or not math.isfinite(n):
            continue
        if name.startswith("second_"):  # more than one publisher on a topic of the loop, or source of the statuses
            if n > 1:
                named = "diagnostics_source_list" if key == "diagnostics_sources" else key[: -len("s_max")] + "_nodes"
                nodes = stats.get(named)
                out.append(dict(fault=name, count=int(n), detail=f"{int(n)} {what}: {nodes}"))
        elif n > 0:
            detail = what
            last = {"travel_limit": "travel_fault", "foreign_transition": "foreign_transition"}.get(name)
            if last and isinstance(stats.get(last), str):
                detail += f"; the last: {stats[last]}"
            out.append(dict(fault=name, count=int(n), detail=detail))
    if isinstance(stats.get("fault"), str) and stats["fault"]:
        out.append(dict(fault="plant", count=1, detail=stats["fault"]))
    return out
