"""Fast paths for the per-sample messages: CDR bytes of one fixed message shape, packed and unpacked in place.

Building and (de)serializing an rclpy message costs 25-50 us in Python
(nested messages are the slowest), several times the numerics of a sample.
The graph's per-sample messages always have the same shape (the same joint
names, frame ids and array lengths), so their CDR encoding is a fixed byte
template in which only the stamp and the float64 values change.

A :class:`Shape` learns that template from rclpy's own serializer: it
serializes a prototype whose numbers are distinct sentinels and finds their
byte offsets. Encoding then is one ``pack_into``; decoding checks the length,
the encapsulation and the fixed strings and counts, and unpacks. Any message
that does not match (a driver with another frame id, a big-endian peer, a
different array length) is decoded by rclpy instead, so the fast path never
changes what is accepted. Tests compare both paths on random values.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

_STAMP = struct.Struct("<iI")


class Shape:
    """One message shape: ``build(stamp, values)`` makes the rclpy prototype with those numbers."""

    def __init__(self, msg_class, build: Callable, n_values: int, stamped: bool = True):
        from builtin_interfaces.msg import Time
        from rclpy.serialization import serialize_message

        self.msg_class = msg_class
        self.build = build
        sentinels = [1.0 + 0.123456789012345 * (i + 1) * 1.0000001 for i in range(n_values)]
        stamp = Time(sec=0x1234567, nanosec=0x7654321)
        proto = _zero_padding(msg_class, serialize_message(build(stamp, sentinels)))
        self.template = bytearray(proto)
        self.size = len(proto)
        self.stamped = stamped
        if proto[:2] != b"\x00\x01" or (stamped and _STAMP.unpack_from(proto, 4) != (stamp.sec, stamp.nanosec)):
            raise RuntimeError(f"{msg_class.__name__}: unexpected CDR prototype")
        offsets = []
        for s in sentinels:
            where = proto.find(struct.pack("<d", s))
            if where < 0 or proto.find(struct.pack("<d", s), where + 1) >= 0:
                raise RuntimeError(f"{msg_class.__name__}: cannot place value {s}")
            offsets.append(where)
        self.offsets = offsets
        # what must match on decode: the encapsulation, every string (length, characters, NUL) and every
        # sequence count; alignment padding is left out, since Fast CDR does not initialise it (other peers'
        # padding may be anything)
        fixed = list(range(2))
        for i in range(4, self.size - 4, 4):
            (length,) = struct.unpack_from("<I", proto, i)
            end = i + 4 + length
            if 1 <= length <= 256 and end <= self.size and proto[end - 1] == 0:
                body = proto[i + 4 : end - 1]
                if all(32 <= b < 127 for b in body):
                    fixed.extend(range(i, end))
        runs = [o for o in offsets if o - 8 not in offsets]
        for o in runs:
            n = 1
            while o + 8 * n in offsets:
                n += 1
            for where in (o - 4, o - 8):
                if where >= 4 and struct.unpack_from("<I", proto, where)[0] == n:
                    fixed.extend(range(where, where + 4))
                    break
        ranges: list[list[int]] = []
        for i in sorted(set(fixed)):
            if ranges and ranges[-1][1] == i:
                ranges[-1][1] = i + 1
            else:
                ranges.append([i, i + 1])
        self.fixed = [(a, b, bytes(proto[a:b])) for a, b in ranges]
        self.values = struct.Struct("<" + "".join(f"{self._gap(i)}d" for i in range(n_values)))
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


def _zero_padding(msg_class, data: bytes) -> bytes:
    """The same CDR message with its alignment padding zeroed.

    Fast CDR leaves padding bytes uninitialised, so a template learned from it
    would carry whatever memory held, different in every process (and recorded
    as such). Re-encoding through rosbags' serializer, which writes zeros,
    gives the same message with deterministic bytes.
    """
    from ..msgtypes import typestore

    msgtype = f"{msg_class.__module__.split('.')[0]}/msg/{msg_class.__name__}"
    ts = typestore()
    clean = bytes(ts.serialize_cdr(ts.deserialize_cdr(data, msgtype), msgtype))
    if len(clean) != len(data):
        raise RuntimeError(f"{msgtype}: rosbags and rclpy disagree on the CDR size ({len(clean)} != {len(data)})")
    return clean
