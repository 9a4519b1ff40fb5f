"""What the test modules share: starting and cleaning up node processes, a probe node, free UDP ports."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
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


_SPARE: dict[str, int] = {}


def spare_domain(name: str) -> int:
    """A second ROS domain for the tests called ``name`` (the same one at every call), held by this session alone
    (:func:`avc_ros.net.domains.session_domain`): for graphs that must not meet the session's other graphs."""
    if name not in _SPARE:
        from avc_ros.net.domains import session_domain

        _SPARE[name] = session_domain()
    return _SPARE[name]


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


#: s a node process may take to exit after SIGINT before :func:`processes` dumps its stacks and kills it: its own
#: teardown bound (avc_ros.nodes.process.TEARDOWN_TIMEOUT, 10 s, after which it dumps and exits by itself) and a
#: margin for a loaded machine. The 5 s used before was inside that bound: a node still tearing down on a loaded
#: machine was SIGKILLed, and a test that then read its exit status failed with -9 and no evidence.
STOP_GRACE = 15.0


@contextlib.contextmanager
def processes():
    """Yield a list to append Popen objects to; every one is stopped afterwards: SIGINT, up to
    :data:`STOP_GRACE` s for all of them to exit, then for any still running SIGUSR1 (a node process writes every
    thread's Python stack to its log) and SIGKILL. A process killed that way gets ``p.hung`` set to the end of
    its log, for a test that reads its exit status afterwards (:func:`stopped_status`)."""
    procs: list[subprocess.Popen] = []
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGUSR1)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(2.0)
                p.kill()
                p.wait()
                p.hung = log_tail(getattr(p, "log", None)) or "(no log kept)"


def stopped_status(p: subprocess.Popen) -> int:
    """The exit status of a process that :func:`processes` stopped, or an AssertionError with the end of its
    log (its stack dump) if it had to be killed."""
    hung = getattr(p, "hung", None)
    if hung is not None:
        raise AssertionError(
            f"{' '.join(map(str, p.args))} (pid {p.pid}) had not exited {STOP_GRACE} s after SIGINT; SIGUSR1 "
            f"sent, then SIGKILL; its log ends:\n{hung}"
        )
    return p.returncode


def start_node(procs, node: str, params: Path, *extra: str, log: Path | None = None) -> subprocess.Popen:
    """``python -m avc_ros.nodes.NODE``, its stdout and stderr to ``log`` (kept as ``p.log`` for
    :func:`exit_status`)."""
    cmd = [sys.executable, "-m", f"avc_ros.nodes.{node}", "--ros-args", "--params-file", str(params), *extra]
    out = open(log, "w") if log else subprocess.DEVNULL
    p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env(), cwd=ROOT)
    p.log = log
    procs.append(p)
    return p


def log_tail(log: Path | None, chars: int = 6000) -> str:
    """The end of a process's log ("" without one)."""
    if log is None or not Path(log).exists():
        return ""
    return Path(log).read_text(errors="replace")[-chars:]


def exit_status(p: subprocess.Popen, timeout: float, log: Path | None = None) -> int:
    """``p``'s exit status once it exits within ``timeout`` s. A node process that has not: SIGUSR1 (a node
    process writes every thread's Python stack to stderr, avc_ros/nodes/process.py), a moment for the dump,
    and an AssertionError with the end of its log (``log``, by default the one :func:`start_node` gave it),
    so that what it waited in is in the test's report; the caller's cleanup kills it."""
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        pass
    log = log if log is not None else getattr(p, "log", None)
    with contextlib.suppress(ProcessLookupError):
        p.send_signal(signal.SIGUSR1)
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(2.0)
    tail = log_tail(log) if log is not None else "(no log kept)"
    after = "still running" if p.poll() is None else f"then exited with status {p.returncode}"
    raise AssertionError(
        f"{' '.join(map(str, p.args))} (pid {p.pid}) had not exited within {timeout} s; SIGUSR1 sent ({after}); "
        f"its log ends:\n{tail}"
    )


def avc(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "avc_ros", *args], capture_output=True, text=True, env=env(), cwd=ROOT, **kw
    )


class ColconInstall:
    """The package built with colcon (colcon-core and colcon-ros from PyPI) into ``base``: ``prefix``
    (install/avc_ros), ``lib`` (where ``ros2 run`` finds the executables) and ``env`` (the environment that
    ``source install/setup.bash`` gives: the install on AMENT_PREFIX_PATH and PYTHONPATH)."""

    def __init__(self, base: Path):
        import shutil

        src = base / "src" / "avc_ros"
        ignore = shutil.ignore_patterns(".venv", ".git", "results", "build", "install", "log", "__pycache__")
        shutil.copytree(ROOT, src, ignore=ignore)
        colcon = Path(sys.executable).with_name("colcon")
        self.build = subprocess.run(
            [str(colcon), "build", "--base-paths", "src", "--build-base", "build", "--install-base", "install"],
            cwd=base,
            capture_output=True,
            text=True,
            env=env(),
            timeout=300,
        )
        self.base = base
        self.prefix = base / "install" / "avc_ros"
        self.lib = self.prefix / "lib" / "avc_ros"
        self.env = env()
        if self.build.returncode == 0:
            site = next(self.prefix.glob("lib/python*/site-packages"))
            self.env["AMENT_PREFIX_PATH"] = str(self.prefix)
            self.env["PYTHONPATH"] = os.pathsep.join(p for p in (str(site), self.env.get("PYTHONPATH", "")) if p)


def free_ports(n: int = 2) -> tuple[int, ...]:
    """``n`` UDP ports on 127.0.0.1 that were free a moment ago (for a target and a host)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return tuple(s.getsockname()[1] for s in socks)
    finally:
        for s in socks:
            s.close()


def params_file(tmp_path, *overrides) -> Path:
    """The effective parameter file of config/avc.yaml with ``overrides`` (NODE.PARAM=VALUE), in tmp_path."""
    from avc_ros.config import load_config, params_file_text

    f = tmp_path / "params.yaml"
    f.write_text(params_file_text(load_config(ROOT / "config" / "avc.yaml", list(overrides))))
    return f


class DiagnosticsListener:
    """An rclpy node in the test process that only listens to the diagnostics (no publisher a node could adapt to)."""

    def __init__(self, name: str = "diagnostics_listener"):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray

        from avc_ros import interfaces as ifc

        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node(name)
        self.diagnostics = {}

        def diag(msg):
            for s in msg.status:
                self.diagnostics[s.name] = (s.level[0], s.message, {kv.key: kv.value for kv in s.values})

        self.node.create_subscription(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC, diag, 10)

    def spin(self, seconds: float, until=None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.02)
            if until is not None and until():
                return

    def close(self) -> None:
        from avc_ros.nodes.participant import release_discovery_listener

        release_discovery_listener(self.node)  # the teardown of a participant as the nodes do it
        self.node.destroy_node()
        self.rclpy.shutdown()


class Probe(DiagnosticsListener):
    """An rclpy node in the test process that plays the plant: publishes states, collects commands and diagnostics."""

    def __init__(self):
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState

        from avc_ros import interfaces as ifc
        from avc_ros.nodes.qos import stream_qos

        super().__init__("probe")
        self.pub = self.node.create_publisher(JointState, ifc.STATE_TOPIC, stream_qos())
        self.commands = []
        self.node.create_subscription(WrenchStamped, ifc.COMMAND_TOPIC, self.commands.append, stream_qos())

    def state(self, k: int, x1=0.001, v1=0.0, x2=0.0, v2=0.0, names=None, frame_id="") -> None:
        from avc_ros.core.state import CartState
        from avc_ros.nodes.messages import joint_state, to_stamp

        msg = joint_state(to_stamp(k * 0.000884), CartState(x1, v1, x2, v2), frame_id=frame_id)
        if names is not None:
            msg.name = names
        self.pub.publish(msg)


#: the most of a realtime run's samples the command watchdog may zero in a run that still counts as completed.
#: Measured, 8 s realtime runs without any fault injected: 3-20 of the 9,050 samples on the quiet machine
#: (up to 0.22 %), 298 and 1,007 (3.3 %, 11 %) with four other test sessions on the 2 cores; 25 % is 2.3x
#: the worst, and a loop whose commands stop arriving zeroes nearly all of them.
WATCHDOG_ZERO_MAX = 0.25


def completed_run(returncode: int, out: Path) -> bool:
    """An ``avc run`` that completed: status 0, or 3 when the only fault is the command watchdog and it zeroed
    at most :data:`WATCHDOG_ZERO_MAX` of the samples.

    A realtime run on this non-real-time machine sees commands come late now and then, long enough for the
    watchdog to give zero force for a sample (a few per run even on a quiet machine); such a run says so in
    metrics.json and exits 3 (the documented status of a faulted run)."""
    import json

    if returncode == 0:
        return True
    m = json.loads((Path(out) / "metrics.json").read_text())
    faults = m.get("faults") or []
    if returncode != 3 or [f["fault"] for f in faults] != ["command_watchdog"]:
        return False
    samples = m["duration"] / m["sample_period"]
    return faults[0]["count"] <= WATCHDOG_ZERO_MAX * samples


def udp_driver(timeout: float = 0.1):
    """The udp driver configured against a fake target socket on loopback: (driver, target socket, host address).

    The driver runs with the ECP's encoder resolution and the given ``udp_timeout`` (s)."""
    from avc_ros import drivers
    from avc_ros.config import load_config

    local, target = free_ports()
    p = load_config(
        None,
        [
            "plant_node.driver=udp",
            "plant_node.encoder_counts_per_meter=226630.0",
            f"plant_node.udp_local_port={local}",
            f"plant_node.udp_target_port={target}",
            f"plant_node.udp_timeout={timeout}",
        ],
    ).section("plant_node")
    d = drivers.load("udp")
    d.configure(p)
    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", target))
    fake.settimeout(1.0)
    return d, fake, ("127.0.0.1", local)
