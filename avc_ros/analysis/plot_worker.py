"""A process that draws figures: it imports matplotlib at once, then draws what it is sent.

``avc analyze`` starts it before reading the recording, so that matplotlib's
import (about a third of a second) and the drawing run beside the reading and
the metrics on a second core. The job arrives on stdin as a pickled list of
``(plotting function name, args, kwargs)``; the answer on stdout is a pickled
``None`` (all written) or the exception that stopped it.

On Linux, a process with no other thread and no ROS loaded forks instead
(:class:`Forked`): the child has numpy and the rest imported already and no
interpreter to start, about 0.1 s less before it can draw. With two figures
or more and a second core, the figure process forks once more when the jobs
arrive (matplotlib imported) and the two draw half each (:func:`draw_shared`).
"""

from __future__ import annotations

import os
import pickle
import sys


def serve(jobs_in, answers_out) -> int:
    """Import matplotlib, read the pickled jobs from ``jobs_in``, draw them, answer on ``answers_out``."""
    from . import plotting  # noqa: F401 -- imports matplotlib: the reason this process exists

    try:
        jobs = pickle.load(jobs_in)
    except EOFError:  # the parent needs no figures after all (or died)
        return 0
    return _answer(draw_shared(jobs), answers_out)


def _answer(result, answers_out) -> int:
    pickle.dump(result, answers_out)
    answers_out.flush()
    return 0


def draw(jobs: list) -> Exception | None:
    """Draw ``jobs`` in order; the exception that stopped them, or None."""
    from . import plotting

    try:
        for name, args, kwargs in jobs:
            getattr(plotting, name)(*args, **kwargs)
    except Exception as e:  # noqa: BLE001 -- handed to the parent, which raises it
        return e
    return None


def draw_shared(jobs: list) -> Exception | None:
    """:func:`draw`, the first job here and the others in a fork of this process on another core (matplotlib
    is imported: the fork can draw at once), where there is a core to spare and forking is safe. The first
    job's error, else the others'; if the fork dies, its jobs are drawn here."""
    if len(jobs) < 2 or len(os.sched_getaffinity(0)) < 2 or not can_fork():
        return draw(jobs)
    rest = jobs[1:]
    try:
        other = Forked(lambda _jobs_in, answers_out: _answer(draw(rest), answers_out))
    except OSError:
        return draw(jobs)
    try:
        mine = draw(jobs[:1])
        other.stdin.close()
        try:
            theirs = pickle.load(other.stdout)
        except (EOFError, pickle.UnpicklingError, OSError):  # it died
            theirs = draw(rest)
    finally:
        other.stdout.close()
        other.wait()
    return mine if mine is not None else theirs


def main() -> int:
    return serve(sys.stdin.buffer, sys.stdout.buffer)


def can_fork() -> bool:
    """Whether this process may fork its figure process: Linux (elsewhere a fork without exec is not safe
    with every library), no other Python thread (its locks would be copied held) and no rclpy (its DDS
    threads and sockets are not the child's business)."""
    import threading

    return (
        sys.platform.startswith("linux")
        and hasattr(os, "fork")
        and threading.active_count() == 1
        and "rclpy" not in sys.modules
    )


class Forked:
    """This process forked to run ``run(jobs_in, answers_out)`` (:func:`serve` by default) on two pipes; the
    part of :class:`subprocess.Popen` that :class:`avc_ros.analysis.analyze.FigureProcess` uses (``stdin``,
    ``stdout``, ``wait``, ``kill``, ...)."""

    def __init__(self, run=None):
        jobs_r, jobs_w = os.pipe()
        answers_r, answers_w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: never returns into the caller's code
            status = 1
            try:
                os.close(jobs_w)
                os.close(answers_r)
                status = (run or serve)(os.fdopen(jobs_r, "rb"), os.fdopen(answers_w, "wb"))
            except BaseException:  # noqa: BLE001 -- no answer: the parent draws the figures itself
                pass
            finally:
                os._exit(status)  # not the parent's atexit handlers, nor its buffered output
        os.close(jobs_r)
        os.close(answers_w)
        self.pid = pid
        self.stdin = os.fdopen(jobs_w, "wb")
        self.stdout = os.fdopen(answers_r, "rb")
        self.returncode = None

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        import subprocess
        import time

        if timeout is None:
            if self.returncode is None:
                self.returncode = os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
            return self.returncode
        deadline, delay = time.monotonic() + timeout, 0.0005
        while self.poll() is None:
            if time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"figure process {self.pid}", timeout)
            time.sleep(delay)
            delay = min(2 * delay, 0.05)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        import signal

        self.send_signal(signal.SIGKILL)


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # every figure is written and closed, the answer flushed: the interpreter's teardown (0.1 s with matplotlib
    # loaded, which the parent would wait for) has nothing left to do
    os._exit(status)
