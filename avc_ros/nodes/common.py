"""What every avc_ros node shares: topic names, QoS, message packing, parameters, diagnostics, main().

The topic contract itself is written down in docs/interfaces.md; the names and
profiles here are its single source in code.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..config import SCHEMA, ConfigError, _check

# Topic names, relative so that a namespace (``--ros-args -r __ns:=/lab1``) moves the whole graph.
STATE_TOPIC = "avc/state"  # sensor_msgs/JointState, plant -> identifier, controller
COMMAND_TOPIC = "avc/force_command"  # geometry_msgs/WrenchStamped, controller -> plant
DISTURBANCE_TOPIC = "avc/disturbance_true"  # geometry_msgs/WrenchStamped, simulated plant only
ESTIMATE_TOPIC = "avc/harmonic_estimate"  # std_msgs/Float64MultiArray, identifier -> controller
DISTURBANCE_ESTIMATE_TOPIC = "avc/disturbance_estimate"  # geometry_msgs/WrenchStamped, identifier: f_e(t)
CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"

#: JointState.name of the two carts, in this order.
JOINT_NAMES = ("primary_cart", "absorber_cart")
#: frame_id of the force messages: the absorber actuator acts between the carts, the disturbance on the primary.
FORCE_FRAME = "absorber_cart"
DISTURBANCE_FRAME = "primary_cart"

#: Fields of the harmonic estimate (Float64MultiArray.data), in order; the layout's one dimension is labelled
#: with them, comma-separated. Times in s, omega in rad/s, forces in N, phase in rad.
ESTIMATE_FIELDS = (
    "t",  # sample time the estimate answers (the state stamp, s)
    "omega_e",  # current best omega (rad/s)
    "amplitude_e",  # current best F0 (N)
    "phase_e",  # current best phase at t = 0 (rad)
    "running_valid",  # 1 if this sample's running estimate was valid, else 0
    "stage",  # 0 waiting, 1 frequency, 2 amplitude, 3 locked
    "latched",  # 1 if a latched estimate exists (the controller's feed-forward), else 0
    "latched_omega",  # latched f_e(t) = a sin(omega (t - t_ref)) + b cos(omega (t - t_ref)); zeros if none
    "latched_a",
    "latched_b",
    "latched_t_ref",
    "restarts",  # identification restarts so far
)
STAGES = ("waiting", "frequency", "amplitude", "locked")

EXIT_OK = 0
EXIT_FAULT = 3  # the run ended on a fault (a watchdog fired, a peer vanished)
EXIT_USAGE = 2  # invalid parameters


def localhost_default() -> None:
    """DDS discovery stays on this machine unless the user chose otherwise."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


# -- QoS --------------------------------------------------------------------------------------
def stream_qos(depth: int = 100, transient_local: bool = False):
    """Per-sample topics: reliable (a recording loses nothing), a deep queue for bursts.

    Publishers (``publisher_qos``) keep 2000 samples (about 2 s) so that a reader
    that falls behind for a moment is caught up instead of losing samples (reliable
    KEEP_LAST drops what a slow reader has not acknowledged once the history is
    full), and offer TRANSIENT_LOCAL: a recorder that asks for it gets the early
    samples even if its reader matched the writer a little after the run began
    (discovery is asynchronous). The identifier and the
    controller subscribe VOLATILE and only see live samples.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
    )


def publisher_qos():
    return stream_qos(2000, transient_local=True)


def subscription_qos(timing_mode: str):
    """Lockstep: TRANSIENT_LOCAL, so a reader that matched a moment late still gets sample 0 (every sample
    counts, and the controller waits for the estimate of each one). Realtime: VOLATILE, live samples only."""
    return stream_qos(100, transient_local=timing_mode == "lockstep")


# -- time --------------------------------------------------------------------------------------
def to_stamp(t: float):
    """builtin_interfaces/Time for t (s), rounded to the nanosecond."""
    from builtin_interfaces.msg import Time

    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def seconds(stamp) -> float:
    """A stamp as float seconds, the time the core works in."""
    return seconds_of(stamp.sec, stamp.nanosec)


# -- messages ----------------------------------------------------------------------------------
def joint_state(stamp, x1: float, v1: float, x2: float, v2: float, applied: float = 0.0):
    """The state message: positions (m), velocities (m/s) of JOINT_NAMES at ``stamp``.

    ``effort`` is [0, applied]: the force (N) the actuator between the carts was
    applying when the sample was taken (the command of the previous sample, as
    clipped and held by the plant); the primary cart has no actuator.
    """
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(JOINT_NAMES)
    msg.position = [x1, x2]
    msg.velocity = [v1, v2]
    msg.effort = [0.0, applied]
    return msg


def parse_joint_state(msg) -> tuple[float, float, float, float] | str:
    """(x1, v1, x2, v2) from a state message, or the reason it is rejected."""
    if tuple(msg.name) != JOINT_NAMES:
        return f"joint names {list(msg.name)} (expected {list(JOINT_NAMES)})"
    if len(msg.position) != 2 or len(msg.velocity) != 2:
        return f"{len(msg.position)} positions and {len(msg.velocity)} velocities (expected 2 and 2)"
    x1, x2 = msg.position
    v1, v2 = msg.velocity
    if not (math.isfinite(x1) and math.isfinite(x2) and math.isfinite(v1) and math.isfinite(v2)):
        return "a non-finite position or velocity"
    return x1, v1, x2, v2


def wrench(stamp, fx: float, frame: str):
    """WrenchStamped with force.x = fx (N) at ``stamp`` (a builtin_interfaces/Time)."""
    from geometry_msgs.msg import WrenchStamped

    msg = WrenchStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    msg.wrench.force.x = fx
    return msg


def estimate_message(values: Sequence[float]):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(ESTIMATE_FIELDS), size=len(ESTIMATE_FIELDS), stride=1)]
    msg.data = [float(v) for v in values]
    return msg


def parse_estimate(msg) -> dict | str:
    """The estimate's fields by name, or the reason it is rejected."""
    if len(msg.data) != len(ESTIMATE_FIELDS):
        return f"{len(msg.data)} values (expected {len(ESTIMATE_FIELDS)})"
    if msg.layout.dim and msg.layout.dim[0].label != ",".join(ESTIMATE_FIELDS):
        return f"layout label {msg.layout.dim[0].label!r}"
    values = list(msg.data)
    if not all(math.isfinite(v) for v in values):
        return "a non-finite value"
    return dict(zip(ESTIMATE_FIELDS, values, strict=True))


# -- parameters --------------------------------------------------------------------------------
#: Node parameters beyond the numerical ones of config.SCHEMA.
def declare_section(node, section: str) -> dict:
    """Declare every parameter of ``section`` on ``node`` and return the checked values.

    Parameters are declared with dynamic typing so that a wrong type in a
    parameter file reaches :func:`avc_ros.config._check`, whose message names
    the parameter and the value. Raises ConfigError.
    """
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for key, spec in SCHEMA[section].items():
        desc = ParameterDescriptor(description=spec.description, dynamic_typing=True)
        value = node.declare_parameter(key, spec.default, desc).value
        values[key] = _check(section, key, value, f"node {node.get_name()}")
    return values


class Throttle:
    """At most one message per ``period`` s (wall clock), counting what was suppressed."""

    def __init__(self, period: float = 1.0):
        self.period = period
        self._last = -math.inf
        self.suppressed = 0

    def __call__(self, log: Callable[[str], None], text: str) -> None:
        now = time.monotonic()
        if now - self._last >= self.period:
            extra = f" ({self.suppressed} more since the last report)" if self.suppressed else ""
            log(text + extra)
            self._last = now
            self.suppressed = 0
        else:
            self.suppressed += 1


# -- statistics --------------------------------------------------------------------------------
@dataclass
class LatencyStats:
    """Latencies (s) of every sample, for a run's distribution; cheap per sample (a list append)."""

    values: list = field(default_factory=list)

    def add(self, seconds_: float) -> None:
        self.values.append(seconds_)

    def summary(self) -> dict:
        if not self.values:
            return {"count": 0, "p50": None, "p99": None, "max": None}
        a = np.asarray(self.values)
        p50, p99 = np.percentile(a, [50.0, 99.0])
        return {"count": int(a.size), "p50": float(p50), "p99": float(p99), "max": float(a.max())}


class RateMeter:
    """Achieved rate (Hz) of an event stream on the wall clock, over the last report interval and overall."""

    def __init__(self):
        self.count = 0
        self._first = None
        self._last_report = (time.monotonic(), 0)

    def tick(self) -> None:
        if self._first is None:
            self._first = time.monotonic()
        self.count += 1

    def recent(self) -> float:
        now = time.monotonic()
        t0, c0 = self._last_report
        self._last_report = (now, self.count)
        return (self.count - c0) / (now - t0) if now > t0 else 0.0

    def overall(self) -> float | None:
        if self._first is None or self.count < 2:
            return None
        span = time.monotonic() - self._first
        return (self.count - 1) / span if span > 0 else None


def diagnostic_array(node, name: str, level: int, message: str, values: dict):
    """A DiagnosticArray with one status; values become KeyValue strings (None -> "")."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="avc_ros")
    status.values = [KeyValue(key=k, value="" if v is None else _fmt(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    arr.status = [status]
    return arr


def _fmt(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


# -- process -----------------------------------------------------------------------------------
def make_executor(kind: str):
    """The executor the nodes use: ``events`` (rclpy.experimental.EventsExecutor) or ``single``."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def spin_until_done(executor, done) -> None:
    """Spin until the Future ``done`` completes.

    Always with a finite timeout: in these rclpy wheels the EventsExecutor's
    spin_until_future_complete without one busy-waits and never dispatches.
    """
    while not done.done():
        executor.spin_until_future_complete(done, timeout_sec=0.5)


def run_node(factory: Callable[[], object], argv: list[str] | None = None) -> int:
    """Create the node from ``factory``, spin it until it is done or signalled; returns the exit status.

    The node provides ``executor_kind``, ``done`` (an rclpy Future whose result
    is ``(status, reason)``), ``run(executor)`` and ``close()``, and a wall-clock
    timer of its own (Python signal handlers run between callbacks). SIGINT and
    SIGTERM complete ``done``, so ``close()`` still runs with the context alive
    (final diagnostics, zero force). An invalid parameter ends with one line
    naming it and status 2.
    """
    localhost_default()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    argv = sys.argv if argv is None else argv
    prog = os.path.basename(argv[0]) if argv else "avc_ros"
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    holder = {}

    def on_signal(signum, _frame):
        node = holder.get("node")
        if node is not None and not node.done.done():
            node.done.set_result((EXIT_OK, f"stopped by {signal.Signals(signum).name}"))
        elif node is None:
            raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = EXIT_OK
    try:
        try:
            node = factory()
        except ConfigError as e:
            print(f"{prog}: error: {e}", file=sys.stderr)
            return EXIT_USAGE
        holder["node"] = node
        # Python runs signal handlers between callbacks; this timer guarantees there is one every 0.1 s.
        node.create_timer(0.1, lambda: None, clock=steady_clock())
        try:
            executor = make_executor(node.executor_kind)
            executor.add_node(node)
            status, reason = node.run(executor)
            if reason:
                (node.get_logger().error if status else node.get_logger().info)(reason)
        finally:
            node.close()
            node.destroy_node()
    except KeyboardInterrupt:
        status = 130
    finally:
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return status


def message_class(msgtype: str):
    """The Python class of "pkg/msg/Type" (what rosidl_runtime_py.get_message does)."""
    import importlib

    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def ack_timeout():
    from rclpy.duration import Duration

    return Duration(seconds=1.0)


# -- per-sample wire shapes (see wire.py) --------------------------------------------------------
_shapes: dict = {}


def shape(name: str):
    """The fixed CDR shapes of the graph's per-sample messages, values in wire order.

    ``state``: x1, x2, v1, v2, effort primary (0), effort absorber; ``command`` and
    ``disturbance``, ``disturbance_estimate``: force.x; ``estimate``: ESTIMATE_FIELDS.
    """
    if name not in _shapes:
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from .wire import Shape

        def state(stamp, v):
            msg = joint_state(stamp, v[0], v[2], v[1], v[3])
            msg.effort = [v[4], v[5]]
            return msg

        builders = {
            "state": (JointState, state, 6, True),
            "command": (WrenchStamped, lambda st, v: wrench(st, v[0], FORCE_FRAME), 1, True),
            "disturbance": (WrenchStamped, lambda st, v: wrench(st, v[0], DISTURBANCE_FRAME), 1, True),
            "estimate": (Float64MultiArray, lambda st, v: estimate_message(v), len(ESTIMATE_FIELDS), False),
        }
        cls, build, n, stamped = builders[name]
        _shapes[name] = Shape(cls, build, n, stamped)
    return _shapes[name]


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def read_state(data: bytes):
    """(stamp sec, nanosec, (x1, v1, x2, v2)) from a serialized state, or the reason it is rejected."""
    sh = shape("state")
    fast = sh.decode(data)
    if fast is None:
        msg = sh.deserialize(data)
        meas = parse_joint_state(msg)
        if isinstance(meas, str):
            return meas
        return msg.header.stamp.sec, msg.header.stamp.nanosec, meas
    sec, nsec, (x1, x2, v1, v2, _e0, _e1) = fast
    if not _finite((x1, x2, v1, v2)):
        return "a non-finite position or velocity"
    return sec, nsec, (x1, v1, x2, v2)


def read_force(data: bytes, name: str = "command"):
    """(stamp sec, nanosec, force.x) from a serialized WrenchStamped, or the reason it is rejected."""
    sh = shape(name)
    fast = sh.decode(data)
    if fast is None:
        msg = sh.deserialize(data)
        sec, nsec, fx = msg.header.stamp.sec, msg.header.stamp.nanosec, msg.wrench.force.x
    else:
        sec, nsec, (fx,) = fast
    if not math.isfinite(fx):
        return "a non-finite force"
    return sec, nsec, fx


def read_estimate(data: bytes):
    """The estimate's fields by name from a serialized message, or the reason it is rejected."""
    sh = shape("estimate")
    fast = sh.decode(data)
    if fast is None:
        return parse_estimate(sh.deserialize(data))
    values = fast[2]
    if not _finite(values):
        return "a non-finite value"
    return dict(zip(ESTIMATE_FIELDS, values, strict=True))


def stamp_of_ns(ns: int):
    """(sec, nanosec) of a time in ns."""
    return divmod(ns, 1_000_000_000)


def seconds_of(sec: int, nanosec: int) -> float:
    """The core's float time of a stamp; the same arithmetic as :func:`seconds`."""
    return sec + nanosec * 1e-9


def steady_clock():
    """The monotonic clock, for watchdogs and diagnostics: it runs whatever /clock does."""
    from rclpy.clock import Clock
    from rclpy.clock_type import ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


def take_state(node, data: bytes):
    """(sec, nanosec, measurement, stamp ns) of a serialized state for ``node``, or None.

    A rejected state is counted in ``node.counts["rejected_states"]`` and logged
    through the node's throttle ``node.warn``.
    """
    state = read_state(data)
    if isinstance(state, str):
        node.counts["rejected_states"] += 1
        node.warn(node.get_logger().warning, f"rejected a state message: {state}")
        return None
    sec, nsec, meas = state
    return sec, nsec, meas, sec * 1_000_000_000 + nsec
