"""The composed layout (loop_container) and the process faults of avc run: kills, Ctrl-C twice, SIGKILL of
avc run itself, a stalled recorder, two runs on one domain, invalid lifecycle requests, re-activation."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import DURATION
from helpers import (
    ROOT,
    DiagnosticsListener,
    avc,
    completed_run,
    env,
    leftovers,
    params_file,
    processes,
    spare_domain,
    start_node,
)

from avc_ros import bag
from avc_ros import interfaces as ifc
from avc_ros.analysis import analyze as analysis
from avc_ros.config import load_config
from avc_ros.net import netns
from avc_ros.offline.scenarios import run_sim

H = 0.000884

NETNS_WHY = netns.available()


def _start_run(out, *args, environ=None):
    return subprocess.Popen(
        [sys.executable, "-m", "avc_ros", "run", "--out", str(out), "--quiet", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=environ or env(),
        cwd=ROOT,
    )


def _wait_connected(out, proc, node="loop_container", timeout=90.0):
    log = out / "logs" / f"{node}.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and "graph connected" in log.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"the run did not connect: {log.read_text() if log.exists() else 'no log'}")


def _pid_of(out, module: str) -> int:
    for pid in leftovers(str(out)):
        with contextlib.suppress(OSError):
            if f"avc_ros.nodes.{module}" in open(f"/proc/{pid}/cmdline").read():
                return pid
    raise AssertionError(f"no {module} process")


def _gone(out, timeout=30.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and leftovers(str(out)):
        time.sleep(0.1)
    return leftovers(str(out))


def _interrupt(*procs) -> None:
    """SIGINT each process, then wait up to 10 s for each; one still running is killed."""
    for p in procs:
        p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@contextlib.contextmanager
def _cleanup(proc, out):
    try:
        yield
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in leftovers(str(out)):  # only the processes of this test's run (its tmp path)
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.graph
def test_the_processes_layout_in_lockstep_also_equals_the_offline_simulation(lockstep_run, tmp_path):
    """The shared lockstep run is composed (the default); the process layout computes the same to 1e-9."""
    out, r = lockstep_run
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "metrics.json").read_text())["layout"] == "composed"
    r = avc("run", "--duration", str(DURATION), "--layout", "processes", "--out", str(tmp_path), timeout=180)
    assert r.returncode == 0, r.stderr
    composed = analysis.load_series(bag.read_recording(out / "bag"))
    procs = analysis.load_series(bag.read_recording(tmp_path / "bag"))
    _, offline, _ = run_sim(load_config(ROOT / "config" / "avc.yaml"), DURATION)
    for name in ("t", "x1", "v1", "x2", "v2", "u", "omega_e", "amplitude_e"):  # (f_e: test_graph says why)
        np.testing.assert_allclose(procs[name], offline.series[name], rtol=0, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(composed[name], offline.series[name], rtol=0, atol=1e-9, err_msg=name)
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
@pytest.mark.parametrize("intra_process", [True, False])
def test_a_short_realtime_composed_run_answers_every_sample(tmp_path, intra_process):
    """Composed, SCHED_FIFO 50 and mlockall by default (bounded: see nodes/realtime.py), 2 s: every state answered
    by a command but those the plant counted late (after a stall the plant catches up with the wall clock, and the
    controller's shallow best-effort queue keeps only the newest states: by design), nothing non-finite, the plant's
    own latency in the bag for every answered sample, the late fraction reported, no process left. With
    intra-process delivery (the default) and without it; with it, the recording still holds every message the loop's
    nodes sent (their publications for other processes wait, they are not dropped), and no state or force reached a
    hosted node twice."""
    r = avc(
        "run", "--mode", "realtime", "--duration", "2", "--out", str(tmp_path), "--quiet",
        "--set", f"loop_container.intra_process={str(intra_process).lower()}", timeout=180,
    )  # fmt: skip
    assert completed_run(r.returncode, tmp_path), r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["layout"] == "composed" and m["mode"] == "realtime"
    print("late fraction", m["late_command_fraction"], "p99", m["loop_latency_p99"], m["realtime_priority"])
    assert m["realtime_priority"].startswith(("SCHED_FIFO 50", "refused")), m["realtime_priority"]
    assert m["lock_memory"] in ("locked", "refused: Cannot allocate memory", "refused: Operation not permitted")
    assert 0.0 <= m["late_command_fraction"] <= 1.0
    assert "recording_gaps" not in m
    rec = bag.read_recording(tmp_path / "bag")
    series = analysis.load_series(rec)
    n = int(round(2.0 / H)) + 1
    assert len(series["t"]) == n
    for name in ("x1", "x2", "v1", "v2"):
        assert np.isfinite(series[name]).all(), name
    assert np.isfinite(series["u_applied"][:-1]).all()  # the force over each interval (the last has none)
    commanded = series["u"][np.isfinite(series["u"])]
    assert len(commanded) and (np.abs(commanded) <= 50.0).all()
    states = {bag.source_time_ns(ifc.STATE_TYPE, d) for _, _, d in rec.messages[analysis.STATE]}
    commands = {bag.source_time_ns(ifc.WRENCH_TYPE, d) for _, _, d in rec.messages[analysis.COMMAND]}
    stats = analysis.plant_statistics(rec)
    unanswered = len(states - commands)
    print("unanswered", unanswered, "late", stats["late_commands"], "overruns", stats["overruns"])
    assert commands <= states
    assert unanswered <= stats["late_commands"], f"{unanswered} samples not answered, {stats['late_commands']} late"
    # every distinct command the controller sent reached the plant: accepted, or refused as too old (a command for
    # a sample before the previous one, after a stall: issue 13's rule). Intra-process delivery is lossless by
    # construction. Through the middleware the real-time subscriptions are best effort with a 5-deep queue (REP
    # 2003), which may drop a command in the burst after a stall, by design: a fresh-clone CI run lost 1 of 2262
    # after a stall of 21 overruns. So there, at most one lost command per overrun.
    reached = stats["commands_received"] + stats["old_commands"]
    if intra_process:
        assert reached == len(commands)
    else:
        assert len(commands) - stats["overruns"] <= reached <= len(commands)
    latency = analysis.plant_latency(rec)
    assert latency is not None and len(latency) == stats["commands_received"] and (latency > 0).all()
    assert "latency.png" in r.stdout
    container = analysis.node_statistics(rec, "loop_container")
    assert container["intra_process"] == str(intra_process)
    if intra_process:  # each state to the controller and each force to the plant, once: what the bag holds
        n_msgs = len(rec.messages[analysis.STATE]) + len(rec.messages[analysis.COMMAND])
        assert container["intra_deliveries"] == n_msgs
        assert container["intra_duplicates"] == 0
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
@pytest.mark.parametrize("victim", ["container", "recorder_node"])
def test_killing_the_loop_process_or_the_recorder_stops_everything_and_leaves_a_readable_bag(tmp_path, victim):
    proc = _start_run(tmp_path, "--mode", "realtime", "--duration", "60")
    with _cleanup(proc, tmp_path):
        _wait_connected(tmp_path, proc)
        time.sleep(0.5)
        os.kill(_pid_of(tmp_path, victim), signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    name = "loop_container" if victim == "container" else victim
    assert proc.returncode == 1
    assert name in stderr
    assert not _gone(tmp_path)
    rec = bag.read_recording(tmp_path / "bag")  # finished by the recorder, or what survives of a killed one
    assert len(rec.messages[analysis.STATE]) > 100
    assert rec.truncated == (victim == "recorder_node")


@pytest.mark.graph
def test_a_second_ctrl_c_still_stops_every_child_and_the_bag_is_finished(tmp_path):
    proc = _start_run(tmp_path, "--mode", "realtime", "--duration", "60")
    with _cleanup(proc, tmp_path):
        _wait_connected(tmp_path, proc)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert not _gone(tmp_path, 5.0)
    rec = bag.read_recording(tmp_path / "bag")
    assert not rec.truncated and len(rec.messages[analysis.STATE]) > 100


@pytest.mark.graph
def test_sigkill_of_avc_run_leaves_no_child_and_the_recorder_finishes_the_bag(tmp_path):
    proc = _start_run(tmp_path, "--mode", "realtime", "--duration", "60")
    with _cleanup(proc, tmp_path):
        _wait_connected(tmp_path, proc)
        time.sleep(0.5)
        proc.kill()
        proc.wait()
        assert not _gone(tmp_path), "children outlived avc run"
    rec = bag.read_recording(tmp_path / "bag")
    assert not rec.truncated and len(rec.messages[analysis.STATE]) > 100


@pytest.mark.graph
def test_two_runs_on_one_domain_do_not_interfere(tmp_path):
    """A second avc run on the domain of a running one refuses to start (exit 2, one line) and the first run
    completes; a foreign plant_node on the domain is refused too, and survives it."""
    first = _start_run(tmp_path / "a", "--mode", "realtime", "--duration", "6")
    with _cleanup(first, tmp_path / "a"):
        _wait_connected(tmp_path / "a", first)
        second = avc("run", "--mode", "realtime", "--duration", "1", "--out", str(tmp_path / "b"), timeout=60)
        assert second.returncode == 2, second.stderr
        assert "in use by another avc run" in second.stderr and "Traceback" not in second.stderr
        out, err = first.communicate(timeout=120)
    assert completed_run(first.returncode, tmp_path / "a"), err
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert m["duration"] == pytest.approx(6.0, abs=0.001)
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_a_foreign_plant_node_on_the_domain_is_refused_by_name_and_left_alone(tmp_path):
    """A plant of someone else's on the domain (not an avc run): refused by name, and left alone. On a domain of
    its own: after other runs on the same domain (the test above), the fresh participant of the check did not
    discover the running plant within 2 s in two suite runs out of two, and the run then drove that plant."""
    domain = str(spare_domain("foreign plant"))
    e = {**env(), "ROS_DOMAIN_ID": domain}
    params = params_file(tmp_path, "plant_node.autostart=false")
    cmd = [sys.executable, "-m", "avc_ros.nodes.plant_node", "--ros-args", "--params-file", str(params)]
    log = open(tmp_path / "foreign.log", "w")
    foreign = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=e, cwd=ROOT)
    try:
        from avc_ros.nodes.lifecycle_client import nodes_present

        deadline = time.monotonic() + 30  # it is up and discoverable (its process may start slowly)
        while not nodes_present(["/plant_node"], int(domain), 0.5) and time.monotonic() < deadline:
            pass
        r = subprocess.run(
            [sys.executable, "-m", "avc_ros", "run", "--duration", "1", "--out", str(tmp_path / "c")],
            capture_output=True, text=True, env=e, cwd=ROOT, timeout=60,
        )  # fmt: skip
        assert r.returncode == 2 and "already has /plant_node" in r.stderr, r.stderr
        assert foreign.poll() is None
    finally:
        _interrupt(foreign)
        log.close()
    assert not leftovers(str(tmp_path / "c"))


FOREIGN_NODE = """
import rclpy, time
rclpy.init()
node = rclpy.create_node("plant_node")  # not avc_ros's: only discovery finds it
end = time.monotonic() + 120
try:
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
except KeyboardInterrupt:
    pass
"""


@pytest.mark.graph
def test_a_foreign_node_found_only_by_discovery_ends_the_run_that_started_beside_it(tmp_path):
    """A /plant_node of another program (no avc_ros announcement): the run starts without waiting for discovery
    and watches while it goes on; the node is found within the watch (up to 2.1 s for a fresh participant, 3.5
    s watched), the run ends with exit 2 naming it, and the foreign node survives."""
    domain = str(spare_domain("foreign node"))
    e = {**env(), "ROS_DOMAIN_ID": domain}
    foreign = subprocess.Popen([sys.executable, "-c", FOREIGN_NODE], env=e, cwd=ROOT)
    try:
        from avc_ros.nodes.lifecycle_client import nodes_present

        deadline = time.monotonic() + 30
        while not nodes_present(["/plant_node"], int(domain), 0.5) and time.monotonic() < deadline:
            pass
        start = time.monotonic()
        r = subprocess.run(
            [sys.executable, "-m", "avc_ros", "run", "--duration", "8", "--out", str(tmp_path / "c")],
            capture_output=True, text=True, env=e, cwd=ROOT, timeout=60,
        )  # fmt: skip
        assert r.returncode == 2 and f"ROS domain {domain} already has /plant_node" in r.stderr, r.stderr
        assert time.monotonic() - start < 8, "the run was not ended when the foreign node was found"
        assert foreign.poll() is None
    finally:
        _interrupt(foreign)
    assert not leftovers(str(tmp_path / "c"))


@pytest.mark.graph
def test_a_foreign_node_that_appears_during_the_run_ends_it_and_the_bag_is_kept(tmp_path):
    """Another program's /plant_node started 4 s into a run (past the start-up's 3.5 s): the run is ended early
    (exit 2, naming it; its partial bag kept and finished, not started again elsewhere)."""
    proc = _start_run(tmp_path, "--mode", "realtime", "--duration", "30")
    foreign = None
    with _cleanup(proc, tmp_path):
        _wait_connected(tmp_path, proc)
        time.sleep(4.0)
        foreign = subprocess.Popen([sys.executable, "-c", FOREIGN_NODE], env=env(), cwd=ROOT)
        try:
            _, stderr = proc.communicate(timeout=60)
        finally:
            _interrupt(foreign)
    assert proc.returncode == 2 and "ended early" in stderr and "already has /plant_node" in stderr, stderr
    rec = bag.read_recording(tmp_path / "bag")
    assert not rec.truncated and len(rec.messages[analysis.STATE]) > 3000  # the 4 s before are kept
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_the_lifecycle_client_configures_only_the_run_s_own_plant(tmp_path):
    """A service request reaches every server of the name: a foreign /plant_node (autostart off, unconfigured)
    is never configured by avc run's lifecycle client. Before the enclave check a suite run on a loaded machine
    configured the foreign plant while the run's own was not yet discovered, and the run waited for ever."""
    from avc_ros.nodes.lifecycle_client import DuplicateNode, LifecycleClient, LifecycleError, bring_up

    domain = spare_domain("lifecycle client")
    e = {**env(), "ROS_DOMAIN_ID": str(domain)}
    params = params_file(tmp_path, "plant_node.autostart=false")
    cmd = [sys.executable, "-m", "avc_ros.nodes.plant_node", "--ros-args", "--params-file", str(params)]
    started = []
    try:
        foreign = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=e, cwd=ROOT)
        started.append(foreign)
        # the run's own plant is not there: the client waits, sends nothing, and gives up
        with pytest.raises(LifecycleError, match="did not appear"):
            bring_up("plant_node", lambda: True, 8.0, domain, enclave="/avc_run_test", token="avc_run_test")
        assert _lifecycle_state(domain, "plant_node") == "unconfigured"
        # a request labelled for another run (what the run's client sends) is refused by the plant
        assert _change_state(domain, "plant_node", "configure@avc_run_test") is False
        assert _lifecycle_state(domain, "plant_node") == "unconfigured"
        # the run's own plant appears beside it: refused by name once the client has discovered the foreign one
        # too, the foreign one still untouched
        client = LifecycleClient(domain, "/avc_run_test")
        try:
            ours = [*cmd, "--enclave", "/avc_run_test"]
            started.append(subprocess.Popen(ours, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=e, cwd=ROOT))
            deadline = time.monotonic() + 30
            while not client.foreign(["/plant_node"]) and time.monotonic() < deadline:
                time.sleep(0.05)
            with pytest.raises(DuplicateNode, match="already has /plant_node"):
                client.bring_up("plant_node", lambda: True, 30.0, enclave="/avc_run_test", token="avc_run_test")
        finally:
            client.close()
        assert foreign.poll() is None
    finally:
        _interrupt(*started)


def _call(domain: int, srv_type, service: str, request):
    """One call of ``service`` on ``domain`` from a probe node of its own: the answer."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("probe_lifecycle", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        client = node.create_client(srv_type, service)
        assert client.wait_for_service(timeout_sec=20)
        future = client.call_async(request)
        end = time.monotonic() + 10
        while not future.done() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        assert future.done(), "no answer"
        return future.result()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def _change_state(domain: int, name: str, label: str) -> bool:
    """ros2 lifecycle set /NAME LABEL on ``domain``: the answer's success."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    request = ChangeState.Request(transition=Transition(label=label))
    return _call(domain, ChangeState, f"/{name}/change_state", request).success


def _lifecycle_state(domain: int, name: str) -> str:
    """ros2 lifecycle get /NAME on ``domain``."""
    from lifecycle_msgs.srv import GetState

    return _call(domain, GetState, f"/{name}/get_state", GetState.Request()).current_state.label


def _lifecycle(node, name: str, transition: int, timeout=10.0) -> bool:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    client = node.create_client(ChangeState, f"/{name}/change_state")
    assert client.wait_for_service(timeout_sec=timeout)
    import rclpy

    future = client.call_async(ChangeState.Request(transition=Transition(id=transition)))
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    assert future.done(), "no answer"
    node.destroy_client(client)
    return future.result().success


@pytest.mark.graph
def test_realtime_plant_resumes_its_rate_after_reactivation_and_survives_invalid_requests(tmp_path):
    import rclpy
    from lifecycle_msgs.msg import Transition
    from sensor_msgs.msg import JointState

    from avc_ros import interfaces as ifc
    from avc_ros.nodes.messages import stamp_ns
    from avc_ros.nodes.qos import subscription_qos

    params = params_file(tmp_path, "all.timing_mode=realtime", "plant_node.wait_for_subscribers=0")
    with processes() as procs:
        plant = start_node(procs, "plant_node", params, log=tmp_path / "plant.log")
        rclpy.init()
        node = rclpy.create_node("reactivation_probe")
        stamps = []
        node.create_subscription(
            JointState, ifc.STATE_TOPIC, lambda m: stamps.append(stamp_ns(m.header.stamp)), subscription_qos("realtime")
        )

        def spin(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.01)

        try:
            deadline = time.monotonic() + 30
            while not stamps and time.monotonic() < deadline:
                spin(0.1)
            assert stamps, "no state from the plant"
            spin(2.0)  # 2 s of samples before the deactivation
            # invalid requests: configure while active, an unknown transition id; the plant refuses and goes on
            assert _lifecycle(node, "plant_node", Transition.TRANSITION_CONFIGURE) is False
            assert _lifecycle(node, "plant_node", 250) is False
            assert plant.poll() is None
            assert _lifecycle(node, "plant_node", Transition.TRANSITION_DEACTIVATE)
            spin(0.5)
            assert _lifecycle(node, "plant_node", Transition.TRANSITION_ACTIVATE)
            spin(0.3)  # the restart
            stamps.clear()
            t0 = time.monotonic()
            spin(1.0)
            wall = time.monotonic() - t0
        finally:
            node.destroy_node()
            rclpy.shutdown()
        assert plant.poll() is None
    advanced = (max(stamps) - min(stamps)) * 1e-9 if stamps else 0.0
    # sample time is locked to the wall clock again (before the fix: it stood still for the 2 s it had run)
    assert advanced > 0.5 * wall, f"{len(stamps)} samples, {advanced:.3f} s of sample time in {wall:.3f} s"
    log = (tmp_path / "plant.log").read_text()
    assert "refused lifecycle transition" in log and "Traceback" not in log
    assert math.isfinite(advanced)


def _udp_sockets(pid: int) -> list[str]:
    """The local addresses (ip:port) of the UDP sockets process ``pid`` has open (/proc/net/udp by inode)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        with contextlib.suppress(OSError):
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    out = []
    for line in open(f"/proc/{pid}/net/udp").read().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes:
            ip_hex, port_hex = f[1].split(":")
            ip = ".".join(str(b) for b in reversed(bytes.fromhex(ip_hex)))
            out.append(f"{ip}:{int(port_hex, 16)}")
    return out


@pytest.mark.graph
def test_a_stalled_recorder_makes_the_bag_say_what_it_missed(tmp_path):
    """The recorder stopped (SIGSTOP) for 3 s of an 8 s real-time run: more than the publishers' 2000-sample
    history. By default (--off-loop-transport udp) it talks UDP over loopback only (avc_ros/net/transport.py): no
    shared-memory buffer of the loop's writers waits for it, so the loop runs on (bench/offloop_bench.py, quiet
    machine: 0 samples at zero force in 4 of 4 such runs over UDP; over shared memory the loop was held up in 3
    of 10, 4986 samples at zero force once and the run failed twice; the bound below is half the stall's 3393
    samples). The bag says what it misses (metadata), avc analyze reports it, avc run warns and exits 3."""
    proc = _start_run(tmp_path, "--mode", "realtime", "--duration", "8")
    with _cleanup(proc, tmp_path):
        _wait_connected(tmp_path, proc)
        time.sleep(1.0)
        recorder = _pid_of(tmp_path, "recorder_node")
        sockets = _udp_sockets(recorder)
        shm = [line for line in open(f"/proc/{recorder}/maps") if "/dev/shm/fastrtps_" in line]
        os.kill(recorder, signal.SIGSTOP)
        try:
            time.sleep(3.0)
        finally:
            os.kill(recorder, signal.SIGCONT)
        _, stderr = proc.communicate(timeout=120)
    assert sockets and all(a.startswith("127.0.0.1:") for a in sockets), sockets  # nothing off loopback
    assert not shm, shm[:3]  # no shared-memory segment: UDP only
    assert proc.returncode == 3, stderr
    rec = bag.read_recording(tmp_path / "bag")
    gaps = analysis.recording_gaps(rec)
    stats = analysis.plant_statistics(rec)
    missed = gaps.get("/avc/state", 0)
    # the account is exact: what the bag holds plus what it says it misses is what the plant published
    assert missed > 0 and missed == stats["states_published"] - len(analysis.loop_states(rec))
    assert stats["stale_zero_force"] < 3393 / 2, stats["stale_zero_force"]  # the loop did not wait for it
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert "WARNING: the recording misses messages" in stderr and "/avc/state" in stderr
    assert m["recording_gaps"] == gaps
    again = avc("analyze", str(tmp_path / "bag"), "--out", str(tmp_path / "again"), "--no-figures")
    assert again.returncode == 0 and "recording_gaps" in again.stdout
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_with_off_loop_transport_shm_the_recorder_keeps_shared_memory_with_the_frozen_reader_check_off(tmp_path):
    """Issue 13 item 9, --off-loop-transport shm: the recorder's Fast DDS profile keeps shared memory
    but sets its ports' healthy_check_timeout_ms to the largest value, so that no writer's watchdog declares a
    frozen recorder's port blocked and rebuilds it inside the loop's publish (measured: with rmw's default, 4 of
    4 runs with a 3 s SIGSTOP blocked the loop, 5225-5712 samples at zero force; with the profile 0 of 4,
    282-837). The loop process keeps rmw's defaults. A count-based stall test of this mode is not made: a reader
    frozen while it holds its port's empty_cv_mutex still blocks every writer (2 of about 24 runs), see
    test_a_stalled_recorder_makes_the_bag_say_what_it_missed for the default, which never blocks."""
    import xml.etree.ElementTree as ET

    from avc_ros.net import transport

    proc = _start_run(tmp_path, "--mode", "realtime", "--duration", "2", "--off-loop-transport", "shm")
    with _cleanup(proc, tmp_path):
        _wait_connected(tmp_path, proc)
        recorder, loop = _pid_of(tmp_path, "recorder_node"), _pid_of(tmp_path, "container")

        def environ(pid):
            raw = open(f"/proc/{pid}/environ", "rb").read().split(b"\0")
            return dict(e.decode(errors="replace").split("=", 1) for e in raw if b"=" in e)

        rec_env, loop_env = environ(recorder), environ(loop)
        shm = [line for line in open(f"/proc/{recorder}/maps") if "/dev/shm/fastrtps_" in line]
        sockets = _udp_sockets(recorder)
        proc.communicate(timeout=120)
    assert sockets and all(a.startswith("127.0.0.1:") for a in sockets), sockets  # nothing off loopback
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in loop_env  # the loop keeps rmw's defaults
    assert loop_env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    profile = ET.parse(rec_env["FASTRTPS_DEFAULT_PROFILES_FILE"]).getroot()
    ns = {"d": profile.tag.split("}")[0].strip("{")} if profile.tag.startswith("{") else {}
    q = "d:" if ns else ""
    kinds = {
        d.findtext(f"{q}type", namespaces=ns): d.findtext(f"{q}healthy_check_timeout_ms", namespaces=ns)
        for d in profile.iter(f"{{{ns['d']}}}transport_descriptor" if ns else "transport_descriptor")
    }
    assert kinds.get("SHM") == str(transport.SHM_HEALTHY_CHECK_OFF_MS), kinds
    assert shm, "the recorder receives over shared memory"
    assert rec_env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"  # the profile as it is (loopback only)
    assert not leftovers(str(tmp_path))


@pytest.mark.graph
def test_a_container_without_the_controller_does_not_hold_the_state_back_from_it(tmp_path):
    """A loop_container hosting the plant and the identifier, the controller in a process of its own: the plant
    must publish each state at once (it waits for the sample's force only when the controller is hosted; held,
    the controller got every state a period late and 99.9 % of the commands were late). Realtime, 3 s."""
    params = params_file(tmp_path, "all.timing_mode=realtime", "plant_node.duration=3.0")
    section = "/**/loop_container:\n  ros__parameters:\n    nodes: plant_node,identifier_node\n"
    params.write_text(params.read_text() + section)
    procs = []
    listener = DiagnosticsListener()
    try:
        start_node(procs, "controller_node", params, log=tmp_path / "controller.log")
        container = start_node(procs, "container", params, log=tmp_path / "container.log")
        deadline = time.monotonic() + 90
        while container.poll() is None and time.monotonic() < deadline:
            listener.spin(0.1)
        listener.spin(0.5)
        assert container.returncode == 0, (tmp_path / "container.log").read_text()
        plant = listener.diagnostics["avc_ros: plant_node"][2]
        hosting = listener.diagnostics["avc_ros: loop_container"][2]
        assert hosting["nodes"] == "plant_node,identifier_node" and hosting["intra_process"] == "True"
        samples, late = int(plant["samples"]), int(plant["late_commands"])
        print("samples", samples, "late", late)
        assert samples > 3000 and late < 0.25 * samples, plant
    finally:
        listener.close()
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


@pytest.mark.graph
@pytest.mark.skipif(bool(NETNS_WHY), reason=f"network namespaces unavailable: {NETNS_WHY}")
def test_a_run_that_chose_its_domain_moves_on_when_it_finds_a_foreign_node_there(tmp_path):
    """Without ROS_DOMAIN_ID the run takes the first free domain at once; a node of its names found there by
    discovery only (another program's) ends that try, and the run starts again on the next domain and completes.
    In a network namespace of its own, so that domain 0 there is the test's alone."""
    ns = f"avc_t_auto{os.getpid()}"
    subprocess.run(["ip", "netns", "add", ns], check=True, capture_output=True)
    foreign = None
    try:
        subprocess.run(["ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up"], check=True, capture_output=True)
        e = {k: v for k, v in env().items() if k != "ROS_DOMAIN_ID"}
        inside = ["ip", "netns", "exec", ns, sys.executable]
        foreign = subprocess.Popen([*inside, "-c", FOREIGN_NODE], env={**e, "ROS_DOMAIN_ID": "0"}, cwd=ROOT)
        r = subprocess.run(
            [*inside, "-m", "avc_ros", "run", "--mode", "realtime", "--duration", "4", "--out", str(tmp_path)],
            capture_output=True, text=True, env=e, cwd=ROOT, timeout=120,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        said = r.stdout + r.stderr
        assert "ROS domain 0 already has /plant_node" in said and "starts again on another domain" in said, said
        m = json.loads((tmp_path / "metrics.json").read_text())
        assert m["domain_id"] == 1 and m["duration"] == pytest.approx(4.0, abs=0.001)
        assert foreign.poll() is None
    finally:
        if foreign is not None:
            _interrupt(foreign)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    assert not leftovers(str(tmp_path))
