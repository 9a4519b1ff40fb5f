"""The node graph as real processes: lockstep equals the offline core, faults are caught, nothing is left running."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import DURATION
from helpers import ROOT, Probe, avc, completed_run, env, leftovers, params_file, processes, start_node

from avc_ros import bag
from avc_ros.analysis import analyze as analysis
from avc_ros.config import load_config
from avc_ros.nodes.messages import stamp_ns
from avc_ros.offline.scenarios import run_sim


@pytest.mark.graph
def test_lockstep_graph_matches_the_offline_simulation(lockstep_run):
    out, r = lockstep_run
    assert r.returncode == 0, r.stderr + r.stdout
    series = analysis.load_series(bag.read_recording(out / "bag"))
    _, offline, _ = run_sim(load_config(ROOT / "config" / "avc.yaml"), DURATION)
    o = offline.series
    assert len(series["t"]) == len(o["t"]) == int(round(DURATION / 0.000884)) + 1
    # (f_e: the graph records the identifier's estimate, the offline column what the law fed forward, which for
    # the default robust law is its observer's lumped force; the chapter's law feeds the estimate forward)
    for name in ("t", "x1", "v1", "x2", "v2", "u", "f", "omega_e", "amplitude_e", "phase_e"):
        np.testing.assert_allclose(series[name], o[name], rtol=0, atol=1e-9, err_msg=name)
    # the force the plant reports having applied is the commanded one
    np.testing.assert_allclose(series["u_applied"][:-1], o["u"][:-1], rtol=0, atol=1e-12)
    assert not leftovers(str(out)), "node processes left running"


ROBUST = [
    "controller_node.scheme=robust",
    "identifier_node.method=algebraic_ekf",
    "plant_node.encoder_counts_per_meter=226630.0",
    "plant_node.velocity_from_positions=true",
    "plant_node.m1=10.5",  # the plant heavier than the model
]


@pytest.mark.graph
def test_the_robust_path_in_the_lockstep_graph_matches_the_offline_simulation(tmp_path):
    """Issue 11's law and estimator, with encoders and a model error, through the node graph: the same numbers
    as the offline loop (the controller node hosts the same control law, fed the applied force the state
    reports)."""
    duration = 1.5  # acquisition (0.3 s) and the tracker's first windows
    args = ["run", "--duration", str(duration), "--out", str(tmp_path)]
    r = avc(*args, *(a for item in ROBUST for a in ("--set", item)), timeout=240)
    assert r.returncode == 0, r.stderr + r.stdout
    series = analysis.load_series(bag.read_recording(tmp_path / "bag"))
    _, offline, _ = run_sim(load_config(ROOT / "config" / "avc.yaml", ROBUST), duration)
    o = offline.series
    assert len(series["t"]) == len(o["t"]) == int(round(duration / 0.000884)) + 1
    for name in ("x1", "v1", "x2", "v2", "u", "omega_e", "amplitude_e", "phase_e"):
        np.testing.assert_allclose(series[name], o[name], rtol=0, atol=1e-9, err_msg=name)
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_the_plants_limits_act_alike_in_the_lockstep_graph_and_offline(tmp_path):
    """A plant force limit (1.5 N) and slew limit (10 N/s) below what the controller asks: ``avc sim`` runs the
    driver behind the plant node's host loop (issue 25 item 3), so the graph and the offline loop clip and slew
    the same commands and compute the same numbers; the force the plant reports is the limited one."""
    limits = ["plant_node.force_limit=1.5", "plant_node.slew_limit=10.0"]
    duration = 1.0
    r = avc("run", "--duration", str(duration), "--out", str(tmp_path), *(a for s in limits for a in ("--set", s)))
    assert r.returncode == 0, r.stderr + r.stdout
    series = analysis.load_series(bag.read_recording(tmp_path / "bag"))
    metrics, offline, _ = run_sim(load_config(ROOT / "config" / "avc.yaml", limits), duration)
    assert metrics["clipped_commands"] > 10 and metrics["slewed_commands"] > 0
    o = offline.series
    for name in ("x1", "v1", "x2", "v2", "u", "omega_e", "amplitude_e", "phase_e"):
        np.testing.assert_allclose(series[name], o[name], rtol=0, atol=1e-9, err_msg=name)
    applied = series["u_applied"]
    assert np.nanmax(np.abs(applied)) <= 1.5 and np.nanmax(np.abs(o["u"])) > 1.5
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_avc_run_writes_the_sim_metrics_plus_the_loop_statistics(lockstep_run):
    out, r = lockstep_run
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("omega_rel_err", "amplitude_rel_err", "u_max_abs", "duration", "sample_period"):
        assert key in metrics
    assert metrics["omega_rel_err"]["0.1"] < 1e-6
    assert metrics["late_command_fraction"] == 0.0  # lockstep: the plant waits for every command
    # SCHED_FIFO and mlockall are the realtime default only: a lockstep loop is paced by its messages
    assert metrics["realtime_priority"] == "off" and metrics["lock_memory"] == "off"
    assert 0 < metrics["loop_latency_p50"] <= metrics["loop_latency_p99"] <= metrics["loop_latency_max"] < 5.0
    assert metrics["achieved_rate_hz"] > 0
    assert metrics["bag"].endswith("bag")
    for png in ("fig4.png", "identification_error.png", "latency.png"):
        assert (out / png).stat().st_size > 10_000
    assert "omega_rel_err" in r.stdout  # the table


@pytest.mark.graph
def test_realtime_mode_ticks_at_the_sample_rate(tmp_path):
    """(With --no-figures, as a script would run it: the metrics and no figure.)"""
    r = avc("run", "--mode", "realtime", "--duration", "2", "--out", str(tmp_path), "--no-figures", timeout=120)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert completed_run(r.returncode, tmp_path), r.stderr
    assert not list(tmp_path.glob("*.png")) and "omega_rel_err" in r.stdout
    # the plant keeps the wall-clock rate whatever the other nodes do
    assert m["achieved_rate_hz"] == pytest.approx(1 / 0.000884, rel=0.03)
    assert m["duration"] == pytest.approx(2.0, abs=0.001)
    # late commands are held or replaced by zero; identification still happens
    assert 0.0 <= m["late_command_fraction"] <= 1.0
    assert m["omega_rel_err"]["0.2"] < 1e-2
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_killed_controller_makes_avc_run_fail_and_stop_everything(tmp_path):
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "avc_ros",
            "run",
            "--duration",
            "60",
            "--layout",
            "processes",
            "--out",
            str(tmp_path),
        ],  # noqa: E501
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env(),
        cwd=ROOT,
    )
    try:
        log = tmp_path / "logs" / "plant_node.log"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "graph connected" not in (log.read_text() if log.exists() else ""):
            time.sleep(0.1)
        time.sleep(0.5)
        victims = [p for p in leftovers(str(tmp_path)) if "controller_node" in open(f"/proc/{p}/cmdline").read()]
        assert victims
        for pid in victims:
            import os

            os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
    assert proc.returncode == 1
    assert "controller_node exited" in stderr
    assert not leftovers(str(tmp_path))


def _run_plant(params, *extra: str) -> subprocess.CompletedProcess:
    """plant_node alone, to its exit."""
    return subprocess.run(
        [sys.executable, "-m", "avc_ros.nodes.plant_node", "--ros-args", "--params-file", str(params), *extra],
        capture_output=True,
        text=True,
        env=env(),
        timeout=60,
    )


@pytest.mark.graph
def test_invalid_parameter_exits_2_naming_it(tmp_path):
    params = params_file(tmp_path)
    r = _run_plant(params, "-p", "sample_period:=-0.001")
    assert r.returncode == 2
    assert "plant_node.sample_period" in r.stderr and "must be > 0" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.graph
def test_controller_rejects_bad_states_and_stops_when_states_stop(tmp_path):
    params = params_file(tmp_path, "all.timing_mode=realtime", "controller_node.state_timeout=0.3")
    with processes() as procs:
        ctrl = start_node(procs, "controller_node", params, "-p", "feedforward:=false", log=tmp_path / "c.log")
        probe = Probe()
        try:
            probe.spin(20, until=lambda: probe.pub.get_subscription_count() > 0)
            assert probe.pub.get_subscription_count() > 0
            probe.spin(0.5)
            probe.state(0)
            probe.spin(5, until=lambda: len(probe.commands) == 1)
            assert len(probe.commands) == 1
            probe.state(1, x1=math.nan)
            probe.state(2, v2=math.inf)
            probe.state(3, names=["primary_cart", "wrong"])
            probe.state(4)
            probe.spin(5, until=lambda: len(probe.commands) == 2)
            probe.spin(0.3)
            stamps = [stamp_ns(m.header.stamp) for m in probe.commands]
            assert stamps == [0, int(round(4 * 0.000884e9))]  # only the good states were answered
            assert all(math.isfinite(m.wrench.force.x) and abs(m.wrench.force.x) <= 50.0 for m in probe.commands)
            # states stop: after the timeout the controller reports it and sends nothing more
            probe.spin(2.5, until=lambda: probe.diagnostics.get("avc_ros: controller_node", (0,))[0] == 2)
            level, message, values = probe.diagnostics["avc_ros: controller_node"]
            assert level == 2 and "no state" in message
            assert values["rejected_states"] == "3"
            assert len(probe.commands) == 2
        finally:
            probe.close()
        assert ctrl.poll() is None  # still alive, waiting for states to return
    log = (tmp_path / "c.log").read_text()
    assert "rejected a state message: a non-finite position or velocity" in log
    assert log.count("rejected a state message") == 1  # throttled: the other two are counted, not logged


@pytest.mark.graph
def test_plant_falls_back_to_zero_force_when_commands_stop(tmp_path):
    """Realtime plant with no controller: every command is missing, the applied force is zero."""
    params = params_file(
        tmp_path, "all.timing_mode=realtime", "plant_node.duration=0.5", "plant_node.wait_for_subscribers=0"
    )
    r = _run_plant(params)
    assert r.returncode == 0, r.stderr
    import re

    found = re.search(r"(\d+) samples, .* late (\d+)", r.stdout + r.stderr)
    assert found, r.stderr
    samples, late = map(int, found.groups())
    assert samples == round(0.5 / 0.000884)
    assert late == samples  # no sample had its command: each ran with zero force


@pytest.mark.graph
def test_lockstep_plant_without_controller_ends_on_a_fault(tmp_path):
    params = params_file(
        tmp_path,
        "plant_node.lockstep_timeout=1.0",
        "plant_node.wait_for_subscribers=0",
        "plant_node.exit_on_fault=true",
    )
    r = _run_plant(params)
    assert r.returncode == 3
    assert "error processing" in r.stderr + r.stdout  # through on_error first
    assert "no force command for t = 0.000000 s" in r.stderr + r.stdout


@pytest.mark.graph
def test_analyze_names_bad_input_and_reads_what_survives_of_a_truncated_bag(lockstep_run, tmp_path):
    out, r = lockstep_run
    assert r.returncode == 0, r.stderr
    missing = avc("analyze", str(tmp_path / "nope"), "--out", str(tmp_path / "a"))
    assert missing.returncode == 2 and "no such bag or file" in missing.stderr and "Traceback" not in missing.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a recording\n")
    bad = avc("analyze", str(junk), "--out", str(tmp_path / "b"))
    assert bad.returncode == 2 and "not an MCAP file" in bad.stderr and "Traceback" not in bad.stderr
    # a recorder killed mid-run leaves a file without its summary: keep what is there
    whole = (out / "bag" / "bag.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) * 2 // 3])
    rec = bag.read_recording(cut)
    assert rec.truncated
    full = bag.read_recording(out / "bag")
    n_cut, n_full = len(rec.messages["/avc/state"]), len(full.messages["/avc/state"])
    assert 0 < n_cut < n_full
    assert rec.messages["/avc/state"] == full.messages["/avc/state"][:n_cut]  # a prefix, byte for byte


@pytest.mark.graph
def test_realtime_records_the_true_disturbance_of_every_state_sample(tmp_path):
    """In realtime a sample whose command did not come before the next one (a late command, a tick that
    catches up several samples) kept its true disturbance pending, and the next sample overwrote it: the bag
    held fewer /avc/disturbance_true than loop states. Now one per state sample, with equal stamps."""
    from avc_ros import bag

    r = avc("run", "--mode", "realtime", "--duration", "3", "--out", str(tmp_path), timeout=120)
    assert completed_run(r.returncode, tmp_path), r.stderr
    rec = bag.read_recording(tmp_path / "bag")
    states = {m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
              for m in rec.decode("/avc/state") if m.header.frame_id == ""}  # fmt: skip
    truth = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in rec.decode("/avc/disturbance_true")]
    assert len(states) > 3000  # 3 s at 1131 Hz
    assert sorted(truth) == sorted(states), (len(truth), len(states), len(set(truth)))
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_every_diagnostics_stamp_is_wall_clock_time_also_in_lockstep(lockstep_run):
    """One clock rule for /diagnostics (docs/interfaces.md): the system clock, whatever the node's own clock. In
    lockstep the controller and the identifier run on the sample time (use_sim_time) and stamped their
    diagnostics with it (seconds since the run began, among the others' seconds since 1970). Each stamp is
    within 2 s before its receive time and after the previous stamp of the same node."""
    from avc_ros import bag

    out, r = lockstep_run
    assert completed_run(r.returncode, out), r.stderr
    rec = bag.read_recording(out / "bag")
    last: dict[str, int] = {}
    nodes = set()
    for log_ns, _pub, data in rec.messages["/diagnostics"]:
        msg = bag.typestore().deserialize_cdr(data, rec.types["/diagnostics"])
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        name = msg.status[0].name
        nodes.add(name)
        assert log_ns - 2_000_000_000 < stamp <= log_ns, (name, stamp, log_ns)
        assert stamp >= last.get(name, 0), name
        last[name] = stamp
    assert {"avc_ros: controller_node", "avc_ros: identifier_node", "avc_ros: plant_node"} <= nodes
