"""Reading a rosbag2 MCAP bag into memory, finished or cut short (for analysis, replay, recovery, info)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from .errors import BagError
from .metadata import bag_files
from .profile import PARAMETERS_METADATA, typestore
from .records import scan_file


@dataclass
class Loss:
    """A part of a recording that could not be read: where, why, and the messages per topic it held."""

    offset: int | None  # byte offset in the file (None: found by a count, not at a place)
    length: int
    reason: str
    start_ns: int | None = None  # log-time range of a lost chunk
    end_ns: int | None = None
    lost: dict[str, int] = field(default_factory=dict)
    kept: bool = False  # a flaw that lost nothing (the chunk's CRC vouches for its content)
    file: str = ""  # which file of a bag of several (split) files; "" for a bag of one

    @property
    def messages_lost(self) -> int:
        return sum(self.lost.values())

    def describe(self) -> str:
        """One line: where, why, what was lost."""
        where = f"bytes {self.offset}..{self.offset + self.length}: " if self.offset is not None else ""
        where = f"{self.file}: {where}" if self.file else where
        span = ""
        if self.start_ns is not None and self.end_ns is not None:
            span = f", log time {self.start_ns * 1e-9:.6f}..{self.end_ns * 1e-9:.6f} s"
        if self.kept:
            what = "its messages are kept"
        elif self.lost:
            what = f"lost {self.messages_lost} messages (" + ", ".join(f"{t} {n}" for t, n in self.lost.items()) + ")"
        else:
            what = "lost an unknown number of messages"
        return f"{where}{self.reason}; {what}{span}"


@dataclass
class Recording:
    """A bag read into memory: per topic its type and (log ns, publish ns, CDR bytes) rows."""

    path: Path
    mcap_file: Path
    types: dict[str, str] = field(default_factory=dict)
    messages: dict[str, list] = field(default_factory=dict)
    qos: dict[str, str] = field(default_factory=dict)  # offered_qos_profiles YAML of each channel
    definitions: dict[str, bytes] = field(default_factory=dict)  # schema text of each topic's type
    type_hashes: dict[str, str] = field(default_factory=dict)  # the channels' topic_type_hash, where they have one
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False  # the file ends early (a recorder killed): everything before the cut is here
    error: str = ""  # how it ends, when truncated
    damage: list[Loss] = field(default_factory=list)  # parts of the file that could not be read
    files: list[Path] = field(default_factory=list)  # every .mcap file read (a split bag has several), in order

    @property
    def messages_lost(self) -> int:
        """Messages known to be lost in damaged parts of the file (not counting a cut-off end)."""
        return sum(d.messages_lost for d in self.damage)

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
    """Read every message (or those of ``topics``) of a bag, tolerating a truncated or damaged file.

    The file is walked record by record (:mod:`.records`), with every length
    checked. A file cut short (recorder killed) keeps everything before the cut
    (``Recording.truncated``); a damaged chunk in the middle is skipped and
    reported in ``Recording.damage`` with the messages it held, and everything
    before and after it is kept. A finished file's statistics are checked
    against what was read: a shortfall is reported as damage too. A bag split
    over several files (``bag_0.mcap``, ``bag_1.mcap``, ... in metadata.yaml) is
    read whole (:func:`merged`); a listed file that is missing or unreadable is
    damage, named.
    """
    files, missing = bag_files(path)
    if len(files) == 1 and not missing:
        return read_file(path, files[0], topics)
    parts, unreadable = [], []
    for f in files:
        try:
            parts.append(read_file(path, f, topics))
        except BagError as e:
            unreadable.append(Loss(None, 0, str(e), file=f.name))
    if not parts:
        raise BagError("; ".join(d.reason for d in unreadable))
    rec = merged(path, parts)
    rec.damage += unreadable
    rec.damage += [Loss(None, 0, f"listed in metadata.yaml but not in {Path(path)}", file=name) for name in missing]
    return rec


def merged(path: str | Path, parts: list[Recording]) -> Recording:
    """One recording of the files ``parts`` of a split bag: each topic's messages from every file in log-time
    order, the metadata records merged (a later file's keys win), the damage of each file named with it.
    BagError when two files give one topic different types."""
    rec = Recording(Path(path), parts[0].mcap_file, files=[p.mcap_file for p in parts])
    for part in parts:
        for topic, msgtype in part.types.items():
            if topic not in rec.types:
                rec.types[topic], rec.messages[topic] = msgtype, []
                rec.definitions[topic] = part.definitions.get(topic, b"")
                rec.qos[topic] = part.qos.get(topic, "")
                if topic in part.type_hashes:
                    rec.type_hashes[topic] = part.type_hashes[topic]
            elif rec.types[topic] != msgtype:
                raise BagError(f"{part.mcap_file}: topic {topic} has the type {msgtype}; "
                               f"{rec.files[0]} gives it {rec.types[topic]}")  # fmt: skip
            rec.messages[topic].extend(part.messages[topic])
        for name, values in part.metadata.items():
            rec.metadata.setdefault(name, {}).update(values)
        if part.truncated:
            rec.truncated = True
            rec.error = "; ".join(e for e in (rec.error, f"{part.mcap_file.name}: {part.error}") if e)
        for d in part.damage:
            d.file = d.file or part.mcap_file.name
            rec.damage.append(d)
    for rows in rec.messages.values():
        rows.sort(key=lambda r: r[0])
    return rec


def read_file(path: str | Path, mcap_file: Path, topics=None) -> Recording:
    """One .mcap file of the bag at ``path`` (see :func:`read_recording`)."""
    try:
        scan = scan_file(mcap_file)
    except ValueError:
        raise BagError(f"{mcap_file}: not an MCAP file") from None
    except OSError as e:
        raise BagError(f"{mcap_file}: cannot read: {e.strerror or e}") from None
    rec = Recording(Path(path), mcap_file, truncated=scan.truncated, error=scan.error, files=[mcap_file])
    chosen: dict[int, str] = {}
    for cid, (topic, encoding, schema_id, meta) in scan.channels.items():
        if topic in rec.types or (topics is not None and topic not in topics) or encoding != "cdr":
            continue
        schema = scan.schemas.get(schema_id)
        rec.types[topic] = schema[0] if schema else ""
        rec.definitions[topic] = schema[2] if schema else b""
        rec.qos[topic] = meta.get("offered_qos_profiles", "")
        if "topic_type_hash" in meta:
            rec.type_hashes[topic] = meta["topic_type_hash"]
        rec.messages[topic] = scan.rows.get(cid, [])
        chosen[cid] = topic
    for name, values in scan.metadata:
        rec.metadata[name] = values

    def named(counts: dict[int, int]) -> dict[str, int]:
        out: dict[str, int] = {}
        for cid, n in counts.items():
            channel = scan.channels.get(cid)
            key = channel[0] if channel else f"channel {cid}"
            out[key] = out.get(key, 0) + n
        return out

    for d in scan.damage:
        rec.damage.append(Loss(d.offset, d.length, d.reason, d.start_ns, d.end_ns, named(d.lost), d.kept))
    orphans = {cid: len(rows) for cid, rows in scan.rows.items() if cid not in scan.channels and rows}
    if orphans:
        rec.damage.append(
            Loss(None, 0, "messages whose channel record was in a damaged part of the file", lost=named(orphans))
        )
    if scan.statistics is not None:
        total, per_channel = scan.statistics
        accounted = {cid: len(rows) for cid, rows in scan.rows.items()}
        for d in scan.damage:
            for cid, n in d.lost.items():
                accounted[cid] = accounted.get(cid, 0) + n
        if total > sum(accounted.values()):
            missing = {cid: n - accounted.get(cid, 0) for cid, n in per_channel.items() if n > accounted.get(cid, 0)}
            rec.damage.append(
                Loss(
                    None,
                    0,
                    f"the file's statistics count {total} messages; {sum(accounted.values())} are read or "
                    "accounted for in damaged chunks",
                    lost=named(missing),
                )
            )
    if (rec.truncated or rec.damage) and not rec.messages:
        what = "; ".join([d.describe() for d in rec.damage] + ([rec.error] if rec.error else []))
        raise BagError(f"{mcap_file}: truncated or damaged before the first message ({what})")
    for rows in rec.messages.values():
        rows.sort(key=lambda r: r[0])
    return rec
