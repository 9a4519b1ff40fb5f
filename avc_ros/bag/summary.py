"""Fast reading of a finished rosbag2 MCAP file through its summary (for ``avc analyze``).

The mcap library parses every record in Python objects (about 1 s for the
113,000 messages of a 20 s recording). A finished file has a summary: its
schemas, channels, metadata index and one index entry per chunk. This reader
takes those from the summary (with the mcap library), then decompresses each
chunk, checks it against its CRC (:func:`.records.chunk_records`, the
check of every chunk read), and walks its records with :func:`.records.chunk_messages` (the stream walk's
own), keeping only the messages of the wanted channels. It returns the same :class:`.reader.Recording`
as :func:`.reader.read_recording` (a test compares them), and ``None``
for a file it does not handle (no summary, no chunk index, a chunk it cannot
decompress, whose CRC or size is wrong or that does not parse, unknown compression): the caller then uses
:func:`.reader.read_recording`, which also handles files cut short.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from . import records
from .metadata import bag_files
from .reader import Recording, merged, read_recording


def read_finished(path: str | Path, topics=None) -> Recording | None:
    """The bag at ``path`` (only ``topics`` if given) read through its summary, or None where this reader
    does not apply (see the module's docstring). Raises BagError as :func:`.metadata.bag_files` does. A bag
    split over several files is read whole (:func:`avc_ros.bag.merged`)."""
    files, missing = bag_files(path)
    if missing:
        return None  # the stream reader names what is missing
    parts = [_read_finished_file(path, f, topics) for f in files]
    if any(p is None for p in parts):
        return None
    return parts[0] if len(parts) == 1 else merged(path, parts)


def _read_finished_file(path: str | Path, mcap_file: Path, topics=None) -> Recording | None:
    """One .mcap file of the bag at ``path`` through its summary (see :func:`read_finished`)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    rec = Recording(Path(path), mcap_file, files=[mcap_file])
    try:
        with open(mcap_file, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if fh.read(8) != b"\x89MCAP0\r\n":
                return None
            fh.seek(0)
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is None or not summary.chunk_indexes:
                return None
            wanted: dict[int, list] = {}
            for cid in sorted(summary.channels):
                ch = summary.channels[cid]
                if ch.message_encoding != "cdr" or ch.topic in rec.types:
                    continue
                if topics is not None and ch.topic not in topics:
                    continue
                schema = summary.schemas.get(ch.schema_id)
                rec.types[ch.topic] = schema.name if schema else ""
                rec.definitions[ch.topic] = schema.data if schema else b""
                rec.qos[ch.topic] = ch.metadata.get("offered_qos_profiles", "")
                if "topic_type_hash" in ch.metadata:
                    rec.type_hashes[ch.topic] = ch.metadata["topic_type_hash"]
                rec.messages[ch.topic] = wanted[cid] = []
            for meta in reader.iter_metadata():
                rec.metadata[meta.name] = dict(meta.metadata)
            for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                if index.chunk_start_offset + index.chunk_length > size:
                    return None  # an index past the end of the file: the stream reader says what is wrong
                fh.seek(index.chunk_start_offset)
                record = fh.read(index.chunk_length)
                if len(record) != index.chunk_length or record[0] != records.CHUNK:
                    return None
                # decompressed, its size and CRC checked: a damaged chunk is the stream reader's to report
                data, note = records.chunk_records(memoryview(record)[records.RECORD_HEADER_SIZE :])
                if note or len(data) != index.uncompressed_size:
                    return None
                records.chunk_messages(data, wanted)
    except (McapError, records.Bad, struct.error, EOFError, ValueError, OSError):
        return None
    for rows in rec.messages.values():
        rows.sort(key=lambda r: r[0])
    return rec


def read(path: str | Path, topics=None) -> Recording:
    """:func:`read_finished`, else :func:`.reader.read_recording`. Raises BagError as that does."""
    rec = read_finished(path, topics)
    return rec if rec is not None else read_recording(path, topics)
