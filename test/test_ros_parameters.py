"""Run-time parameters through the rcl_interfaces services, exactly as ``ros2 param`` calls them.

``ros2 param set /plant_node force_limit 2`` sends a SetParameters request with an INTEGER value;
``ros2 param describe`` a DescribeParameters request. A good value must change what the node publishes and
what its diagnostics say; a bad one must be refused with a reason naming the parameter, the value and the rule.
"""

from __future__ import annotations

import math
import signal
import time

import pytest
from helpers import exit_status, params_file, processes, start_node

from avc_ros import interfaces as ifc

H = 0.000884


def value_msg(value):
    """A ParameterValue as ``ros2 param set`` builds it from its argument (YAML: 2 is an integer)."""
    from rcl_interfaces.msg import ParameterType, ParameterValue

    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)


class Client:
    """A test node: the parameter and lifecycle services' client, and (optionally) the plant's controller."""

    def __init__(self, name="param_client"):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray

        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node(name)
        self.diagnostics = {}
        self.clients = {}

        def diag(msg):
            for s in msg.status:
                self.diagnostics[s.name] = {kv.key: kv.value for kv in s.values}

        self.node.create_subscription(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC, diag, 100)
        self.on_spin = None

    def spin(self, seconds: float, until=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.01)
            if self.on_spin is not None:
                self.on_spin()
            if until is not None and until():
                return True
        return until is None

    def call(self, srv_type, name: str, request, timeout: float = 20.0):
        client = self.clients.get(name)
        if client is None:
            client = self.clients[name] = self.node.create_client(srv_type, name)
        assert self.spin(timeout, until=client.service_is_ready), f"{name} did not appear"
        future = client.call_async(request)
        assert self.spin(timeout, until=future.done), f"{name} did not answer"
        return future.result()

    def set(self, node: str, name: str, value):
        """ros2 param set NODE NAME VALUE: the SetParametersResult."""
        from rcl_interfaces.msg import Parameter
        from rcl_interfaces.srv import SetParameters

        req = SetParameters.Request(parameters=[Parameter(name=name, value=value_msg(value))])
        return self.call(SetParameters, f"{node}/set_parameters", req).results[0]

    def get(self, node: str, name: str):
        from rcl_interfaces.srv import GetParameters

        v = self.call(GetParameters, f"{node}/get_parameters", GetParameters.Request(names=[name])).values[0]
        return (None, v.bool_value, v.integer_value, v.double_value, v.string_value)[v.type]

    def describe(self, node: str, names):
        from rcl_interfaces.srv import DescribeParameters

        req = DescribeParameters.Request(names=list(names))
        return {d.name: d for d in self.call(DescribeParameters, f"{node}/describe_parameters", req).descriptors}

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.shutdown()


class Controller:
    """Plays the controller of a lockstep plant: answers every new state with ``force`` N; keeps the states."""

    def __init__(self, client: Client, force: float):
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState

        from avc_ros.nodes.qos import publisher_qos, subscription_qos

        self.force = force
        self.states = []  # (t, applied)
        self.marks = {}  # label -> number of states before the mark
        node = client.node
        self.pub = node.create_publisher(WrenchStamped, ifc.COMMAND_TOPIC, publisher_qos())
        node.create_subscription(JointState, ifc.STATE_TOPIC, self.on_state, subscription_qos("lockstep"))

    def on_state(self, msg) -> None:
        from avc_ros.nodes.messages import stamp_ns, wrench

        t = stamp_ns(msg.header.stamp) * 1e-9
        if self.states and t <= self.states[-1][0]:
            return
        self.states.append((t, msg.effort[1]))
        self.pub.publish(wrench(msg.header.stamp, self.force, ifc.FORCE_FRAME))

    def mark(self, label: str) -> None:
        self.marks[label] = len(self.states)

    def applied_since(self, label: str) -> list[float]:
        return [a for _t, a in self.states[self.marks[label] :]]


@pytest.mark.graph
def test_plant_limits_set_at_run_time_take_effect_bad_values_refused(tmp_path):
    params = params_file(
        tmp_path,
        "plant_node.wait_for_subscribers=1",
        "plant_node.x1_limit=0.0",
        "plant_node.x2_limit=0.0",
        "plant_node.lockstep_timeout=30.0",
    )
    with processes() as procs:
        plant = start_node(procs, "plant_node", params, log=tmp_path / "plant.log")
        client = Client()
        try:
            ctl = Controller(client, force=4.0)
            assert client.spin(60, until=lambda: len(ctl.states) > 300), (tmp_path / "plant.log").read_text()
            assert ctl.states[-1][1] == pytest.approx(4.0)

            # `ros2 param set /plant_node force_limit 2`: an integer, for a double parameter
            ctl.mark("before")
            result = client.set("/plant_node", "force_limit", 2)
            assert result.successful, result.reason
            ctl.mark("limited")
            client.spin(30, until=lambda: len(ctl.states) > ctl.marks["limited"] + 100)
            after = ctl.applied_since("limited")
            # from the next sample on (at most one sample was in flight), clipped exactly to the new limit
            assert after[2:] == [2.0] * len(after[2:])
            assert client.get("/plant_node", "force_limit") == 2.0

            # the slew limit: 100 N/s is at most 0.0884 N per sample, on the way back up to 4 N
            assert client.set("/plant_node", "slew_limit", 100.0).successful
            assert client.set("/plant_node", "force_limit", 50.0).successful
            ctl.mark("slewed")
            client.spin(30, until=lambda: len(ctl.states) > ctl.marks["slewed"] + 100)
            ramp = ctl.applied_since("slewed")
            steps = [b - a for a, b in zip(ramp, ramp[1:], strict=False)]
            assert all(0.0 <= s <= 100.0 * H + 1e-12 for s in steps), steps
            assert ramp[0] <= 2.0 + 2 * 100.0 * H + 1e-12 and ramp[-1] == 4.0  # from 2 N to 4 N in steps

            # the diagnostics show the limits in force
            client.spin(5, until=lambda: client.diagnostics.get("avc_ros: plant_node", {}).get("slew_limit") == "100.0")
            diag = client.diagnostics["avc_ros: plant_node"]
            assert diag["force_limit"] == "50.0" and diag["slew_limit"] == "100.0"

            # bad values: refused with a reason naming the parameter, the value and the rule; nothing changes
            for name, value, words in (
                ("force_limit", "abc", ("force_limit", "'abc'", "expected a number")),
                ("force_limit", -5, ("force_limit", "-5", "> 0")),
                ("force_limit", math.nan, ("force_limit", "nan", "finite")),
                ("timing_mode", "bogus", ("timing_mode", "'bogus'", "one of lockstep, realtime")),
                ("timing_mode", "realtime", ("timing_mode", "'realtime'", "read-only")),
                ("wait_for_subscribers", 1.5, ("wait_for_subscribers", "1.5", "integer")),
            ):
                r = client.set("/plant_node", name, value)
                assert not r.successful, (name, value)
                assert all(w in r.reason for w in words), r.reason
            assert client.get("/plant_node", "force_limit") == 50.0
            assert client.get("/plant_node", "timing_mode") == "lockstep"

            # describe: type, unit, range and read_only, as the schema has them
            from rcl_interfaces.msg import ParameterType

            d = client.describe("/plant_node", ["force_limit", "timing_mode", "wait_for_subscribers", "sample_period"])
            f = d["force_limit"]
            assert f.type == ParameterType.PARAMETER_DOUBLE and not f.read_only and "(N)" in f.description
            assert (f.floating_point_range[0].from_value, f.floating_point_range[0].to_value) == (0.0, math.inf)
            assert d["timing_mode"].read_only and "lockstep, realtime" in d["timing_mode"].additional_constraints
            assert d["wait_for_subscribers"].integer_range[0].from_value == 0
            sp = d["sample_period"].floating_point_range[0]
            assert d["sample_period"].read_only and (sp.from_value, sp.to_value) == (1e-6, 1.0)
            assert plant.poll() is None
        finally:
            client.close()


@pytest.mark.graph
def test_controller_feedforward_set_at_run_time_changes_the_command(tmp_path):
    """Realtime controller, fed a latched estimate and states by the test: with feedforward the command includes
    f_e (eq. 23); after `ros2 param set /controller_node feedforward false` it does not, and diagnostics agree."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from avc_ros.config import load_config
    from avc_ros.core import scenario
    from avc_ros.core.estimator import HarmonicEstimate
    from avc_ros.core.simulation import control_step
    from avc_ros.core.state import CartState
    from avc_ros.nodes.messages import estimate_message, joint_state, stamp_ns, to_stamp
    from avc_ros.nodes.qos import publisher_qos

    params = params_file(tmp_path, "all.timing_mode=realtime", "controller_node.scheme=chapter")  # eq. 23's law
    p = load_config(params).section("controller_node")
    with processes() as procs:
        start_node(procs, "controller_node", params, log=tmp_path / "controller.log")
        client = Client()
        try:
            node = client.node
            commands = {}
            node.create_subscription(
                WrenchStamped,
                ifc.COMMAND_TOPIC,
                lambda m: commands.__setitem__(stamp_ns(m.header.stamp), m.wrench.force.x),
                publisher_qos(),
            )
            pub_state = node.create_publisher(JointState, ifc.STATE_TOPIC, publisher_qos())
            pub_est = node.create_publisher(Float64MultiArray, ifc.ESTIMATE_TOPIC, publisher_qos())
            connected = lambda: pub_state.get_subscription_count() and pub_est.get_subscription_count()  # noqa: E731
            assert client.spin(30, until=connected)
            client.spin(0.5)
            est = HarmonicEstimate(12.0, 1.5, 0.5, 0.0)
            values = [0.0] * len(ifc.ESTIMATE_FIELDS)
            values[ifc.ESTIMATE_FIELDS.index("latched")] = 1.0
            latched = dict(latched_omega=12.0, latched_a=1.5, latched_b=0.5, latched_t_ref=0.0)
            for field, v in latched.items():
                values[ifc.ESTIMATE_FIELDS.index(field)] = v
            pub_est.publish(estimate_message(values))
            client.spin(0.5)
            meas = CartState(0.002, 0.0, 0.001, 0.0)
            controller, trajectory = scenario.build_controller(p), scenario.build_trajectory(p)

            def command_at(k: int) -> float:
                t = k * H
                pub_state.publish(joint_state(to_stamp(t), meas))
                ns = stamp_ns(to_stamp(t))
                assert client.spin(10, until=lambda: ns in commands), f"no command for sample {k}"
                return commands[ns]

            with_ff = command_at(1)
            t1 = 1 * H
            assert with_ff == pytest.approx(
                control_step(controller, trajectory.evaluate(t1), est.derivatives(t1), meas), abs=1e-12
            )
            r = client.set("/controller_node", "feedforward", False)
            assert r.successful, r.reason
            without = command_at(2)
            t2 = 2 * H
            expected = control_step(controller, trajectory.evaluate(t2), (0.0, 0.0, 0.0), meas)
            assert without == pytest.approx(expected, abs=1e-12)
            assert abs(without - with_ff) > 0.1  # f_e(t) is about 0.5 N here: the change is visible
            diag = lambda: client.diagnostics.get("avc_ros: controller_node", {})  # noqa: E731
            assert client.spin(5, until=lambda: diag().get("feedforward") == "False")
            assert client.set("/controller_node", "feedforward", "no").successful is False
        finally:
            client.close()


@pytest.mark.graph
def test_identifier_restart_service_restarts_the_identification(tmp_path):
    """`ros2 service call /identifier_node/restart std_srvs/srv/Trigger`: the next estimates count one restart."""
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    from avc_ros.nodes.qos import publisher_qos

    params = params_file(
        tmp_path, "plant_node.wait_for_subscribers=2", "plant_node.lockstep_timeout=30.0", "plant_node.x2_limit=0.0"
    )
    restarts_at = ifc.ESTIMATE_FIELDS.index("restarts")
    with processes() as procs:
        start_node(procs, "identifier_node", params, log=tmp_path / "identifier.log")
        start_node(procs, "plant_node", params, log=tmp_path / "plant.log")
        client = Client()
        try:
            estimates = []
            client.node.create_subscription(
                Float64MultiArray, ifc.ESTIMATE_TOPIC, lambda m: estimates.append(tuple(m.data)), publisher_qos()
            )
            ctl = Controller(client, force=0.0)
            assert client.spin(60, until=lambda: len(estimates) > 200), (tmp_path / "identifier.log").read_text()
            assert estimates[-1][restarts_at] == 0.0
            r = client.call(Trigger, "/identifier_node/restart", Trigger.Request())
            assert r.success, r.message
            # the test's subscription may still hold a backlog of estimates from before the restart (a loaded
            # machine: the identifier ran 5352 samples ahead once): wait for the first one that counts it
            assert client.spin(30, until=lambda: estimates[-1][restarts_at] == 1.0), estimates[-1]
            assert {e[restarts_at] for e in estimates} == {0.0, 1.0}
            assert client.spin(
                5, until=lambda: client.diagnostics.get("avc_ros: identifier_node", {}).get("restart_requests") == "1"
            )
            assert ctl.states
        finally:
            client.close()


def lifecycle(client: Client, node: str, transition=None, label: str = ""):
    """ros2 lifecycle set NODE LABEL (or a raw transition id); without a transition: ros2 lifecycle get."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    if transition is None and not label:
        return client.call(GetState, f"{node}/get_state", GetState.Request()).current_state.label
    req = ChangeState.Request(transition=Transition(id=transition or 0, label=label))
    return client.call(ChangeState, f"{node}/change_state", req).success


@pytest.mark.graph
def test_plant_lifecycle_refuses_invalid_transitions_and_recovers_from_a_fault(tmp_path):
    """An invalid transition is answered success=false and the plant lives; a fault (no command within the
    lockstep timeout) goes through on_error to unconfigured with zero force; configure and activate start a new
    run in the same process."""
    from sensor_msgs.msg import JointState

    from avc_ros.nodes.qos import subscription_qos

    # autostart off: the run (and its 2 s lockstep timeout) starts when the test activates the plant, not when
    # the process is up -- with autostart and a 1 s timeout, a first GetState that took over 1 s to be discovered
    # on a loaded machine found the plant already faulted (2 failures in 8 runs)
    params = params_file(
        tmp_path, "plant_node.wait_for_subscribers=0", "plant_node.lockstep_timeout=2.0", "plant_node.autostart=false"
    )
    with processes() as procs:
        plant = start_node(procs, "plant_node", params, log=tmp_path / "plant.log")
        client = Client()
        try:
            stamps = []

            def take(m):  # loop samples only (not the states the plant publishes while inactive)
                if m.header.frame_id != ifc.INACTIVE_STATE_FRAME:
                    stamps.append(m.header.stamp.nanosec)

            client.node.create_subscription(JointState, ifc.STATE_TOPIC, take, subscription_qos("lockstep"))
            assert lifecycle(client, "/plant_node") == "unconfigured"
            assert lifecycle(client, "/plant_node", label="configure")
            assert lifecycle(client, "/plant_node", label="activate")
            assert lifecycle(client, "/plant_node") == "active"
            assert lifecycle(client, "/plant_node", transition=99) is False  # no such transition
            assert lifecycle(client, "/plant_node", label="configure") is False  # not from active
            assert plant.poll() is None and lifecycle(client, "/plant_node") == "active"
            # no controller: the lockstep timeout fires after 2 s, on_error, unconfigured, the process lives
            assert client.spin(20, until=lambda: lifecycle(client, "/plant_node") == "unconfigured")
            assert plant.poll() is None
            log = (tmp_path / "plant.log").read_text()
            assert "no force command for t = 0.000000 s" in log and "error processing" in log
            assert lifecycle(client, "/plant_node", label="activate") is False  # not from unconfigured
            # recovery without a restart
            n = len(stamps)
            assert lifecycle(client, "/plant_node", label="configure")
            assert lifecycle(client, "/plant_node", label="activate")
            assert client.spin(10, until=lambda: len(stamps) > n), "no state after the new activation"
            assert stamps[n] == 0  # a new run, from sample 0
            assert client.spin(20, until=lambda: lifecycle(client, "/plant_node") == "unconfigured")
            assert plant.poll() is None
        finally:
            client.close()


@pytest.mark.graph
def test_safety_limits_may_only_be_tightened_at_run_time_and_every_change_is_recorded(tmp_path):
    """Issue 30.1: any node could set force_limit, slew_limit and command_timeout to 1e308 and the travel limits
    to 0 (none) through the plant's parameter service; all were accepted, and nothing in the bag said so."""
    from avc_ros import bag
    from avc_ros.analysis import analyze as analysis

    # the run starts once the recorder takes the state (its readers, /parameter_events's too, are made together),
    # not on the test's controller alone: a change made before the recorder existed was missed (a run beside
    # other tests, where the recorder came up after the plant's first 300 samples)
    params = params_file(
        tmp_path,
        "plant_node.wait_for_subscribers=2",
        "plant_node.wait_for_nodes=recorder_node",
        "plant_node.lockstep_timeout=30.0",
    )
    bag_dir = tmp_path / "bag"
    with processes() as procs:
        recorder = start_node(procs, "recorder_node", params, "-p", f"output:={bag_dir}", log=tmp_path / "rec.log")
        plant = start_node(procs, "plant_node", params, log=tmp_path / "plant.log")
        client = Client()
        try:
            ctl = Controller(client, force=4.0)
            assert client.spin(60, until=lambda: len(ctl.states) > 300), (tmp_path / "plant.log").read_text()
            names = ("force_limit", "slew_limit", "command_timeout", "x1_limit", "x2_limit")
            start = {k: client.get("/plant_node", k) for k in names}
            assert start == dict(zip(names, (50.0, 20000.0, 0.01, 0.05, 0.1), strict=True))  # config/avc.yaml
            # looser than at start-up: refused with the parameter, the value and the start-up limit; nothing changes
            for name, value in (
                ("force_limit", 1e308),
                ("slew_limit", 1e308),
                ("command_timeout", 1e308),
                ("x1_limit", 0.0),  # 0 = no travel limit at all
                ("x2_limit", 0),
                ("slew_limit", 0.0),
                ("x1_limit", 0.06),
                ("force_limit", 50.5),
            ):
                r = client.set("/plant_node", name, value)
                assert not r.successful, (name, value)
                assert name in r.reason and "looser than" in r.reason and repr(start[name]) in r.reason, r.reason
            assert {k: client.get("/plant_node", k) for k in start} == start
            # tighter: taken and applied from the next sample on; the start-up value is allowed again later
            assert client.set("/plant_node", "force_limit", 3).successful
            ctl.mark("tight")
            client.spin(30, until=lambda: len(ctl.states) > ctl.marks["tight"] + 100)
            assert ctl.applied_since("tight")[2:] == [3.0] * len(ctl.applied_since("tight")[2:])
            assert client.set("/plant_node", "x1_limit", 0.04).successful
            assert client.set("/plant_node", "force_limit", 50.0).successful
            client.spin(1.0)
            assert plant.poll() is None
        finally:
            client.close()
        for p in (plant, recorder):
            p.send_signal(signal.SIGINT)
            assert exit_status(p, 60) == 0
    # every change is in the bag (/parameter_events) and in the analysis' report
    changes = analysis.parameter_changes(bag.read_recording(bag_dir))
    mine = [(c["node"], c["parameter"], c["value"]) for c in changes if c["node"] == "/plant_node"]
    assert mine == [("/plant_node", "force_limit", 3.0), ("/plant_node", "x1_limit", 0.04)] + [
        ("/plant_node", "force_limit", 50.0)
    ]
    assert all(c["t"] >= 0.0 for c in changes)
    (tmp_path / "analysis").mkdir()
    metrics, _, _ = analysis.analyze(bag_dir, tmp_path / "analysis", figures=False)
    assert metrics["parameter_changes"] == changes
