"""A small CDR reader for the message types the analysis reads, without rosbags.

Building rosbags' Jazzy type store (its 200 message classes and their
generated codecs) takes about 0.2 s of a 1.5 s ``avc analyze``; the analysis
needs five types. :data:`TYPES` describes them field by field (as in their
``.msg`` files); :func:`walk` reads a classic little- or big-endian CDR message
of one of them: the decoded fields and the byte offset of every float64.
Anything it does not know or that does not parse gives None, and the caller
falls back to rosbags (a test compares both on random messages).
"""

from __future__ import annotations

import struct
from types import SimpleNamespace

#: type -> ((field, type), ...) for the types the analysis reads and those they contain. ``T[]`` is a
#: sequence (uint32 count, then the elements).
TYPES: dict[str, tuple[tuple[str, str], ...]] = {
    "builtin_interfaces/msg/Time": (("sec", "int32"), ("nanosec", "uint32")),
    "std_msgs/msg/Header": (("stamp", "builtin_interfaces/msg/Time"), ("frame_id", "string")),
    "sensor_msgs/msg/JointState": (
        ("header", "std_msgs/msg/Header"),
        ("name", "string[]"),
        ("position", "float64[]"),
        ("velocity", "float64[]"),
        ("effort", "float64[]"),
    ),
    "geometry_msgs/msg/Vector3": (("x", "float64"), ("y", "float64"), ("z", "float64")),
    "geometry_msgs/msg/Wrench": (("force", "geometry_msgs/msg/Vector3"), ("torque", "geometry_msgs/msg/Vector3")),
    "geometry_msgs/msg/WrenchStamped": (("header", "std_msgs/msg/Header"), ("wrench", "geometry_msgs/msg/Wrench")),
    "std_msgs/msg/MultiArrayDimension": (("label", "string"), ("size", "uint32"), ("stride", "uint32")),
    "std_msgs/msg/MultiArrayLayout": (("dim", "std_msgs/msg/MultiArrayDimension[]"), ("data_offset", "uint32")),
    "std_msgs/msg/Float64MultiArray": (("layout", "std_msgs/msg/MultiArrayLayout"), ("data", "float64[]")),
    "diagnostic_msgs/msg/KeyValue": (("key", "string"), ("value", "string")),
    "diagnostic_msgs/msg/DiagnosticStatus": (
        ("level", "byte"),
        ("name", "string"),
        ("message", "string"),
        ("hardware_id", "string"),
        ("values", "diagnostic_msgs/msg/KeyValue[]"),
    ),
    "diagnostic_msgs/msg/DiagnosticArray": (
        ("header", "std_msgs/msg/Header"),
        ("status", "diagnostic_msgs/msg/DiagnosticStatus[]"),
    ),
}

_PRIMITIVES = {"float64": ("d", 8), "int32": ("i", 4), "uint32": ("I", 4), "byte": ("B", 1), "uint8": ("B", 1)}
_HEAD = 4  # the encapsulation header; alignment counts from its end


class Invalid(Exception):
    """The bytes are not a message of the type."""


class _Reader:
    def __init__(self, data: bytes, offsets: dict[str, int] | None):
        if len(data) < _HEAD or data[0] != 0 or data[1] not in (0, 1):
            raise Invalid("not classic CDR")
        self.data = data
        self.order = "<" if data[1] == 1 else ">"
        self.pos = _HEAD
        self.offsets = offsets

    def align(self, size: int) -> None:
        self.pos += -(self.pos - _HEAD) % size

    def primitive(self, kind: str, path: str):
        code, size = _PRIMITIVES[kind]
        self.align(size)
        if self.pos + size > len(self.data):
            raise Invalid("cut short")
        if kind == "float64" and self.offsets is not None:
            self.offsets[path] = self.pos
        (value,) = struct.unpack_from(self.order + code, self.data, self.pos)
        self.pos += size
        return value

    def count(self, least: int) -> int:
        n = self.primitive("uint32", "")
        if n * least > len(self.data) - self.pos:
            raise Invalid("a count larger than the message")
        return n

    def string(self) -> str:
        n = self.count(1)
        raw = self.data[self.pos : self.pos + n]
        self.pos += n
        if n == 0 or raw[-1] != 0:
            raise Invalid("a string without its NUL")
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError:
            raise Invalid("a string that is not UTF-8") from None

    def value(self, kind: str, path: str):
        if kind.endswith("[]"):
            item = kind[:-2]
            n = self.count(_PRIMITIVES.get(item, (None, 1))[1])
            if item == "float64":
                if n:  # an empty sequence has no alignment after its count (Fast CDR and rosbags alike)
                    self.align(8)
                if self.offsets is not None:
                    for i in range(n):
                        self.offsets[f"{path}[{i}]"] = self.pos + 8 * i
                values = struct.unpack_from(f"{self.order}{n}d", self.data, self.pos)
                self.pos += 8 * n
                return values
            return tuple(self.value(item, f"{path}[{i}]") for i in range(n))
        if kind == "string":
            return self.string()
        if kind in _PRIMITIVES:
            return self.primitive(kind, path)
        fields = TYPES.get(kind)
        if fields is None:
            raise Invalid(f"unknown type {kind}")
        prefix = f"{path}." if path else ""
        return SimpleNamespace(**{name: self.value(sub, prefix + name) for name, sub in fields})


def walk(msgtype: str, data: bytes, offsets: dict[str, int] | None = None) -> SimpleNamespace | None:
    """The message of ``msgtype`` in the CDR ``data`` (fields as attributes, sequences as tuples), or None for
    a type not in :data:`TYPES` or bytes that are not such a message. The byte offset of each float64 goes to
    ``offsets`` (paths as in :func:`avc_ros.bag.field_value`: ``position[1]``, ``wrench.force.x``)."""
    if msgtype not in TYPES:
        return None
    try:
        reader = _Reader(data, offsets)
        msg = reader.value(msgtype, "")
    except (Invalid, struct.error):
        return None
    if not 0 <= len(data) - reader.pos < 4:  # only the padding to a multiple of 4 may follow
        return None
    return msg


def decode_all(msgtype: str, datas) -> list[SimpleNamespace] | None:
    """:func:`walk` of each message, or None if any is not one this reader knows."""
    out = []
    for data in datas:
        msg = walk(msgtype, data)
        if msg is None:
            return None
        out.append(msg)
    return out
