"""A node process that does not exit after its stop signal: it says where it waits, and its teardown is bounded.

nodes/process.py: SIGUSR1 dumps every thread's Python stack to stderr; once the stop signal arrives (or the
run ends) a watchdog bounds the teardown (TEARDOWN_TIMEOUT): past it the stacks go to stderr and the process
exits with status 1. The recorder finishes its bag with the watchdog paused, so it never cuts a recording.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest
from helpers import ROOT, env, exit_status, log_tail, params_file, processes, spare_domain

from avc_ros import bag


def _env() -> dict:
    """The tests' environment on a ROS domain of this module's own: a process ended by the watchdog (or a peer
    killed here) leaves its participant undisposed, and the other tests' graphs would see it until its lease
    expires (a dead identifier_node subscribed to avc/state)."""
    return {**env(), "ROS_DOMAIN_ID": str(spare_domain("teardown"))}


def _python(code: str, log, *args: str) -> subprocess.Popen:
    """``python -c code args`` with its stdout and stderr in ``log`` (``p.log``), on this module's domain."""
    out = open(log, "w")
    cmd = [sys.executable, "-c", textwrap.dedent(code), *args]
    p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=_env(), cwd=ROOT)
    p.log = log
    return p


def _node(node: str, params, log) -> subprocess.Popen:
    """``python -m avc_ros.nodes.NODE`` as helpers.start_node starts it, on this module's domain."""
    cmd = [sys.executable, "-m", f"avc_ros.nodes.{node}", "--ros-args", "--params-file", str(params)]
    p = subprocess.Popen(cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT, env=_env(), cwd=ROOT)
    p.log = log
    return p


def _wait_for(log, text: str, p: subprocess.Popen, seconds: float = 60.0) -> None:
    end = time.monotonic() + seconds
    while text not in log_tail(log, 100_000) and p.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    assert text in log_tail(log, 100_000), log_tail(log)


def _interrupted_status(p: subprocess.Popen, ready: str, seconds: float) -> int:
    """Once ``ready`` is in p's log, SIGINT, and p's exit status within ``seconds`` (it is killed if still there)."""
    try:
        _wait_for(p.log, ready, p)
        p.send_signal(signal.SIGINT)
        return exit_status(p, seconds)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.slow
def test_the_watchdog_fires_past_its_time_and_not_while_paused(tmp_path):
    """The mechanism alone (no ROS): armed, a wait past its time ends the process with status 1 and the stacks
    (the frame that waited); the same wait inside ``paused()``, or in wait_for_acks (a publisher whose
    acknowledgements take 1 s), does not."""
    code = """
        import sys, time
        from avc_ros.nodes.process import wait_for_acks, watchdog
        watchdog.seconds = 0.2
        def wait_here(s):
            time.sleep(s)
        class SlowAcks:
            def wait_for_all_acked(self, timeout):
                wait_here(1.0)
        watchdog.arm()
        if sys.argv[1] == "paused":
            with watchdog.paused():
                wait_here(1.0)
            watchdog.disarm()
        elif sys.argv[1] == "acks":
            wait_for_acks([SlowAcks()])
            watchdog.disarm()
        else:
            wait_here(60.0)
        print("the wait ended")
    """
    fired = _python(code, tmp_path / "fired.log", "armed")
    assert exit_status(fired, 30) == 1, log_tail(fired.log)
    out = log_tail(fired.log)
    assert "Timeout (0:00:00.200000)!" in out and "in wait_here" in out and "the wait ended" not in out, out
    for mode in ("paused", "acks"):
        p = _python(code, tmp_path / f"{mode}.log", mode)
        assert exit_status(p, 30) == 0, log_tail(p.log)
        assert "the wait ended" in log_tail(p.log) and "Timeout" not in log_tail(p.log), mode


@pytest.mark.graph
def test_sigusr1_dumps_a_running_node_s_stacks_and_it_goes_on(tmp_path):
    params = params_file(tmp_path)
    with processes() as procs:
        p = _node("identifier_node", params, tmp_path / "identifier.log")
        procs.append(p)
        _wait_for(p.log, "identifier: method", p)  # built: past the SIGUSR1 registration
        # until a dump shows it spinning (the first may come while it still sets up, in gc.collect)
        end = time.monotonic() + 30
        while "in spin_until_done" not in log_tail(p.log, 100_000) and p.poll() is None and time.monotonic() < end:
            p.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
        out = log_tail(p.log, 100_000)
        assert "most recent call first" in out and "in spin_until_done" in out, out
        assert p.poll() is None, out
        p.send_signal(signal.SIGINT)
        assert exit_status(p, 20) == 0, log_tail(p.log)


@pytest.mark.graph
def test_a_teardown_that_waits_for_ever_ends_with_status_1_and_the_stacks(tmp_path):
    """A node whose close() never returns (a stand-in for a wait in the middleware's teardown): after SIGINT
    it exits with status 1 within the watchdog's time (here 2 s) and its log shows where it waited. Without
    the watchdog it would wait for ever and exit_status would raise."""
    code = """
        import sys, time
        from avc_ros.nodes import process
        from avc_ros.nodes.identifier_node import IdentifierNode

        process.watchdog.seconds = 2.0

        class Stuck(IdentifierNode):
            def close(self):
                print("closing", flush=True)
                time.sleep(3600)

        argv = ["stuck", "--ros-args", "--params-file", sys.argv[1], "-r", "__node:=stuck_identifier"]
        raise SystemExit(process.run_node(Stuck, argv))
    """
    p = _python(code, tmp_path / "stuck.log", str(params_file(tmp_path)))
    assert _interrupted_status(p, "identifier: method", 60) == 1, log_tail(p.log)
    out = log_tail(p.log)
    assert "closing" in out and "Timeout (0:00:02)!" in out and "in close" in out, out


@pytest.mark.graph
def test_the_recorder_finishes_its_bag_with_the_watchdog_paused(tmp_path):
    """The recorder's bag is written whatever it takes: the watchdog is not armed while the writer finishes
    the file (checked from inside BagWriter.close), and the bag is complete."""
    code = """
        import sys
        from avc_ros.bag import writer
        from avc_ros.nodes import process, recorder_node

        finish = writer.BagWriter.close

        def close(self):
            print(f"watchdog armed while the bag is finished: {process.watchdog.armed}", flush=True)
            finish(self)

        writer.BagWriter.close = close
        argv = ["recorder", "--ros-args", "--params-file", sys.argv[1], "-p", f"output:={sys.argv[2]}"]
        status = process.run_node(recorder_node.RecorderNode, argv)
        print(f"watchdog armed after: {process.watchdog.armed}", flush=True)
        raise SystemExit(status)
    """
    out = tmp_path / "bag"
    p = _python(code, tmp_path / "recorder.log", str(params_file(tmp_path)), str(out))
    assert _interrupted_status(p, "recording ", 30) == 0, log_tail(p.log)
    log = log_tail(p.log)
    assert "watchdog armed while the bag is finished: False" in log and "watchdog armed after: True" in log, log
    assert not bag.read_recording(out).truncated and (out / "metadata.yaml").is_file()


@pytest.mark.graph
def test_the_participant_s_discovery_listener_is_detached_before_teardown(tmp_path):
    """release_discovery_listener (nodes/participant.py) does what rmw's destroy_participant does first, with a
    finite timeout: afterwards the node's participant learns of no new endpoint (a topic that a second
    participant in the same process, the control, does see), and rmw's own set_listener(nullptr) at teardown
    has nothing left to wait for. Calling it twice is harmless; the process then exits normally."""
    code = """
        import subprocess, sys, time
        import rclpy
        from rclpy.context import Context
        from avc_ros.nodes.participant import release_discovery_listener

        PEER = (
            "import rclpy, sys, time; from std_msgs.msg import Empty; rclpy.init(); "
            "n = rclpy.create_node('peer'); p = n.create_publisher(Empty, sys.argv[1], 10); time.sleep(120)"
        )

        def topics(node):
            return {name for name, _ in node.get_topic_names_and_types()}

        def seen(node, topic, seconds=60.0):
            end = time.monotonic() + seconds
            while topic not in topics(node) and time.monotonic() < end:
                time.sleep(0.05)
            return topic in topics(node)

        rclpy.init()
        released = rclpy.create_node("released")
        control_context = Context()
        rclpy.init(context=control_context)
        control = rclpy.create_node("control", context=control_context)
        peers = [subprocess.Popen([sys.executable, "-c", PEER, "/before_release"])]
        try:
            print("before the release, seen:", seen(released, "/before_release"), flush=True)
            print("release:", release_discovery_listener(released), flush=True)
            print("again:", release_discovery_listener(released), flush=True)
            peers.append(subprocess.Popen([sys.executable, "-c", PEER, "/after_release"]))
            print("the control sees the new topic:", seen(control, "/after_release"), flush=True)
            time.sleep(1.0)
            print("the released node sees it:", "/after_release" in topics(released), flush=True)
        finally:
            for p in peers:
                p.kill()
                p.wait()
        control.destroy_node()
        released.destroy_node()
        rclpy.shutdown(context=control_context)
        rclpy.shutdown()
        print("done", flush=True)
    """
    p = _python(code, tmp_path / "release.log")
    try:
        assert exit_status(p, 120) == 0, log_tail(p.log)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    out = log_tail(p.log)
    for line in (
        "before the release, seen: True",
        "release: released",
        "again: released",
        "the control sees the new topic: True",
        "the released node sees it: False",
        "done",
    ):
        assert line in out, out
