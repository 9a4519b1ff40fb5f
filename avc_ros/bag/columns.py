"""The fixed-column decoder: float64 fields of many CDR messages of one shape, decoded in one vectorized pass."""

from __future__ import annotations

import numpy as np

from ..stamps import ns_of
from . import cdr
from .profile import STAMPED_TYPES, source_time_ns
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


def fixed_columns(msgtype: str, datas: list[bytes], paths: list[str]) -> dict[str, np.ndarray] | None:
    """The float64 fields at ``paths`` of many CDR messages of one fixed shape, decoded at once; else None.

    The layout is learned from the first message (:func:`.cdr.layout`: from the
    fields of :data:`.cdr.TYPES` for the graph's types, without rosbags, else
    from rosbags' definitions). The fast path applies only when every message
    is little-endian, has the first one's length and, outside its values and
    alignment padding, the same bytes (the strings and the sequences' counts);
    otherwise the caller decodes one by one. ``stamp_ns`` holds the header
    stamps of stamped types.
    """
    if not datas or any(len(d) != len(datas[0]) for d in datas):
        return None
    lay = cdr.layout(msgtype, datas[0], None if msgtype in cdr.TYPES else cdr.rosbags_definitions)
    if lay is None or not lay.little_endian:
        return None
    offsets = lay.float64
    if not set(paths) <= set(offsets):
        return None
    table = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(len(datas), len(datas[0]))
    fixed = np.zeros(len(datas[0]), dtype=bool)
    for a, b in lay.fixed():
        fixed[a:b] = True
    if not (table[:, fixed] == table[0, fixed]).all():
        return None
    out = {p: np.ascontiguousarray(table[:, offsets[p] : offsets[p] + 8]).view("<f8").ravel() for p in paths}
    if msgtype in STAMPED_TYPES:
        sec = np.ascontiguousarray(table[:, 4:8]).view("<i4").ravel().astype(np.int64)
        nsec = np.ascontiguousarray(table[:, 8:12]).view("<u4").ravel().astype(np.int64)
        out["stamp_ns"] = ns_of(sec, nsec)
    return out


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
