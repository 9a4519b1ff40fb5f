"""Two network namespaces joined by a veth pair: two "hosts" on one machine, for multi-host tests (root only).

Each namespace has its loopback and one end of the pair, with a private
address (10.231.N.1 and .2 /30) and a route for multicast (DDS discovery), and
nothing else: no route out, so nothing it sends leaves the two. Packet loss
each way is injected with iptables (``-m statistic --mode random``) on each
namespace's output. :func:`hosts` removes both namespaces, which removes the
pair and the rules with them, however the body ends.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from dataclasses import dataclass


class NetnsError(Exception):
    """The namespaces could not be set up (no permission, no ``ip`` or ``iptables``)."""


@dataclass
class Hosts:
    a: str  # namespace names
    b: str
    addr_a: str
    addr_b: str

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


@contextlib.contextmanager
def hosts(tag: str, loss_a_to_b: float = 0.0, loss_b_to_a: float = 0.0, subnet: int = 0):
    """Yield :class:`Hosts` (namespaces ``avc-TAG-a`` and ``avc-TAG-b``), losing the given fractions of the
    packets each way; both namespaces are gone afterwards."""
    a, b = f"avc-{tag}-a", f"avc-{tag}-b"
    addr_a, addr_b = f"10.231.{subnet}.1", f"10.231.{subnet}.2"
    if (loss_a_to_b or loss_b_to_a) and shutil.which("iptables") is None:
        raise NetnsError("no iptables command: packet loss cannot be injected (apt-get install iptables)")
    made = []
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
        yield Hosts(a, b, addr_a, addr_b)
    finally:
        for ns in made:  # removes the veth pair and the namespace's iptables rules with it
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
