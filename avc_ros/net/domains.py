"""ROS domain ids held by file locks, so that two graphs on this machine never meet.

Two kinds of holder, each with its own lock file per (network namespace, domain id):

- an ``avc run`` (:class:`DomainLock`, kind ``run``): :func:`avc_ros.app.graph.claim_domain` takes the domain
  ``ROS_DOMAIN_ID`` names, or the first free one from 0 up;
- a session of the tests or the benchmarks (:func:`session_domain`, kind ``session``): one domain for every
  process the session starts, from the top of the range down, where runs are least likely to be. A run that
  chooses its own domain passes over the sessions' (:func:`session_held`).

And every avc_ros node process announces its nodes on its domain (:func:`announce_nodes`, one lock file per
process, held while it runs), so that ``avc run`` knows at once, without listening to the middleware, that
a node of its names runs on a domain outside any run (someone's ``ros2 run avc_ros plant_node``):
:func:`nodes_on_domain`. Nodes of other programs are found by discovery only (avc_ros.app.graph).

Domain ids stay in 0..:data:`MAX_DOMAIN_ID`: on Linux the ports of the higher ids fall into the kernel's
ephemeral range (ROS 2's "The ROS_DOMAIN_ID" concept page), where another socket can hold them. A lock is a
``flock``: released when its holder exits, however it exits. Depends on nothing but the standard library,
so a benchmark can take its domain before it imports rclpy.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path

MAX_DOMAIN_ID = 101  # the ROS 2 domain ids safe on every platform


def _net() -> int:
    """The network namespace's inode: graphs in different namespaces do not meet."""
    try:
        return os.stat("/proc/self/ns/net").st_ino
    except OSError:
        return 0


class DomainLock:
    """An exclusive lock on a ROS domain id for this network namespace (a file lock: released when the
    holder exits, however it exits). ``kind``: ``run`` (an ``avc run``) or ``session`` (tests, benchmarks)."""

    def __init__(self, domain_id: int, kind: str = "run"):
        self.domain_id = domain_id
        name = f"domain{domain_id}" if kind == "run" else f"{kind}-domain{domain_id}"
        self.path = Path(tempfile.gettempdir()) / f"avc_ros-net{_net()}-{name}.lock"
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


#: this process's announcements of its nodes: (the locked file's descriptor, its path), released at exit
_ANNOUNCED: list[tuple[int, Path]] = []


def _presence_glob(domain_id: int) -> str:
    return f"avc_ros-net{_net()}-domain{domain_id}-pid*.nodes"


def announce_nodes(domain_id: int, names, run_id: str = "") -> None:
    """Say, until this process exits, that it runs the nodes ``names`` (fully qualified) on ``domain_id``, for
    the run ``run_id`` ("" outside a run): a file locked while the process lives (a flock, released however
    it exits). Best effort: a directory that cannot be written leaves the nodes to be found by discovery."""
    path = Path(tempfile.gettempdir()) / _presence_glob(domain_id).replace("pid*", f"pid{os.getpid()}")
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.ftruncate(fd, 0)
        os.write(fd, "".join(f"{n}\n" for n in [f"run {run_id}", *names]).encode())
    except OSError:
        os.close(fd)
        return
    _ANNOUNCED.append((fd, path))


def withdraw_nodes() -> None:
    """End this process's announcements (:func:`announce_nodes`): its files removed, their locks released. A
    process that dies without it leaves a file whose lock is free, which :func:`nodes_on_domain` removes."""
    while _ANNOUNCED:
        fd, path = _ANNOUNCED.pop()
        with contextlib.suppress(OSError):
            path.unlink()
        with contextlib.suppress(OSError):
            os.close(fd)


def nodes_on_domain(domain_id: int, run_id: str | None = None) -> dict[int, list[str]]:
    """pid -> the node names announced (:func:`announce_nodes`) by each live avc_ros process on ``domain_id``,
    those of the run ``run_id`` left out. A file whose process has ended (its lock free) is removed."""
    found: dict[int, list[str]] = {}
    for path in Path(tempfile.gettempdir()).glob(_presence_glob(domain_id)):
        try:
            pid = int(path.name.rsplit("-pid", 1)[1].split(".")[0])
            fd = os.open(path, os.O_RDONLY)
        except (OSError, ValueError):
            continue
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:  # held: the process runs
                lines = os.read(fd, 1 << 16).decode(errors="replace").splitlines()
                if lines and lines[0].startswith("run ") and run_id is not None and lines[0][4:] == run_id:
                    continue
                found[pid] = [n for n in lines[1:] if n]
                continue
            with contextlib.suppress(OSError):  # its process has ended
                path.unlink()
        finally:
            os.close(fd)
    return found
