"""Real-time scheduling of the loop process: SCHED_FIFO priority, CPU affinity, memory locking.

In realtime timing mode the loop process tries SCHED_FIFO (``realtime_priority``,
50 by default) and mlockall (``lock_memory``, on by default), as ros2_control's
controller manager tries SCHED_FIFO 50 on any kernel. Each knob is applied by
:func:`apply` and, where the operating system refuses it (no privilege, no
real-time budget, a core that does not exist), the refusal is logged in one line
that says how to grant it (:data:`GRANT`), recorded in the returned status (which
the loop process reports in its diagnostics) and the process goes on without it.

A SCHED_FIFO thread that never sleeps starves every normal thread on its core
(the kernel's RT throttling keeps 5 % back, ``sched_rt_runtime_us``; nothing here
relies on it). So before raising the priority the process bounds itself with
RLIMIT_RTTIME: a real-time thread that runs ``RTTIME_SOFT`` s without blocking
gets SIGXCPU, on which every thread of the process drops back to normal
scheduling (with one error line), and one that runs ``RTTIME_HARD`` s is killed by
the kernel. The loop sleeps between samples (timers), so it never comes near.

No rclpy: the unit tests drive it directly.
"""

from __future__ import annotations

import ctypes
import os
import resource
import signal
from collections.abc import Callable

RTTIME_SOFT = 0.2  # s of CPU without blocking after which a FIFO thread is demoted (SIGXCPU)
RTTIME_HARD = 2.0  # s after which the kernel kills it (SIGKILL)

MCL_CURRENT, MCL_FUTURE = 1, 2

#: how to grant what was refused, per knob (the end of the refusal's one line)
GRANT = {
    "realtime_priority": "raise the rtprio limit (ulimit -r 98, or '@realtime - rtprio 98' in "
    "/etc/security/limits.conf) or give the process CAP_SYS_NICE; loop_container.realtime_priority=0 turns it off",
    "lock_memory": "raise the memlock limit (ulimit -l unlimited, or '@realtime - memlock unlimited' in "
    "/etc/security/limits.conf) or give the process CAP_IPC_LOCK; loop_container.lock_memory=false turns it off",
}

#: the status of the last :func:`apply` in this process (the diagnostics entries)
status: dict = {}


def parse_cores(text: str) -> set[int]:
    """``"0,1"`` or ``"1"`` or ``"0-1"`` -> the set of core numbers; raises ValueError for anything else."""
    cores: set[int] = set()
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, dash, hi = part.partition("-")
        if dash:
            a, b = int(lo), int(hi)
            if a > b:
                raise ValueError(f"{part!r} is not a range")
            cores.update(range(a, b + 1))
        else:
            cores.add(int(part))
    if not cores or min(cores) < 0:
        raise ValueError(f"{text!r} is not a list of core numbers")
    return cores


def threads() -> list[int]:
    """The thread ids of this process."""
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        return [0]


def _set_fifo(priority: int) -> int:
    """SCHED_FIFO ``priority`` for every thread of the process (threads started later inherit it from the
    thread that starts them); returns how many threads. Raises OSError if the first one is refused."""
    n = 0
    for tid in threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            n += 1
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError:
            if n == 0:
                raise
    return n


def demote() -> None:
    """Every thread back to SCHED_OTHER (normal scheduling)."""
    for tid in threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def _bound_rt_time(log_error: Callable[[str], None]) -> None:
    soft, hard = int(RTTIME_SOFT * 1e6), int(RTTIME_HARD * 1e6)  # microseconds
    resource.setrlimit(resource.RLIMIT_RTTIME, (soft, hard))

    def on_xcpu(_signum, _frame):
        demote()
        status["realtime_priority"] = f"demoted: a thread ran {RTTIME_SOFT} s without sleeping"
        log_error(f"a SCHED_FIFO thread ran {RTTIME_SOFT} s without sleeping: back to normal scheduling")

    signal.signal(signal.SIGXCPU, on_xcpu)


def lock_memory() -> None:
    """mlockall(MCL_CURRENT | MCL_FUTURE) through libc; raises OSError when refused."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def apply(
    priority: int,
    affinity: str,
    memory_lock: bool,
    log_info: Callable[[str], None],
    log_warning: Callable[[str], None],
    log_error: Callable[[str], None] | None = None,
) -> dict:
    """Apply the knobs to this process; returns (and keeps in :data:`status`) one diagnostics entry per knob.

    ``priority`` 0 leaves the scheduling alone; ``affinity`` "" leaves the cores alone.
    """
    log_error = log_error or log_warning
    out: dict = {}
    if affinity:
        try:
            cores = parse_cores(affinity)
            os.sched_setaffinity(0, cores)  # the threads started from now on inherit it
            for tid in threads():
                try:
                    os.sched_setaffinity(tid, cores)
                except OSError:
                    pass
            out["cpu_affinity"] = ",".join(map(str, sorted(cores)))
            log_info(f"cpu_affinity: cores {out['cpu_affinity']}")
        except (ValueError, OSError) as e:
            why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            out["cpu_affinity"] = f"refused: {why}"
            log_warning(f"cpu_affinity = {affinity!r} refused ({why}); running on cores {_cores()}")
    else:
        out["cpu_affinity"] = f"off (cores {_cores()})"
    if memory_lock:
        try:
            lock_memory()
            out["lock_memory"] = "locked"
            log_info("lock_memory: all current and future pages locked")
        except OSError as e:
            out["lock_memory"] = f"refused: {e.strerror}"
            log_warning(
                f"lock_memory refused ({e.strerror}); pages may be swapped out. To grant it: {GRANT['lock_memory']}"
            )
    else:
        out["lock_memory"] = "off"
    if priority:
        try:
            _bound_rt_time(log_error)
            n = _set_fifo(priority)
            out["realtime_priority"] = f"SCHED_FIFO {priority} ({n} threads)"
            log_info(
                f"realtime_priority: SCHED_FIFO {priority} for {n} threads "
                f"(a thread running {RTTIME_SOFT} s without sleeping is demoted)"
            )
        except (OSError, ValueError) as e:
            why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            out["realtime_priority"] = f"refused: {why}"
            log_warning(
                f"realtime_priority = {priority} refused ({why}); running with normal scheduling. "
                f"To grant it: {GRANT['realtime_priority']}"
            )
    else:
        out["realtime_priority"] = "off"
    status.clear()
    status.update(out)
    return out


def _cores() -> str:
    try:
        return ",".join(map(str, sorted(os.sched_getaffinity(0))))
    except OSError:
        return "?"
