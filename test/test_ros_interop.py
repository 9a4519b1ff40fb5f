"""The graph among other ROS 2 software: the recorder adapts to what publishers offer; namespaces."""

from __future__ import annotations

import signal
import time

import pytest
from helpers import exit_status, log_tail, params_file, processes, start_node

from avc_ros import bag
from avc_ros import interfaces as ifc


@pytest.mark.graph
def test_recorder_adapts_to_default_sensor_data_and_graph_publishers(tmp_path):
    """`create_publisher(JointState, 'avc/state', 10)` (reliable, volatile), a sensor-data publisher (best effort)
    and the graph's own profile (reliable, TRANSIENT_LOCAL): the recorder records all three."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from avc_ros.core.state import CartState
    from avc_ros.nodes.messages import estimate_message, joint_state, to_stamp, wrench
    from avc_ros.nodes.qos import publisher_qos

    out = tmp_path / "bag"
    params = params_file(tmp_path)
    n = 50
    with processes() as procs:
        rec = start_node(
            procs, "recorder_node", params, "-p", f"output:={out}", "-p", "compression:=none", log=tmp_path / "r.log"
        )
        rclpy.init()
        node = rclpy.create_node("driver_like")
        try:
            pubs = {
                "default": node.create_publisher(JointState, ifc.STATE_TOPIC, 10),
                "sensor": node.create_publisher(Float64MultiArray, ifc.ESTIMATE_TOPIC, qos_profile_sensor_data),
                "graph": node.create_publisher(WrenchStamped, ifc.COMMAND_TOPIC, publisher_qos()),
            }
            end = time.monotonic() + 30
            while time.monotonic() < end and not all(p.get_subscription_count() for p in pubs.values()):
                rclpy.spin_once(node, timeout_sec=0.05)
            assert all(p.get_subscription_count() for p in pubs.values()), (tmp_path / "r.log").read_text()
            for k in range(n):
                st = to_stamp(k * 0.001)
                pubs["default"].publish(joint_state(st, CartState(0.001 * k, 0.0, 0.0, 0.0)))
                pubs["sensor"].publish(estimate_message([float(k)] * len(ifc.ESTIMATE_FIELDS)))
                pubs["graph"].publish(wrench(st, 0.1 * k, ifc.FORCE_FRAME))
                rclpy.spin_once(node, timeout_sec=0.005)  # best effort on loopback: paced, not a burst
            for p in pubs.values():
                p.wait_for_all_acked()
            time.sleep(0.5)
        finally:
            node.destroy_node()
            rclpy.shutdown()
        rec.send_signal(signal.SIGINT)
        assert exit_status(rec, 20) == 0, log_tail(rec.log)
    r = bag.read_recording(out)
    counts = {t: len(m) for t, m in r.messages.items()}
    assert counts.get("/avc/state") == n and counts.get("/avc/force_command") == n, counts
    assert counts.get("/avc/harmonic_estimate", 0) >= n * 0.9, counts  # best effort may lose one on a busy host
    assert "best_effort" in r.qos["/avc/harmonic_estimate"].lower() or "2" in r.qos["/avc/harmonic_estimate"]


@pytest.mark.graph
def test_two_graphs_in_two_namespaces_each_record_their_own_bag(tmp_path):
    """Two complete lockstep graphs (-r __ns:=/lab1, /lab2) on one domain, with one parameter file whose
    sections are /**/NODE: each plant runs its own duration with its own disturbance, each bag holds its own
    namespace's topics and the numbers of its own plant."""
    params = params_file(tmp_path, "plant_node.duration=0.1", "plant_node.wait_for_subscribers=3")
    amplitude = {"lab1": 2.0, "lab2": 1.0}
    with processes() as procs:
        plants = {}
        for ns, f0 in amplitude.items():
            ros = ["-r", f"__ns:=/{ns}"]
            start_node(
                procs,
                "recorder_node",
                params,
                *ros,
                "-p",
                f"output:={tmp_path / ns}",
                "-p",
                f"subscribe_last:={ifc.STATE_TOPIC}",
                log=tmp_path / f"{ns}-recorder.log",
            )
            start_node(procs, "identifier_node", params, *ros, log=tmp_path / f"{ns}-identifier.log")
            start_node(procs, "controller_node", params, *ros, log=tmp_path / f"{ns}-controller.log")
            # a second file for this namespace's plant only: its fully qualified name
            own = tmp_path / f"{ns}.yaml"
            own.write_text(f"/{ns}/plant_node:\n  ros__parameters:\n    disturbance_amplitude: {f0}\n")
            plants[ns] = start_node(
                procs, "plant_node", params, *ros, "--params-file", str(own), log=tmp_path / f"{ns}-plant.log"
            )
        for p in plants.values():
            assert exit_status(p, 120) == 0, log_tail(p.log)
        for p in procs:
            if p not in plants.values():
                p.send_signal(signal.SIGINT)
        for p in procs:
            assert exit_status(p, 20) == 0, log_tail(p.log)
    n = round(0.1 / 0.000884) + 1
    for ns, f0 in amplitude.items():
        r = bag.read_recording(tmp_path / ns)
        mine = {t for t in r.messages if t.startswith(f"/{ns}/")}
        # every relative topic of the graph, in its own namespace (/diagnostics is global)
        relative = {t for t in ifc.RECORDED_TOPICS if not t.startswith("/")}
        assert mine == {f"/{ns}/{t}" for t in relative}, sorted(r.messages)
        assert not [t for t in r.messages if t.startswith("/lab") and not t.startswith(f"/{ns}/")]
        # every sample once, counted by content: a lockstep plant publishes a sample again when no command came
        # within 0.2 s (a retry; on a loaded machine the first sample's answer took longer: 115 messages, 114
        # samples), and the bag holds what was on the topic
        assert len({raw for _, _, raw in r.messages[f"/{ns}/avc/state"]}) == n
        assert len({raw for _, _, raw in r.messages[f"/{ns}/avc/force_command"]}) == n
        # the disturbance is this namespace's plant's: F0 sin(12 t) at the last sample
        from avc_ros.nodes.messages import read_force

        _sec, _nsec, f = read_force(r.messages[f"/{ns}/avc/disturbance_true"][-1][2], "disturbance")
        import math

        assert f == pytest.approx(f0 * math.sin(12.0 * (n - 1) * 0.000884), rel=1e-9)
