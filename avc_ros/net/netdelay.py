"""Delay every packet of an NFQUEUE queue by a fixed time: the kernel has no ``sch_netem`` (root only).

``iptables ... -j NFQUEUE --queue-num N`` hands each matching packet to the netlink client bound to queue N,
and the kernel holds it until the client gives a verdict. This client (standard library only: the nfnetlink
queue protocol over an ``AF_NETLINK`` socket) asks for the packets' metadata only, never their bytes, and
accepts each one ``delay`` seconds after it read it, in order: the delay is constant, so one batch verdict
(accept every queued packet up to id N) releases all the packets that are due. A packet is held at least
``delay`` (from when this program read it); the wake-up latency of a user-space process adds to that, so
measure the delay that results (a ping across the link) rather than assume it.

Started by :func:`avc_ros.net.netns.hosts` inside a network namespace (queues are per namespace)::

    python -m avc_ros.net.netdelay --queue 0 --delay 0.0005

It prints ``ready`` once bound (packets queued before that would be dropped, so add the iptables rule after
it), and on SIGTERM/SIGINT one line ``packets N held_mean_s X held_max_s Y`` (N packets released, the time
each was held in this program).
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import errno
import os
import select
import signal
import socket
import struct
import sys
import time

NETLINK_NETFILTER = 12
NFNL_SUBSYS_QUEUE = 3
NFQNL_MSG_PACKET, NFQNL_MSG_VERDICT, NFQNL_MSG_CONFIG, NFQNL_MSG_VERDICT_BATCH = 0, 1, 2, 3
NFQA_PACKET_HDR = 1  # in a packet message
NFQA_VERDICT_HDR = 2  # in a verdict message
NFQA_CFG_CMD, NFQA_CFG_PARAMS, NFQA_CFG_QUEUE_MAXLEN, NFQA_CFG_MASK, NFQA_CFG_FLAGS = 1, 2, 3, 4, 5
NFQNL_CFG_CMD_BIND = 1
NFQNL_COPY_META = 1
NFQA_CFG_F_GSO = 4  # hand GSO packets over unsegmented (their bytes are not looked at)
NF_ACCEPT = 1
NLM_F_REQUEST, NLM_F_ACK = 1, 4
NLMSG_ERROR = 2
SOL_NETLINK, NETLINK_NO_ENOBUFS = 270, 5
SO_RCVBUFFORCE = 33
PR_SET_PDEATHSIG, PR_SET_TIMERSLACK = 1, 29
NLMSG_HDR = struct.Struct("=IHHII")  # len, type, flags, seq, pid
NFGENMSG = struct.Struct("=BBH")  # family, version, res_id (big-endian queue number, packed by hand)


class NfqueueError(Exception):
    pass


def _attr(kind: int, payload: bytes) -> bytes:
    n = 4 + len(payload)
    return struct.pack("=HH", n, kind) + payload + b"\0" * (-n % 4)


def _message(msg: int, queue: int, attrs: bytes, flags: int = NLM_F_REQUEST, seq: int = 0, family: int = 0) -> bytes:
    body = NFGENMSG.pack(family, 0, socket.htons(queue)) + attrs
    return NLMSG_HDR.pack(NLMSG_HDR.size + len(body), (NFNL_SUBSYS_QUEUE << 8) | msg, flags, seq, 0) + body


def config_messages(queue: int, maxlen: int) -> list[bytes]:
    """Bind ``queue``, then ask for metadata only, a queue of ``maxlen`` packets and GSO packets whole."""
    bind = _attr(NFQA_CFG_CMD, struct.pack("!BxH", NFQNL_CFG_CMD_BIND, 0))
    params = (
        _attr(NFQA_CFG_PARAMS, struct.pack("!IB", 0, NFQNL_COPY_META))
        + _attr(NFQA_CFG_QUEUE_MAXLEN, struct.pack("!I", maxlen))
        + _attr(NFQA_CFG_MASK, struct.pack("!I", NFQA_CFG_F_GSO))
        + _attr(NFQA_CFG_FLAGS, struct.pack("!I", NFQA_CFG_F_GSO))
    )
    flags = NLM_F_REQUEST | NLM_F_ACK
    return [_message(NFQNL_MSG_CONFIG, queue, bind, flags, 1), _message(NFQNL_MSG_CONFIG, queue, params, flags, 2)]


def batch_verdict(queue: int, last_id: int) -> bytes:
    """Accept every packet of ``queue`` up to and including id ``last_id``."""
    return _message(NFQNL_MSG_VERDICT_BATCH, queue, _attr(NFQA_VERDICT_HDR, struct.pack("!II", NF_ACCEPT, last_id)))


def parse(data: bytes) -> tuple[list[int], list[tuple[int, int]]]:
    """The packet ids of the queued-packet messages in ``data``, and the (seq, error) of its netlink acks."""
    ids, acks = [], []
    off = 0
    while off + NLMSG_HDR.size <= len(data):
        n, kind, _flags, seq, _pid = NLMSG_HDR.unpack_from(data, off)
        if n < NLMSG_HDR.size:
            break
        if kind == NLMSG_ERROR:
            acks.append((seq, -struct.unpack_from("=i", data, off + NLMSG_HDR.size)[0]))
        elif kind == (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_PACKET:
            a = off + NLMSG_HDR.size + NFGENMSG.size
            while a + 4 <= off + n:
                alen, atype = struct.unpack_from("=HH", data, a)
                if alen < 4:
                    break
                if atype & 0x3FFF == NFQA_PACKET_HDR:
                    ids.append(struct.unpack_from("!I", data, a + 4)[0])
                    break
                a += (alen + 3) & ~3
        off += (n + 3) & ~3
    return ids, acks


def open_queue(queue: int, maxlen: int = 4096) -> socket.socket:
    s = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
    s.bind((0, 0))
    s.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 4 << 20)
    for seq, msg in enumerate(config_messages(queue, maxlen), 1):
        s.send(msg)
        _, acks = parse(s.recv(65536))
        for aseq, err in acks:
            if aseq == seq and err:
                s.close()
                raise NfqueueError(f"nfqueue {queue}: configuration refused: {errno.errorcode.get(err, err)}")
    s.setsockopt(SOL_NETLINK, NETLINK_NO_ENOBUFS, 1)
    s.setblocking(False)
    return s


def run(queue: int, delay: float, maxlen: int = 4096, priority: int = 0, out=sys.stdout) -> None:
    """Release each packet of ``queue`` ``delay`` s after reading it, until SIGTERM or SIGINT (also sent when
    the process that started this one ends). ``priority`` > 0: SCHED_FIFO at that priority, so that the
    wake-ups are not queued behind other processes (it sleeps between packets, so it takes little CPU)."""
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0)  # select's timeout, not 50 us of timer slack, sets the wake-up
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent ended before the death signal was armed
        return
    if priority:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    s = open_queue(queue, maxlen)
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(1))
    held: collections.deque[tuple[float, int]] = collections.deque()  # (due, id), oldest first
    count, held_sum, held_max = 0, 0.0, 0.0
    print("ready", file=out, flush=True)
    while not stop:
        timeout = max(0.0, held[0][0] - time.monotonic()) if held else 0.1  # 0.1: how soon a signal is seen
        try:
            readable, _, _ = select.select([s], [], [], timeout)
        except InterruptedError:
            continue
        if readable:
            while True:
                try:
                    data = s.recv(1 << 16)
                except BlockingIOError:
                    break
                due = time.monotonic() + delay
                held.extend((due, i) for i in parse(data)[0])
        now = time.monotonic()
        last = None
        while held and held[0][0] <= now:
            due, last = held.popleft()
            h = now - due + delay
            count, held_sum, held_max = count + 1, held_sum + h, max(held_max, h)
        if last is not None:
            s.send(batch_verdict(queue, last))
    if held:  # release what is still held: the caller stops us before it removes the rule
        s.send(batch_verdict(queue, held[-1][1]))
    s.close()
    print(f"packets {count} held_mean_s {held_sum / max(count, 1):.6g} held_max_s {held_max:.6g}", file=out, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m avc_ros.net.netdelay", description=__doc__.splitlines()[0])
    ap.add_argument("--queue", type=int, default=0, help="NFQUEUE queue number (0-65535)")
    ap.add_argument("--delay", type=float, required=True, help="seconds each packet is held (>= 0)")
    ap.add_argument("--maxlen", type=int, default=4096, help="packets the kernel may queue")
    ap.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority 1-98; 0 = normal scheduling")
    args = ap.parse_args(argv)
    for name, ok in (("queue", 0 <= args.queue <= 65535), ("delay", 0 <= args.delay < 10),
                     ("maxlen", args.maxlen >= 1), ("priority", 0 <= args.priority <= 98)):  # fmt: skip
        if not ok:
            print(f"netdelay: --{name} {getattr(args, name)}: out of range", file=sys.stderr)
            return 2
    try:
        run(args.queue, args.delay, args.maxlen, args.priority)
    except (NfqueueError, OSError) as e:
        print(f"netdelay: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
