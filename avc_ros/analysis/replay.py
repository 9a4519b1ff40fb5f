"""What a replay publishes, and when: the schedule of ``avc replay`` / ``replay_node`` (no rclpy needed).

A recording's messages are replayed on their recorded log (receive) times, as
``ros2 bag play`` does, relative to the first selected message and divided by
the rate. Topics can be selected and renamed (``a:=b``). The node
(:mod:`avc_ros.nodes.replay_node`) does the publishing; this module decides
what and when, so that it can be tested without ROS.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..bag import LATCHED_TOPICS, BagError, Recording


@dataclass
class ReplayPlan:
    """Messages in replay order: ``offsets`` (ns after the first, at rate 1), output topic index, CDR bytes."""

    source: str
    topics: list[str]  # output topic names
    types: list[str]  # their message types
    transient_local: list[bool]  # whether the recorded topic was one of the graph's latched streams
    offsets_ns: np.ndarray  # int64, nondecreasing
    log_ns: np.ndarray  # int64, the recorded log times (for /clock)
    topic_index: np.ndarray  # int32 index into topics
    data: list[bytes] = field(repr=False, default_factory=list)

    def __len__(self) -> int:
        return len(self.data)

    @property
    def duration_ns(self) -> int:
        return int(self.offsets_ns[-1]) if len(self.offsets_ns) else 0

    def counts(self) -> dict[str, int]:
        n = np.bincount(self.topic_index, minlength=len(self.topics))
        return {t: int(c) for t, c in zip(self.topics, n, strict=True)}


def parse_remaps(items) -> dict[str, str]:
    """``["/a:=/b", ...]`` -> ``{"/a": "/b"}``; raises BagError on a malformed item."""
    out = {}
    for item in items:
        src, sep, dst = item.partition(":=")
        if not sep or not src.strip() or not dst.strip():
            raise BagError(f"--remap {item!r}: expected FROM:=TO, for example /avc/state:=/lab1/avc/state")
        out[_absolute(src.strip())] = _absolute(dst.strip())
    return out


def _absolute(name: str) -> str:
    return name if name.startswith("/") else "/" + name


def plan_replay(rec: Recording, topics=None, remaps: dict[str, str] | None = None) -> ReplayPlan:
    """The schedule for replaying ``rec``: all its topics, or those named in ``topics``, renamed by ``remaps``.

    Raises BagError naming the file when a requested topic is not in the
    recording, a remap names a topic that is not replayed, two topics would be
    published on one name, or nothing is left to replay.
    """
    remaps = remaps or {}
    available = sorted(rec.types)
    if topics:
        selected = [_absolute(t) for t in topics]
        missing = [t for t in selected if t not in rec.types]
        if missing:
            raise BagError(f"{rec.mcap_file}: no topic {', '.join(missing)} in this recording (it has {available})")
    else:
        selected = [t for t in available if rec.messages[t]]
    unused = sorted(set(remaps) - set(selected))
    if unused:
        raise BagError(f"{rec.mcap_file}: --remap of {', '.join(unused)}, which is not replayed (replayed: {selected})")
    outputs = [remaps.get(t, t) for t in selected]
    if len(set(outputs)) != len(outputs):
        raise BagError(f"{rec.mcap_file}: the remaps publish two topics on one name: {outputs}")
    rows = [(log, i, data) for i, t in enumerate(selected) for log, _pub, data in rec.messages[t]]
    if not rows:
        raise BagError(f"{rec.mcap_file}: no messages to replay on {selected or available}")
    rows.sort(key=lambda r: (r[0], r[1]))  # stable: the recorded order of equal log times within a topic
    log_ns = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
    return ReplayPlan(
        source=str(rec.mcap_file),
        topics=outputs,
        types=[rec.types[t] for t in selected],
        transient_local=[t in LATCHED_TOPICS for t in selected],
        offsets_ns=log_ns - log_ns[0],
        log_ns=log_ns,
        topic_index=np.fromiter((r[1] for r in rows), dtype=np.int32, count=len(rows)),
        data=[r[2] for r in rows],
    )


def due_times(plan: ReplayPlan, rate: float) -> np.ndarray:
    """Seconds after the start at which each message is published, at ``rate`` times the recorded speed."""
    if not rate > 0 or not np.isfinite(rate):
        raise BagError(f"--rate {rate}: must be a positive number")
    return plan.offsets_ns.astype(float) * 1e-9 / rate
