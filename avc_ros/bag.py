"""rosbag2 bags in the MCAP storage format: writing (for the recorder) and reading (for analysis, replay).

Needs no rclpy. The file layout is what ``ros2 bag record -s mcap`` writes:
profile ``ros2``; one ``ros2msg`` schema per type (the full definition with its
dependencies, from the rosbags Jazzy type store); ``cdr`` messages; each
channel's ``topic_type_hash``-free metadata ``offered_qos_profiles``; a
``rosbag2`` metadata record with the serialized metadata.yaml; chunk indexes
and statistics (the mcap library's writer); and metadata.yaml beside the file.
Log time is the recorder's receive time; publish time is the message's own
stamp where it has one.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .interfaces import GRAPH_TOPICS as GRAPH_TOPICS
from .interfaces import LATCHED_TOPICS as LATCHED_TOPICS
from .interfaces import STAMPED_TYPES as STAMPED_TYPES
from .msgtypes import typestore as typestore

PARAMETERS_METADATA = "avc_parameters"  # MCAP metadata record: the run's effective parameters
GAPS_METADATA = "avc_recording_gaps"  # MCAP metadata record: topic -> messages sent but not recorded
METADATA_FILE = "metadata.yaml"


class BagError(Exception):
    """A recording that cannot be used; the message names the file and what is wrong."""


def message_definition(msgtype: str) -> str:
    """The ros2msg schema text of ``msgtype`` with its dependencies, as rosbag2 stores it."""
    try:
        text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    except Exception as e:  # noqa: BLE001 -- rosbags raises its own TypesysError subclasses
        raise BagError(f"unknown message type {msgtype!r}: {e}") from None
    return text


def source_time_ns(msgtype: str, data: bytes) -> int | None:
    """The stamp at the start of a stamped CDR message (ns), or None for unstamped types."""
    if msgtype not in STAMPED_TYPES or len(data) < 12:
        return None
    little = data[1] == 1
    sec, nsec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return sec * 1_000_000_000 + nsec


def qos_yaml(profiles) -> str:
    """offered_qos_profiles as rosbag2 (Jazzy, metadata version 9) writes them; ``profiles`` are rosbags Qos."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    return yaml.safe_dump(dump_qos_v9(list(profiles)), sort_keys=False).strip() if profiles else ""


@dataclass
class _Topic:
    name: str
    msgtype: str
    channel: int
    qos: str
    count: int = 0


class BagWriter:
    """Write one rosbag2 MCAP bag: ``BAG/BAG.mcap`` (the name of the directory) plus metadata.yaml.

    Chunks are 256 KiB before compression, about 0.4 s of the graph at 1131 Hz: a
    recorder killed outright loses at most that much (the chunk being written).
    """

    def __init__(self, path: str | Path, compression: str = "zstd", chunk_size: int = 1 << 18):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        if self.path.exists() and any(self.path.iterdir()):
            raise BagError(f"{self.path}: the bag directory exists and is not empty")
        self.path.mkdir(parents=True, exist_ok=True)
        self.file_name = self.path.name + ".mcap"
        self._fh = open(self.path / self.file_name, "wb")  # noqa: SIM115 -- closed in close()
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=kind)
        self._writer.start(profile="ros2", library="avc_ros recorder (mcap-python)")
        self.compression = compression
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, _Topic] = {}
        self.custom: dict[str, str] = {}
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.closed = False

    def add_topic(self, name: str, msgtype: str, qos_profiles=(), qos: str | None = None, definition=None) -> _Topic:
        """A channel for ``name``; ``qos`` (YAML text) and ``definition`` (ros2msg bytes) copy another bag's."""
        sid = self._schemas.get(msgtype)
        if sid is None:
            text = definition if definition is not None else message_definition(msgtype).encode()
            sid = self._writer.register_schema(msgtype, "ros2msg", text)
            self._schemas[msgtype] = sid
        if qos is None:
            qos = qos_yaml(qos_profiles)
        channel = self._writer.register_channel(name, "cdr", sid, {"offered_qos_profiles": qos})
        topic = _Topic(name, msgtype, channel, qos)
        self.topics[name] = topic
        return topic

    def write(self, topic: _Topic, log_ns: int, data: bytes, publish_ns: int | None = None) -> None:
        if publish_ns is None:
            publish_ns = source_time_ns(topic.msgtype, data)
        self._writer.add_message(topic.channel, log_ns, data, log_ns if publish_ns is None else publish_ns, topic.count)
        topic.count += 1
        if self.first_ns is None:
            self.first_ns = log_ns
        self.last_ns = log_ns if self.last_ns is None else max(self.last_ns, log_ns)

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name, values)

    def add_parameters(self, params: dict) -> None:
        """The run's effective parameters, as JSON per section (read back by :func:`read_parameters`)."""
        self.add_metadata(PARAMETERS_METADATA, {k: json.dumps(v) for k, v in params.items()})

    def _metadata(self) -> dict:
        start = self.first_ns or 0
        duration = (self.last_ns or 0) - start
        count = sum(t.count for t in self.topics.values())
        return {
            "rosbag2_bagfile_information": {
                "version": 9,
                "storage_identifier": "mcap",
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": count,
                "topics_with_message_count": [
                    {
                        "topic_metadata": {
                            "name": t.name,
                            "type": t.msgtype,
                            "serialization_format": "cdr",
                            "offered_qos_profiles": yaml.safe_load(t.qos) if t.qos else [],
                            "type_description_hash": "",
                        },
                        "message_count": t.count,
                    }
                    for t in self.topics.values()
                ],
                "compression_format": "",
                "compression_mode": "",
                "relative_file_paths": [self.file_name],
                "files": [
                    {
                        "path": self.file_name,
                        "starting_time": {"nanoseconds_since_epoch": start},
                        "duration": {"nanoseconds": duration},
                        "message_count": count,
                    }
                ],
                "custom_data": self.custom or None,
                "ros_distro": "jazzy",
            }
        }

    def close(self) -> None:
        """Finish the MCAP file (summary, indexes, statistics) and write metadata.yaml."""
        if self.closed:
            return
        self.closed = True
        text = yaml.safe_dump(self._metadata(), sort_keys=False)
        self._writer.add_metadata("rosbag2", {"serialized_metadata": text})
        self._writer.finish()
        self._fh.close()
        (self.path / METADATA_FILE).write_text(text)


# -- reading -----------------------------------------------------------------------------------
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

    The layout is learned from the first message: re-encoded (rosbags) with a
    distinct sentinel in each float64 field, which gives the fields' byte
    offsets. The fast path applies only when every message has the first one's
    length and, outside the float64 fields and the header stamp, the same bytes
    (strings, counts, encapsulation, padding); otherwise the caller decodes
    one by one.
    ``stamp_ns`` holds the header stamps of stamped types.
    """
    import dataclasses

    if not datas or any(len(d) != len(datas[0]) for d in datas):
        return None
    ts = typestore()
    first = ts.deserialize_cdr(datas[0], msgtype)
    if any(field_value(first, p) is None for p in paths):
        return None
    leaves: dict[str, float] = {}  # every float64 of the message gets a sentinel: those vary per message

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
    if len(proto) != len(datas[0]):
        return None
    offsets = {}
    for p, value in leaves.items():
        key = struct.pack("<d", value)
        at = proto.find(key)
        if at < 0 or proto.find(key, at + 1) >= 0:
            return None
        offsets[p] = at
    if not set(paths) <= set(offsets):
        return None
    table = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(len(datas), len(proto))
    variable = np.zeros(len(proto), dtype=bool)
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
        out["stamp_ns"] = sec * 1_000_000_000 + nsec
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


def find_mcap(path: str | Path) -> Path:
    """The .mcap file of a bag directory (via metadata.yaml when present) or a bare .mcap file."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag or file")
    if path.is_file():
        return path
    meta = path / METADATA_FILE
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = info.get("relative_file_paths") or [f["path"] for f in info.get("files", [])]
        except (yaml.YAMLError, KeyError, TypeError):
            raise BagError(f"{meta}: not a rosbag2 metadata file") from None
        if info.get("storage_identifier") != "mcap":
            raise BagError(f"{meta}: storage {info.get('storage_identifier')!r}; only mcap bags are supported")
        for name in files:
            if (path / name).is_file():
                return path / name
        raise BagError(f"{meta}: lists {files}, none of which exists in {path}")
    found = sorted(path.glob("*.mcap"))
    if not found:
        raise BagError(f"{path}: no metadata.yaml and no .mcap file in the directory")
    return found[0]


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
    writer = BagWriter(dst, compression)
    try:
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
    finally:
        writer.close()
