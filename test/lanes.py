"""The whole suite in two lanes at once (``make test``).

- **The timing lane:** the tests marked ``timing`` (a realtime loop, a discovery window: their checks depend
  on the wall clock), one at a time, at the niceness the command was given: they find the machine as they
  would alone.
- **The other lane:** every other test (the lockstep graph, the in-process and the slow ones), one worker per
  core (``-n auto``), under SCHED_IDLE: they run only on CPU the timing lane leaves (a normal thread that
  wakes preempts them at once, where beside nice-19 work a controller in a process of its own still came
  late for a third of its samples), and their results do not depend on the machine's speed.

Each lane is a pytest session of its own, on a ROS domain it alone holds (``conftest.py``). When the user
set ``ROS_DOMAIN_ID`` the two lanes would meet on it, so they run one after the other instead. The timing
lane's output is shown as it runs, the other lane's once it ends; the exit status is the worse of the two.
Ctrl-C reaches both sessions (one process group), and each tears its tests down.

    python test/lanes.py [PYTEST ARGS]
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the niceness of the other lane where SCHED_IDLE is refused (both are inherited by every process its tests start)
OTHER_LANE_NICENESS = 19


def _idle() -> None:
    """The other lane's scheduling, in its pytest process before it starts."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(OTHER_LANE_NICENESS)


def pytest(marker: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "pytest", "-q", "-m", marker, *args, "test"]


def main(argv: list[str]) -> int:
    timing = pytest("timing", *argv)
    other = pytest("not timing", "-n", "auto", *argv)
    if os.environ.get("ROS_DOMAIN_ID", "").strip():
        print("ROS_DOMAIN_ID is set: the two lanes run one after the other, on that domain", flush=True)
        a = subprocess.call(other, cwd=ROOT)
        b = subprocess.call(timing, cwd=ROOT)
        return 0 if a == b == 0 else (a or b)
    with tempfile.TemporaryFile() as log:
        rest = subprocess.Popen(other, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, preexec_fn=_idle)
        print(f"the other lane runs under SCHED_IDLE (pid {rest.pid}); its output follows the timing lane's")
        print("timing lane:", flush=True)
        lane = subprocess.Popen(timing, cwd=ROOT)
        # the terminal's Ctrl-C reaches both sessions; this one waits for them to tear down and reports
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        a = lane.wait()
        b = rest.wait()
        print("\nthe other lane:", flush=True)
        log.seek(0)
        sys.stdout.buffer.write(log.read())
        sys.stdout.flush()
    return 0 if a == b == 0 else (a or b)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
