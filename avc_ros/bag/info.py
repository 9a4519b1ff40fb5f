"""What a recording holds: the rows and summary of ``avc bag info``, as data and as text lines."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .reader import Loss, read_recording


@dataclass
class TopicInfo:
    topic: str
    msgtype: str
    count: int


@dataclass
class BagInfo:
    """A recording's summary: its file, receive-time span, message counts per topic, and what is wrong with it."""

    file: Path
    duration_s: float  # last minus first receive time
    topics: list[TopicInfo] = field(default_factory=list)  # sorted by topic name
    truncated: bool = False
    error: str = ""  # how a truncated file ends
    damage: list[Loss] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)  # every file of a bag split over several, in order

    @property
    def messages(self) -> int:
        return sum(t.count for t in self.topics)

    @property
    def messages_lost(self) -> int:
        return sum(d.messages_lost for d in self.damage)

    def lines(self) -> list[str]:
        """The text ``avc bag info`` prints."""
        out = [f"file:      {f}" for f in self.files or [self.file]]
        out += [
            f"duration:  {self.duration_s:.3f} s (receive times)",
            f"messages:  {self.messages}" + ("  (cut short: " + self.error + ")" if self.truncated else ""),
        ]
        out += [f"damaged:   {d.describe()}" for d in self.damage]
        width = max((len(t.topic) for t in self.topics), default=5)
        out += [f"  {t.topic:<{width}}  {t.count:>8}  {t.msgtype}" for t in self.topics]
        return out


def bag_info(path: str | Path) -> BagInfo:
    """The summary of the bag at ``path`` (directory or .mcap file); BagError when it cannot be read at all."""
    rec = read_recording(path)
    logs = [r[0] for rows in rec.messages.values() for r in rows]
    span = (max(logs) - min(logs)) * 1e-9 if logs else 0.0
    topics = [TopicInfo(t, rec.types[t], len(rec.messages[t])) for t in sorted(rec.types)]
    return BagInfo(rec.mcap_file, span, topics, rec.truncated, rec.error, list(rec.damage), list(rec.files))
