"""Intra-process delivery between a container's hosted nodes (avc_ros/nodes/intra.py).

The delivery against an executor that records what it is asked to run (order, the bytes, hold and
release, the slack jobs, a callback that raises), then a hosted subscription on a real rclpy executor:
a hosted publisher's messages arrive once (not again over the middleware), and a publisher in another
node (a process of its own for the subscription: not hosted) is taken once it is discovered.
"""

from __future__ import annotations

import time

import pytest

from avc_ros.nodes import intra


class RecordingExecutor:
    """create_task queues; run() runs what is queued, in order, as the EventsExecutor does."""

    def __init__(self):
        self.tasks = []

    def create_task(self, fn, *args):
        self.tasks.append((fn, args))

    def run(self):
        while self.tasks:
            fn, args = self.tasks.pop(0)
            fn(*args)


class Publisher:
    def __init__(self):
        self.published = []

    def publish(self, msg):
        self.published.append(msg)


class State:  # a message type stands for itself (the key is topic and type)
    pass


def test_delivery_runs_through_the_executor_in_order_and_never_inside_the_sender():
    d = intra.IntraProcess()
    ex = RecordingExecutor()
    got = []
    d.subscribe("/avc/state", State, lambda data: got.append(("a", data)))
    d.subscribe("/avc/state", State, lambda data: got.append(("b", data)))
    assert d.deliver("/avc/state", State, b"s0")  # before the executor: kept
    d.attach(ex)
    assert d.deliver("/avc/state", State, b"s1")
    assert got == []  # nothing runs inside the sending callback
    assert not d.deliver("/avc/state", object, b"x")  # another type on the same name: not a subscriber of it
    assert not d.deliver("/avc/other", State, b"x")
    ex.run()
    assert got == [("a", b"s0"), ("b", b"s0"), ("a", b"s1"), ("b", b"s1")]
    assert d.counts["intra_deliveries"] == 4
    assert d.local_subscriber_count("/avc/state", State) == 2


def test_a_chain_of_deliveries_runs_in_tasks_of_a_bounded_size_so_other_events_get_their_turn():
    """A lockstep loop delivers on and on (state, force, next state, ...): one task runs at most BUDGET of
    them, then queues a new task behind what else the executor has (here a timer's event)."""
    d = intra.IntraProcess()
    ex = RecordingExecutor()
    d.attach(ex)
    order = []

    def hop(data):
        k = int(data)
        order.append(k)
        if k == 0:
            ex.create_task(lambda: order.append("timer"))  # another event, queued meanwhile
        if k < 40:
            d.deliver("/t", State, str(k + 1).encode())

    d.subscribe("/t", State, hop)
    d.deliver("/t", State, b"0")
    assert len(ex.tasks) == 1  # one task for the deliveries, however many
    ex.run()
    assert order == [*range(d.BUDGET), "timer", *range(d.BUDGET, 41)]
    assert not d.scheduled and not d.queue


def test_held_publications_go_out_in_order_at_release_and_slack_jobs_one_per_sample():
    d = intra.IntraProcess()
    d.attach(RecordingExecutor())
    pub = Publisher()
    d.hold()
    for msg in (b"state", b"force"):
        d.deferred.append((pub, msg))
    assert pub.published == []
    d.release()
    assert pub.published == [b"state", b"force"] and not d.held and not d.deferred
    ran = []
    d.in_slack(lambda: ran.append("now"))  # not paced: at once
    assert ran == ["now"]
    d.paced = True
    d.in_slack(lambda: ran.append("j1"))
    d.in_slack(lambda: ran.append("j2"))
    assert ran == ["now"]
    d.idle()
    assert ran == ["now", "j1"]  # one per answered sample
    d.stop_pacing()  # the loop stops: what waits runs
    assert ran == ["now", "j1", "j2"] and not d.paced


def test_a_copy_over_the_middleware_of_an_intra_process_message_is_dropped_once_per_delivery():
    d = intra.IntraProcess()
    d.attach(RecordingExecutor())
    sub = d.subscribe("/t", State, lambda data: None)
    d.deliver("/t", State, b"m")  # no middleware subscription yet: nothing to remember
    assert not sub.pending
    sub.local_only = False
    d.deliver("/t", State, b"m")
    d.deliver("/t", State, b"m")  # a lockstep retry: the same bytes twice
    assert sub.is_copy(b"m") and sub.is_copy(b"m")
    assert not sub.is_copy(b"m")  # a third arrival is a message of its own
    assert not sub.is_copy(b"other")
    for i in range(300):  # copies never delivered (best effort) are forgotten, oldest first
        d.deliver("/t", State, bytes([i % 256, i // 256]))
    assert len(sub.pending) == 256 and not sub.is_copy(bytes([0, 0]))


def test_a_callback_that_raises_is_kept_for_the_container_to_raise():
    d = intra.IntraProcess()
    ex = RecordingExecutor()
    d.attach(ex)
    d.subscribe("/t", State, lambda data: 1 / 0)
    d.subscribe("/t", State, lambda data: None)
    d.deliver("/t", State, b"m")
    ex.run()  # the executor goes on (in the EventsExecutor an exception escaping a task is a crash)
    with pytest.raises(ZeroDivisionError):
        d.raise_failure()


@pytest.mark.graph
def test_a_hosted_subscription_takes_hosted_messages_once_and_a_foreign_publisher_once_discovered():
    import rclpy
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState

    from avc_ros.core.state import CartState
    from avc_ros.nodes import messages as m
    from avc_ros.nodes.qos import StreamSubscription, publisher_qos, subscription_qos

    rclpy.init()
    try:
        delivery = intra.IntraProcess()
        delivery.POLL = 0.1
        hosted_pub = rclpy.create_node("intra_hosted_plant")
        hosted_sub = rclpy.create_node("intra_hosted_controller")
        foreign = rclpy.create_node("intra_foreign_driver")
        for node in (hosted_pub, hosted_sub):
            delivery.add_node(node)
        hosted_sub.intra = delivery
        pub = hosted_pub.create_publisher(JointState, "avc/state", publisher_qos())
        delivery.advertise(pub.topic_name, JointState)
        got = []
        sub = StreamSubscription(hosted_sub, JointState, "avc/state", got.append, subscription_qos("lockstep"))
        delivery.connect()
        assert sub.subscription is None  # a hosted node publishes the topic: no middleware subscription
        ex = EventsExecutor()
        for node in (hosted_pub, hosted_sub, foreign):
            ex.add_node(node)
        delivery.attach(ex)

        def spin(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.02)

        def hosted_send(k):  # what AvcNode.send does
            data = m.encode_state(0, k, CartState(0.0, 0.0, 0.0, 0.0), 0.0)
            delivery.deliver(pub.topic_name, JointState, data)
            pub.publish(data)
            return data

        sent = [hosted_send(k) for k in range(5)]
        spin(0.5)
        assert got == sent
        foreign_pub = foreign.create_publisher(JointState, "avc/state", publisher_qos())
        spin(1.0)  # discovered by the poll: the middleware subscription is made
        assert sub.subscription is not None
        deadline = time.monotonic() + 10
        while sub.subscription.get_publisher_count() < 2 and time.monotonic() < deadline:
            spin(0.05)
        sent += [hosted_send(k) for k in range(5, 10)]
        foreign_data = m.encode_state(1, 0, CartState(1.0, 0.0, 0.0, 0.0), 0.0)
        foreign_pub.publish(foreign_data)
        spin(1.0)
        # each hosted message once (its middleware copy dropped), the hosted history not replayed, the foreign one
        assert sorted(got) == sorted(sent + [foreign_data])
        assert delivery.counts["intra_duplicates"] == 5
        ex.shutdown()
    finally:
        rclpy.try_shutdown()
