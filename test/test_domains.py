"""ROS domain ids for the tests' and benchmarks' sessions (avc_ros.net.domains): each held by one session alone, in the
range whose ports stay out of Linux's ephemeral ones, and passed over by a run that chooses its own domain."""

import os
import subprocess
import sys

import pytest
from helpers import ROOT

from avc_ros.net.domains import MAX_DOMAIN_ID, DomainLock, ensure_session_domain, session_domain, session_held

TAKE = "from avc_ros.net.domains import session_domain; print(session_domain())"


@pytest.mark.slow
def test_the_session_holds_its_domain_and_another_process_gets_another():
    ours = int(os.environ["ROS_DOMAIN_ID"])  # (conftest: this session's)
    assert 0 <= ours <= MAX_DOMAIN_ID and session_held(ours)
    extra = session_domain()
    assert extra != ours and session_held(extra) and 1 <= extra <= MAX_DOMAIN_ID
    other = subprocess.run([sys.executable, "-c", TAKE], capture_output=True, text=True, cwd=ROOT, check=True)
    theirs = int(other.stdout)
    assert theirs not in (ours, extra)
    assert not session_held(theirs)  # released when that process exited


@pytest.mark.slow
def test_a_domain_an_avc_run_holds_is_not_taken():
    probe = subprocess.run([sys.executable, "-c", TAKE], capture_output=True, text=True, cwd=ROOT, check=True)
    free = int(probe.stdout)  # the id the next session would get
    run = DomainLock(free)
    assert run.acquire()
    try:
        other = subprocess.run([sys.executable, "-c", TAKE], capture_output=True, text=True, cwd=ROOT, check=True)
        assert int(other.stdout) != free
    finally:
        run.release()


def test_a_domain_the_user_set_is_kept_and_held():
    environ = {"ROS_DOMAIN_ID": " 42 "}
    assert ensure_session_domain(environ) == 42 and environ["ROS_DOMAIN_ID"] == " 42 "
    assert session_held(42)  # another session, or a run choosing its own domain, passes over it
    environ = {}
    domain = ensure_session_domain(environ)
    assert environ["ROS_DOMAIN_ID"] == str(domain) and session_held(domain)


def test_node_announcements_are_seen_at_once_by_run_and_gone_with_their_process(tmp_path, monkeypatch):
    """avc run finds an avc_ros node of another graph on its domain without discovery: each node process holds a
    locked file naming its nodes (flock: per open file, so a second open in this process sees the lock too)."""
    import tempfile

    from avc_ros.net import domains

    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))  # this test's files only
    domain, pid = 7, os.getpid()
    assert domains.nodes_on_domain(domain) == {}
    domains.announce_nodes(domain, ["/plant_node", "/controller_node"], run_id="avc_run_a")
    try:
        assert domains.nodes_on_domain(domain) == {pid: ["/plant_node", "/controller_node"]}
        assert domains.nodes_on_domain(domain, run_id="avc_run_a") == {}  # the run's own nodes are not another's
        assert domains.nodes_on_domain(domain, run_id="avc_run_b") == {pid: ["/plant_node", "/controller_node"]}
        assert domains.nodes_on_domain(domain + 1) == {}
    finally:
        domains.withdraw_nodes()
    assert domains.nodes_on_domain(domain) == {} and not list(tmp_path.iterdir())
    # a process that died without withdrawing leaves its file unlocked: not a node, and removed
    stale = tmp_path / domains._presence_glob(domain).replace("pid*", "pid999999")
    stale.write_text("run \n/plant_node\n")
    assert domains.nodes_on_domain(domain) == {} and not stale.exists()
