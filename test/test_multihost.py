"""The graph across two "hosts" over DDS: network namespaces joined by a veth pair (issue 15, part 2; root)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from helpers import ROOT, completed_run, leftovers

from avc_ros import bag
from avc_ros.net import netns

WHY = netns.available()
DURATION = 3.0
SAMPLES = int(DURATION / 0.000884)


@pytest.mark.graph
@pytest.mark.slow
@pytest.mark.skipif(bool(WHY), reason=f"network namespaces unavailable: {WHY}")
@pytest.mark.parametrize("loss", [0.0, 0.01])
def test_plant_and_recorder_on_one_host_identifier_and_controller_on_the_other(tmp_path, loss):
    if loss and shutil.which("iptables") is None:
        pytest.skip("no iptables to inject loss with (.ci/run installs it)")
    with netns.hosts(f"{os.getpid() % 10000}{int(loss * 100)}", loss, loss, subnet=int(loss * 100)) as h:
        env = h.env()
        env["PYTHONUNBUFFERED"] = "1"
        cmd = h.exec_prefix(h.a) + [
            sys.executable, "-m", "avc_ros", "run", "--mode", "realtime", "--duration", str(DURATION),
            "--out", str(tmp_path), "--place", f"identifier={h.b},controller={h.b}",
        ]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
        sent_a, sent_b = h.packets(h.a), h.packets(h.b)
    assert not subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.count(h.a)
    assert completed_run(r.returncode, tmp_path), r.stderr + r.stdout
    # the loop closed across the pair: the states went out of A, the estimates and commands out of B
    assert sent_a > SAMPLES and sent_b > SAMPLES, (sent_a, sent_b)
    rec = bag.read_recording(tmp_path / "bag")
    states = len(rec.messages["/avc/state"])
    commands = len(rec.messages["/avc/force_command"])
    assert states >= SAMPLES  # recorded beside the plant: every sample
    assert commands > SAMPLES // 2, commands  # from the other host, through the loss
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["achieved_rate_hz"] == pytest.approx(1 / 0.000884, rel=0.05)
    assert not leftovers(str(tmp_path))


DELAY = 0.0005  # s each way: the 0.5 ms


def _root_rules() -> str:
    """The iptables rules outside the test's namespaces (the delay and the loss must add none)."""
    return "".join(subprocess.run(["iptables", "-t", t, "-S"], capture_output=True, text=True).stdout
                   for t in ("filter", "mangle", "raw", "nat"))  # fmt: skip


def _delay_pids(h) -> dict[str, list[int]]:
    """namespace -> PIDs of the delay programs running in it (found by their network namespace)."""
    inode = {ns: os.stat(f"/run/netns/{ns}").st_ino for ns in (h.a, h.b)}
    out = {ns: [] for ns in inode}
    for d in os.listdir("/proc"):
        try:
            cmd = open(f"/proc/{d}/cmdline", "rb").read()
            net = os.stat(f"/proc/{d}/ns/net").st_ino
        except (OSError, ValueError):
            continue
        for ns, ino in inode.items():
            if net == ino and b"netdelay.py" in cmd:
                out[ns].append(int(d))
    return out


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _namespaces() -> str:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


@pytest.mark.slow
@pytest.mark.skipif(bool(WHY), reason=f"network namespaces unavailable: {WHY}")
def test_injected_delay_shows_in_the_ping_round_trip_and_leaves_nothing_behind():
    """0.5 ms each way (NFQUEUE + avc_ros.net.netdelay, as there is no sch_netem): a ping across the pair, which
    the delay program does not measure, takes at least 1 ms; without the delay the same pair answers in
    less; every echo and reply went through the two queues and none was lost; afterwards no namespace, no
    delay program and no iptables rule outside them is left."""
    for tool, pkg in (("iptables", "iptables"), ("ping", "iputils-ping")):
        if shutil.which(tool) is None:
            pytest.skip(f"no {tool} command (.ci/run installs {pkg})")
    rules = _root_rules()
    tag = f"d{os.getpid() % 10000}"
    with netns.hosts(tag, subnet=210) as h:
        base = h.ping(50)
    with netns.hosts(tag, subnet=210, delay_a_to_b=DELAY, delay_b_to_a=DELAY) as h:
        pids = _delay_pids(h)
        in_a = subprocess.run(h.exec_prefix(h.a) + ["iptables", "-S", "OUTPUT"], capture_output=True, text=True)
        delayed = h.ping(50)
    assert [len(pids[h.a]), len(pids[h.b])] == [1, 1], pids
    assert "-o veth-a -j NFQUEUE --queue-num 0" in in_a.stdout, in_a.stdout
    assert base["received"] == delayed["received"] == 50, (base, delayed)
    assert base["rtt_min_s"] < 2 * DELAY <= delayed["rtt_min_s"], (base, delayed)
    for ns in (h.a, h.b):  # the echoes went through A's queue, the replies through B's, none dropped
        st = h.delay_stats[ns]
        assert st["queued_total"] >= 50 and st["queue_dropped"] == st["user_dropped"] == 0, st
        assert st["program"].startswith("packets "), st
    assert h.a not in _namespaces() and h.b not in _namespaces()
    assert all(_gone(p) for p in pids[h.a] + pids[h.b]), pids
    assert _root_rules() == rules


@pytest.mark.slow
@pytest.mark.skipif(bool(WHY), reason=f"network namespaces unavailable: {WHY}")
def test_delay_programs_and_namespaces_are_removed_when_the_body_fails():
    if shutil.which("iptables") is None:
        pytest.skip("no iptables command (.ci/run installs it)")
    rules = _root_rules()
    with pytest.raises(RuntimeError, match="the body failed"):
        with netns.hosts(f"f{os.getpid() % 10000}", 0.01, 0.01, subnet=211, delay_a_to_b=DELAY) as h:
            pids = _delay_pids(h)
            raise RuntimeError("the body failed")
    assert [len(pids[h.a]), len(pids[h.b])] == [1, 0], pids  # A to B delayed only
    assert h.a not in _namespaces() and h.b not in _namespaces()
    assert all(_gone(p) for p in pids[h.a]), pids
    assert _root_rules() == rules


@pytest.mark.parametrize("key", ["delay_a_to_b", "loss_b_to_a"])
def test_a_bad_delay_or_loss_is_refused_before_anything_is_made(key):
    with pytest.raises(netns.NetnsError, match=f"{key} nan"):
        with netns.hosts("never", **{key: float("nan")}):
            pass


def test_the_delay_program_refuses_a_bad_argument_in_one_line(capsys):
    from avc_ros.net import netdelay

    assert netdelay.main(["--delay", "-0.001"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "netdelay: --delay -0.001: out of range"
