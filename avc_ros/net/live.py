"""The live view: the graph's topics on a Foxglove WebSocket server (no rclpy here).

:class:`LiveBridge` holds a ``foxglove-sdk`` WebSocket server, reached through
:class:`avc_ros.net.live_relay.SubprotocolRelay` so that clients of either subprotocol
(``foxglove.sdk.v1`` and the established ``foxglove.websocket.v1``) connect, with
one channel per topic: ``ros2msg`` schema (the full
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

from foxglove.websocket import ServerListener

from .. import interfaces as ifc
from ..bag import message_definition, source_time_ns

#: The subprotocols served: the SDK's own, and the established one (through the relay).
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
SUBPROTOCOL = SUBPROTOCOLS[0]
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
#: Types whose header stamp is the sample time (/diagnostics is stamped with the wall clock)
_SAMPLE_STAMPED = frozenset({ifc.STATE_TYPE, ifc.WRENCH_TYPE})
#: Least sample time (ns) between two time messages to the clients (time_base "sample": 100 Hz at most)
TIME_PERIOD_NS = 10_000_000


class LiveError(Exception):
    """The server cannot be started (the port is taken, a bad rate limit): one line, exit status 2."""


def parse_rate_limits(text: str, where: str) -> dict[str, float]:
    """``"/avc/state=100,/avc/force_command=50"`` -> {topic: Hz} (:func:`avc_ros.config.parse_rate_limits`); raises
    LiveError naming a bad item."""
    from ..config import ConfigError
    from ..config import parse_rate_limits as parse

    try:
        return parse(text, where)
    except ConfigError as e:
        raise LiveError(str(e)) from None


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
    clients: set = field(default_factory=set)  # ids of the clients subscribed (the server's own reports)
    due: int = 0  # messages logged times the clients subscribed at that moment
    sample_stamped: bool = False  # its header stamp is the sample time (the state and the forces)


class _Subscriptions(ServerListener):
    """The SDK server's listener: which client is subscribed to which channel (``_Topic.clients``), and the
    clients' parameter requests, answered by ``parameters`` (see :class:`LiveBridge`)."""

    def __init__(self, parameters=None):
        self.by_channel: dict[int, _Topic] = {}
        self.pending: dict[int, set] = {}  # subscriptions to a channel the bridge has not registered yet
        self.parameters = parameters
        self.server = None
        self.graph_wanted = False  # a client is subscribed to the connection graph

    def on_get_parameters(self, client, param_names, request_id=None) -> list:
        try:
            return [_parameter(n, v) for n, v in self.parameters.get(list(param_names))]
        except Exception as e:  # noqa: BLE001 -- a failed request is the client's news, not the server's end
            self._status(f"get parameters: {e}")
            return []

    def on_set_parameters(self, client, parameters, request_id=None) -> list:
        """Set through the node's own set_parameters service (its validation); a refusal is sent to the
        clients as an error status with the node's reason, and the answer holds the values now in force."""
        try:
            results = self.parameters.set([(p.name, p.get_value()) for p in parameters])
        except Exception as e:  # noqa: BLE001
            self._status(f"set parameters: {e}")
            return []
        for name, ok, reason in results:
            if not ok:
                self._status(f"{name}: refused: {reason}")
        return [_parameter(n, v) for n, v in self.parameters.get([n for n, _ok, _r in results])]

    def on_connection_graph_subscribe(self) -> None:
        self.graph_wanted = True  # (publishing from this callback would deadlock: the graph's timer does it)

    def on_connection_graph_unsubscribe(self) -> None:
        self.graph_wanted = False

    def _status(self, text: str) -> None:
        import foxglove

        if self.server is not None:
            self.server.publish_status(text, foxglove.StatusLevel.Error)

    def on_subscribe(self, client, channel) -> None:
        topic = self.by_channel.get(channel.id)
        (topic.clients if topic is not None else self.pending.setdefault(channel.id, set())).add(client.id)

    def on_unsubscribe(self, client, channel) -> None:
        topic = self.by_channel.get(channel.id)
        (topic.clients if topic is not None else self.pending.get(channel.id, set())).discard(client.id)

    def register(self, topic: _Topic) -> None:
        cid = topic.channel.id()
        topic.clients |= self.pending.pop(cid, set())
        self.by_channel[cid] = topic


def _parameter(name: str, value):
    import foxglove

    return foxglove.Parameter(name, value=value)


@dataclass
class LiveBridge:
    """A Foxglove WebSocket server and its channels; ``forward`` is the hot path.

    ``topics_first``: (name, msgtype, ros2msg definition or None) of channels made before the server starts
    listening, so that a client never sees a channel appear while it connects (:meth:`add_topic` still
    adds one later, for a topic whose type is found only at run time).

    ``parameters``: the graph's parameters for the clients (Foxglove's Parameters capability, advertised only
    then): an object with ``get(names) -> [(name, value)]`` (all of them for no names) and
    ``set([(name, value)]) -> [(name, accepted, reason)]``; :meth:`publish_parameters` tells the subscribed
    clients of a change. ``services``, ``connection_graph``: offer them (:meth:`add_service`,
    :meth:`publish_graph`). ``time_base``: see :meth:`forward`.
    """

    host: str = "127.0.0.1"
    port: int = 8765
    rate_limits: dict = field(default_factory=dict)
    backlog: int = 1024
    reference: dict | None = None  # {"controller": section, "omega": rad/s, "F0": N}, or None
    name: str = "avc_ros"
    topics_first: list = field(default_factory=list)
    parameters: object = None
    services: bool = False  # offer services (Foxglove's Services capability; :meth:`add_service`)
    connection_graph: bool = False  # offer the connection graph (:meth:`publish_graph`)
    time_base: str = "receive"  # the messages' log time: "receive" (as given) or "sample" (see forward)

    def __post_init__(self):
        import foxglove

        from .live_relay import SubprotocolRelay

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
        self._subs = _Subscriptions(self.parameters)
        capabilities = [foxglove.Capability.Parameters] if self.parameters is not None else []
        capabilities += [foxglove.Capability.Services] if self.services else []
        capabilities += [foxglove.Capability.ConnectionGraph] if self.connection_graph else []
        if self.time_base not in ("receive", "sample"):
            raise LiveError(f"time_base {self.time_base!r}: expected receive or sample")
        self._sample_time = self.time_base == "sample"
        self._now = self._sent_time = 0  # time_base sample: the newest sample time, the last time message
        capabilities += [foxglove.Capability.Time] if self._sample_time else []
        self.topics: dict[str, _Topic] = {}
        self._ref_channel = None
        self._trajectory = None
        if self.reference is not None:
            from ..core import scenario

            self._trajectory = scenario.build_trajectory(self.reference["controller"])
            self._ref_channel = foxglove.Channel(REFERENCE_TOPIC, schema=REFERENCE_SCHEMA, message_encoding="json")
            self._ref = _Topic(REFERENCE_TOPIC, "json", self._ref_channel, 0)
            self._subs.register(self._ref)
        for name, msgtype, definition in self.topics_first:
            self.add_topic(name, msgtype, definition)
        self.server = None
        try:
            # the SDK server listens on a private loopback port; clients reach it through the relay
            self.server = foxglove.start_server(
                name=self.name, host="127.0.0.1", port=0, message_backlog_size=self.backlog,
                server_listener=self._subs, capabilities=capabilities,
                supported_encodings=["cdr"] if self.services else None,
            )  # fmt: skip
            self._subs.server = self.server
            self.relay = SubprotocolRelay(self.host, self.port, self.server.port)
        except Exception as e:  # noqa: BLE001 -- the SDK raises its own error types
            if self.server is not None:
                self.server.stop()
            raise LiveError(f"cannot serve on {self.host}:{self.port}: {e}") from None
        self.started = time.monotonic()
        self.cpu0 = time.process_time()

    def add_service(self, name: str, srv_type: str, request: str, response: str, handler) -> None:
        """Offer the service ``name`` of ``srv_type`` (ros2msg ``request`` / ``response`` definitions, CDR);
        ``handler(request CDR) -> response CDR`` answers a call (in the server's thread)."""
        fg = self._foxglove

        def schema(part: str, text: str):
            return fg.MessageSchema(encoding="cdr", schema=fg.Schema(name=f"{srv_type}_{part}", encoding="ros2msg",
                                                                     data=text.encode()))  # fmt: skip

        kind = fg.ServiceSchema(srv_type, request=schema("Request", request), response=schema("Response", response))
        self.server.add_services([fg.Service(name, schema=kind, handler=lambda r: handler(r.payload))])

    def graph_wanted(self) -> bool:
        """Whether a client is subscribed to the connection graph."""
        return self._subs.graph_wanted

    def publish_graph(self, published: dict, subscribed: dict, services: dict) -> None:
        """The connection graph: topic -> publisher ids, topic -> subscriber ids, service -> provider ids."""
        graph = self._foxglove.ConnectionGraph()
        for topic, ids in published.items():
            graph.set_published_topic(topic, sorted(ids))
        for topic, ids in subscribed.items():
            graph.set_subscribed_topic(topic, sorted(ids))
        for name, ids in services.items():
            graph.set_advertised_service(name, sorted(ids))
        self.server.publish_connection_graph(graph)

    def publish_parameters(self, values) -> None:
        """[(name, value)] changed: to the clients subscribed to those parameters."""
        self.server.publish_parameter_values([_parameter(n, v) for n, v in values])

    @property
    def bound_port(self) -> int:
        return self.relay.port

    def add_topic(self, name: str, msgtype: str, definition: bytes | None = None) -> _Topic:
        """A channel for ``name`` of ``msgtype`` (``definition``: another bag's ros2msg text)."""
        if name in self.topics:
            return self.topics[name]
        fg = self._foxglove
        text = definition if definition else message_definition(msgtype).encode()
        schema = fg.Schema(name=msgtype, encoding="ros2msg", data=text)
        channel = fg.Channel(name, schema=schema, message_encoding="cdr")
        hz = self.rate_limits.get(name)
        topic = _Topic(
            name, msgtype, channel, int(round(1e9 / hz)) if hz else 0, sample_stamped=msgtype in _SAMPLE_STAMPED
        )
        self._subs.register(topic)
        self.topics[name] = topic
        return topic

    def forward(self, topic: _Topic, data: bytes, log_ns: int) -> None:
        """Send ``data`` (CDR) to the subscribed clients, unless the rate limit or no subscriber skips it.

        ``time_base`` "sample": the log time is the sample time instead of ``log_ns``: a state's or a force's
        own header stamp, for any other message the newest such stamp before it; and the clients are sent
        the sample time as the server's time (Foxglove's Time capability) at most every 10 ms of it."""
        if self._sample_time:
            log_ns = self._sample_log_time(topic, data)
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
        topic.due += len(topic.clients)
        if self._ref_channel is not None and topic.name == _STATE and self._ref_channel.has_sinks():
            self._reference(data, log_ns)

    def restart_time(self) -> None:
        """time_base sample: the sample time starts again (a replay's next pass)."""
        self._now = self._sent_time = 0

    def _sample_log_time(self, topic: _Topic, data: bytes) -> int:
        if topic.sample_stamped:
            stamp = source_time_ns(topic.msgtype, data)
            if stamp is not None:
                if stamp > self._now:
                    self._now = stamp
                    if stamp - self._sent_time >= TIME_PERIOD_NS:
                        self._sent_time = stamp
                        self.server.broadcast_time(stamp)
                return stamp
        return self._now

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
        self._ref.due += len(self._ref.clients)

    def _all_topics(self) -> list[_Topic]:
        return list(self.topics.values()) + ([self._ref] if self._ref_channel is not None else [])

    def due(self) -> int:
        """Messages the server was handed for its subscribed clients, summed over the clients."""
        return sum(t.due for t in self._all_topics())

    def sent(self) -> int:
        """Messages written to the clients' sockets, summed over the clients (the relay's count)."""
        return self.relay.delivered()

    def in_flight(self) -> int:
        """Messages due to clients and not sent yet: queued in the server, or lost from a full client queue
        (the SDK reports an overflow once, not per message, so after a drain this is what was lost)."""
        return self.due() - self.sent()

    def subscribed_clients(self) -> set:
        """Ids of the clients subscribed to at least one channel now."""
        out = set()
        for t in self._all_topics():
            out |= t.clients
        return out

    def clients(self) -> int:
        """Clients connected now."""
        return sum(1 for c in self.relay.clients() if c.open)

    def client_report(self) -> str:
        """Each client's subprotocol and the messages it was sent, then the totals and what was lost."""
        each = ", ".join(f"{c.peer} {c.subprotocol} sent {c.messages}" for c in self.relay.clients())
        due, sent = self.due(), self.sent()
        return f"clients: {each or 'none'}; due {due}, sent {sent}, not sent (lost) {due - sent}"

    def counts(self) -> dict:
        """Diagnostics values: per topic forwarded / rate-limited / unsubscribed, the SDK's drop reports, what
        the clients were due and sent, CPU."""
        out = {}
        received = 0
        for t in self._all_topics():
            out[f"forwarded {t.name}"] = t.forwarded
            if t.msgtype != "json":
                out[f"rate_limited {t.name}"] = t.rate_limited
                out[f"unsubscribed {t.name}"] = t.unsubscribed
                received += t.forwarded + t.rate_limited + t.unsubscribed
        out["received"] = received
        out["client_queue_overflows"] = _overflows.overflows - self._base[0]
        out["clients_disconnected_slow"] = _overflows.disconnected - self._base[1]
        out["clients"] = self.clients()
        out["due_to_clients"] = self.due()
        out["sent_to_clients"] = self.sent()
        cpu = time.process_time() - self.cpu0
        out["cpu_seconds"] = cpu
        out["cpu_per_message_us"] = cpu / received * 1e6 if received else None
        return out

    def close(self) -> None:
        self.relay.close()
        for t in self.topics.values():
            t.channel.close()
        if self._ref_channel is not None:
            self._ref_channel.close()
        self.server.stop()


def reference_of_config(cfg) -> dict:
    """The :attr:`LiveBridge.reference` settings of a Config (controller trajectory, true disturbance)."""
    plant = cfg.simulated_plant()  # the truth of a simulated plant, the far end's of a udp run
    return {
        "controller": cfg.section("controller_node"),
        "omega": float(plant["disturbance_frequency"]),
        "F0": float(plant["disturbance_amplitude"]),
    }


def recording_topics(rec) -> list[tuple[str, str, bytes | None]]:
    """The (name, type, definition) of a recording's channels, for :attr:`LiveBridge.topics_first`."""
    from ..analysis import replay

    plan = replay.plan_replay(rec)
    return [(n, t, rec.definitions.get(n) or None) for n, t in zip(plan.topics, plan.types, strict=True)]


def wait_for_clients(bridge: LiveBridge, n: int, stop=lambda: False, settle_s: float = 0.5) -> bool:
    """Wait until ``n`` clients are subscribed to a channel and no subscription changed for ``settle_s``
    (a client subscribes channel by channel); False when ``stop()`` ended it first."""
    last, since = None, time.monotonic()
    while not stop():
        subs = {(c, t.name) for t in bridge._all_topics() for c in tuple(t.clients)}  # (the server thread adds)
        if subs != last:
            last, since = subs, time.monotonic()
        elif len({c for c, _ in subs}) >= n and time.monotonic() - since >= settle_s:
            return True
        time.sleep(0.02)
    return False


class _Pacer:
    """The replay's rule for bursts: never more than ``window`` messages handed to the server and not yet
    sent to the clients (``window`` below the per-client queue, so no client queue overflows). When the
    clients take nothing for ``stall_s`` (one stopped reading), the pacing ends: the replay goes on at its
    recorded times, and what a client misses shows as lost in the final counts."""

    def __init__(self, bridge: LiveBridge, window: int, stall_s: float, stop):
        self.bridge, self.window, self.stall_s, self.stop = bridge, window, stall_s, stop
        self.stalled = False

    def wait(self, window: int | None = None) -> None:
        if self.stalled:
            return
        window = self.window if window is None else window
        b = self.bridge
        sent, since = b.sent(), time.monotonic()
        while b.due() - sent > window and not self.stop():
            time.sleep(0.0005)
            now_sent = b.sent()
            if now_sent != sent:
                sent, since = now_sent, time.monotonic()
            elif time.monotonic() - since > self.stall_s:
                self.stalled = True
                return


def serve_recording(
    bridge: LiveBridge, rec, rate: float = 1.0, loop: bool = False, stop=lambda: False, wait_for: int = 0,
    stall_s: float = 1.0,
) -> int:  # fmt: skip
    """Forward a recording's messages on their recorded receive times (divided by ``rate``); returns the passes
    made. ``stop()`` ends it early. The messages keep their recorded receive times as log times.

    ``wait_for``: first wait for that many clients (:func:`wait_for_clients`). A burst (the recorder's
    messages close together in receive time) goes out as fast as the clients take it (:class:`_Pacer`), and
    the end waits until every client was sent everything (or stalled for ``stall_s``)."""
    from ..analysis import replay

    plan = replay.plan_replay(rec)
    due = replay.due_times(plan, rate)
    pairs = zip(plan.topics, plan.types, strict=True)
    topics = [bridge.add_topic(n, t, rec.definitions.get(n) or None) for n, t in pairs]
    if wait_for and not wait_for_clients(bridge, wait_for, stop):
        return 0
    pacer = _Pacer(bridge, max(1, bridge.backlog // 2), stall_s, stop)
    check = max(1, bridge.backlog // 16)  # messages between two looks at the clients' progress
    passes = 0
    while True:
        start = time.perf_counter()
        shift = 0 if not passes else int(passes * (plan.duration_ns + 1))
        bridge.restart_time()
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
                if j % check == 0:
                    pacer.wait()
            i = j
        passes += 1
        if not loop:
            pacer.wait(0)  # drain: the server is not stopped with messages still queued
            return passes


def message_frame(frame: bytes) -> tuple[int, int, bytes]:
    """(subscription id, log time ns, payload) of a binary Message Data frame (opcode 1) of the protocol."""
    if not frame or frame[0] != 1:
        raise ValueError(f"not a message data frame (opcode {frame[:1].hex() or 'none'})")
    sub, log_ns = struct.unpack_from("<IQ", frame, 1)
    return sub, log_ns, frame[13:]
