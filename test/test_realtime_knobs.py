"""The real-time knobs of the loop process (nodes/realtime.py) and the container's node list, without ROS."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
from helpers import ROOT, env

from avc_ros.config import ConfigError
from avc_ros.nodes import realtime


class Log:
    def __init__(self):
        self.info, self.warning, self.error = [], [], []

    def args(self):
        return self.info.append, self.warning.append, self.error.append


def test_core_lists_parse_and_bad_ones_are_refused():
    assert realtime.parse_cores("1") == {1}
    assert realtime.parse_cores("0, 1") == {0, 1}
    assert realtime.parse_cores("0-2") == {0, 1, 2}
    for bad in ("", "x", "-1", "2-1"):
        with pytest.raises(ValueError):
            realtime.parse_cores(bad)


def test_a_refused_affinity_is_one_line_and_a_diagnostics_entry(monkeypatch):
    before = os.sched_getaffinity(0)
    log = Log()
    status = realtime.apply(0, str(os.cpu_count() + 7), False, *log.args())
    assert os.sched_getaffinity(0) == before  # unchanged, and the process goes on
    assert status["cpu_affinity"].startswith("refused:")
    assert len(log.warning) == 1 and "cpu_affinity" in log.warning[0] and "refused" in log.warning[0]
    assert status["realtime_priority"] == "off" and status["lock_memory"] == "off"
    assert realtime.status == status


def test_a_refused_priority_and_memory_lock_are_reported_and_skipped(monkeypatch):
    def no_fifo(*_a):
        raise PermissionError(1, "Operation not permitted")

    def no_lock():
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(realtime, "_bound_rt_time", lambda _log: None)
    monkeypatch.setattr(os, "sched_setscheduler", no_fifo)
    monkeypatch.setattr(realtime, "lock_memory", no_lock)
    log = Log()
    status = realtime.apply(50, "", True, *log.args())
    assert status["realtime_priority"] == "refused: Operation not permitted"
    assert status["lock_memory"] == "refused: Cannot allocate memory"
    assert len(log.warning) == 2 and not log.error
    assert any("realtime_priority = 50 refused" in w for w in log.warning)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="Linux scheduling")
def test_a_fifo_thread_that_does_not_sleep_is_demoted(tmp_path):
    """The bound on a busy FIFO thread: RLIMIT_RTTIME demotes it after RTTIME_SOFT s (the loop here stops
    after 1 s of wall time whatever happens, on one core, so that it cannot starve the machine)."""
    code = textwrap.dedent(
        """
        import os, sys, time
        from avc_ros.nodes import realtime
        s = realtime.apply(1, "0", False, print, print, print)
        if not s["realtime_priority"].startswith("SCHED_FIFO"):
            print("REFUSED", s); sys.exit(0)
        assert os.sched_getscheduler(0) == os.SCHED_FIFO
        end = time.monotonic() + 1.0
        while time.monotonic() < end and os.sched_getscheduler(0) == os.SCHED_FIFO:
            pass
        print("POLICY", os.sched_getscheduler(0), realtime.status["realtime_priority"])
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env(), cwd=ROOT, timeout=30)
    assert r.returncode == 0, r.stderr
    if "REFUSED" in r.stdout:
        pytest.skip(f"SCHED_FIFO not permitted here: {r.stdout.strip()}")
    assert f"POLICY {os.SCHED_OTHER} demoted" in r.stdout, r.stdout
    assert "back to normal scheduling" in r.stdout


def test_the_container_names_its_nodes_plant_first_and_refuses_others():
    from avc_ros.nodes.container import parse_nodes

    assert parse_nodes("controller_node, plant_node") == ["plant_node", "controller_node"]
    cases = (("", "names no node"), ("plant_node,recorder_node", "not a hostable"), ("plant_node,plant_node", "twice"))
    for bad, why in cases:
        with pytest.raises(ConfigError, match=why):
            parse_nodes(bad)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO") or os.geteuid() != 0, reason="needs root to drop to a user")
def test_a_user_without_rt_limits_gets_one_line_per_refusal_saying_how_to_grant_it_and_runs_on():
    """The realtime default as an unprivileged user (nobody: rtprio limit 0, a memlock limit far below the
    process): SCHED_FIFO 50 and mlockall are refused, each in one line naming the limit and the capability that
    grant it and the parameter that turns it off, and the process goes on at normal scheduling."""
    code = textwrap.dedent(
        """
        import os, resource
        from avc_ros.nodes import realtime  # imported first: nobody cannot read the interpreter's files
        os.setgroups([]); os.setgid(65534); os.setuid(65534)
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        resource.setrlimit(resource.RLIMIT_MEMLOCK, (65536, 65536))
        lines = []
        s = realtime.apply(50, "", True, lines.append, lines.append, lines.append)
        assert os.sched_getscheduler(0) == os.SCHED_OTHER
        for line in lines:
            print("LINE", line)
        print("STATUS", s["realtime_priority"], "|", s["lock_memory"])
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env(), cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = [line for line in r.stdout.splitlines() if line.startswith("LINE")]
    assert len(lines) == 2, r.stdout
    fifo = next(line for line in lines if "realtime_priority = 50 refused" in line)
    assert "ulimit -r" in fifo and "CAP_SYS_NICE" in fifo and "realtime_priority=0" in fifo
    lock = next(line for line in lines if "lock_memory refused" in line)
    assert "ulimit -l" in lock and "CAP_IPC_LOCK" in lock and "lock_memory=false" in lock
    assert "STATUS refused: Operation not permitted | refused: Cannot allocate memory" in r.stdout, r.stdout
