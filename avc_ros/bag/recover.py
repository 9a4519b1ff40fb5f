"""Recovery: a finished copy of everything readable in a bag, finished or cut short."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path

from .errors import BagError, OutputError
from .reader import Recording, read_recording
from .writer import BagWriter

RECOVERY_METADATA = "avc_recovery"  # MCAP metadata record of a recovered bag: what its source lost


def recover(src: str | Path, dst: str | Path, compression: str = "zstd") -> Recording:
    """Copy everything readable of the bag ``src`` (finished or cut short) into a new, finished bag ``dst``.

    Channels keep their types, schema text, offered QoS and type hash; messages keep their
    log and publish times and order; metadata records other than rosbag2's own
    (which is rewritten) are copied. When ``src`` was cut short or damaged, the
    copy says so in an ``avc_recovery`` metadata record (the source, how it
    ends, and each damaged part with the messages it held). Returns what was
    read from ``src`` (see :func:`recovery_report`).
    """
    rec = read_recording(src)
    extra = {}
    if rec.truncated or rec.damage:
        extra[RECOVERY_METADATA] = {
            "source": str(rec.mcap_file),
            "truncated": json.dumps(rec.truncated),
            "error": rec.error,
            "damage": json.dumps([asdict(d) for d in rec.damage]),
        }
    write_copy(rec, dst, compression, extra)
    return rec


def recovery_report(rec: Recording, dst: str | Path) -> list[str]:
    """What :func:`recover` did, as the lines ``avc bag recover`` prints: how the source ends, what was lost."""
    n = sum(len(m) for m in rec.messages.values())
    lines = []
    if rec.damage:
        lines.append(
            f"{rec.mcap_file} is damaged: {len(rec.damage)} unreadable or inconsistent part(s), "
            f"{rec.messages_lost} messages lost:"
        )
        lines += [f"  {d.describe()}" for d in rec.damage]
    if rec.truncated:
        lines.append(f"{rec.mcap_file} was cut short ({rec.error}); recovered {n} messages into {dst}")
    elif rec.damage:
        lines.append(f"recovered the {n} readable messages into {dst}")
    else:
        lines.append(f"{rec.mcap_file} is complete; nothing to recover: copied all {n} messages into {dst}")
    return lines


def write_copy(rec: Recording, dst: str | Path, compression: str = "zstd", metadata: dict | None = None) -> None:
    """Write what ``rec`` holds as a new, finished bag ``dst`` (see :func:`recover`)."""
    dst = Path(dst)
    if dst.exists():
        raise BagError(f"{dst}: exists already; choose a new directory for the recovered bag")
    try:
        _write_copy(rec, dst, compression, metadata)
    except OutputError:
        shutil.rmtree(dst, ignore_errors=True)  # a copy cut short by a full disk is no copy; the source is intact
        raise


def _write_copy(rec: Recording, dst: Path, compression: str, metadata: dict | None) -> None:
    with BagWriter(dst, compression) as writer:
        topics = {
            t: writer.add_topic(
                t,
                rec.types[t],
                qos=rec.qos.get(t, ""),
                definition=rec.definitions.get(t) or None,
                digest=rec.type_hashes.get(t),
            )
            for t in rec.types
        }
        rows = [(log, pub, t, data) for t in rec.types for log, pub, data in rec.messages[t]]
        rows.sort(key=lambda r: r[0])
        for log, pub, t, data in rows:
            writer.write(topics[t], log, data, pub)
        for name, values in rec.metadata.items():
            if name != "rosbag2" and name not in (metadata or {}):
                writer.add_metadata(name, values)
        for name, values in (metadata or {}).items():
            writer.add_metadata(name, values)
