"""QoS profiles of the graph's topics (the rules are in docs/interfaces.md)."""

from __future__ import annotations


def stream_qos(depth: int = 100, transient_local: bool = False):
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
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
    )


def publisher_qos():
    return stream_qos(2000, transient_local=True)


#: depth of the real-time per-sample subscriptions on the critical path (REP 2003 sensor data: 5)
REALTIME_DEPTH = 5


def subscription_qos(timing_mode: str, critical: bool = True):
    """The per-sample subscriptions (state, command, estimate) of the graph's nodes.

    Lockstep: reliable and TRANSIENT_LOCAL, so a reader that matched a moment late still gets sample 0 (every
    sample counts, and the controller waits for the estimate of each one). Realtime: best effort and volatile
    (REP 2003 sensor-data style): with reliable delivery a lost or delayed sample holds back every later one,
    while a late sample is worth nothing to the loop. On the critical path (``critical``: the controller's
    state and estimate, the plant's command) the queue is shallow (:data:`REALTIME_DEPTH`), so that a reader
    that fell behind takes the newest samples, not a backlog; the identifier (off the critical path, and every
    sample counts for its integrals) keeps a deep queue to catch up after a pause.
    """
    if timing_mode == "lockstep":
        return stream_qos(100, transient_local=True)
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=REALTIME_DEPTH if critical else 100,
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
