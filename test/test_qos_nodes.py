"""The nodes' subscriptions accept what a driver is likely to offer (docs/interfaces.md, QoS).

Each case starts an identifier, a controller and a plant, each in a namespace of its own, and plays their peers
from this process with one publisher profile: ``create_publisher(JointState, 'avc/state', 10)`` (reliable,
volatile), the sensor-data profile (best effort, volatile), and the graph's own (reliable, TRANSIENT_LOCAL). The
publishers appear after the nodes have subscribed (a subscription that asks for more than is offered matches
nothing of it until it adapts), and each node must answer: the identifier with an estimate, the controller with
commands (it needs the estimate of the previous sample: the estimate subscription is tested too), the plant
with its next sample once it has the command of the current one.
"""

from __future__ import annotations

import time

import pytest
from helpers import params_file, processes, start_node

from avc_ros import interfaces as ifc

H = 0.000884


def _profiles(name: str):
    """(the states' publisher profile, the estimate's and the command's)."""
    from rclpy.qos import qos_profile_sensor_data

    from avc_ros.nodes.qos import publisher_qos

    # mixed: one node adapts one subscription to a reliable offer and another to a best-effort one
    return {
        "default": (10, 10),
        "sensor_data": (qos_profile_sensor_data,) * 2,
        "graph": (publisher_qos(),) * 2,
        "mixed": (10, qos_profile_sensor_data),
    }[name]


def _stamp_ns(data: bytes) -> int:
    from avc_ros.nodes.messages import read_force

    sec, nsec, _u = read_force(data)
    return sec * 1_000_000_000 + nsec


@pytest.mark.graph
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("profile", ["default", "sensor_data", "graph", "mixed"])
def test_default_sensor_data_and_graph_publishers_drive_each_node(tmp_path, profile, mode):
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from avc_ros.core.state import CartState
    from avc_ros.nodes.messages import estimate_message, joint_state, to_stamp, wrench
    from avc_ros.nodes.qos import StreamSubscription, stream_qos

    params = params_file(
        tmp_path,
        f"all.timing_mode={mode}",
        "plant_node.wait_for_subscribers=0",
        "plant_node.publish_clock=false",
        "plant_node.lockstep_timeout=60.0",  # a fault would end the plant's case, not show the QoS
        "controller_node.state_timeout=60.0",
    )
    logs = {n: tmp_path / f"{n}.log" for n in ("identifier_node", "controller_node", "plant_node")}
    state_qos, other_qos = _profiles(profile)
    with processes() as procs:
        start_node(procs, "identifier_node", params, "-r", "__ns:=/i", log=logs["identifier_node"])
        start_node(procs, "controller_node", params, "-r", "__ns:=/c", log=logs["controller_node"])
        plant = ["-r", "__ns:=/p"] if mode == "lockstep" else None  # a realtime plant would run on without us
        if plant:
            start_node(procs, "plant_node", params, *plant, log=logs["plant_node"])
        rclpy.init()
        node = rclpy.create_node("driver_like")
        try:
            estimates, commands, states = [], [], []
            node.create_subscription(Float64MultiArray, "/i/" + ifc.ESTIMATE_TOPIC, estimates.append, stream_qos())
            node.create_subscription(WrenchStamped, "/c/" + ifc.COMMAND_TOPIC, commands.append, stream_qos(), raw=True)
            node.create_subscription(JointState, "/p/" + ifc.STATE_TOPIC, states.append, stream_qos(100, True))

            def spin(seconds, until):
                end = time.monotonic() + seconds
                while time.monotonic() < end and not until():
                    rclpy.spin_once(node, timeout_sec=0.02)
                return until()

            # the nodes are up and subscribed before the publishers appear
            topics = ["/i/" + ifc.STATE_TOPIC, "/c/" + ifc.STATE_TOPIC, "/c/" + ifc.ESTIMATE_TOPIC]
            topics += ["/p/" + ifc.COMMAND_TOPIC] if plant else []
            up = spin(60, lambda: all(node.count_subscribers(t) for t in topics))
            assert up, {n: f.read_text() for n, f in logs.items() if f.exists()}
            state_i = node.create_publisher(JointState, "/i/" + ifc.STATE_TOPIC, state_qos)
            state_c = node.create_publisher(JointState, "/c/" + ifc.STATE_TOPIC, state_qos)
            estimate_c = node.create_publisher(Float64MultiArray, "/c/" + ifc.ESTIMATE_TOPIC, other_qos)
            command_p = node.create_publisher(WrenchStamped, "/p/" + ifc.COMMAND_TOPIC, other_qos)

            def answered(k):
                """The identifier answered state k, the controller commanded k, the plant took k + 1 samples."""
                ns = int(round(k * H * 1e9))
                ok = any(abs(m.data[0] - k * H) < 1e-9 for m in estimates) and ns in {_stamp_ns(c) for c in commands}
                return ok and (not plant or len({(s.header.stamp.sec, s.header.stamp.nanosec) for s in states}) > k + 1)

            sent_estimates = []
            for k in range(4):
                if k == 3:  # after the overlap: the replaced subscriptions are gone, the new ones answer
                    spin(StreamSubscription.OVERLAP, lambda: False)
                    one_each = spin(10, lambda: all(node.count_subscribers(t) == 1 for t in topics))
                    assert one_each, {t: node.count_subscribers(t) for t in topics}
                state = joint_state(to_stamp(k * H), CartState(0.001, 0.0, 0.0, 0.0))
                values = [0.0] * len(ifc.ESTIMATE_FIELDS)
                values[0] = k * H
                sent_estimates.append(estimate_message(values))  # the command of sample k + 1 needs it

                def send(state=state):
                    state_i.publish(state)
                    state_c.publish(state)
                    for e in sent_estimates:  # again too: one may have gone before the subscription adapted
                        estimate_c.publish(e)
                    if plant and states:  # the command of the plant's newest sample
                        command_p.publish(wrench(states[-1].header.stamp, 0.0, ifc.FORCE_FRAME))

                # a volatile publisher's first messages go before the subscription has adapted: send again,
                # as the lockstep plant does, until answered
                end = time.monotonic() + 30
                while time.monotonic() < end and not answered(k):
                    send()
                    spin(0.1, lambda k=k: answered(k))
                assert answered(k), (
                    f"{profile}, {mode}: sample {k} not answered: {len(estimates)} estimates, {len(commands)} "
                    f"commands, {len(states)} states; "
                    + "; ".join(f"{n}: {f.read_text()[-2000:]}" for n, f in logs.items() if f.exists())
                )
        finally:
            node.destroy_node()
            rclpy.shutdown()
    # the nodes said what they adapted to; the graph's own profile changes nothing
    adapted = [n for n, f in logs.items() if f.exists() and "to accept it" in f.read_text()]
    if profile == "graph" or mode == "realtime":
        assert adapted == []
    else:
        assert sorted(adapted) == sorted(n for n in logs if plant or n != "plant_node")


def test_accepting_weakens_only_what_an_offer_requires():
    from rclpy.qos import DurabilityPolicy as D
    from rclpy.qos import QoSPolicyKind, qos_profile_sensor_data
    from rclpy.qos import ReliabilityPolicy as R

    from avc_ros.nodes.qos import accepting, publisher_qos, stream_qos, subscription_qos

    lockstep, realtime = subscription_qos("lockstep"), subscription_qos("realtime")
    default = stream_qos(10)  # what create_publisher(..., 10) offers: reliable, volatile

    def policies(p):
        return p.reliability, p.durability, p.depth

    assert policies(accepting(lockstep, [publisher_qos()])) == (R.RELIABLE, D.TRANSIENT_LOCAL, 100)
    assert policies(accepting(lockstep, [publisher_qos(), default])) == (R.RELIABLE, D.VOLATILE, 100)
    assert policies(accepting(lockstep, [qos_profile_sensor_data])) == (R.BEST_EFFORT, D.VOLATILE, 100)
    assert policies(accepting(lockstep, [], [QoSPolicyKind.RELIABILITY])) == (R.BEST_EFFORT, D.TRANSIENT_LOCAL, 100)
    for offers in ([publisher_qos()], [default], [qos_profile_sensor_data]):
        assert policies(accepting(realtime, offers)) == policies(realtime)  # it accepts every offer as it is


def test_a_throttled_warning_and_a_throttled_error_of_one_node_both_log():
    """The plant's throttle warned of a rejected command and then raised ValueError at the travel fault's error
    (rclpy refuses a second severity at one call site): the loop container died once the lockstep plant accepted
    a volatile rogue publisher's commands (test_faults' rogue publisher)."""
    from rclpy.logging import get_logger

    from avc_ros.nodes.stats import Throttle

    throttle, logger = Throttle(0.0), get_logger("throttle_test")
    for log in (logger.warning, logger.error, logger.info, logger.warning):
        throttle(log, "a message")


@pytest.mark.graph
def test_a_lockstep_reader_that_stalls_loses_nothing_of_a_stream_that_does_not_wait():
    """A lockstep subscription is KEEP_ALL: 500 samples published while its reader does not take any (a stalled
    process) all arrive afterwards. With the KEEP_LAST 100 it had, the reader's history kept the newest 100 and
    the rest were lost (the replayed-stream test of test_recording.py lost states that way under load)."""
    import rclpy
    from std_msgs.msg import UInt32

    from avc_ros.nodes.participant import release_discovery_listener
    from avc_ros.nodes.qos import publisher_qos, subscription_qos

    rclpy.init()
    try:
        node = rclpy.create_node("keep_all_probe")
        got = []
        node.create_subscription(UInt32, "keep_all_probe", lambda m: got.append(m.data), subscription_qos("lockstep"))
        pub = node.create_publisher(UInt32, "keep_all_probe", publisher_qos())
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.01)
        for i in range(500):  # nothing is taken meanwhile: no spin
            pub.publish(UInt32(data=i))
        assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        deadline = time.monotonic() + 10
        while len(got) < 500 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.01)
        assert got == list(range(500))
        release_discovery_listener(node)
        node.destroy_node()
    finally:
        rclpy.shutdown()
