"""Recovery: a finished copy of everything readable in a bag, finished or cut short."""

from __future__ import annotations

from pathlib import Path

from .errors import BagError
from .reader import Recording, read_recording
from .writer import BagWriter


def recover(src: str | Path, dst: str | Path, compression: str = "zstd") -> Recording:
    """Copy everything readable of the bag ``src`` (finished or cut short) into a new, finished bag ``dst``.

    Channels keep their types, schema text and offered QoS; messages keep their
    log and publish times and order; metadata records other than rosbag2's own
    (which is rewritten) are copied. Returns what was read from ``src``.
    """
    rec = read_recording(src)
    write_copy(rec, dst, compression)
    return rec


def write_copy(rec: Recording, dst: str | Path, compression: str = "zstd") -> None:
    """Write what ``rec`` holds as a new, finished bag ``dst`` (see :func:`recover`)."""
    dst = Path(dst)
    if dst.exists():
        raise BagError(f"{dst}: exists already; choose a new directory for the recovered bag")
    with BagWriter(dst, compression) as writer:
        topics = {
            t: writer.add_topic(t, rec.types[t], qos=rec.qos.get(t, ""), definition=rec.definitions.get(t) or None)
            for t in rec.types
        }
        rows = [(log, pub, t, data) for t in rec.types for log, pub, data in rec.messages[t]]
        rows.sort(key=lambda r: r[0])
        for log, pub, t, data in rows:
            writer.write(topics[t], log, data, pub)
        for name, values in rec.metadata.items():
            if name != "rosbag2":
                writer.add_metadata(name, values)
