"""Two network namespaces joined by a veth pair: two "hosts" on one machine, for multi-host tests (root only).

Each namespace has its loopback and one end of the pair, with a private
address (10.231.N.1 and .2 /30) and a route for multicast (DDS discovery), and
nothing else: no route out, so nothing it sends leaves the two. Packet loss
each way is injected with iptables (``-m statistic --mode random``) on each
namespace's output. Delay each way (the kernel has no ``sch_netem``) is injected
by a user-space program in the sending namespace, :mod:`avc_ros.net.netdelay`, that
holds the packets an iptables NFQUEUE rule hands it (after the loss rule: the
packets that survive it). :func:`hosts` stops those programs and removes both
namespaces, which removes the pair and the rules with them, however the body ends.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import select
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

DELAY_QUEUE = 0  # NFQUEUE queue number (queues are per namespace)


class NetnsError(Exception):
    """The namespaces could not be set up (no permission, no ``ip`` or ``iptables``)."""


@dataclass
class Hosts:
    a: str  # namespace names
    b: str
    addr_a: str
    addr_b: str
    delay_a_to_b: float = 0.0  # s, injected
    delay_b_to_a: float = 0.0
    # filled when the context ends: namespace -> what its delay program and its kernel queue counted
    delay_stats: dict = field(default_factory=dict)

    def env(self) -> dict:
        """The environment for DDS across the pair: discovery on the subnet, UDP only (no shared memory,
        which would join the namespaces' processes behind the network's back)."""
        e = dict(os.environ)
        e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        e["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
        return e

    def exec_prefix(self, ns: str) -> list[str]:
        return ["ip", "netns", "exec", ns]

    def packets(self, ns: str) -> int:
        """Packets sent out of ``ns``'s end of the pair so far."""
        dev = "veth-a" if ns == self.a else "veth-b"
        out = _run(self.exec_prefix(ns) + ["cat", f"/sys/class/net/{dev}/statistics/tx_packets"])
        return int(out.strip())

    def ping(self, count: int = 20, interval: float = 0.01, src: str | None = None) -> dict:
        """ICMP echo from ``src`` (default A) to the other end (``ping``, from iputils): the round trip
        the network gives, measured outside the delay program. Seconds; ``None`` where no reply came."""
        src = src or self.a
        if shutil.which("ping") is None:
            raise NetnsError("no ping command: the round trip cannot be measured (apt-get install iputils-ping)")
        dst = self.addr_b if src == self.a else self.addr_a
        cmd = self.exec_prefix(src) + ["ping", "-n", "-q", "-c", str(count), "-i", f"{interval:g}", "-W", "1", dst]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=30 + 2 * count * interval)
        sent = re.search(r"(\d+) packets transmitted, (\d+) received", r.stdout)
        if sent is None:
            raise NetnsError(f"{' '.join(cmd)}: {(r.stderr or r.stdout).strip()}")
        out = {"sent": int(sent.group(1)), "received": int(sent.group(2))}
        rtt = re.search(r"= ([\d.]+)/([\d.]+)/([\d.]+)/([\d.]+) ms", r.stdout)
        for i, k in enumerate(("rtt_min_s", "rtt_avg_s", "rtt_max_s", "rtt_mdev_s"), 1):
            out[k] = round(float(rtt.group(i)) * 1e-3, 9) if rtt else None
        return out


def _run(cmd: list[str]) -> str:
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        raise NetnsError(f"{' '.join(cmd)}: {r.stderr.strip() or f'exit status {r.returncode}'}")
    return r.stdout


def available() -> str:
    """'' when namespaces can be made here, else why not."""
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    name = f"avc-probe-{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if r.returncode:
        return f"ip netns add is not permitted here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return ""


def _start_delay(ns: str, delay: float, priority: int) -> subprocess.Popen:
    """The delay program in ``ns``, bound to its queue (it has printed ``ready``)."""
    cmd = ["ip", "netns", "exec", ns, sys.executable, str(Path(__file__).with_name("netdelay.py"))]
    cmd += ["--queue", str(DELAY_QUEUE), "--delay", repr(delay), "--priority", str(priority)]
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 20
    line = ""
    while time.monotonic() < deadline and p.poll() is None:
        if select.select([p.stdout], [], [], 0.2)[0]:
            line = p.stdout.readline().strip()
            break
    if line != "ready":
        _stop_delay(p)
        err = p.stderr.read().strip() if p.stderr else ""
        raise NetnsError(f"delay program in {ns} did not start: {err or line or 'no answer in 20 s'}")
    return p


def _stop_delay(p: subprocess.Popen) -> str:
    """Stop one delay program (by its PID, SIGTERM then SIGKILL); its last line (what it counted)."""
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    out = p.stdout.read() if p.stdout else ""
    return out.strip().splitlines()[-1] if out.strip() else ""


def _queue_counters(ns: str) -> dict:
    """The kernel's counters of the delay queue in ``ns`` (/proc/net/netfilter/nfnetlink_queue)."""
    r = subprocess.run(["ip", "netns", "exec", ns, "cat", "/proc/net/netfilter/nfnetlink_queue"],
                       capture_output=True, text=True)  # fmt: skip
    for line in r.stdout.splitlines():
        f = line.split()
        if len(f) >= 8 and f[0] == str(DELAY_QUEUE):
            return {"queued_total": int(f[7]), "queue_dropped": int(f[5]), "user_dropped": int(f[6])}
    return {}


@contextlib.contextmanager
def hosts(
    tag: str,
    loss_a_to_b: float = 0.0,
    loss_b_to_a: float = 0.0,
    subnet: int = 0,
    delay_a_to_b: float = 0.0,
    delay_b_to_a: float = 0.0,
    delay_priority: int = 0,
):
    """Yield :class:`Hosts` (namespaces ``avc-TAG-a`` and ``avc-TAG-b``), losing the given fractions of the
    packets each way and holding the others the given seconds each way (``delay_priority``: SCHED_FIFO
    priority of the delay programs, 0 = normal); the delay programs are stopped and both namespaces are
    gone afterwards."""
    a, b = f"avc-{tag}-a", f"avc-{tag}-b"
    addr_a, addr_b = f"10.231.{subnet}.1", f"10.231.{subnet}.2"
    for name, v, hi in (("loss_a_to_b", loss_a_to_b, 1), ("loss_b_to_a", loss_b_to_a, 1),
                        ("delay_a_to_b", delay_a_to_b, 10), ("delay_b_to_a", delay_b_to_a, 10)):  # fmt: skip
        if not (math.isfinite(v) and 0 <= v <= hi):
            raise NetnsError(f"{name} {v}: must be in [0, {hi}]")
    if (loss_a_to_b or loss_b_to_a or delay_a_to_b or delay_b_to_a) and shutil.which("iptables") is None:
        raise NetnsError("no iptables command: packet loss or delay cannot be injected (apt-get install iptables)")
    made = []
    delayers: dict[str, subprocess.Popen] = {}
    h = Hosts(a, b, addr_a, addr_b, delay_a_to_b, delay_b_to_a)
    try:
        for ns in (a, b):
            _run(["ip", "netns", "add", ns])
            made.append(ns)
        _run(["ip", "link", "add", "veth-a", "netns", a, "type", "veth", "peer", "name", "veth-b", "netns", b])
        for ns, dev, addr in ((a, "veth-a", addr_a), (b, "veth-b", addr_b)):
            x = ["ip", "netns", "exec", ns]
            _run(x + ["ip", "addr", "add", f"{addr}/30", "dev", dev])
            _run(x + ["ip", "link", "set", dev, "up", "multicast", "on"])
            _run(x + ["ip", "link", "set", "lo", "up"])
            _run(x + ["ip", "route", "add", "224.0.0.0/4", "dev", dev])
        for ns, dev, p in ((a, "veth-a", loss_a_to_b), (b, "veth-b", loss_b_to_a)):
            if p > 0:
                _run(["ip", "netns", "exec", ns, "iptables", "-A", "OUTPUT", "-o", dev, "-m", "statistic",
                      "--mode", "random", "--probability", f"{p:.6f}", "-j", "DROP"])  # fmt: skip
        for ns, dev, d in ((a, "veth-a", delay_a_to_b), (b, "veth-b", delay_b_to_a)):
            if d > 0:  # the program first: a queue with no program bound to it drops what it is handed
                delayers[ns] = _start_delay(ns, d, delay_priority)
                _run(["ip", "netns", "exec", ns, "iptables", "-A", "OUTPUT", "-o", dev,
                      "-j", "NFQUEUE", "--queue-num", str(DELAY_QUEUE)])  # fmt: skip
        yield h
    finally:
        for ns, p in delayers.items():
            counters = _queue_counters(ns)  # gone with the program's socket
            h.delay_stats[ns] = {"program": _stop_delay(p), **counters}
        for ns in made:  # removes the veth pair and the namespace's iptables rules with it
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
