"""Issue 13: the graph attacked -- forged stamps, wrong frames, spoofed datagrams, vanishing disturbances.

Each test reproduces one defect found by attacking the running graph (it failed before the fix).
"""

from __future__ import annotations

import math

from avc_ros.config import load_config
from avc_ros.drivers.host import ACCEPTED, AHEAD, DUPLICATE, OLD, HostLoop, stamp_ns
from avc_ros.drivers.safety import SafeActuator, SafetyLimits
from avc_ros.drivers.sim import SimDriver

LIMITS = SafetyLimits(force_limit=50.0, slew_limit=0.0, x1_limit=0.0, x2_limit=0.0, command_timeout=0.01)


def _plant(*overrides: str) -> dict:
    return load_config(None, list(overrides)).section("plant_node")


def _host(limits: SafetyLimits = LIMITS) -> HostLoop:
    d = SimDriver()
    d.configure(_plant())
    d.activate()
    host = HostLoop(d, limits)
    host.observe(d.read(0.0))
    return host


def _advance(host: HostLoop) -> float:
    """Write the force for the current sample, observe the next; returns the force written."""
    u = host.step()
    host.observe(host.driver.read(0.0))
    return u


# -- item 1: the command watchdog -----------------------------------------------------------------
def test_a_future_stamped_command_cannot_defeat_the_watchdog():
    """One command stamped 3000 s ahead held 11.6 N until the travel limit latched: the safety layer's age
    check caught positive ages only, so a command from the future was never stale."""
    host = _host()
    act: SafeActuator = host.safety
    t = host.sample.t
    assert not act.set_command(11.6, t + 3000.0)  # the safety layer itself refuses a command from the future
    assert act.counts["refused_commands"] == 1 and act.output(t) == 0.0
    # and through the host loop: refused and counted, and later good commands are still taken (not duplicates)
    assert host.command(11.6, stamp_ns(t + 3000.0)) == AHEAD
    assert host.counts["ahead_commands"] == 1
    assert host.command(1.0, host.sample_ns) == ACCEPTED
    assert _advance(host) == 1.0
    assert host.command(2.0, host.sample_ns) == ACCEPTED


def test_only_the_current_or_previous_sample_can_be_answered_and_the_watchdog_ages_in_plant_time():
    host = _host()
    stamps = []
    for _ in range(20):
        stamps.append(host.sample_ns)
        _advance(host)
    assert host.command(3.0, stamps[-5]) == OLD  # an older sample's command: refused and counted
    assert host.counts["old_commands"] == 1 and host.safety.command is None
    assert host.command(3.0, stamps[-1]) == ACCEPTED  # the previous sample's (a late command): taken
    assert host.command(3.0, stamps[-1]) == DUPLICATE
    assert host.command(3.0, stamp_ns(host.sample.t + 1e-9 * 7)) == AHEAD  # no sample has this stamp
    # the watchdog: the accepted command's age counts from the plant's own sample it answered
    h = host.driver.sample_period
    n = 0
    while _advance(host) == 3.0:
        n += 1
    assert host.safety.counts["watchdog_zero"] == 1
    assert n == int(math.floor((0.01 + 1e-12) / h))  # held while within command_timeout of t_{k-1}
