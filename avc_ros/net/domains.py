"""ROS domain ids held by file locks, so that two graphs on this machine never meet.

Two kinds of holder, each with its own lock file per (network namespace, domain id):

- an ``avc run`` (:class:`DomainLock`, kind ``run``): :func:`avc_ros.app.graph.claim_domain` takes the domain
  ``ROS_DOMAIN_ID`` names, or the first free one from 0 up;
- a session of the tests or the benchmarks (:func:`session_domain`, kind ``session``): one domain for every
  process the session starts, from the top of the range down, where runs are least likely to be. A run that
  chooses its own domain passes over the sessions' (:func:`session_held`).

Domain ids stay in 0..:data:`MAX_DOMAIN_ID`: on Linux the ports of the higher ids fall into the kernel's
ephemeral range (ROS 2's "The ROS_DOMAIN_ID" concept page), where another socket can hold them. A lock is a
``flock``: released when its holder exits, however it exits. Depends on nothing but the standard library,
so a benchmark can take its domain before it imports rclpy.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

MAX_DOMAIN_ID = 101  # the ROS 2 domain ids safe on every platform


class DomainLock:
    """An exclusive lock on a ROS domain id for this network namespace (a file lock: released when the
    holder exits, however it exits). ``kind``: ``run`` (an ``avc run``) or ``session`` (tests, benchmarks)."""

    def __init__(self, domain_id: int, kind: str = "run"):
        self.domain_id = domain_id
        try:
            net = os.stat("/proc/self/ns/net").st_ino
        except OSError:
            net = 0
        name = f"domain{domain_id}" if kind == "run" else f"{kind}-domain{domain_id}"
        self.path = Path(tempfile.gettempdir()) / f"avc_ros-net{net}-{name}.lock"
        self.fd = None
        self.listener = None  # what claimed it listens with (avc_ros.app.graph.claim_domain), handed on open

    def acquire(self) -> bool:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd
        return True

    def holder(self) -> str:
        try:
            return self.path.read_text().strip() or "?"
        except OSError:
            return "?"

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


#: the session locks this process holds (kept open: released at exit)
_HELD: list[DomainLock] = []


def session_held(domain_id: int) -> bool:
    """A test or benchmark session (of any process, this one included: a flock conflicts across open files) holds
    the domain."""
    probe = DomainLock(domain_id, "session")
    if probe.acquire():
        probe.release()
        return False
    return True


def session_domain() -> int:
    """A domain id for a session of the tests or the benchmarks, held until this process exits: the highest one
    that no other session holds and no ``avc run`` holds now. Each call holds one more. RuntimeError when every
    id is taken."""
    for domain in range(MAX_DOMAIN_ID, 0, -1):
        lock = DomainLock(domain, "session")
        if not lock.acquire():
            continue
        run = DomainLock(domain)
        if not run.acquire():  # an avc run is on it
            lock.release()
            continue
        run.release()
        _HELD.append(lock)
        return domain
    raise RuntimeError(f"no ROS domain in 1..{MAX_DOMAIN_ID} is free of other test or benchmark sessions")


def ensure_session_domain(environ=os.environ) -> int:
    """``ROS_DOMAIN_ID`` for a test or benchmark session: the user's if set, else :func:`session_domain`'s, written
    into ``environ`` (so that every process the session starts inherits it). Returns the domain id.

    The user's domain is held as a session's too (when no other session holds it already), so that a run that
    chooses its own domain, and another session, pass over it as they pass over any session's."""
    given = environ.get("ROS_DOMAIN_ID", "").strip()
    if given:
        domain = int(given)
        lock = DomainLock(domain, "session")
        if lock.acquire():
            _HELD.append(lock)
        return domain
    domain = session_domain()
    environ["ROS_DOMAIN_ID"] = str(domain)
    return domain
