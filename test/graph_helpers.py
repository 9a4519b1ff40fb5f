"""Starting and cleaning up node processes in tests."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def env() -> dict:
    e = dict(os.environ)
    e.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    e["PYTHONUNBUFFERED"] = "1"
    return e


def leftovers(marker: str) -> list[int]:
    """PIDs of processes whose command line contains ``marker`` (a test's tmp path)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd and "avc_ros" in cmd:
            out.append(int(d.name))
    return out


@contextlib.contextmanager
def processes():
    """Yield a list to append Popen objects to; every one is stopped (SIGINT, then SIGKILL) afterwards."""
    procs: list[subprocess.Popen] = []
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def start_node(procs, node: str, params: Path, *extra: str, log: Path | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", f"avc_ros.nodes.{node}", "--ros-args", "--params-file", str(params), *extra]
    out = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115
    p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env(), cwd=ROOT)
    procs.append(p)
    return p


def avc(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "avc_ros.cli", *args], capture_output=True, text=True, env=env(), cwd=ROOT, **kw
    )
