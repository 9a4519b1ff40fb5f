"""QoS profiles of the graph's topics (the rules are in docs/interfaces.md)."""

from __future__ import annotations


def stream_qos(depth: int = 100, transient_local: bool = False, keep_all: bool = False):
    """Per-sample topics: reliable (a recording loses nothing), a deep queue for bursts.

    Publishers (``publisher_qos``) keep 2000 samples (about 2 s) so that a reader
    that falls behind for a moment is caught up instead of losing samples (reliable
    KEEP_LAST drops what a slow reader has not acknowledged once the history is
    full), and offer TRANSIENT_LOCAL: a recorder that asks for it gets the early
    samples even if its reader matched the writer a little after the run began
    (discovery is asynchronous). The identifier and the
    controller subscribe VOLATILE and only see live samples.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
    )


def publisher_qos():
    return stream_qos(2000, transient_local=True)


#: depth of the real-time per-sample subscriptions on the critical path (REP 2003 sensor data: 5)
REALTIME_DEPTH = 5
#: the depth of the identifier's realtime state queue: 2000 samples, 1.77 s at the ECP's rate. Its own work pauses
#: it (the polish at the latch, the refit at 1 s: 30-110 ms on an idle machine; its first samples: up to 0.3 s),
#: and with 100 a 1.2 s realtime run over UDP lost 40-340 of its states, after which the fit has the lost ones'
#: forces as unknowns
OFF_PATH_DEPTH = 2000


def subscription_qos(timing_mode: str, critical: bool = True):
    """The per-sample subscriptions (state, command, estimate) of the graph's nodes.

    Lockstep: reliable and TRANSIENT_LOCAL, so a reader that matched a moment late still gets sample 0 (every sample
    counts, and the controller waits for the estimate of each one), and KEEP_ALL: in a lockstep run the loop never
    lets a backlog build, but a stream that does not wait for its readers (``avc replay`` of a recorded run into a
    fresh identifier) overflowed a KEEP_LAST 100 reader when the reader's process stalled for 100 samples (0.18 s at
    half the recorded pace), and the samples lost were gone for good. Realtime: best effort and volatile (REP 2003
    sensor-data style): with reliable delivery a lost or delayed sample holds back every later one, while a late
    sample is worth nothing to the loop. On the critical path (``critical``: the controller's state and estimate,
    the plant's command) the queue is shallow (:data:`REALTIME_DEPTH`), so that a reader that fell behind takes the
    newest samples, not a backlog; the identifier (off the critical path, and every sample counts for its integrals)
    keeps a deep queue (:data:`OFF_PATH_DEPTH`) to catch up after a pause.
    """
    if timing_mode == "lockstep":
        return stream_qos(100, transient_local=True, keep_all=True)
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=REALTIME_DEPTH if critical else OFF_PATH_DEPTH,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def adapted_qos(offered, depth: int = 10000):
    """A subscription that matches every publisher in ``offered`` (their QoS profiles), as ``ros2 bag record``
    adapts its own: reliable only if every publisher is, TRANSIENT_LOCAL only if every publisher offers it
    (so a late-matched recorder still gets their history), otherwise best effort and volatile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    offered = list(offered)
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def accepting(profile, offered=(), weaken=()):
    """``profile`` weakened only as far as a publisher in ``offered`` (QoS profiles) requires to be matched.

    A subscription that asks for more than a publisher offers matches nothing of it: a reliable one no
    best-effort publisher (the sensor-data profile), a TRANSIENT_LOCAL one no volatile publisher (the common
    ``create_publisher(JointState, 'avc/state', 10)``). The result is best effort if a publisher is (or
    ``weaken`` holds ``QoSPolicyKind.RELIABILITY``), volatile if one is (or ``weaken`` holds ``DURABILITY``);
    the depth and the rest stay. The graph's own publishers (reliable, TRANSIENT_LOCAL) weaken nothing.
    """
    from rclpy.qos import DurabilityPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy

    offered = list(offered)
    weaken = {int(k) for k in weaken}  # the events' kinds are rmw's enum, of the same values
    best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered)
    best_effort = best_effort or int(QoSPolicyKind.RELIABILITY) in weaken
    volatile = any(q.durability == DurabilityPolicy.VOLATILE for q in offered)
    volatile = volatile or int(QoSPolicyKind.DURABILITY) in weaken
    return QoSProfile(
        history=profile.history,
        depth=profile.depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else profile.reliability,
        durability=DurabilityPolicy.VOLATILE if volatile else profile.durability,
    )


def _describe(profile) -> str:
    return f"{profile.reliability.name.lower()}, {profile.durability.name.lower()}"


class StreamSubscription:
    """A per-sample subscription (raw) that accepts what its publishers offer (docs/interfaces.md, QoS).

    It starts with the timing mode's profile (:func:`subscription_qos`). A publisher whose offer that profile
    does not match (a best-effort or volatile one, against lockstep's reliable TRANSIENT_LOCAL) raises the
    subscription's incompatible-QoS event; the subscription is then created again with the profile
    :func:`accepting` the offers of every publisher on the topic, as ``ros2 bag record`` adapts its own. The old
    subscription stays for :attr:`OVERLAP` s, so that nothing queued in it is lost; what both deliver meanwhile
    arrives twice, and the nodes answer a repeated stamp as the repeat it is. The graph's own publishers never
    raise the event: with them lockstep stays reliable and TRANSIENT_LOCAL end to end, and exact. Realtime's
    best-effort, volatile profile matches every offer and never changes. An adapted subscription keeps its
    profile until the node ends.
    """

    OVERLAP = 1.0  # s of wall time both subscriptions run after a change

    def __init__(self, node, cls, topic: str, callback, profile):
        from rclpy.event_handler import SubscriptionEventCallbacks

        from .process import steady_clock

        self.node, self.cls, self.callback, self.profile = node, cls, callback, profile
        self.events = SubscriptionEventCallbacks(incompatible_qos=self.on_incompatible, use_default_callbacks=True)
        self.weaken: set = set()  # the policies the events named since the last change
        self.retired: list = []  # (monotonic deadline, subscription) replaced, still running for OVERLAP
        self.adapt_timer = node.create_timer(0.05, self.on_timer, clock=steady_clock())
        self.adapt_timer.cancel()
        self.subscription = None
        self.intra = getattr(node, "intra", None)  # hosted in a container: intra-process delivery (nodes/intra.py)
        if self.intra is None:
            self.local = None
            self.subscription = self.create(topic)
            self.topic_name = self.subscription.topic_name  # resolved (namespace, remapping)
        else:
            self.topic_name = node.resolve_topic_name(topic)
            self.local = self.intra.subscribe(self.topic_name, cls, callback)
            self.poll_timer = None
            self.intra.on_connect(self.connect)

    def create(self, topic: str):
        callback = self.callback if self.local is None else self.on_middleware_message
        return self.node.create_subscription(
            self.cls, topic, callback, self.profile, event_callbacks=self.events, raw=True
        )

    # -- hosted in a container (intra-process delivery) ----------------------------------------
    def connect(self) -> None:
        """Every hosted node exists: subscribe over the middleware now if no hosted node publishes the topic,
        otherwise once a publisher outside the hosted nodes appears."""
        from .process import steady_clock

        if not self.intra.has_local_publisher(self.topic_name, self.cls):
            self.subscribe_middleware()
        else:
            self.poll_timer = self.node.create_timer(
                self.intra.POLL, lambda: self.intra.in_slack(self.on_poll), clock=steady_clock()
            )

    def on_poll(self) -> None:
        if self.subscription is not None:
            return
        infos = self.node.get_publishers_info_by_topic(self.topic_name)
        if any(not self.intra.is_hosted(i) for i in infos):
            self.poll_timer.cancel()
            # volatile: the hosted publisher's history (what the hosted nodes already got) is not replayed
            from rclpy.qos import QoSPolicyKind

            self.profile = accepting(self.profile, weaken={QoSPolicyKind.DURABILITY})
            self.subscribe_middleware()

    def subscribe_middleware(self) -> None:
        self.local.local_only = False
        self.subscription = self.create(self.topic_name)

    def on_middleware_message(self, data: bytes) -> None:
        if self.local.is_copy(data):  # a hosted node's message, already delivered intra-process
            self.intra.counts["intra_duplicates"] += 1
            return
        self.callback(data)

    def get_publisher_count(self) -> int:
        if self.subscription is None:
            return int(self.intra.has_local_publisher(self.topic_name, self.cls))
        return self.subscription.get_publisher_count()

    def on_incompatible(self, event) -> None:
        """A publisher offers less than this subscription asks for: adapt, outside this callback."""
        self.weaken.add(event.last_policy_kind)
        self.adapt_timer.reset()

    def on_timer(self) -> None:
        import time

        now = time.monotonic()
        if self.weaken:
            offers = [p.qos_profile for p in self.node.get_publishers_info_by_topic(self.topic_name)]
            profile = accepting(self.profile, offers, self.weaken)
            self.weaken = set()
            if (profile.reliability, profile.durability) != (self.profile.reliability, self.profile.durability):
                text = (
                    f"{self.topic_name}: a publisher offers less than {_describe(self.profile)}; subscribing "
                    f"{_describe(profile)} to accept it"
                )
                # two calls: rclpy refuses a call site whose severity changes between calls
                if profile.reliability != self.profile.reliability:
                    self.node.get_logger().warning(text + "; samples may be lost on this topic")
                else:
                    self.node.get_logger().info(text)
                self.profile = profile
                self.retired.append((now + self.OVERLAP, self.subscription))
                self.subscription = self.create(self.topic_name)
        while self.retired and self.retired[0][0] <= now:
            self.node.destroy_subscription(self.retired.pop(0)[1])
        if not self.weaken and not self.retired:
            self.adapt_timer.cancel()
