"""The fixed-column decoder: float64 fields of many CDR messages of one shape, decoded in one vectorized pass."""

from __future__ import annotations

import struct

import numpy as np

from ..stamps import ns_of
from . import cdr
from .profile import STAMPED_TYPES, source_time_ns, typestore
from .reader import Recording


def field_value(msg, path: str):
    """``msg`` at a path such as ``position[1]`` or ``wrench.force.x``; None where the path does not exist."""
    value = msg
    for part in path.split("."):
        name, _, index = part.partition("[")
        value = getattr(value, name, None)
        if value is None:
            return None
        if index:
            i = int(index[:-1])
            if i >= len(value):
                return None
            value = value[i]
    return float(value)


def _sentinel(i: int) -> float:
    return -(1.0 + i * 2.0**-20) * 2.0**-1000  # tiny, distinctive: never a plausible recorded value


def fixed_columns(msgtype: str, datas: list[bytes], paths: list[str]) -> dict[str, np.ndarray] | None:
    """The float64 fields at ``paths`` of many CDR messages of one fixed shape, decoded at once; else None.

    The layout is learned from the first message: the byte offsets of its
    float64 fields, from :mod:`.cdr` for the graph's types (no rosbags), else by
    re-encoding it (rosbags) with a distinct sentinel in each. The fast path
    applies only when every message has the first one's length and, outside
    the float64 fields and the header stamp, the same bytes (strings, counts,
    encapsulation, padding); otherwise the caller decodes one by one.
    ``stamp_ns`` holds the header stamps of stamped types.
    """
    if not datas or any(len(d) != len(datas[0]) for d in datas):
        return None
    offsets: dict[str, int] = {}  # every float64 of the message: those vary per message
    if cdr.walk(msgtype, datas[0], offsets) is None:
        offsets = _learned_offsets(msgtype, datas[0])
        if offsets is None:
            return None
    if not set(paths) <= set(offsets):
        return None
    table = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(len(datas), len(datas[0]))
    variable = np.zeros(len(datas[0]), dtype=bool)
    for at in offsets.values():
        variable[at : at + 8] = True
    stamped = msgtype in STAMPED_TYPES
    if stamped:
        variable[4:12] = True
    if datas[0][1] != 1 or not (table[:, ~variable] == table[0, ~variable]).all():
        return None
    out = {p: np.ascontiguousarray(table[:, offsets[p] : offsets[p] + 8]).view("<f8").ravel() for p in paths}
    if stamped:
        sec = np.ascontiguousarray(table[:, 4:8]).view("<i4").ravel().astype(np.int64)
        nsec = np.ascontiguousarray(table[:, 8:12]).view("<u4").ravel().astype(np.int64)
        out["stamp_ns"] = ns_of(sec, nsec)
    return out


def _learned_offsets(msgtype: str, data: bytes) -> dict[str, int] | None:
    """The byte offsets of every float64 of the message ``data`` from rosbags (for the types :mod:`.cdr` does
    not know): it is re-encoded with a distinct sentinel in each float64 field; None where that fails."""
    import dataclasses

    ts = typestore()
    first = ts.deserialize_cdr(data, msgtype)
    leaves: dict[str, float] = {}

    def substitute(obj, path: str):
        if isinstance(obj, float):
            leaves[path] = _sentinel(len(leaves))
            return leaves[path]
        if isinstance(obj, np.ndarray) and obj.dtype == np.float64:
            return np.array([substitute(float(x), f"{path}[{i}]") for i, x in enumerate(obj)])
        if dataclasses.is_dataclass(obj):
            changes = {f.name: substitute(getattr(obj, f.name), f"{path}.{f.name}" if path else f.name)
                       for f in dataclasses.fields(obj)}  # fmt: skip
            return dataclasses.replace(obj, **changes)
        return obj

    proto = bytes(ts.serialize_cdr(substitute(first, ""), msgtype))
    if len(proto) != len(data):
        return None
    offsets = {}
    for p, value in leaves.items():
        key = struct.pack("<d", value)
        at = proto.find(key)
        if at < 0 or proto.find(key, at + 1) >= 0:
            return None
        offsets[p] = at
    return offsets


def columns(rec: Recording, topic: str, paths: list[str]) -> dict[str, np.ndarray]:
    """The float64 fields at ``paths`` of every message of ``topic`` (NaN where a message lacks one).

    Fixed-shape streams are decoded at once (:func:`fixed_columns`); anything
    else message by message through rosbags. Includes ``stamp_ns`` for stamped
    types.
    """
    msgtype = rec.types[topic]
    datas = [d for _, _, d in rec.messages[topic]]
    fast = fixed_columns(msgtype, datas, paths)
    if fast is not None:
        return fast
    msgs = rec.decode(topic)
    out = {}
    for p in paths:
        values = (field_value(m, p) for m in msgs)
        out[p] = np.array([np.nan if v is None else v for v in values], dtype=float)
    if msgtype in STAMPED_TYPES:
        out["stamp_ns"] = np.array([source_time_ns(msgtype, d) for d in datas], dtype=np.int64)
    return out
