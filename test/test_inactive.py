"""The plant while not actuating (issue 14, lifecycle): the measured state at a low rate, marked
``header.frame_id = "inactive"`` with zero force; consumers never take it for a loop sample."""

from __future__ import annotations

import time

import numpy as np
import pytest

from avc_ros import bag
from avc_ros import interfaces as ifc
from avc_ros.analysis import analyze as analysis
from avc_ros.config import load_config
from avc_ros.core.state import CartState

# -- the marking ----------------------------------------------------------------------------------------------


def test_the_marking_is_found_in_both_encodings_and_refused_as_a_loop_sample():
    from rclpy.serialization import serialize_message

    from avc_ros.nodes import messages as m

    state = CartState(0.01, -0.2, 0.03, 0.4)
    fast = m.encode_state(3, 5, state, 0.0, inactive=True)
    slow = serialize_message(m.joint_state(m.to_stamp(3.000000005), state, 0.0, frame_id=ifc.INACTIVE_STATE_FRAME))
    loop = m.encode_state(3, 5, state, 0.0)
    assert ifc.is_inactive_state(fast) and ifc.is_inactive_state(slow)
    assert not ifc.is_inactive_state(loop)
    assert not ifc.is_inactive_state(serialize_message(m.joint_state(m.to_stamp(1.0), state, frame_id="base")))
    assert m.read_state(loop) == (3, 5, state, 0.0)
    for data in (fast, slow):
        assert "not actuating" in m.read_state(data)

    class Node:
        counts = dict(rejected_states=0, inactive_states=0)

    assert m.take_state(Node, fast) is None and m.take_state(Node, slow) is None
    assert Node.counts == dict(rejected_states=0, inactive_states=2)
    assert m.take_state(Node, loop)[2] == state


# -- the drivers ------------------------------------------------------------------------------------------------


def _sim(*overrides):
    from avc_ros import drivers

    p = load_config(None, ["plant_node.position_noise_std=1e-5", *overrides]).section("plant_node")
    d = drivers.load("sim")
    d.configure(p)
    return d


def _loop(d, n: int) -> list:
    """n loop samples (read, write) with a force that depends on the measurement."""
    out = []
    for _ in range(n):
        s = d.read(0.0)
        out.append(s)
        d.write(-50.0 * s.x1)
    return out


def test_the_sim_driver_holds_its_sample_while_inactive_and_the_loop_is_unchanged():
    """Reads while inactive measure the current sample once and let no time pass: the run that follows is
    the same sample for sample as one without them (the sensor is noisy and stateful)."""
    plain, held = _sim(), _sim()
    a = held.read_inactive()
    assert held.read_inactive() == a and a.t == 0.0 and a.applied == 0.0
    for d in (plain, held):
        d.activate()
    first = _loop(plain, 200)
    assert _loop(held, 200) == first
    for d in (plain, held):
        d.deactivate()
    b = held.read_inactive()
    c = plain.read(0.0)  # the next sample, measured by the loop's read
    assert b.t == c.t == pytest.approx(200 * plain.h) and b.state == c.state
    assert b.applied == 0.0 and held.read_inactive() == b  # held: time does not pass
    with pytest.raises(Exception, match="read_inactive"):
        held.activate()
        held.read_inactive()


def test_the_udp_driver_reads_the_targets_states_while_inactive_without_a_silence_fault():
    from helpers import udp_driver

    from avc_ros.drivers import udp
    from avc_ros.drivers.base import DriverError

    d, fake, host = udp_driver(timeout=0.2)
    try:
        assert d.read_inactive() is None  # nothing sent yet (the reference target waits for the enable)
        h = 884_000
        for seq in range(1, 6):  # a target that runs its clock from power-up, zero force
            fake.sendto(udp.pack_state(seq, seq * h, 100 * seq, 0, 0.0, 0), host)
        time.sleep(0.05)
        s = d.read_inactive()
        assert s.t == pytest.approx(5 * h * 1e-9) and s.applied == 0.0
        assert s.x1 == pytest.approx(500 / 226630.0) and s.v1 == pytest.approx((100 / 226630.0) / (h * 1e-9))
        assert d.read_inactive() is None and d.counters["lost"] == 0
        time.sleep(0.3)  # silent for longer than udp_timeout: no fault while nothing is actuated
        assert d.read_inactive() is None
        with pytest.raises(DriverError, match="no packet"):
            d.read(0.0)  # the loop's read does fault
    finally:
        d.shutdown()
        fake.close()


# -- the analysis ---------------------------------------------------------------------------------------------


def _bag(path, cfg, series, inactive: bool) -> None:
    """A recording of a simulated run; with ``inactive``, also the plant's states while not actuating: before
    the run (held at t = 0, other positions), in the middle (at loop stamps) and after it (later stamps)."""
    ts = bag.typestore()
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    JointState, Vector3 = T["sensor_msgs/msg/JointState"], T["geometry_msgs/msg/Vector3"]
    Wrench, WrenchStamped = T["geometry_msgs/msg/Wrench"], T["geometry_msgs/msg/WrenchStamped"]
    Float64MultiArray, Layout = T["std_msgs/msg/Float64MultiArray"], T["std_msgs/msg/MultiArrayLayout"]
    s = series
    n = len(s["t"])

    def state_cdr(ns, x1, v1, x2, v2, applied, frame=""):
        stamp = Time(ns // 1_000_000_000, ns % 1_000_000_000)
        js = JointState(
            Header(stamp, frame),
            list(ifc.JOINT_NAMES),
            np.array([x1, x2]),
            np.array([v1, v2]),
            np.array([0.0, applied]),
        )
        return bytes(ts.serialize_cdr(js, ifc.STATE_TYPE))

    def marked(ns, k):
        return state_cdr(ns, 0.004 + 1e-6 * k, 0.1, -0.002, 0.3, 0.0, ifc.INACTIVE_STATE_FRAME)

    with bag.BagWriter(path) as w:
        state = w.add_topic(analysis.STATE, ifc.STATE_TYPE)
        command = w.add_topic(analysis.COMMAND, ifc.WRENCH_TYPE)
        estimate = w.add_topic(analysis.ESTIMATE, ifc.ESTIMATE_TYPE)
        log = 1_000_000_000
        if inactive:
            for k in range(20):
                w.write(state, log, marked(0, k))
                log += 100_000_000
        applied = 0.0
        for k in range(n):
            ns = int(round(s["t"][k] * 1e9))
            stamp = Time(ns // 1_000_000_000, ns % 1_000_000_000)
            w.write(state, log, state_cdr(ns, s["x1"][k], s["v1"][k], s["x2"][k], s["v2"][k], applied))
            if inactive and k % 500 == 250:
                w.write(state, log + 10, marked(ns, k))
            force = Wrench(Vector3(float(s["u"][k]), 0.0, 0.0), Vector3(0.0, 0.0, 0.0))
            cmd = WrenchStamped(Header(stamp, ifc.FORCE_FRAME), force)
            w.write(command, log + 1000, bytes(ts.serialize_cdr(cmd, ifc.WRENCH_TYPE)))
            data = np.zeros(len(ifc.ESTIMATE_FIELDS))
            data[:4] = s["t"][k], s["omega_e"][k], s["amplitude_e"][k], s["phase_e"][k]
            est = Float64MultiArray(Layout([], 0), data)
            w.write(estimate, log + 2000, bytes(ts.serialize_cdr(est, ifc.ESTIMATE_TYPE)))
            applied = float(s["u"][k])
            log += 884_000
        if inactive:  # after a deactivation: held at the last stamp, then a target's later times
            for k in range(20):
                ns = int(round(s["t"][-1] * 1e9)) + (k % 2) * k * 100_000_000
                w.write(state, log, marked(ns, k))
                log += 100_000_000
        w.add_parameters({name: cfg.section(name) for name in ("plant_node", "identifier_node", "controller_node")})


def test_a_recording_with_inactive_states_analyses_to_the_same_metrics(tmp_path):
    from avc_ros.offline.scenarios import run_sim

    cfg = load_config(None, [])
    _metrics, result, _ = run_sim(cfg, 4.0)
    _bag(tmp_path / "plain", cfg, result.series, inactive=False)
    _bag(tmp_path / "marked", cfg, result.series, inactive=True)
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    plain, _, plain_warnings = analysis.analyze(tmp_path / "plain", tmp_path / "a", figures=False)
    marked, _, marked_warnings = analysis.analyze(tmp_path / "marked", tmp_path / "b", figures=False)
    rec = bag.read_recording(tmp_path / "marked")
    n_marked = sum(1 for _, _, d in rec.messages[analysis.STATE] if ifc.is_inactive_state(d))
    assert n_marked == 20 + len(range(250, len(result.series["t"]), 500)) + 20
    assert marked.pop("inactive_states") == n_marked and "inactive_states" not in plain
    marked.pop("bag"), plain.pop("bag")
    assert marked == plain and marked_warnings == plain_warnings
    # mixed in, the marked states would lengthen the run and spoil the replay of the true x1
    assert plain["x1_true_source"] == "replayed" and plain["duration"] == pytest.approx(4.0, abs=1e-3)
    series = analysis.load_series(rec)
    assert len(series["t"]) == len(result.series["t"]) and series["x1"][0] == result.series["x1"][0]


# -- the nodes ------------------------------------------------------------------------------------------------


def _change(node, name: str, transition: int) -> bool:
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    client = node.create_client(ChangeState, f"/{name}/change_state")
    assert client.wait_for_service(timeout_sec=30)
    future = client.call_async(ChangeState.Request(transition=Transition(id=transition)))
    rclpy.spin_until_future_complete(node, future, timeout_sec=10)
    node.destroy_client(client)
    assert future.done(), "no answer"
    return future.result().success


@pytest.mark.graph
def test_the_plant_publishes_marked_states_while_not_actuating(tmp_path):
    """Unconfigured: nothing; configured (inactive): marked states at about inactive_state_rate, zero force,
    held at t = 0; active: unmarked loop samples only; deactivated: marked states again, held at the sample after
    the last loop sample. The diagnostics say actuating False / True."""
    from helpers import Probe, params_file, processes, start_node
    from lifecycle_msgs.msg import Transition
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from avc_ros.nodes.messages import stamp_ns

    rate = 20.0
    params = params_file(
        tmp_path,
        "plant_node.autostart=false",
        "all.timing_mode=realtime",
        "plant_node.wait_for_subscribers=0",
        f"plant_node.inactive_state_rate={rate}",
    )
    with processes() as procs:
        plant = start_node(procs, "plant_node", params, log=tmp_path / "plant.log")
        probe = Probe()
        got = []  # (wall time, frame_id, stamp ns, effort[1])
        sub_qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        probe.node.create_subscription(
            JointState,
            ifc.STATE_TOPIC,
            lambda msg: got.append((time.monotonic(), msg.header.frame_id, stamp_ns(msg.header.stamp), msg.effort[1])),
            sub_qos,
        )

        def plant_diag():
            return probe.diagnostics.get("avc_ros: plant_node", (0, "", {}))[2]

        try:
            probe.spin(30, until=lambda: plant_diag().get("lifecycle_state") == "unconfigured")
            assert plant_diag().get("actuating") == "False"
            probe.spin(1.0)
            assert got == []  # unconfigured: the driver is not open
            assert _change(probe.node, "plant_node", Transition.TRANSITION_CONFIGURE)
            probe.spin(10, until=lambda: got)
            assert got, "no state while inactive"
            t0 = time.monotonic()
            probe.spin(2.0)
            window = [g for g in got if g[0] >= t0]
            expected = rate * (time.monotonic() - t0)
            assert 0.25 * expected <= len(window) <= 1.1 * expected + 2, (len(window), expected)
            assert {(frame, ns, effort) for _, frame, ns, effort in got} == {(ifc.INACTIVE_STATE_FRAME, 0, 0.0)}
            probe.spin(5, until=lambda: plant_diag().get("lifecycle_state") == "inactive")
            assert plant_diag()["actuating"] == "False" and int(plant_diag()["inactive_states"]) > 0

            n = len(got)
            assert _change(probe.node, "plant_node", Transition.TRANSITION_ACTIVATE)
            probe.spin(10, until=lambda: any(g[1] == "" for g in got[n:]))
            first_loop = next(i for i in range(n, len(got)) if got[i][1] == "")
            probe.spin(1.5, until=lambda: plant_diag().get("actuating") == "True")
            probe.spin(1.0)
            assert plant_diag()["actuating"] == "True" and plant_diag()["lifecycle_state"] == "active"
            running = got[first_loop:]
            assert len(running) > 100 and {g[1] for g in running} == {""}, "a marked state while actuating"

            n = len(got)
            assert _change(probe.node, "plant_node", Transition.TRANSITION_DEACTIVATE)
            probe.spin(10, until=lambda: any(g[1] == ifc.INACTIVE_STATE_FRAME for g in got[n:]))
            probe.spin(1.5)
            after = got[n:]
            loop_after = [g for g in after if g[1] == ""]
            marked_after = [g for g in after if g[1] == ifc.INACTIVE_STATE_FRAME]
            assert len(marked_after) >= 3
            last_loop = max(g[2] for g in got if g[1] == "")
            # held: the sample after the last loop sample (deactivation writes zero force over its period)
            assert {(ns, effort) for _, _, ns, effort in marked_after} == {(last_loop + 884_000, 0.0)}
            # the marked states come after the last loop sample (at most those already in flight before)
            assert all(g[0] <= marked_after[0][0] for g in loop_after)
            probe.spin(3, until=lambda: plant_diag().get("lifecycle_state") == "inactive")
            assert plant_diag()["actuating"] == "False"
            assert plant.poll() is None
        finally:
            probe.close()


@pytest.mark.graph
def test_the_identifier_and_the_controller_neither_integrate_nor_answer_marked_states(tmp_path):
    from helpers import Probe, params_file, processes, start_node
    from std_msgs.msg import Float64MultiArray

    from avc_ros.nodes.qos import stream_qos

    params = params_file(tmp_path, "all.timing_mode=realtime", "identifier_node.niceness=0")
    with processes() as procs:
        start_node(procs, "controller_node", params, "-p", "feedforward:=false", log=tmp_path / "c.log")
        start_node(procs, "identifier_node", params, log=tmp_path / "i.log")
        probe = Probe()
        estimates = []
        probe.node.create_subscription(Float64MultiArray, ifc.ESTIMATE_TOPIC, estimates.append, stream_qos())

        def diag(node):
            return probe.diagnostics.get(f"avc_ros: {node}", (0, "", {}))[2]

        try:
            probe.spin(30, until=lambda: probe.pub.get_subscription_count() >= 2)
            assert probe.pub.get_subscription_count() >= 2
            probe.spin(0.5)
            for k in range(30):
                probe.state(k, frame_id=ifc.INACTIVE_STATE_FRAME)
                probe.spin(0.01)
            done = lambda: all(diag(n).get("inactive_states") == "30" for n in ("controller_node", "identifier_node"))  # noqa: E731
            probe.spin(10, until=done)
            assert done(), (diag("controller_node"), diag("identifier_node"))
            assert probe.commands == [] and estimates == []
            assert diag("identifier_node")["samples"] == "0" and diag("controller_node")["commands"] == "0"
            for k in range(30, 33):  # loop samples are answered (the check above can fail)
                probe.state(k)
            probe.spin(5, until=lambda: len(probe.commands) >= 3 and len(estimates) >= 3)
            assert len(probe.commands) == 3 and len(estimates) == 3
        finally:
            probe.close()
