"""The ros2 profile of the graph's bags: topics, types, schema text, stamps and QoS (no file I/O).

Needs no rclpy: message definitions and codecs come from the rosbags Jazzy type store.
"""

from __future__ import annotations

import struct

import yaml

from .errors import BagError

#: The graph's topics and their types (relative names resolved in the root namespace).
GRAPH_TOPICS = {
    "/avc/state": "sensor_msgs/msg/JointState",
    "/avc/force_command": "geometry_msgs/msg/WrenchStamped",
    "/avc/disturbance_true": "geometry_msgs/msg/WrenchStamped",
    "/avc/harmonic_estimate": "std_msgs/msg/Float64MultiArray",
    "/avc/disturbance_estimate": "geometry_msgs/msg/WrenchStamped",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
#: Topics whose publishers offer TRANSIENT_LOCAL (all of the graph's); the recorder asks for it on these, so that
#: what was published before it matched a publisher is recorded too.
LATCHED_TOPICS = set(GRAPH_TOPICS)
#: Types whose CDR payload begins with a builtin_interfaces/Time stamp (header first, or the time itself).
STAMPED_TYPES = {
    "sensor_msgs/msg/JointState",
    "geometry_msgs/msg/WrenchStamped",
    "diagnostic_msgs/msg/DiagnosticArray",
    "rosgraph_msgs/msg/Clock",
}
PARAMETERS_METADATA = "avc_parameters"  # MCAP metadata record: the run's effective parameters

_typestore = None


def typestore():
    """The rosbags type store of ROS 2 Jazzy (message definitions and fast CDR codecs)."""
    global _typestore
    if _typestore is None:
        from rosbags.typesys import Stores, get_typestore

        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


def message_definition(msgtype: str) -> str:
    """The ros2msg schema text of ``msgtype`` with its dependencies, as rosbag2 stores it."""
    try:
        text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    except Exception as e:  # noqa: BLE001 -- rosbags raises its own TypesysError subclasses
        raise BagError(f"unknown message type {msgtype!r}: {e}") from None
    return text


def source_time_ns(msgtype: str, data: bytes) -> int | None:
    """The stamp at the start of a stamped CDR message (ns), or None for unstamped types."""
    if msgtype not in STAMPED_TYPES or len(data) < 12:
        return None
    little = data[1] == 1
    sec, nsec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return sec * 1_000_000_000 + nsec


def qos_yaml(profiles) -> str:
    """offered_qos_profiles as rosbag2 (Jazzy, metadata version 9) writes them; ``profiles`` are rosbags Qos."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    return yaml.safe_dump(dump_qos_v9(list(profiles)), sort_keys=False).strip() if profiles else ""
