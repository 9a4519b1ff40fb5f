"""The ROS 2 Jazzy message definitions without rclpy: rosbags' type store (definitions and CDR codecs)."""

from __future__ import annotations

_typestore = None


def typestore():
    """The rosbags type store of ROS 2 Jazzy (message definitions and fast CDR codecs), built once."""
    global _typestore
    if _typestore is None:
        from rosbags.typesys import Stores, get_typestore

        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore
