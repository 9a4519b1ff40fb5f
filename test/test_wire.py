"""The fixed-shape CDR fast path agrees with rclpy's own serializer, and falls back on anything else."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message

from avc_ros import interfaces as ifc
from avc_ros.core.state import CartState
from avc_ros.nodes import messages as c

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
stamps = st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 999_999_999))


@settings(max_examples=200, deadline=None)
@given(stamps, st.lists(finite, min_size=5, max_size=5))
def test_state_fast_path_equals_rclpy(stamp, v):
    from builtin_interfaces.msg import Time

    x1, v1, x2, v2, applied = v
    msg = c.joint_state(Time(sec=stamp[0], nanosec=stamp[1]), CartState(x1, v1, x2, v2), applied)
    data = serialize_message(msg)
    assert c.read_state(data) == (stamp[0], stamp[1], (x1, v1, x2, v2), applied)
    # and the encoder writes what rclpy reads back
    back = deserialize_message(c.encode_state(*stamp, CartState(x1, v1, x2, v2), applied), msg.__class__)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == stamp
    assert list(back.name) == list(ifc.JOINT_NAMES)
    assert list(back.position) == [x1, x2] and list(back.velocity) == [v1, v2] and list(back.effort) == [0, applied]


@settings(max_examples=100, deadline=None)
@given(stamps, finite)
def test_force_fast_path_equals_rclpy(stamp, fx):
    from builtin_interfaces.msg import Time

    data = serialize_message(c.wrench(Time(sec=stamp[0], nanosec=stamp[1]), fx, ifc.FORCE_FRAME))
    assert c.read_force(data) == (stamp[0], stamp[1], fx)
    back = deserialize_message(c.shape("command").encode(*stamp, (fx,)), c.shape("command").msg_class)
    assert back.wrench.force.x == fx and back.header.frame_id == ifc.FORCE_FRAME


@settings(max_examples=100, deadline=None)
@given(st.lists(finite, min_size=len(ifc.ESTIMATE_FIELDS), max_size=len(ifc.ESTIMATE_FIELDS)))
def test_estimate_fast_path_equals_rclpy(values):
    data = serialize_message(c.estimate_message(values))
    assert c.read_estimate(data) == dict(zip(ifc.ESTIMATE_FIELDS, values, strict=True))


def test_other_shapes_take_the_slow_path_with_the_same_rules():
    from builtin_interfaces.msg import Time

    stamp = Time(sec=3, nanosec=5)
    msg = c.joint_state(stamp, CartState(1.0, 2.0, 3.0, 4.0))
    msg.header.frame_id = "ecp_base"  # a driver with a frame id: not the template, still accepted
    assert c.shape("state").decode(serialize_message(msg)) is None
    assert c.read_state(serialize_message(msg)) == (3, 5, (1.0, 2.0, 3.0, 4.0), 0.0)
    msg.name = ["primary_cart", "absorber"]
    assert "joint names" in c.read_state(serialize_message(msg))
    msg = c.joint_state(stamp, CartState(1.0, 2.0, 3.0, 4.0))
    msg.position = [1.0, 2.0, 3.0]
    msg.velocity = [1.0]  # same byte length as a good message, wrong counts
    assert "3 positions and 1 velocities" in c.read_state(serialize_message(msg))
    for bad in (math.nan, math.inf, -math.inf):
        assert "non-finite" in c.read_state(serialize_message(c.joint_state(stamp, CartState(bad, 0.0, 0.0, 0.0))))
        assert "non-finite" in c.read_force(serialize_message(c.wrench(stamp, bad, ifc.FORCE_FRAME)))
    other_frame = serialize_message(c.wrench(stamp, 1.5, "world"))
    assert c.shape("command").decode(other_frame) is None
    assert c.read_force(other_frame) == "frame_id 'world' (expected 'absorber_cart')"  # issue 13.3: not applied
    assert c.read_force(serialize_message(c.wrench(stamp, 1.5, ifc.FORCE_FRAME))) == (3, 5, 1.5)


@settings(max_examples=50, deadline=None)
@given(stamps, st.lists(finite, min_size=5, max_size=5))
def test_encoded_bytes_equal_rosbags_serialization(stamp, v):
    """A second, independent serializer (which zeroes the alignment padding) writes the very same bytes."""
    from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
    from rosbags.typesys.stores.ros2_jazzy import sensor_msgs__msg__JointState as JointState
    from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Header as Header

    from avc_ros.msgtypes import typestore

    x1, v1, x2, v2, applied = v
    msg = JointState(
        Header(Time(*stamp), ""),
        list(ifc.JOINT_NAMES),
        np.array([x1, x2]),
        np.array([v1, v2]),
        np.array([0.0, applied]),
    )
    expected = bytes(typestore().serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    assert c.encode_state(*stamp, CartState(x1, v1, x2, v2), applied) == expected
