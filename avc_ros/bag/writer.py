"""Writing a rosbag2 MCAP bag (the recorder's and recovery's writer).

The file layout is what ``ros2 bag record -s mcap`` writes: profile ``ros2``;
one ``ros2msg`` schema per type (the full definition with its dependencies,
from the rosbags Jazzy type store); ``cdr`` messages; each channel's
``offered_qos_profiles`` and ``topic_type_hash`` (the RIHS01 type description
hash, also metadata.yaml's ``type_description_hash``); a ``rosbag2`` metadata
record with the serialized metadata.yaml; chunk indexes and statistics (the
mcap library's writer); and metadata.yaml beside the file.

Times are what rosbag2 Jazzy's mcap plugin writes: log time is the receive
time (``recv_timestamp``), publish time the send time (``send_timestamp``, the
publisher's source timestamp in ``ros2 bag record``); a writer given no send
time uses the receive time for both, as rosbag2's ``Writer.write(message,
topic, type, time)`` does. Neither is the message's header stamp (sample time,
near 1970 in lockstep): that stays in the message.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import yaml

from .errors import BagError, OutputError, writing
from .metadata import METADATA_FILE, bagfile_information
from .profile import PARAMETERS_METADATA, message_definition, qos_yaml, type_hash

COMPRESSIONS = ("zstd", "lz4", "none")


@dataclass
class Topic:
    """One channel of a bag being written, and how many messages it has so far."""

    name: str
    msgtype: str
    channel: int
    qos: str
    count: int = 0
    type_hash: str = ""  # RIHS01_..., or "" when not known


_Topic = Topic  # the name before the package split


class BagWriter:
    """Write one rosbag2 MCAP bag: ``BAG/BAG.mcap`` (the name of the directory) plus metadata.yaml.

    Chunks are 256 KiB before compression, about 0.4 s of the graph at 1131 Hz: a
    recorder killed outright loses at most that much (the chunk being written).
    A context manager: leaving the ``with`` block finishes the bag, also on an
    exception, so that what was written is kept::

        with BagWriter(path) as w:
            topic = w.add_topic("/lab/state", "sensor_msgs/msg/JointState")
            w.write(topic, log_ns, data)
    """

    def __init__(self, path: str | Path, compression: str = "zstd", chunk_size: int = 1 << 18):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        if compression not in COMPRESSIONS:
            raise BagError(f"{self.path}: compression {compression!r}: expected one of {', '.join(COMPRESSIONS)}")
        with writing(self.path):
            if self.path.exists() and any(self.path.iterdir()):
                raise BagError(f"{self.path}: the bag directory exists and is not empty")
            self.path.mkdir(parents=True, exist_ok=True)
        self.file_name = self.path.name + ".mcap"
        self.file = self.path / self.file_name
        with writing(self.file, keep_partial=True):
            self._fh = open(self.file, "wb")  # closed in close()
            kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
            self._writer = Writer(self._fh, chunk_size=chunk_size, compression=kind[compression])
            self._writer.start(profile="ros2", library="avc_ros recorder (mcap-python)")
            self._header_bytes = self._fh.tell()  # the magic and the header record: no recording yet
        self.compression = compression
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, Topic] = {}
        self.custom: dict[str, str] = {}
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.closed = False

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add_topic(
        self, name: str, msgtype: str, qos_profiles=(), qos: str | None = None, definition=None, digest=None
    ) -> Topic:
        """A channel for ``name``; ``qos`` (YAML text) and ``definition`` (ros2msg bytes) copy another bag's.

        ``digest``: the type description hash (``RIHS01_...``; ``""``: unknown), what rclpy reports for the
        publishers' type; by default the hash of the type store's definition (:func:`.profile.type_hash`).
        """
        if digest is None:
            digest = type_hash(msgtype, definition)
        sid = self._schemas.get(msgtype)
        if sid is None:
            text = definition if definition is not None else message_definition(msgtype).encode()
            with writing(self.file, keep_partial=True):
                sid = self._writer.register_schema(msgtype, "ros2msg", text)
            self._schemas[msgtype] = sid
        if qos is None:
            qos = qos_yaml(qos_profiles)
        with writing(self.file, keep_partial=True):
            channel = self._writer.register_channel(
                name, "cdr", sid, {"offered_qos_profiles": qos, "topic_type_hash": digest}
            )
        topic = Topic(name, msgtype, channel, qos, type_hash=digest)
        self.topics[name] = topic
        return topic

    def write(self, topic: Topic, log_ns: int, data: bytes, publish_ns: int | None = None) -> None:
        """One message: ``log_ns`` the receive time, ``publish_ns`` the send time (default: ``log_ns``)."""
        try:
            self._writer.add_message(
                topic.channel, log_ns, data, log_ns if publish_ns is None else publish_ns, topic.count
            )
        except OSError as e:  # a full disk: a chunk is written out when it fills
            raise OutputError(self.file, e) from None
        topic.count += 1
        # metadata.yaml's start and duration: the earliest and latest receive time (rosbag2's SequentialWriter)
        self.first_ns = log_ns if self.first_ns is None else min(self.first_ns, log_ns)
        self.last_ns = log_ns if self.last_ns is None else max(self.last_ns, log_ns)

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        with writing(self.file, keep_partial=True):
            self._writer.add_metadata(name, values)

    def add_parameters(self, params: dict) -> None:
        """The run's effective parameters, as JSON per section (read back by ``Recording.parameters``)."""
        self.add_metadata(PARAMETERS_METADATA, {k: json.dumps(v) for k, v in params.items()})

    def _metadata(self) -> dict:
        start = self.first_ns or 0
        topics = [(t.name, t.msgtype, t.qos, t.count, t.type_hash) for t in self.topics.values()]
        return bagfile_information(self.file_name, topics, start, (self.last_ns or 0) - start, self.custom)

    def close(self) -> None:
        """Finish the MCAP file (summary, indexes, statistics) and write metadata.yaml.

        Raises :class:`OutputError` (naming the file) when the disk is full; the
        file is closed in any case.
        """
        if self.closed:
            return
        self.closed = True
        text = yaml.safe_dump(self._metadata(), sort_keys=False)
        try:
            with writing(self.file, keep_partial=True):
                try:
                    self._writer.add_metadata("rosbag2", {"serialized_metadata": text})
                    self._writer.finish()
                finally:
                    self._fh.close()
        except OutputError:
            self._discard_if_empty()
            raise
        with writing(self.path / METADATA_FILE):
            (self.path / METADATA_FILE).write_text(text)

    def _discard_if_empty(self) -> None:
        """After a failed write: a file that holds no more than its header (a disk full from the start) is no
        recording; it is removed, and the bag directory with it if that is left empty. Anything more is kept
        (:func:`avc_ros.bag.read_recording` reads a file cut short)."""
        import contextlib
        import os

        with contextlib.suppress(OSError):
            if os.path.getsize(self.file) <= self._header_bytes:
                os.unlink(self.file)
                if not any(self.path.iterdir()):
                    self.path.rmdir()
