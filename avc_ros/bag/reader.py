"""Reading a rosbag2 MCAP bag into memory, finished or cut short (for analysis, replay, recovery, info)."""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

from .errors import BagError
from .metadata import find_mcap
from .profile import PARAMETERS_METADATA, typestore


@dataclass
class Recording:
    """A bag read into memory: per topic its type and (log ns, publish ns, CDR bytes) rows."""

    path: Path
    mcap_file: Path
    types: dict[str, str] = field(default_factory=dict)
    messages: dict[str, list] = field(default_factory=dict)
    qos: dict[str, str] = field(default_factory=dict)  # offered_qos_profiles YAML of each channel
    definitions: dict[str, bytes] = field(default_factory=dict)  # schema text of each topic's type
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    error: str = ""

    def parameters(self) -> dict | None:
        meta = self.metadata.get(PARAMETERS_METADATA)
        if meta is None:
            return None
        return {k: json.loads(v) for k, v in meta.items()}

    def decode(self, topic: str) -> list:
        """The messages of ``topic`` decoded (rosbags' Jazzy type store), in log-time order."""
        ts = typestore()
        msgtype = self.types[topic]
        if msgtype not in ts.types:
            raise BagError(f"{self.mcap_file}: topic {topic} has the unknown message type {msgtype}")
        return [ts.deserialize_cdr(data, msgtype) for _, _, data in self.messages[topic]]


def read_recording(path: str | Path, topics=None) -> Recording:
    """Read every message (or those of ``topics``) of a bag, tolerating a truncated file.

    A finished file is read through its summary; an unfinished one (recorder
    killed) is walked record by record with the mcap stream reader, keeping
    everything before the damage (``Recording.truncated`` is then true).
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    mcap_file = find_mcap(path)
    rec = Recording(Path(path), mcap_file)
    schemas: dict[int, Schema] = {}
    channels: dict[int, str] = {}
    with open(mcap_file, "rb") as fh:
        head = fh.read(8)
        if head != b"\x89MCAP0\r\n":
            raise BagError(f"{mcap_file}: not an MCAP file")
        fh.seek(0)
        reader = StreamReader(fh, skip_magic=False)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is not None:
                        rec.messages[topic].append((record.log_time, record.publish_time, record.data))
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    if record.topic in rec.types or (topics is not None and record.topic not in topics):
                        continue
                    if record.message_encoding != "cdr":
                        continue
                    schema = schemas.get(record.schema_id)
                    rec.types[record.topic] = schema.name if schema else ""
                    rec.definitions[record.topic] = schema.data if schema else b""
                    rec.qos[record.topic] = record.metadata.get("offered_qos_profiles", "")
                    rec.messages[record.topic] = []
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata):
                    rec.metadata[record.name] = dict(record.metadata)
        except (McapError, struct.error, EOFError, ValueError) as e:
            rec.truncated = True
            rec.error = str(e) or f"{type(e).__name__}: the file ends inside a record"
    if rec.truncated and not rec.messages:
        raise BagError(f"{mcap_file}: truncated or damaged before the first message ({rec.error})")
    for rows in rec.messages.values():
        rows.sort(key=lambda r: r[0])
    return rec
