"""Fast paths for the per-sample messages: CDR bytes of one fixed message shape, packed and unpacked in place.

Building and (de)serializing an rclpy message costs 25-50 us in Python
(nested messages are the slowest), several times the numerics of a sample.
The graph's per-sample messages always have the same shape (the same joint
names, frame ids and array lengths), so their CDR encoding is a fixed byte
template in which only the stamp and the float64 values change.

A :class:`Shape` takes that template from rclpy's own serializer (a prototype
message) and its layout from the one CDR layout reader,
:func:`avc_ros.bag.cdr.layout`: where each value is, and which bytes are the
message's structure (the encapsulation, every string, every sequence count and
the other primitives) and which are alignment padding. Encoding then is one
``pack_into``; decoding checks the length and the structure, and unpacks. Any
message that does not match (a driver with another frame id, a big-endian
peer, a different array length) is decoded by rclpy instead, so the fast path
never changes what is accepted. Tests compare both paths on random values.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

_STAMP = struct.Struct("<iI")
_STAMP_PATHS = ("header.stamp.sec", "header.stamp.nanosec")


class Shape:
    """One message shape: ``build(stamp, values)`` makes the rclpy prototype with those numbers, which go to the
    float64 fields at ``paths`` (in that order, which is the wire order: increasing offsets); ``stamped``: the
    message starts with a ``std_msgs/Header``."""

    def __init__(self, msg_class, build: Callable, paths: Sequence[str], stamped: bool = True):
        from builtin_interfaces.msg import Time
        from rclpy.serialization import serialize_message

        from ..bag import cdr

        self.msg_class = msg_class
        self.build = build
        self.paths = tuple(paths)
        self.stamped = stamped
        msgtype = f"{msg_class.__module__.split('.')[0]}/msg/{msg_class.__name__}"
        proto = serialize_message(build(Time(sec=0, nanosec=0), [0.0] * len(self.paths)))
        lay = cdr.layout(msgtype, proto)
        if lay is None or not lay.little_endian:
            raise RuntimeError(f"{msgtype}: not a little-endian CDR message of the layout reader's types")
        if stamped and tuple(lay.leaves.get(p, (None,))[0] for p in _STAMP_PATHS) != (4, 8):
            raise RuntimeError(f"{msgtype}: no header stamp at the start")
        missing = [p for p in self.paths if p not in lay.float64]
        if missing:
            raise RuntimeError(f"{msgtype}: no float64 field {', '.join(missing)}")
        offsets = [lay.float64[p] for p in self.paths]
        if offsets != sorted(offsets):
            raise RuntimeError(f"{msgtype}: the values must be given in wire order")
        template = bytearray(proto)
        for a, b in lay.padding:  # Fast CDR leaves padding uninitialised: zero, as rosbags writes it
            template[a:b] = bytes(b - a)
        self.template = template
        self.size = len(proto)
        self.offsets = offsets
        # what must match on decode: the structure and every primitive that is neither a value nor the stamp (a
        # frame's other force components, a layout's size and stride); padding may be anything (Fast CDR does not
        # initialise it)
        free = {*self.paths, *(_STAMP_PATHS if stamped else ())}
        self.fixed = [(a, b, bytes(template[a:b])) for a, b in lay.fixed(free)]
        self.values = struct.Struct("<" + "".join(f"{self._gap(i)}d" for i in range(len(offsets))))
        self._first = offsets[0] if offsets else 0
        # for encoding: contiguous runs of values (a pad byte in pack_into would overwrite the counts between)
        self._runs = []
        for i, o in enumerate(offsets):
            if self._runs and self._runs[-1][0] + 8 * self._runs[-1][2] == o:
                self._runs[-1][2] += 1
            else:
                self._runs.append([o, i, 1])
        self._runs = [(o, i, struct.Struct(f"<{n}d")) for o, i, n in self._runs]

    def _gap(self, i: int) -> str:
        if i == 0:
            return ""
        gap = self.offsets[i] - self.offsets[i - 1] - 8
        return f"{gap}x" if gap else ""

    def encode(self, stamp_sec: int, stamp_nanosec: int, values: Sequence[float]) -> bytes:
        """CDR bytes of the message with this stamp and these values (in wire order)."""
        buf = self.template
        if self.stamped:
            _STAMP.pack_into(buf, 4, stamp_sec, stamp_nanosec)
        for offset, first, run in self._runs:
            run.pack_into(buf, offset, *values[first : first + run.size // 8])
        return bytes(buf)

    def decode(self, data: bytes) -> tuple[int, int, tuple] | None:
        """(sec, nanosec, values) when ``data`` has this shape, else None (decode it with rclpy then)."""
        if len(data) != self.size:
            return None
        for a, b, expected in self.fixed:
            if data[a:b] != expected:
                return None
        sec, nsec = _STAMP.unpack_from(data, 4) if self.stamped else (0, 0)
        return sec, nsec, self.values.unpack_from(data, self._first)

    def deserialize(self, data: bytes):
        """The full rclpy message (the slow path)."""
        from rclpy.serialization import deserialize_message

        return deserialize_message(data, self.msg_class)
