"""The ros2 profile of the graph's bags: topics, types, schema text, type hashes, stamps and QoS (no file I/O).

Needs no rclpy: message definitions and codecs come from the rosbags Jazzy type store.
"""

from __future__ import annotations

import struct
from functools import cache

import yaml

from ..interfaces import GRAPH_TOPICS as GRAPH_TOPICS
from ..interfaces import LATCHED_TOPICS as LATCHED_TOPICS
from ..interfaces import STAMPED_TYPES as STAMPED_TYPES
from ..msgtypes import typestore as typestore
from ..stamps import ns_of
from .errors import BagError

PARAMETERS_METADATA = "avc_parameters"  # MCAP metadata record: the run's effective parameters
GAPS_METADATA = "avc_recording_gaps"  # MCAP metadata record: topic -> messages sent but not recorded


def message_definition(msgtype: str) -> str:
    """The ros2msg schema text of ``msgtype`` with its dependencies, as rosbag2 stores it."""
    try:
        text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    except Exception as e:  # rosbags raises its own TypesysError subclasses
        raise BagError(f"unknown message type {msgtype!r}: {e}") from None
    return text


@cache
def _store_hash(msgtype: str) -> str:
    ts = typestore()
    return ts.hash_rihs01(msgtype) if msgtype in ts.fielddefs else ""


def type_hash(msgtype: str, definition: bytes | None = None) -> str:
    """The RIHS01 type description hash (REP 2011) of ``msgtype``, as rclpy reports it for the Jazzy packages.

    Computed by rosbags from its Jazzy type store (a test checks it against rclpy's for the graph's types).
    ``""`` (what rosbag2 writes for a hash it cannot determine) for a type the store does not know, or when
    ``definition`` (ros2msg bytes) is given and is not the store's definition of that type.
    """
    digest = _store_hash(msgtype)
    if digest and definition is not None and definition != message_definition(msgtype).encode():
        return ""
    return digest


def source_time_ns(msgtype: str, data: bytes) -> int | None:
    """The stamp at the start of a stamped CDR message (ns), or None for unstamped types."""
    if msgtype not in STAMPED_TYPES or len(data) < 12:
        return None
    little = data[1] == 1
    sec, nsec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return ns_of(sec, nsec)


def qos_yaml(profiles) -> str:
    """offered_qos_profiles as rosbag2 (Jazzy, metadata version 9) writes them; ``profiles`` are rosbags Qos."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    return yaml.safe_dump(dump_qos_v9(list(profiles)), sort_keys=False).strip() if profiles else ""
