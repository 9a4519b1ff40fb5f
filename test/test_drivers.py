"""Drivers behind one interface: the safety limits, the UDP protocol under loss, and the conformance checks."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest
from helpers import ROOT, avc, completed_run, env, free_ports, leftovers, udp_driver

from avc_ros import drivers
from avc_ros.checks import conformance
from avc_ros.config import load_config
from avc_ros.core.state import CartState
from avc_ros.drivers import udp
from avc_ros.drivers.base import DriverError, Sample
from avc_ros.drivers.safety import SafeActuator, SafetyLimits
from avc_ros.drivers.sim import SimDriver

ECP_COUNTS = "plant_node.encoder_counts_per_meter=226630.0"


def _plant(*overrides: str) -> dict:
    return load_config(None, list(overrides)).simulated_plant()  # the section, and the simulated bench's keys


def _udp_plant(*overrides: str) -> dict:
    """The plant section with the udp driver selected (its parameters are the udp driver's own)."""
    return _plant("plant_node.driver=udp", *overrides)


# -- safety ---------------------------------------------------------------------------------------
def _actuator(**limits) -> tuple[SafeActuator, SimDriver]:
    d = SimDriver()
    d.configure(_plant())
    d.activate()
    base = dict(force_limit=50.0, slew_limit=20000.0, x1_limit=0.05, x2_limit=0.1, command_timeout=0.01)
    base.update(limits)
    return SafeActuator(d, SafetyLimits(**base)), d


def test_force_and_slew_limits_and_the_watchdog():
    act, d = _actuator()
    h = d.sample_period
    s = d.read(0)
    act.observe(s)
    assert act.set_command(80.0, s.t) and act.counts["clipped_commands"] == 1
    written = []
    for _ in range(5):
        written.append(act.step(s.t))
        s = d.read(0)
        act.observe(s)
    step = 20000.0 * h  # 17.68 N per sample
    assert written == pytest.approx([step, 2 * step, 50.0, 50.0, 50.0])
    # the watchdog: the command answered t = 0; once it is older than 10 ms the force is zero, at once
    while s.t <= 0.01 + 1e-12:
        assert act.step(s.t) == 50.0
        s = d.read(0)
    assert act.step(s.t) == 0.0 and act.counts["watchdog_zero"] == 1


def test_non_finite_commands_are_refused_and_travel_faults_latch_until_reset():
    act, d = _actuator(x1_limit=0.001)
    s = d.read(0)
    act.observe(s)
    assert act.set_command(3.0, s.t)
    for bad in (math.nan, math.inf, -math.inf):
        assert not act.set_command(bad, s.t)
    assert act.counts["refused_commands"] == 3 and act.output(s.t) == 3.0  # the good command stands
    act.observe(Sample(s.t, CartState(0.002, 0.0, 0.0, 0.0)))
    assert act.fault.startswith("x1 = 0.002000 m beyond")
    assert act.set_command(3.0, s.t) and act.output(s.t) == 0.0  # latched: zero force although commanded
    assert "still outside" in act.reset()
    act.observe(Sample(s.t, CartState(0.0005, 0.0, 0.0, 0.0)))
    assert act.fault and act.output(s.t) == 0.0  # back inside is not enough: it takes a reset
    assert act.reset() == "" and not act.fault
    assert act.output(s.t) == 0.0  # the reset also drops the old command
    act.observe(Sample(s.t, CartState(math.nan, 0.0, 0.0, 0.0)))
    assert "not a finite position" in act.fault


# -- the UDP driver against hand-made packets -----------------------------------------------------


def test_udp_driver_drops_duplicates_reordering_and_junk_and_never_delivers_a_stale_sample():
    d, fake, host = udp_driver()
    try:
        d.activate()
        first = udp.unpack_command(fake.recv(64))
        assert first[0] & udp.FLAG_ENABLE and first[3] == 0.0  # activation: enabled, zero force

        def state(seq, k, e1=0):
            fake.sendto(udp.pack_state(seq, int(k * 884_000), e1, 0, 0.0, 0), host)

        state(1, 1, e1=226630)
        s = d.read(0.5)
        assert s.t == pytest.approx(884e-6) and s.x1 == pytest.approx(1.0)
        state(1, 1)  # duplicate
        fake.sendto(b"garbage", host)  # malformed
        fake.sendto(udp.pack_state(2, 2 * 884_000, 0, 0, 0.0, 0)[:-1], host)  # truncated
        assert d.read(0.05) is None
        state(4, 4)
        state(3, 3)  # late: older than the newest
        state(6, 6)  # seq 5 lost
        time.sleep(0.02)
        s4 = d.read(0.05)
        assert s4.t == pytest.approx(4 * 884e-6)  # in sequence order, each once
        s = d.read(0.05)
        assert s.t == pytest.approx(6 * 884e-6)
        assert d.read(0.02) is None
        c = d.counters
        assert c["duplicate_or_late"] == 2 and c["malformed"] == 2 and c["lost"] == 3
        # the velocity is the difference over the target's sample times, across the lost ones
        assert s4.v1 == pytest.approx((0.0 - 1.0) / (3 * 884e-6))
        # the command answers the newest sample, in target units
        d.write(2.5)
        cmd = udp.unpack_command(fake.recv(64))
        assert cmd[2] == 6 * 884_000 and cmd[3] == pytest.approx(2.5)
        d.deactivate()
        assert not udp.unpack_command(fake.recv(64))[0] & udp.FLAG_ENABLE
    finally:
        d.shutdown()
        fake.close()


def test_udp_driver_reports_a_silent_target():
    d, fake, host = udp_driver(timeout=0.1)
    try:
        d.activate()
        fake.sendto(udp.pack_state(1, 884_000, 0, 0, 0.0, 0), host)
        assert d.read(0.5) is not None
        with pytest.raises(DriverError, match="no packet from 127.0.0.1"):
            for _ in range(20):
                d.read(0.02)
    finally:
        d.shutdown()
        fake.close()


def test_udp_driver_refuses_non_loopback_and_bad_settings():
    with pytest.raises(DriverError, match="only loopback"):
        drivers.load("udp").configure(_udp_plant(ECP_COUNTS, "plant_node.udp_target_host=8.8.8.8"))
    with pytest.raises(DriverError, match="encoder_counts_per_meter must be > 0"):
        drivers.load("udp").configure(_udp_plant())
    with pytest.raises(DriverError, match=r"no such driver \(registered: sim, udp"):
        drivers.load("ecp_usb")


# -- conformance ------------------------------------------------------------------------------------
def test_the_sim_driver_passes_every_conformance_check():
    checks = conformance.run_checks("sim", _plant())
    assert [c.name for c in checks if not c.passed] == []
    assert len(checks) == len(conformance.CHECKS)


class CarelessDriver(SimDriver):
    """Keeps pushing after deactivate and runs at the wrong rate: what the checks are for."""

    def on_configure(self, params):
        super().on_configure(params)
        self.sample_period = self.context.sample_period * 1.5  # declares one rate, runs at another

    def on_deactivate(self):
        pass

    def on_read(self, timeout):
        s = super().on_read(timeout)
        if s is not None and self.state == "inactive":
            self.plant.step(3.0, self.h)  # the actuator still on
            s = Sample(s.t, s.state, 3.0)
        return s


@pytest.mark.slow
def test_conformance_fails_a_careless_driver(monkeypatch):
    monkeypatch.setitem(drivers.base.BUILTINS, "careless", "test_drivers:CarelessDriver")
    failed = {c.name for c in conformance.run_checks("careless", _plant()) if not c.passed}
    assert failed == {"sample times monotonic, at the declared rate", "zero force on deactivate"}


def _target(port: int, host_port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "ecp-target", "--set", ECP_COUNTS,
         "--set", f"plant_node.udp_target_port={port}", "--set", f"plant_node.udp_local_port={host_port}", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip


@pytest.mark.parametrize("faults", [(), ("--drop", "0.05", "--jitter", "0.0005", "--seed", "3")])
@pytest.mark.slow
def test_the_udp_driver_with_the_reference_target_passes_every_check(faults):
    host_port, port = free_ports()
    target = _target(port, host_port, *faults)
    try:
        time.sleep(0.8)
        plant = _udp_plant(ECP_COUNTS, f"plant_node.udp_target_port={port}", f"plant_node.udp_local_port={host_port}")
        checks = conformance.run_checks("udp", plant)
    finally:
        target.terminate()
        out, err = target.communicate(timeout=10)
    assert [(c.name, c.detail) for c in checks if not c.passed] == []
    assert "states sent" in out, err


@pytest.mark.slow
def test_avc_conformance_prints_the_table_and_exits_nonzero_on_failure(tmp_path):
    ok = avc("conformance", "--driver", "sim", "--out", str(tmp_path), timeout=120)
    assert ok.returncode == 0 and "8 of 8 checks passed" in ok.stdout, ok.stdout + ok.stderr
    import json

    report = json.loads((tmp_path / "conformance.json").read_text())
    assert report["driver"] == "sim" and len(report["checks"]) == 8 and all(c["passed"] for c in report["checks"])
    # no target listening: every check fails, by name, with the reason
    host_port, port = free_ports()
    bad = avc(
        "conformance", "--driver", "udp", "--out", str(tmp_path / "bad"), "--set", ECP_COUNTS,
        "--set", f"plant_node.udp_target_port={port}", "--set", f"plant_node.udp_local_port={host_port}",
        timeout=120,
    )  # fmt: skip
    assert bad.returncode == 1 and "0 of 8 checks passed" in bad.stdout and "no packet from" in bad.stdout
    unknown = avc("conformance", "--driver", "ecp_usb", "--out", str(tmp_path / "unknown"), timeout=60)
    assert unknown.returncode == 1 and "no such driver" in unknown.stdout


# -- the graph over UDP ---------------------------------------------------------------------------
@pytest.mark.parametrize("drop", ["0", "0.05"])
@pytest.mark.graph
def test_the_graph_runs_the_section6_identification_over_udp(tmp_path, drop):
    host_port, port = free_ports()
    target = _target(port, host_port, "--drop", drop)
    sets = [ECP_COUNTS, f"plant_node.udp_target_port={port}", f"plant_node.udp_local_port={host_port}"]
    try:
        time.sleep(0.5)
        args = ["run", "--mode", "realtime", "--duration", "1.2", "--out", str(tmp_path), "--quiet"]
        for s in [*sets, "plant_node.driver=udp", "identifier_node.method=algebraic_ekf"]:
            args += ["--set", s]
        r = avc(*args, timeout=180)
    finally:
        target.terminate()
        target.communicate(timeout=10)
    import json

    m = json.loads((tmp_path / "metrics.json").read_text())
    assert completed_run(r.returncode, tmp_path), r.stderr + r.stdout
    # encoder quantization and a real transport, identified by algebraic_ekf (the force known, lost states' forces
    # unknowns of its fit). Measured on a quiet machine, 12 such runs (6 without loss, 6 with 5 %): omega at 1 s
    # 3.6e-6 to 7.4e-5 and F0 1.0e-5 to 1.4e-4 (issue 11's encoder targets: 1e-4 and 1e-3). The bounds are 13x
    # and 14x the worst (the loop is late for 24-83 % of the samples in these runs, and a loaded machine starves
    # the identifier further); with the chapter's latched identifier this test allowed 5e-2 at 0.2 s
    assert m["omega_rel_err"]["1.0"] < 1e-3
    assert m["amplitude_rel_err"]["1.0"] < 2e-3
    assert m["u_max_abs"] <= 50.0
    assert m["achieved_rate_hz"] == pytest.approx(1 / 0.000884, rel=0.1)
    assert not leftovers(str(tmp_path))


# -- the plant as a managed node ----------------------------------------------------------------------
@pytest.mark.graph
def test_the_plant_is_a_lifecycle_node_that_drives_only_while_active(tmp_path):
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from sensor_msgs.msg import JointState

    from avc_ros import interfaces as ifc
    from avc_ros.config import params_file_text
    from avc_ros.nodes.qos import stream_qos

    params = tmp_path / "params.yaml"
    cfg = load_config(
        None, ["plant_node.autostart=false", "all.timing_mode=realtime", "plant_node.wait_for_subscribers=0"]
    )
    params.write_text(params_file_text(cfg))
    plant = subprocess.Popen(
        [sys.executable, "-m", "avc_ros.nodes.plant_node", "--ros-args", "--params-file", str(params)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env(), cwd=ROOT,
    )  # fmt: skip
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("lifecycle_probe", context=context)
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    states, marked = [], []  # loop samples; the states published while inactive (marked, zero force)

    def take(msg):
        (marked if msg.header.frame_id == ifc.INACTIVE_STATE_FRAME else states).append(msg)

    node.create_subscription(JointState, ifc.STATE_TOPIC, take, stream_qos(), raw=False)
    get = node.create_client(GetState, "/plant_node/get_state")
    change = node.create_client(ChangeState, "/plant_node/change_state")

    def call(client, request):
        future = client.call_async(request)
        end = time.monotonic() + 10
        while not future.done() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        return future.result()

    def spin(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)

    def transition(tid):
        return call(change, ChangeState.Request(transition=Transition(id=tid))).success

    try:
        assert get.wait_for_service(timeout_sec=20) and change.wait_for_service(timeout_sec=5)
        assert call(get, GetState.Request()).current_state.label == "unconfigured"
        spin(0.5)
        assert states == []  # nothing is driven before activation
        assert transition(Transition.TRANSITION_CONFIGURE)
        assert call(get, GetState.Request()).current_state.label == "inactive"
        spin(0.5)
        assert states == []  # inactive: marked states only (test_inactive.py), at zero force
        assert all(list(m.effort) == [0.0, 0.0] for m in marked)
        assert transition(Transition.TRANSITION_ACTIVATE)
        spin(1.0)
        assert len(states) > 300  # about 1131 per second once active
        assert transition(Transition.TRANSITION_DEACTIVATE)
        spin(0.3)
        n = len(states)
        spin(0.5)
        assert len(states) == n  # inactive: no more samples, the actuator at zero
        assert transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
        out, _ = plant.communicate(timeout=20)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        if plant.poll() is None:
            plant.kill()
            plant.wait()
    assert plant.returncode == 0, out
    assert "inactive: zero force" in out and "shut down through the lifecycle interface" in out


@pytest.mark.graph
def test_a_target_that_goes_silent_ends_the_run_on_a_fault_with_zero_force(tmp_path):
    from avc_ros.config import params_file_text

    host_port, port = free_ports()
    target = _target(port, host_port, "--silent-after", "0.5")
    cfg = load_config(
        None,
        [ECP_COUNTS, f"plant_node.udp_target_port={port}", f"plant_node.udp_local_port={host_port}",
         "plant_node.driver=udp", "all.timing_mode=realtime", "plant_node.wait_for_subscribers=0",
         "plant_node.exit_on_fault=true"],
    )  # fmt: skip
    params = tmp_path / "params.yaml"
    params.write_text(params_file_text(cfg))
    try:
        r = subprocess.run(
            [sys.executable, "-m", "avc_ros.nodes.plant_node", "--ros-args", "--params-file", str(params)],
            capture_output=True, text=True, env=env(), cwd=ROOT, timeout=60,
        )  # fmt: skip
    finally:
        target.terminate()
        target.communicate(timeout=10)
    assert r.returncode == 3, r.stderr
    assert "no packet from 127.0.0.1" in r.stderr
    # it ran until the target fell silent (0.5 s of samples from the target's enable), not longer. The driver is
    # enabled at the node's activation, and the states until the graph is ready (the next watch tick: nominally at
    # most 0.05 s, but a late timer callback on a loaded machine took 0.059 s) are not the run's: that wait is read
    # off the two log lines' stamps
    import re

    def stamp(message):
        return float(re.search(r"\[(\d+\.\d+)\] \[plant_node\]: " + re.escape(message), r.stderr).group(1))

    wait = stamp("graph connected, starting at t = 0") - stamp("active: the run starts once the graph is connected")
    assert 0.0 <= wait < 0.5, wait
    samples = int(re.search(r"stopped at t = [\d.]+ s: (\d+) samples", r.stderr).group(1))
    assert round((0.5 - wait) / 0.000884) - 5 <= samples <= round(0.5 / 0.000884) + 1, (samples, wait)
