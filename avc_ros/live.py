"""The live view: the graph's topics on a Foxglove WebSocket server (no rclpy here).

:class:`LiveBridge` holds a ``foxglove-sdk`` WebSocket server (subprotocol
``foxglove.sdk.v1``) with one channel per topic: ``ros2msg`` schema (the full
definition from the rosbags Jazzy type store, as a bag stores it) and ``cdr``
messages, so the Foxglove app decodes them with no configuration. Messages are
forwarded as the serialized bytes they arrived in (nothing is deserialized),
with their receive time as log time. It is fed by :mod:`avc_ros.nodes.live_node`
(raw subscriptions to the running graph) or by :func:`serve_recording` (a
bag's messages on their recorded receive times, ``avc replay --live``).

Never in the way of the graph: ``forward`` does not block. It skips a message
over the topic's rate limit, or when no client subscribes to the channel; a
client that reads too slowly loses its oldest messages in the SDK's per-client
queue (``backlog`` messages), and one whose control queue also fills is
disconnected. Everything skipped is counted (:meth:`LiveBridge.counts`).

A derived channel, :data:`REFERENCE_TOPIC` (JSON), carries what the recording
does not: the reference L*(t) of eq. (24) at each forwarded state's stamp, and
the true omega and F0 of the simulated disturbance, for the panels of Fig. 4.
"""

from __future__ import annotations

import logging
import struct
import time
from dataclasses import dataclass, field

from . import interfaces as ifc
from .bag import message_definition, source_time_ns

#: The subprotocol the SDK's server speaks (it refuses the legacy foxglove.websocket.v1).
SUBPROTOCOL = "foxglove.sdk.v1"
REFERENCE_TOPIC = "/avc/live/reference"
REFERENCE_SCHEMA = {
    "type": "object",
    "title": "avc_ros live reference",
    "properties": {
        "t": {"type": "number", "description": "sample time of the state (s)"},
        "L_star": {"type": "number", "description": "reference position L*(t) of eq. (24) (m)"},
        "omega": {"type": "number", "description": "true disturbance frequency (rad/s)"},
        "F0": {"type": "number", "description": "true disturbance amplitude (N)"},
    },
}
_STATE = ifc.absolute(ifc.STATE_TOPIC)


class LiveError(Exception):
    """The server cannot be started (the port is taken, a bad rate limit): one line, exit status 2."""


def parse_rate_limits(text: str, where: str) -> dict[str, float]:
    """``"/avc/state=100,/avc/force_command=50"`` -> {topic: Hz}; raises LiveError naming a bad item."""
    out = {}
    for item in (i.strip() for i in text.split(",")):
        if not item:
            continue
        topic, sep, hz = item.rpartition("=")
        try:
            value = float(hz)
        except ValueError:
            value = float("nan")
        if not sep or not topic.strip() or not (value > 0 and value < float("inf")):
            raise LiveError(f"{where}: rate_limits item {item!r}: expected TOPIC=HZ with HZ > 0, e.g. /avc/state=100")
        out[ifc.absolute(topic.strip())] = value
    return out


class _Overflows(logging.Handler):
    """Counts the SDK's reports of a client whose queue overflowed (oldest messages dropped) or that it
    disconnected for being too slow."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.overflows = 0
        self.disconnected = 0

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if "outbox" in text and "full" in text:
            self.overflows += 1
        elif "Dropping client" in text or "dropping connection" in text:
            self.disconnected += 1


_overflows = _Overflows()


@dataclass
class _Topic:
    name: str
    msgtype: str
    channel: object
    period_ns: int  # 0 = no rate limit
    next_ns: int = 0
    forwarded: int = 0
    rate_limited: int = 0
    unsubscribed: int = 0  # no client subscribed to the channel


@dataclass
class LiveBridge:
    """A Foxglove WebSocket server and its channels; ``forward`` is the hot path."""

    host: str = "127.0.0.1"
    port: int = 8765
    rate_limits: dict = field(default_factory=dict)
    backlog: int = 1024
    reference: dict | None = None  # {"controller": section, "omega": rad/s, "F0": N}, or None
    name: str = "avc_ros"

    def __post_init__(self):
        import foxglove

        foxglove.set_log_level("INFO")  # the SDK's reports reach Python logging, where _overflows counts them
        sdk_log = logging.getLogger("foxglove")
        # its INFO reports must pass the logger itself, whatever the root logger's level (WARNING by default:
        # the records never reached the handler, and no drop was ever counted)
        if sdk_log.getEffectiveLevel() > logging.INFO:
            sdk_log.setLevel(logging.INFO)
        if _overflows not in sdk_log.handlers:
            sdk_log.addHandler(_overflows)
        self._base = (_overflows.overflows, _overflows.disconnected)
        self._foxglove = foxglove
        try:
            self.server = foxglove.start_server(
                name=self.name, host=self.host, port=self.port, message_backlog_size=self.backlog
            )
        except Exception as e:  # noqa: BLE001 -- the SDK raises its own error types
            raise LiveError(f"cannot serve on {self.host}:{self.port}: {e}") from None
        self.topics: dict[str, _Topic] = {}
        self._ref_channel = None
        self._trajectory = None
        if self.reference is not None:
            from .core import scenario

            self._trajectory = scenario.build_trajectory(self.reference["controller"])
            self._ref_channel = foxglove.Channel(REFERENCE_TOPIC, schema=REFERENCE_SCHEMA, message_encoding="json")
            self._ref = _Topic(REFERENCE_TOPIC, "json", self._ref_channel, 0)
        self.started = time.monotonic()
        self.cpu0 = time.process_time()

    @property
    def bound_port(self) -> int:
        return self.server.port

    def add_topic(self, name: str, msgtype: str, definition: bytes | None = None) -> _Topic:
        """A channel for ``name`` of ``msgtype`` (``definition``: another bag's ros2msg text)."""
        if name in self.topics:
            return self.topics[name]
        fg = self._foxglove
        text = definition if definition else message_definition(msgtype).encode()
        schema = fg.Schema(name=msgtype, encoding="ros2msg", data=text)
        channel = fg.Channel(name, schema=schema, message_encoding="cdr")
        hz = self.rate_limits.get(name)
        topic = _Topic(name, msgtype, channel, int(round(1e9 / hz)) if hz else 0)
        self.topics[name] = topic
        return topic

    def forward(self, topic: _Topic, data: bytes, log_ns: int) -> None:
        """Send ``data`` (CDR) to the subscribed clients, unless the rate limit or no subscriber skips it."""
        if topic.period_ns:
            if log_ns < topic.next_ns:
                topic.rate_limited += 1
                return
            # on the grid of the limit's period while the stream keeps up with it; a new grid after a pause
            nxt = topic.next_ns + topic.period_ns
            topic.next_ns = nxt if log_ns < nxt else log_ns + topic.period_ns
        channel = topic.channel
        if not channel.has_sinks():
            topic.unsubscribed += 1
            return
        channel.log(data, log_time=log_ns)
        topic.forwarded += 1
        if self._ref_channel is not None and topic.name == _STATE and self._ref_channel.has_sinks():
            self._reference(data, log_ns)

    def _reference(self, state_cdr: bytes, log_ns: int) -> None:
        stamp = source_time_ns(ifc.STATE_TYPE, state_cdr)
        if stamp is None:
            return
        t = stamp * 1e-9
        self._ref_channel.log(
            {"t": t, "L_star": float(self._trajectory.evaluate(t)[0]), "omega": self.reference["omega"],
             "F0": self.reference["F0"]},
            log_time=log_ns,
        )  # fmt: skip
        self._ref.forwarded += 1

    def counts(self) -> dict:
        """Diagnostics values: per topic forwarded / rate-limited / unsubscribed, the SDK's drop reports, CPU."""
        out = {}
        received = 0
        for t in list(self.topics.values()) + ([self._ref] if self._ref_channel is not None else []):
            out[f"forwarded {t.name}"] = t.forwarded
            if t.msgtype != "json":
                out[f"rate_limited {t.name}"] = t.rate_limited
                out[f"unsubscribed {t.name}"] = t.unsubscribed
                received += t.forwarded + t.rate_limited + t.unsubscribed
        out["received"] = received
        out["client_queue_overflows"] = _overflows.overflows - self._base[0]
        out["clients_disconnected_slow"] = _overflows.disconnected - self._base[1]
        cpu = time.process_time() - self.cpu0
        out["cpu_seconds"] = cpu
        out["cpu_per_message_us"] = cpu / received * 1e6 if received else None
        return out

    def close(self) -> None:
        for t in self.topics.values():
            t.channel.close()
        if self._ref_channel is not None:
            self._ref_channel.close()
        self.server.stop()


def reference_of_config(cfg) -> dict:
    """The :attr:`LiveBridge.reference` settings of a Config (controller trajectory, true disturbance)."""
    plant = cfg.section("plant_node")
    return {
        "controller": cfg.section("controller_node"),
        "omega": float(plant["disturbance_frequency"]),
        "F0": float(plant["disturbance_amplitude"]),
    }


def serve_recording(bridge: LiveBridge, rec, rate: float = 1.0, loop: bool = False, stop=lambda: False) -> int:
    """Forward a recording's messages on their recorded receive times (divided by ``rate``); returns the passes
    made. ``stop()`` ends it early. The messages keep their recorded receive times as log times."""
    from . import replay

    plan = replay.plan_replay(rec)
    due = replay.due_times(plan, rate)
    pairs = zip(plan.topics, plan.types, strict=True)
    topics = [bridge.add_topic(n, t, rec.definitions.get(n) or None) for n, t in pairs]
    passes = 0
    while True:
        start = time.perf_counter()
        shift = 0 if not passes else int(passes * (plan.duration_ns + 1))
        i, n = 0, len(plan)
        while i < n:
            if stop():
                return passes
            now = time.perf_counter() - start
            if due[i] > now:
                time.sleep(min(due[i] - now, 0.05))
                continue
            j = i
            while j < n and due[j] <= now:
                bridge.forward(topics[plan.topic_index[j]], plan.data[j], int(plan.log_ns[j]) + shift)
                j += 1
            i = j
        passes += 1
        if not loop:
            return passes


def message_frame(frame: bytes) -> tuple[int, int, bytes]:
    """(subscription id, log time ns, payload) of a binary Message Data frame (opcode 1) of the protocol."""
    if not frame or frame[0] != 1:
        raise ValueError(f"not a message data frame (opcode {frame[:1].hex() or 'none'})")
    sub, log_ns = struct.unpack_from("<IQ", frame, 1)
    return sub, log_ns, frame[13:]
