"""A small CDR reader, and the one place the byte layout of a CDR message is learned.

Building rosbags' Jazzy type store (its 200 message classes and their
generated codecs) takes about 0.2 s of a 1.5 s ``avc analyze``; the analysis
needs five types. :data:`TYPES` describes them field by field (as in their
``.msg`` files); :func:`walk` reads a classic little- or big-endian CDR message
of one of them: the decoded fields and the byte offset of every float64.
Anything it does not know or that does not parse gives None, and the caller
falls back to rosbags (a test compares both on random messages).

:func:`layout` walks a message the same way and says where everything is (:class:`Layout`): the offset of
every primitive value, the alignment padding, and so the bytes that are the message's structure (the
encapsulation, the strings, the counts). Both fast paths learn their layout here: the graph's per-sample
messages (:class:`avc_ros.nodes.wire.Shape`, from a prototype rclpy serialized) and the recordings' fixed
columns (:func:`avc_ros.bag.columns.fixed_columns`); for a type outside :data:`TYPES` the fields come from
rosbags' definitions (:func:`rosbags_definitions`).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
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

_PRIMITIVES = {
    "float64": ("d", 8), "float32": ("f", 4), "int64": ("q", 8), "uint64": ("Q", 8), "int32": ("i", 4),
    "uint32": ("I", 4), "int16": ("h", 2), "uint16": ("H", 2), "int8": ("b", 1), "uint8": ("B", 1),
    "byte": ("B", 1), "char": ("B", 1), "octet": ("B", 1), "bool": ("?", 1),
}  # fmt: skip
_HEAD = 4  # the encapsulation header; alignment counts from its end


class Invalid(Exception):
    """The bytes are not a message of the type."""


class _Reader:
    def __init__(self, data: bytes, offsets: dict[str, int] | None, definitions=None, layout: bool = False):
        if len(data) < _HEAD or data[0] != 0 or data[1] not in (0, 1):
            raise Invalid("not classic CDR")
        self.data = data
        self.order = "<" if data[1] == 1 else ">"
        self.pos = _HEAD
        self.offsets = offsets
        self.definitions = definitions or TYPES.get
        # with ``layout``: path -> (offset, kind) of every primitive value, and the padding's (start, end)
        self.leaves: dict[str, tuple[int, str]] | None = {} if layout else None
        self.padding: list[tuple[int, int]] = []

    def align(self, size: int) -> None:
        gap = -(self.pos - _HEAD) % size
        if gap and self.leaves is not None:
            self.padding.append((self.pos, self.pos + gap))
        self.pos += gap

    def primitive(self, kind: str, path: str):
        code, size = _PRIMITIVES[kind]
        self.align(size)
        if self.pos + size > len(self.data):
            raise Invalid("cut short")
        if kind == "float64" and self.offsets is not None:
            self.offsets[path] = self.pos
        if path and self.leaves is not None:
            self.leaves[path] = (self.pos, kind)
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
        if kind.endswith("]"):
            item, _, bound = kind[:-1].partition("[")
            if bound:  # a fixed-size array: no count
                n = int(bound)
                if self.pos + n * _PRIMITIVES.get(item, (None, 1))[1] > len(self.data):
                    raise Invalid("cut short")
            else:
                n = self.count(_PRIMITIVES.get(item, (None, 1))[1])
            if item == "float64":
                if n:  # an empty sequence has no alignment after its count (Fast CDR and rosbags alike)
                    self.align(8)
                if self.pos + 8 * n > len(self.data):
                    raise Invalid("cut short")
                if self.offsets is not None or self.leaves is not None:
                    for i in range(n):
                        if self.offsets is not None:
                            self.offsets[f"{path}[{i}]"] = self.pos + 8 * i
                        if self.leaves is not None:
                            self.leaves[f"{path}[{i}]"] = (self.pos + 8 * i, "float64")
                values = struct.unpack_from(f"{self.order}{n}d", self.data, self.pos)
                self.pos += 8 * n
                return values
            return tuple(self.value(item, f"{path}[{i}]") for i in range(n))
        if kind == "string":
            return self.string()
        if kind in _PRIMITIVES:
            return self.primitive(kind, path)
        fields = self.definitions(kind)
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


@dataclass(frozen=True)
class Layout:
    """Where everything of one CDR message is: ``leaves`` maps the path of every primitive value (as in
    :func:`walk`'s offsets: ``header.stamp.sec``, ``position[1]``) to its (byte offset, primitive type), and
    ``padding`` holds the (start, end) of every run of alignment bytes (and of the encapsulation's two option
    bytes). The other bytes are the message's structure: the encapsulation's kind, the strings (their lengths,
    characters and NUL) and the sequences' counts."""

    size: int
    little_endian: bool
    leaves: dict[str, tuple[int, str]]
    padding: tuple[tuple[int, int], ...]

    @property
    def float64(self) -> dict[str, int]:
        """path -> offset of every float64 value."""
        return {p: at for p, (at, kind) in self.leaves.items() if kind == "float64"}

    def fixed(self, values=None) -> list[tuple[int, int]]:
        """The (start, end) ranges of the bytes that are neither padding nor a value: the structure, plus the
        primitive values whose path is not in ``values`` (default: every value varies)."""
        free = bytearray(self.size)  # 1 where a byte may differ between messages of this layout
        for a, b in self.padding:
            free[a:b] = b"\x01" * (b - a)
        for p, (at, kind) in self.leaves.items():
            if values is None or p in values:
                free[at : at + _PRIMITIVES[kind][1]] = b"\x01" * _PRIMITIVES[kind][1]
        ranges: list[tuple[int, int]] = []
        start = None
        for i in range(self.size + 1):
            if i < self.size and not free[i]:
                start = i if start is None else start
            elif start is not None:
                ranges.append((start, i))
                start = None
        return ranges


def layout(msgtype: str, data: bytes, definitions: Callable | None = None) -> Layout | None:
    """The :class:`Layout` of the CDR message ``data`` of ``msgtype``, or None where :func:`walk` would give
    None. ``definitions``: type name -> its fields as in :data:`TYPES` (default: :data:`TYPES`; for any type,
    :func:`rosbags_definitions`). The padding after the last field (to a multiple of 4) is padding too."""
    lookup = definitions or TYPES.get
    if lookup(msgtype) is None:
        return None
    try:
        reader = _Reader(data, None, lookup, layout=True)
        reader.value(msgtype, "")
    except (Invalid, struct.error, KeyError, ValueError):
        return None
    if not 0 <= len(data) - reader.pos < 4:
        return None
    padding = [(2, 4), *reader.padding]  # (the encapsulation's options: 0 by every writer, meaning nothing here)
    if reader.pos < len(data):
        padding.append((reader.pos, len(data)))
    return Layout(len(data), data[1] == 1, dict(reader.leaves), tuple(padding))


@cache
def _rosbags_fields(msgtype: str) -> tuple[tuple[str, str], ...] | None:
    from rosbags.typesys.base import Nodetype

    from ..msgtypes import typestore

    defs = typestore().fielddefs.get(msgtype)
    if defs is None:
        return None

    def name(node) -> str | None:
        kind, spec = node
        if kind == Nodetype.BASE:
            base = spec[0]
            return "string" if base == "string" else base if base in _PRIMITIVES else None
        if kind == Nodetype.NAME:
            return spec
        inner = name(spec[0])
        if inner is None:
            return None
        if kind == Nodetype.ARRAY:
            return f"{inner}[{spec[1]}]"
        return f"{inner}[]"  # a sequence (a bounded one is read as unbounded: the count says how many)

    fields = tuple((field, name(node)) for field, node in defs[1])
    return None if any(kind is None for _, kind in fields) else fields


def rosbags_definitions(msgtype: str) -> tuple[tuple[str, str], ...] | None:
    """The fields of ``msgtype`` as in :data:`TYPES`: from :data:`TYPES`, else from rosbags' Jazzy type store
    (imported only then); None for a type neither knows or one with a field this reader cannot read (wstring)."""
    return TYPES.get(msgtype) or _rosbags_fields(msgtype)


def decode_all(msgtype: str, datas) -> list[SimpleNamespace] | None:
    """:func:`walk` of each message, or None if any is not one this reader knows."""
    out = []
    for data in datas:
        msg = walk(msgtype, data)
        if msg is None:
            return None
        out.append(msg)
    return out
