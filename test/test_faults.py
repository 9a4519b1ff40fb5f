"""Issue 13: the graph attacked -- forged stamps, wrong frames, spoofed datagrams, vanishing disturbances.

Each test reproduces one defect found by attacking the running graph (it failed before the fix).
"""

from __future__ import annotations

import math
import time

import pytest

from avc_ros.config import load_config
from avc_ros.drivers.host import ACCEPTED, AHEAD, DUPLICATE, OLD, HostLoop
from avc_ros.drivers.safety import SafeActuator, SafetyLimits
from avc_ros.drivers.sim import SimDriver
from avc_ros.stamps import ns_of_time

#: s of sample time of the rogue-publisher runs: a lockstep run of 30 s takes 4-8 s of wall time, 2x and more the
#: longest a rogue that appears during the run took to be discovered
ROGUE_RUN = 30.0
LIMITS = SafetyLimits(force_limit=50.0, slew_limit=0.0, x1_limit=0.0, x2_limit=0.0, command_timeout=0.01)


def _plant(*overrides: str) -> dict:
    return load_config(None, list(overrides)).simulated_plant()  # the section, and the simulated bench's keys


def _host(limits: SafetyLimits = LIMITS) -> HostLoop:
    d = SimDriver()
    d.configure(_plant())
    d.activate()
    host = HostLoop(d, limits)
    host.observe(d.read(0.0))
    return host


def _advance(host: HostLoop) -> float:
    """Write the force for the current sample, observe the next; returns the force written."""
    u = host.step()
    host.observe(host.driver.read(0.0))
    return u


# -- item 1: the command watchdog -----------------------------------------------------------------
def test_a_future_stamped_command_cannot_defeat_the_watchdog():
    """One command stamped 3000 s ahead held 11.6 N until the travel limit latched: the safety layer's age
    check caught positive ages only, so a command from the future was never stale."""
    host = _host()
    act: SafeActuator = host.safety
    t = host.sample.t
    assert not act.set_command(11.6, t + 3000.0)  # the safety layer itself refuses a command from the future
    assert act.counts["refused_commands"] == 1 and act.output(t) == 0.0
    # and through the host loop: refused and counted, and later good commands are still taken (not duplicates)
    assert host.command(11.6, ns_of_time(t + 3000.0)) == AHEAD
    assert host.counts["ahead_commands"] == 1
    assert host.command(1.0, host.sample_ns) == ACCEPTED
    assert _advance(host) == 1.0
    assert host.command(2.0, host.sample_ns) == ACCEPTED


def test_only_the_current_or_previous_sample_can_be_answered_and_the_watchdog_ages_in_plant_time():
    host = _host()
    stamps = []
    for _ in range(20):
        stamps.append(host.sample_ns)
        _advance(host)
    assert host.command(3.0, stamps[-5]) == OLD  # an older sample's command: refused and counted
    assert host.counts["old_commands"] == 1 and host.safety.command is None
    assert host.command(3.0, stamps[-1]) == ACCEPTED  # the previous sample's (a late command): taken
    assert host.command(3.0, stamps[-1]) == DUPLICATE
    assert host.command(3.0, ns_of_time(host.sample.t + 1e-9 * 7)) == AHEAD  # no sample has this stamp
    # the watchdog: the accepted command's age counts from the plant's own sample it answered
    h = host.driver.sample_period
    n = 0
    while _advance(host) == 3.0:
        n += 1
    assert host.safety.counts["watchdog_zero"] == 1
    assert n == int(math.floor((0.01 + 1e-12) / h))  # held while within command_timeout of t_{k-1}


# -- item 2: a state far ahead of the stream ------------------------------------------------------
def test_a_state_far_ahead_is_refused_not_adopted_as_the_time_base():
    from avc_ros import stamps

    h = 884_000
    gate = stamps.StampGate()
    assert [gate.classify(k * h) for k in range(3)] == ["new"] * 3
    assert gate.classify(2 * h + 1000 * 10**9) == "ahead"  # one state stamped +1000 s
    assert [gate.classify(k * h) for k in range(3, 6)] == ["new"] * 3  # the real stream goes on
    assert gate.classify(5 * h) == "duplicate" and gate.classify(4 * h) == "old"
    assert gate.counts == dict(ahead=1, old=1, rebased=0)
    # a time base that moves for good (a target restarted at t = 0) is taken after REBASE_AFTER states
    assert all(gate.classify(k * h) == "new" for k in range(6, 100))
    verdicts = [gate.classify(k * h) for k in range(stamps.REBASE_AFTER)]
    assert verdicts[:-1] == ["old"] * (stamps.REBASE_AFTER - 1) and verdicts[-1] == "rebased"
    assert gate.classify(stamps.REBASE_AFTER * h) == "new"


@pytest.mark.graph
def test_one_state_stamped_1000_s_ahead_does_not_silence_the_controller_and_the_identifier(tmp_path):
    from helpers import Probe, params_file, processes, start_node
    from std_msgs.msg import Float64MultiArray

    from avc_ros import interfaces as ifc
    from avc_ros.nodes.messages import stamp_ns
    from avc_ros.nodes.qos import stream_qos

    params = params_file(tmp_path, "all.timing_mode=realtime", "identifier_node.niceness=0")
    with processes() as procs:
        start_node(procs, "controller_node", params, "-p", "feedforward:=false", log=tmp_path / "c.log")
        start_node(procs, "identifier_node", params, log=tmp_path / "i.log")
        probe = Probe()
        estimates = []
        probe.node.create_subscription(Float64MultiArray, ifc.ESTIMATE_TOPIC, estimates.append, stream_qos())
        try:
            probe.spin(30, until=lambda: probe.pub.get_subscription_count() >= 2)
            assert probe.pub.get_subscription_count() >= 2
            probe.spin(0.5)
            probe.state(0)
            probe.spin(5, until=lambda: len(probe.commands) == 1 and len(estimates) == 1)
            probe.state(int(1000.0 / 0.000884))  # one state stamped about 1000 s ahead
            for k in range(1, 4):
                probe.state(k)
            probe.spin(5, until=lambda: len(probe.commands) >= 4 and len(estimates) >= 4)
            probe.spin(1.2)  # the diagnostics
        finally:
            probe.close()
    h_ns = 0.000884e9
    assert [stamp_ns(c.header.stamp) for c in probe.commands] == [int(round(k * h_ns)) for k in range(4)]
    assert [e.data[0] for e in estimates] == pytest.approx([k * 0.000884 for k in range(4)])
    assert probe.diagnostics["avc_ros: controller_node"][2]["ahead_states"] == "1"
    assert probe.diagnostics["avc_ros: identifier_node"][2]["ahead_states"] == "1"


# -- item 5: spoofed UDP state --------------------------------------------------------------------


def test_the_udp_driver_refuses_spoofed_and_implausible_state():
    """No sender check, sequence numbers up to 2^31 ahead, time and positions unchecked: a sequence jump
    ended the run with a false 'no packet' message, a huge time crashed the plant, a 9475 m sample latched a
    travel fault, a NaN effort was accepted."""
    import socket

    from helpers import udp_driver

    from avc_ros.drivers import udp
    from avc_ros.drivers.base import DriverError

    d, fake, host = udp_driver(timeout=0.3)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    h = 884_000
    try:
        d.activate()
        fake.recv(64)

        def send(sock, seq, t_ns, e1=0, applied=0.0):
            sock.sendto(udp.pack_state(seq, t_ns, e1, 0, applied, 0), host)

        send(fake, 1, h)
        assert d.read(0.5).t == pytest.approx(884e-6)
        send(spoof, 2, 2 * h, e1=226630 // 100)  # another sender: not the target
        send(fake, 2 + 2**31 - 2, 3 * h)  # a sequence number 2^31 ahead
        send(fake, 2, 2**62)  # a huge time
        send(fake, 2, 2 * h + 5 * 10**9)  # seq + 1 but 5 s later
        send(fake, 2, 2 * h, e1=9475 * 226630)  # 9475 m
        send(fake, 2, 2 * h, applied=math.nan)  # NaN effort
        send(fake, 2, 2 * h, applied=1e9)  # an implausible force
        time.sleep(0.05)
        assert d.read(0.05) is None
        c = d.counters
        assert c["foreign"] == 1 and c["implausible"] == 6 and c["lost"] == 0
        send(fake, 2, 2 * h, e1=2266)  # the real next sample is still taken
        s = d.read(0.5)
        assert s.t == pytest.approx(2 * 884e-6) and s.x1 == pytest.approx(0.01, rel=1e-3)
        # a stream of refused packets is not silence: the fault says what was refused
        with pytest.raises(DriverError, match=r"no acceptable state .* [1-9][0-9]* refused \(the last: .*sequence"):
            for _ in range(40):
                send(fake, 2**20, 3 * h)
                d.read(0.02)
    finally:
        d.shutdown()
        fake.close()
        spoof.close()


# -- item 20: the conformance checks judge the driver, not the host's scheduling ----------------------
class LossyDriver(SimDriver):
    """Every other sample lost on its way (as with a dropped packet): the next delivered one is 2 h later."""

    def on_write(self, force):
        super().on_write(force)
        super().on_write(force)


def test_the_travel_check_does_not_need_the_sample_after_the_reset_inside_the_band(monkeypatch):
    """The undamped plant crosses the +-0.5 mm band in about two samples; the reset succeeds on the one
    sample inside, and the old check needed the next delivered sample to be inside too: one lost packet
    failed it, and its FAIL row listed every criterion as True."""
    from avc_ros import drivers
    from avc_ros.checks import conformance

    monkeypatch.setitem(drivers.base.BUILTINS, "lossy", "test_faults:LossyDriver")
    monkeypatch.setattr(conformance, "CHECKS", [c for c in conformance.CHECKS if c[0].startswith("travel")])
    (check,) = conformance.run_checks("lossy", _plant())
    assert check.passed, check.detail
    for criterion in ("zero force while latched: True", "reset inside accepted: True", "force resumed after reset"):
        assert criterion in check.detail


@pytest.mark.slow
def test_the_watchdog_check_passes_after_a_pause_that_queued_samples():
    """A 12 ms pause before the watchdog check (numpy.ma's import in the rate check) queued 18 samples; the
    host wrote 2 N to them in 0.2 ms and the target, which applies only the newest command, never applied it."""
    import subprocess
    import sys

    from helpers import ROOT, env, free_ports

    from avc_ros.checks import conformance

    host_port, port = free_ports()
    target = subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "ecp-target", "--set", "plant_node.encoder_counts_per_meter=226630.0",
         "--set", f"plant_node.udp_target_port={port}", "--set", f"plant_node.udp_local_port={host_port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip

    def pause(host):
        time.sleep(0.03)  # about 34 samples queue up
        return conformance.Check("pause", True, "")

    checks = dict(conformance.CHECKS)
    sequence = [("pause", pause), ("watchdog", checks["zero force after the command timeout"])] * 3
    try:
        time.sleep(0.8)
        plant = _plant(
            "plant_node.driver=udp",
            "plant_node.encoder_counts_per_meter=226630.0",
            f"plant_node.udp_target_port={port}",
            f"plant_node.udp_local_port={host_port}",
        )
        saved, conformance.CHECKS = conformance.CHECKS, sequence
        try:
            results = conformance.run_checks("udp", plant)
        finally:
            conformance.CHECKS = saved
    finally:
        target.terminate()
        target.communicate(timeout=10)
    assert [(c.name, c.detail) for c in results if not c.passed] == []


# -- item 6: the reference target and forged commands -------------------------------------------------
@pytest.mark.parametrize("pair", ["configured", "first"])
def test_the_reference_target_takes_commands_only_from_its_paired_host(pair):
    """avc ecp-target applied 50 N for 1.05 s from a forged sender, 944 ms of it after the host had
    latched a travel fault."""
    import socket
    import threading

    from helpers import free_ports

    from avc_ros.drivers import udp
    from avc_ros.drivers.ecp_target import EcpTarget

    host_port, port = free_ports()
    params = _plant("plant_node.driver=udp", "plant_node.encoder_counts_per_meter=226630.0")
    target = EcpTarget(params, port, host_port, pair=pair)
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host.bind(("127.0.0.1", host_port))
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind(("127.0.0.1", 0))
    if pair == "first":  # the forger is first -- but without the enable bit it does not pair
        forger.sendto(udp.pack_command(1, 0, 50.0, enable=False), ("127.0.0.1", port))
        time.sleep(0.01)
    host.sendto(udp.pack_command(1, 0, 0.0), ("127.0.0.1", port))  # the host enables the actuator at 0 N
    runner = threading.Thread(target=target.run, args=(0.5,))
    runner.start()
    try:
        for seq in range(2, 40):
            forger.sendto(udp.pack_command(10_000 + seq, 0, 50.0), ("127.0.0.1", port))
            host.sendto(udp.pack_command(seq, 0, 0.0), ("127.0.0.1", port))
            time.sleep(0.002)
    finally:
        runner.join(timeout=10)
        host.close()
        forger.close()
    assert target.stats.foreign_commands >= 20 and target.stats.commands >= 20
    assert target.stats.zero_force_samples == target.stats.samples  # the forged 50 N was never applied


# -- items 4 and 7: a second command publisher; a faulted run's metrics and exit status --------------------
def test_the_faults_of_a_run_come_from_the_plants_final_diagnostics():
    from avc_ros.analysis.analyze import faults_of

    clean = dict(travel_faults=0.0, stale_zero_force=0.0, refused_commands=0.0, rejected_commands=0.0)
    assert faults_of({**clean, "command_publishers_max": 1.0, "fault": ""}) == []
    faults = faults_of(
        {**clean, "travel_faults": 1.0, "travel_fault": "x1 = 0.06 m beyond", "stale_zero_force": 12.0}
        | {"command_publishers_max": 2.0, "command_publisher_nodes": "/controller_node, /rogue"}
    )
    assert [(f["fault"], f["count"]) for f in faults] == [
        ("travel_limit", 1),
        ("command_watchdog", 12),
        ("second_command_publisher", 2),
    ]
    assert "x1 = 0.06 m beyond" in faults[0]["detail"] and "/rogue" in faults[2]["detail"]


@pytest.mark.graph
def test_a_faulted_run_says_so_in_metrics_and_exits_3_and_a_rogue_publisher_is_reported(tmp_path):
    """A travel fault exited 0 and metrics.json did not mention it; a second command publisher went
    unnoticed (its 50 N were applied while no recorded command exceeded 8 N)."""
    import json
    import subprocess
    import sys
    import threading

    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from helpers import ROOT, env
    from test_composed import _wait_connected

    from avc_ros import interfaces as ifc
    from avc_ros.nodes.messages import to_stamp, wrench

    # The rogue appears once the run's graph is connected (a controller started by mistake during a run). One
    # that existed before the run was not seen by the run's plant within an 8 s run (9.5 s from its start) in a
    # fresh-clone CI run of c5d8613: a new participant's discovery of an old one has no bound here (its
    # announcements reach the old one at once; the old one's answer may come only with its periodic ones), and
    # until then neither sees the other's data. One that appears later is discovered within about 2 s (0.02-2.1 s
    # over 8 tries), which an 8 s lockstep run (2-3 s of wall time) once did not leave it: ROGUE_RUN s of sample time.
    out_dir = tmp_path / "out"
    run = subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "run", "--duration", str(ROGUE_RUN), "--out", str(out_dir),
         "--set", "plant_node.x1_limit=0.0001"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip
    stop = threading.Event()
    rogue = None
    try:
        _wait_connected(out_dir, run)
        rclpy.init()
        rogue = rclpy.create_node("rogue")
        pub = rogue.create_publisher(WrenchStamped, ifc.COMMAND_TOPIC, 10)  # volatile: the recorder cannot match it

        def publish():
            while not stop.is_set():
                pub.publish(wrench(to_stamp(0.0), 50.0, ifc.FORCE_FRAME))
                stop.wait(0.01)

        threading.Thread(target=publish, daemon=True).start()
        out, err = run.communicate(timeout=300)
    finally:
        stop.set()
        if run.poll() is None:
            run.kill()
            run.wait()
        if rogue is not None:
            rogue.destroy_node()
            rclpy.shutdown()
    assert run.returncode == 3, err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    faults = {f["fault"]: f for f in metrics["faults"]}
    assert faults.get("travel_limit", {}).get("count") == 1, (metrics["faults"], err)
    second = faults.get("second_command_publisher", {})
    assert second.get("count") == 2 and "/rogue" in second["detail"], (metrics["faults"], err)
    assert "fault: travel_limit" in err and "exit status 3" in err
    # the controller's and the identifier's logs were empty: they now say what they did
    # (in the composed layout the controller logs into the loop container's log)
    logs = "".join(f.read_text() for f in (tmp_path / "out" / "logs").glob("*.log"))
    assert "[controller_node]: stopped: commands" in logs
    assert "[identifier_node]: stopped at stage" in logs


# -- item 13: a zero or vanishing disturbance ------------------------------------------------------------
@pytest.mark.parametrize(
    "overrides",
    [
        ["plant_node.disturbance_amplitude=0"],
        ["plant_node.k1=1100", "identifier_node.restart_period=1"],
    ],
)
def test_a_zero_disturbance_or_a_mismatched_model_with_restarts_runs_to_the_end(overrides):
    """Both ended in a RecursionError: a failed latch restarted the cycle on a sample already used, the next
    sample looked like a gap, and gap filling recursed without end."""
    from avc_ros.offline.scenarios import run_sim

    metrics, result, _ = run_sim(load_config(None, overrides), 1.5)
    assert len(result.series["t"]) == round(1.5 / 0.000884) + 1 or len(result.series["t"]) > 1600
    assert all(math.isfinite(u) for u in result.series["u"])


def test_no_disturbance_is_a_valid_outcome_and_latches_no_spurious_omega():
    """With F0 = 0 and 2 um of position noise a spurious omega was latched (amplitudes of 0.01-0.06 N)."""
    from avc_ros.offline.scenarios import run_sim

    noisy = ["plant_node.position_noise_std=2e-6", "identifier_node.restart_period=0.35"]
    noisy += ["controller_node.scheme=chapter", "identifier_node.method=algebraic"]  # the chapter's identifier
    for seed in range(3):
        overrides = ["plant_node.disturbance_amplitude=0", f"plant_node.noise_seed={seed}", *noisy]
        _, result, _ = run_sim(load_config(None, overrides), 1.5)
        est = result.estimator
        assert est.status().latched is None and est.counters["no_disturbance"] >= 1
        assert est.feedforward(1.0) == (0.0, 0.0, 0.0)  # the controller runs with no feed-forward
    _, result, _ = run_sim(load_config(None, ["plant_node.disturbance_amplitude=2", *noisy]), 1.0)
    assert result.estimator.status().latched is not None  # a real disturbance still latches


# -- item 8: the travel limit only zeroes the force; an optional brake in the sim --------------------------
@pytest.mark.parametrize("brake", [0.0, 500.0])
def test_the_sim_travel_brake_limits_the_overshoot_past_the_travel_limit(brake):
    limits = SafetyLimits(force_limit=50.0, slew_limit=0.0, x1_limit=0.005, x2_limit=0.0, command_timeout=0.01)
    d = SimDriver()
    d.configure(_plant("plant_node.x1_limit=0.005", f"plant_node.sim_travel_brake={brake}"))
    d.activate()
    host = HostLoop(d, limits)
    host.observe(d.read(0.0))
    peak = 0.0
    for _ in range(int(1.0 / d.sample_period)):
        host.command(20.0, host.sample_ns)
        _advance(host)
        peak = max(peak, abs(host.sample.x1))
    assert host.safety.fault  # latched: zero force from then on
    if brake == 0.0:  # the default, as on the real ECP: zero force only, the cart coasts on
        assert peak > 0.005 + 0.025 and d.counters["braked_samples"] == 0  # measured: 61 mm for a 5 mm limit
    else:
        assert peak < 0.005 + 0.010 and d.counters["braked_samples"] > 0  # measured: 10.7 mm


# -- item 18 and minor: bad configuration is one line and exit 2 -------------------------------------------
@pytest.mark.parametrize(
    "content, args, expected",
    [
        (bytes(range(256)) * 2, ["sim"], "not a text file"),
        (("a: " + "[" * 5000 + "]" * 5000).encode(), ["sim"], "not valid YAML"),
        (b"/**:\n  ros__parameters:\n    sample_period: 1.0e-300\n", ["sim"], "must be >= 1e-06"),
        (b"msd:\n  ros__parameters:\n    sample_period: 1.0e-300\n", ["identify-msd"], "must be >= 1e-06"),  # hung
        (b"plant_node:\n  ros__parameters:\n    integration_substeps: 1000000000\n", ["sim"], "must be <= 1000"),
        (b"plant_node:\n  ros__parameters:\n    udp_target_port: 99999\n", ["ecp-target"], "must be <= 65535"),
        (
            b"plant_node:\n  ros__parameters:\n    udp_local_port: 99999\n",
            ["conformance", "--driver", "udp"],
            "<= 65535",
        ),
    ],
)
def test_bad_parameter_files_give_one_line_and_exit_2(tmp_path, capsys, content, args, expected):
    from avc_ros.app import cli

    f = tmp_path / "bad.yaml"
    f.write_bytes(content)
    if args[0] in ("ecp-target", "conformance"):
        f.write_bytes(b"plant_node:\n  ros__parameters:\n    driver: udp\n" + content.split(b"ros__parameters:\n")[1])
    status = cli.main([*args, "--params-file", str(f), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert status == 2 and len(err.strip().splitlines()) == 1 and expected in err and "Traceback" not in err


# -- issue 30, item 6: a second publisher of the state or the estimate ----------------------------------
def test_a_second_state_or_estimate_publisher_is_a_fault_of_the_run():
    from avc_ros.analysis.analyze import faults_of

    clean = dict(travel_faults=0.0, command_publishers_max=1.0, state_publishers_max=1.0, estimate_publishers_max=1.0)
    assert faults_of({**clean, "fault": ""}) == []
    faults = faults_of(
        {**clean, "state_publishers_max": 2.0, "state_publisher_nodes": "/plant_node, /rogue"}
        | {"estimate_publishers_max": 3.0, "estimate_publisher_nodes": "/identifier_node, /a, /b"}
        | {"disturbance_estimate_publishers_max": 2.0, "disturbance_estimate_publisher_nodes": "/identifier_node, /a"}
    )
    assert [(f["fault"], f["count"]) for f in faults] == [
        ("second_state_publisher", 2),
        ("second_estimate_publisher", 3),
        ("second_disturbance_estimate_publisher", 2),
    ]
    assert "/rogue" in faults[0]["detail"] and "/b" in faults[1]["detail"] and "/a" in faults[2]["detail"]


@pytest.mark.graph
def test_a_rogue_state_and_estimate_publisher_is_counted_named_and_fails_the_run(tmp_path):
    """Only command publishers were counted: a flood of invalid states (and estimates) from a second publisher
    went unnoticed, faults [] and exit 0."""
    import json
    import subprocess
    import sys
    import threading

    import rclpy
    from helpers import ROOT, env
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from test_composed import _wait_connected

    from avc_ros import interfaces as ifc
    from avc_ros.nodes.messages import to_stamp

    out = tmp_path / "out"
    run = subprocess.Popen(  # the rogue appears once the graph is connected: see the test above
        [sys.executable, "-m", "avc_ros", "run", "--duration", str(ROGUE_RUN), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip
    stop = threading.Event()
    rogue = None
    try:
        _wait_connected(out, run)
        rclpy.init()
        rogue = rclpy.create_node("rogue_plant")
        pub_state = rogue.create_publisher(JointState, ifc.STATE_TOPIC, 10)
        pub_estimate = rogue.create_publisher(Float64MultiArray, ifc.ESTIMATE_TOPIC, 10)

        def publish():  # invalid states (NaN positions) and malformed estimates: refused by the nodes, but there
            k = 0
            while not stop.is_set():
                state = JointState(name=list(ifc.JOINT_NAMES), position=[math.nan] * 2, velocity=[0.0] * 2)
                state.effort, state.header.stamp = [0.0, 0.0], to_stamp(k * 0.000884)
                pub_state.publish(state)
                pub_estimate.publish(Float64MultiArray(data=[1.0, 2.0]))
                k += 1
                stop.wait(0.01)

        threading.Thread(target=publish, daemon=True).start()
        _, err = run.communicate(timeout=300)
    finally:
        stop.set()
        if run.poll() is None:
            run.kill()
            run.wait()
        if rogue is not None:
            rogue.destroy_node()
            rclpy.shutdown()
    assert run.returncode == 3, err
    faults = {f["fault"]: f for f in json.loads((out / "metrics.json").read_text())["faults"]}
    for name in ("second_state_publisher", "second_estimate_publisher"):
        assert faults.get(name, {}).get("count") == 2 and "/rogue_plant" in faults[name]["detail"], (faults, err)
    assert "fault: second_state_publisher" in err and "exit status 3" in err


# -- issue 30, item 2: a replay into a run's domain -----------------------------------------------------
def _diagnostics_bag(path, statuses, run_id: str) -> None:
    """A bag of plant statuses only: ``statuses`` are (run_id, process, samples, command publishers)."""
    from avc_ros import bag
    from avc_ros import interfaces as ifc

    ts = bag.typestore()
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    names = ("DiagnosticArray", "DiagnosticStatus", "KeyValue")
    Array, Status, KeyValue = (T[f"diagnostic_msgs/msg/{n}"] for n in names)
    with bag.BagWriter(path) as w:
        if run_id:
            w.add_metadata(ifc.RUN_METADATA, {"run_id": run_id})
        topic = w.add_topic(ifc.DIAGNOSTICS_TOPIC, ifc.DIAGNOSTICS_TYPE)
        for k, (run, process, samples, publishers) in enumerate(statuses):
            values = dict(run_id=run, process=process, samples=str(samples), command_publishers_max=str(publishers))
            status = Status(0, "avc_ros: plant_node", "running", "avc_ros", [KeyValue(a, b) for a, b in values.items()])
            msg = Array(Header(Time(k, 0), ""), [status])
            w.write(topic, (k + 1) * 10**9, bytes(ts.serialize_cdr(msg, ifc.DIAGNOSTICS_TYPE)))


def test_a_second_source_of_plant_statuses_is_a_fault_and_the_runs_own_plant_is_analysed(tmp_path):
    """The replayed plant's statuses (22,624 samples, 0 late) shadowed the live plant's: the analysis took the
    last status of the name, whoever sent it, and reported faults []."""
    from avc_ros import bag
    from avc_ros.analysis import analyze as analysis

    live, replayed = ("avc_run_1_5", "host pid 10"), ("avc_run_9_3", "host pid 77")
    statuses = [(*live, 100, 2), (*replayed, 500, 1), (*live, 16968, 2), (*replayed, 22624, 1)]
    _diagnostics_bag(tmp_path / "b", statuses, run_id=live[0])
    stats = analysis.plant_statistics(bag.read_recording(tmp_path / "b"))
    assert stats["samples"] == 16968.0 and stats["process"] == "host pid 10"  # the run's own, not the last
    faults = {f["fault"]: f for f in analysis.faults_of(stats)}
    assert faults["second_plant_diagnostics"]["count"] == 2
    assert "avc_run_9_3, host pid 77: 2 statuses" in faults["second_plant_diagnostics"]["detail"]
    assert faults["second_command_publisher"]["count"] == 2  # the live plant's count, which the replay hid
    # one source: no fault; a bag that names no run: the last status, as before
    _diagnostics_bag(tmp_path / "c", [(*live, 100, 1), (*live, 200, 1)], run_id="")
    stats = analysis.plant_statistics(bag.read_recording(tmp_path / "c"))
    assert stats["samples"] == 200.0 and analysis.faults_of(stats) == []


@pytest.mark.graph
def test_avc_replay_refuses_a_domain_an_avc_run_holds_unless_asked(tmp_path, monkeypatch):
    """avc replay took no domain lock: into a running graph's domain it took over the controller and hid it."""
    import os

    from helpers import avc, spare_domain

    from avc_ros.net.domains import DomainLock

    _diagnostics_bag(tmp_path / "b", [("r", "p", 1, 1), ("r", "p", 2, 1)], run_id="r")
    domain = spare_domain("replay_lock")  # this session's own second domain, with no graph on it
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))  # what the avc subprocesses inherit
    run = DomainLock(domain)
    assert run.acquire()  # as an avc run holds it
    try:
        refused = avc("replay", str(tmp_path / "b"), timeout=120)
        asked = avc("replay", str(tmp_path / "b"), "--into-run", timeout=120)
    finally:
        run.release()
    lines = refused.stderr.strip().splitlines()
    assert refused.returncode == 2 and len(lines) == 1 and "Traceback" not in refused.stderr, refused.stderr
    assert f"ROS domain {domain}" in lines[0] and f"pid {os.getpid()}" in lines[0] and "--into-run" in lines[0]
    assert asked.returncode == 0, asked.stderr
    # a free domain: the replay holds it as a run would while it publishes (a run started meanwhile skips it)
    import subprocess
    import sys

    from helpers import ROOT, env, exit_status, processes

    with processes() as procs, open(tmp_path / "replay.log", "w") as log:
        replay = subprocess.Popen(
            [sys.executable, "-m", "avc_ros", "replay", str(tmp_path / "b"), "--rate", "0.1"],
            stdout=log, stderr=subprocess.STDOUT, env=env(), cwd=ROOT,
        )  # fmt: skip
        procs.append(replay)
        probe = DomainLock(domain)
        # watched through the pid the holder writes into the lock file, never by taking the lock: a probe that
        # took it for an instant could be what the replay found held (it then refuses, exit 2: one failure in a
        # fresh-clone run of 010d34d, the replay's output lost)
        deadline = time.monotonic() + 60  # (its 1 s of recording lasts 10 s at rate 0.1)
        while replay.poll() is None and probe.holder() != str(replay.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        held = replay.poll() is None and probe.holder() == str(replay.pid)
        assert held, f"the replay did not hold its domain: {(tmp_path / 'replay.log').read_text()[-2000:]}"
        assert exit_status(replay, 120) == 0
    assert probe.acquire()  # released at its end
    probe.release()


# -- issue 30, item 4: lifecycle transitions requested from outside the run -------------------------------
@pytest.mark.graph
@pytest.mark.parametrize("mode, transition", [("lockstep", "deactivate"), ("realtime", "shutdown")])
def test_a_lifecycle_transition_from_outside_the_run_is_a_fault_naming_its_source(tmp_path, mode, transition):
    """A shutdown sent to the plant mid-run ended the run with exit 0 and no fault; a deactivate in lockstep left
    the run waiting until lockstep_timeout (exit 1), and in realtime a reactivation recorded a second run."""
    import json
    import subprocess
    import sys

    import rclpy
    from helpers import ROOT, env
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from avc_ros import bag
    from avc_ros import interfaces as ifc

    out = tmp_path / "out"
    run = subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "run", "--mode", mode, "--duration", "20", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip
    rclpy.init()
    node = rclpy.create_node("intruder")
    try:
        states = []
        take = lambda m: states.append(m) if m.header.frame_id != ifc.INACTIVE_STATE_FRAME else None  # noqa: E731
        node.create_subscription(JointState, ifc.STATE_TOPIC, take, qos_profile_sensor_data)
        get = node.create_client(GetState, "/plant_node/get_state")
        change = node.create_client(ChangeState, "/plant_node/change_state")
        end = time.monotonic() + 180
        while len(states) < 300 and run.poll() is None and time.monotonic() < end:  # the loop runs
            rclpy.spin_once(node, timeout_sec=0.05)
        assert len(states) >= 300 and get.wait_for_service(timeout_sec=30), run.poll()
        future = change.call_async(ChangeState.Request(transition=Transition(label=transition)))
        end = time.monotonic() + 5
        while not future.done() and time.monotonic() < end:  # the answer, if the plant sends it before it ends
            rclpy.spin_once(node, timeout_sec=0.05)
        _, err = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        node.destroy_node()
        rclpy.shutdown()
    assert run.returncode == 3, err
    metrics = json.loads((out / "metrics.json").read_text())
    faults = {f["fault"]: f for f in metrics["faults"]}
    foreign = faults.get("foreign_transition", {})
    assert foreign.get("count") == 1 and "/intruder" in foreign["detail"] and transition in foreign["detail"], faults
    assert "fault: foreign_transition" in err
    # one run in the bag: the loop's sample stamps never go back (a second run would start again at t = 0)
    from avc_ros.analysis.analyze import loop_states
    from avc_ros.bag.profile import source_time_ns

    stamps = [source_time_ns(ifc.STATE_TYPE, data) for _, _, data in loop_states(bag.read_recording(out / "bag"))]
    assert stamps and all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
    assert stamps[-1] < 20 * 10**9 * 0.9  # ended by the fault, well before its 20 s
