"""Building and reading the graph's messages: stamps, the state, forces, the estimate (fast CDR paths in wire.py).

The numbers of each per-sample message are mapped by field name
(:func:`avc_ros.interfaces.state_wire_values`), never shuffled by index.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .. import interfaces as ifc
from .. import stamps
from ..core.state import CartState


def to_stamp(t: float):
    """builtin_interfaces/Time for t (s), rounded to the nanosecond."""
    from builtin_interfaces.msg import Time

    sec, nanosec = stamps.parts_of(stamps.ns_of_time(t))
    return Time(sec=sec, nanosec=nanosec)


def stamp_ns(stamp) -> int:
    """The integer nanoseconds of a message's ``builtin_interfaces/Time`` stamp."""
    return stamps.ns_of(stamp.sec, stamp.nanosec)


def joint_state(stamp, state: CartState, applied: float = 0.0, frame_id: str = ""):
    """The state message: positions (m), velocities (m/s) of the carts (:data:`avc_ros.interfaces.JOINT_NAMES`).

    ``effort`` is [0, applied]: the force (N) the actuator between the carts was
    applying when the sample was taken (the command of the previous sample, as
    clipped and held by the plant); the primary cart has no actuator. ``frame_id``
    is "" for a loop sample, :data:`avc_ros.interfaces.INACTIVE_STATE_FRAME` for a
    state published while the plant is not actuating.
    """
    from sensor_msgs.msg import JointState

    s = state.with_velocities()
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.name = list(ifc.JOINT_NAMES)
    msg.position = [s.x1, s.x2]
    msg.velocity = [s.v1, s.v2]
    msg.effort = [0.0, applied]
    return msg


def parse_joint_state(msg) -> tuple[CartState, float] | str:
    """(state, applied force) from a state message, or the reason it is rejected."""
    if tuple(msg.name) != ifc.JOINT_NAMES:
        return f"joint names {list(msg.name)} (expected {list(ifc.JOINT_NAMES)})"
    if len(msg.position) != 2 or len(msg.velocity) != 2:
        return f"{len(msg.position)} positions and {len(msg.velocity)} velocities (expected 2 and 2)"
    x1, x2 = msg.position
    v1, v2 = msg.velocity
    if not (math.isfinite(x1) and math.isfinite(x2) and math.isfinite(v1) and math.isfinite(v2)):
        return "a non-finite position or velocity"
    applied = msg.effort[1] if len(msg.effort) == 2 else math.nan
    return CartState(x1, v1, x2, v2), applied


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
    msg.layout.dim = [MultiArrayDimension(label=",".join(ifc.ESTIMATE_FIELDS), size=len(ifc.ESTIMATE_FIELDS), stride=1)]
    msg.data = [float(v) for v in values]
    return msg


def parse_estimate(msg) -> dict | str:
    """The estimate's fields by name, or the reason it is rejected."""
    if len(msg.data) != len(ifc.ESTIMATE_FIELDS):
        return f"{len(msg.data)} values (expected {len(ifc.ESTIMATE_FIELDS)})"
    if msg.layout.dim and msg.layout.dim[0].label != ",".join(ifc.ESTIMATE_FIELDS):
        return f"layout label {msg.layout.dim[0].label!r}"
    values = list(msg.data)
    if not all(math.isfinite(v) for v in values):
        return "a non-finite value"
    return dict(zip(ifc.ESTIMATE_FIELDS, values, strict=True))


def message_class(msgtype: str):
    """The Python class of "pkg/msg/Type" (what rosidl_runtime_py.get_message does)."""
    import importlib

    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


# -- per-sample wire shapes (see wire.py) --------------------------------------------------------
_shapes: dict = {}


def shape(name: str):
    """The fixed CDR shapes of the graph's per-sample messages, values in wire order.

    ``state``: :data:`avc_ros.interfaces.STATE_WIRE_FIELDS`; ``command`` and
    ``disturbance``, ``disturbance_estimate``: force.x; ``estimate``: ifc.ESTIMATE_FIELDS.
    """
    if name not in _shapes:
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from .wire import Shape

        def state(stamp, v):
            msg = joint_state(stamp, *ifc.state_from_wire(v))
            msg.effort = [v[4], v[5]]
            return msg

        def inactive_state(stamp, v):
            msg = state(stamp, v)
            msg.header.frame_id = ifc.INACTIVE_STATE_FRAME
            return msg

        force = ("wrench.force.x",)
        data = tuple(f"data[{i}]" for i in range(len(ifc.ESTIMATE_FIELDS)))
        builders = {
            "state": (JointState, state, ifc.STATE_WIRE_FIELDS, True),
            "inactive_state": (JointState, inactive_state, ifc.STATE_WIRE_FIELDS, True),
            "command": (WrenchStamped, lambda st, v: wrench(st, v[0], ifc.FORCE_FRAME), force, True),
            "disturbance": (WrenchStamped, lambda st, v: wrench(st, v[0], ifc.DISTURBANCE_FRAME), force, True),
            "estimate": (Float64MultiArray, lambda st, v: estimate_message(v), data, False),
        }
        cls, build, paths, stamped = builders[name]
        _shapes[name] = Shape(cls, build, paths, stamped)
    return _shapes[name]


#: every per-sample shape (see :func:`shape`)
SHAPES = ("state", "inactive_state", "command", "disturbance", "estimate")


def prepare_shapes() -> None:
    """Learn every per-sample shape now (a node calls it when it is built), not at the loop's first sample."""
    for name in SHAPES:
        shape(name)


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def read_state(data: bytes):
    """(stamp sec, nanosec, state, applied force) from a serialized state, or the reason it is rejected."""
    sh = shape("state")
    fast = sh.decode(data)
    if fast is None:
        msg = sh.deserialize(data)
        if msg.header.frame_id == ifc.INACTIVE_STATE_FRAME:
            return f"frame_id {ifc.INACTIVE_STATE_FRAME!r}: the plant is not actuating (not a loop sample)"
        parsed = parse_joint_state(msg)
        if isinstance(parsed, str):
            return parsed
        return msg.header.stamp.sec, msg.header.stamp.nanosec, *parsed
    sec, nsec, values = fast
    state, applied = ifc.state_from_wire(values)
    if not _finite(state):
        return "a non-finite position or velocity"
    return sec, nsec, state, applied


def encode_state(sec: int, nanosec: int, state: CartState, applied: float, inactive: bool = False) -> bytes:
    """CDR bytes of the state message (the fast path); ``inactive``: marked as not actuating
    (:data:`avc_ros.interfaces.INACTIVE_STATE_FRAME`)."""
    return shape("inactive_state" if inactive else "state").encode(sec, nanosec, ifc.state_wire_values(state, applied))


#: frame_id of each force shape (the contract: :mod:`avc_ros.interfaces`)
_FORCE_FRAMES = {"command": ifc.FORCE_FRAME, "disturbance": ifc.DISTURBANCE_FRAME}


def read_force(data: bytes, name: str = "command"):
    """(stamp sec, nanosec, force.x) from a serialized WrenchStamped, or the reason it is rejected.

    A force in another frame than the contract's (a command not in ``absorber_cart``) is rejected: the fast
    path matches the frame in its template, the slow path checks it."""
    sh = shape(name)
    fast = sh.decode(data)
    if fast is None:
        msg = sh.deserialize(data)
        frame = _FORCE_FRAMES[name]
        if msg.header.frame_id != frame:
            return f"frame_id {msg.header.frame_id!r} (expected {frame!r})"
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
    return dict(zip(ifc.ESTIMATE_FIELDS, values, strict=True))


stamp_of_ns = stamps.parts_of
seconds_of = stamps.time_of


def take_state(node, data: bytes):
    """(sec, nanosec, state, applied force, stamp ns) of a serialized state for ``node``, or None.

    A rejected state is counted in ``node.counts["rejected_states"]`` and logged
    through the node's throttle ``node.warn``. A state marked as not actuating
    (:func:`avc_ros.interfaces.is_inactive_state`) is not a loop sample: it is
    counted in ``node.counts["inactive_states"]`` and not returned.
    """
    state = read_state(data)
    if isinstance(state, str):
        if ifc.is_inactive_state(data):  # refused by read_state's slow path, and not a defect: counted apart
            node.counts["inactive_states"] = node.counts.get("inactive_states", 0) + 1
            return None
        node.counts["rejected_states"] += 1
        node.warn(node.get_logger().warning, f"rejected a state message: {state}")
        return None
    sec, nsec, meas, applied = state
    return sec, nsec, meas, applied, stamps.ns_of(sec, nsec)
