"""``udp``: the plant on a real-time target (ECP box, Simulink Real-Time, firmware), over UDP.

The wire protocol is in docs/udp-protocol.md; :data:`STATE` and :data:`COMMAND`
are its byte layouts. The target owns the sample clock: every sample period it
applies the newest command, samples the encoders and sends a state packet. The
driver converts encoder counts to metres (``encoder_counts_per_meter``), the
force to the target's units (``udp_force_gain`` units per N), and
differences positions over the target's sample times for the velocities.

Loss, reordering, duplicates and silence: a packet whose sequence number is not
newer than the last accepted one is dropped (counted as ``duplicate_or_late``),
a jump in sequence counts the missing ones as ``lost``, a malformed packet is
counted and dropped, and samples are delivered once each, in sequence order,
with their own sample times: the host never sees an old sample as a new one. No
acceptable packet for ``udp_timeout`` s raises DriverError (the host then
commands zero force and reports the fault); the target, for its part, applies
zero force when its commands stop.

Spoofed and implausible state is refused and counted, never delivered: a
datagram from any other address or port than the configured target's
(``foreign``); and (``implausible``) a sequence number more than
``udp_timeout / h`` + 16 ahead (no target loses more without the driver timing
out), a sample time that is not the expected one (the last accepted time plus
the sequence step times h, within h / 4) or is beyond the stamp's range, a
position beyond ``udp_max_position``, an applied force that is not finite or is
beyond twice ``force_limit`` (the host never commands more than the limit).

Authentication (``udp_key_file``): with a key shared by host and target every
datagram, both ways, carries a tag, HMAC-SHA256 over the datagram with the key,
truncated to :data:`TAG_SIZE` bytes, and the flag :data:`FLAG_AUTH`. With a key
configured a datagram without a valid tag is refused and counted
(``unauthenticated``): a sender that forges the target's (or the host's) address
and port cannot make a packet either end accepts. Without a key the address and
port are all that tell the peer from a forger.
"""

from __future__ import annotations

import collections
import hmac
import math
import select
import socket
import struct
import time

from ..core.params import Param
from ..core.plant import SIMULATED_PLANT
from ..core.state import CartState
from .base import Driver, DriverError, Sample

VERSION = 1
STATE_MAGIC = b"AVCS"
COMMAND_MAGIC = b"AVCC"
#: target -> host: magic, version, flags, seq, sample time (ns), encoder 1, encoder 2 (counts),
#: force being applied (target units), sequence number of the last command applied
STATE = struct.Struct("<4sHHIqiifI")
#: host -> target: magic, version, flags, seq, sample time the command answers (ns), force (target units)
COMMAND = struct.Struct("<4sHHIqf")
FLAG_ENABLE = 1  # command: actuator enabled; without it the target applies zero force
FLAG_FAULT = 1  # state: the target is in a fault (e-stop, amplifier fault) and applies zero force
FLAG_AUTH = 2  # both: a TAG_SIZE-byte authentication tag follows the datagram (udp_key_file)
TAG_SIZE = 16  # bytes of HMAC-SHA256 kept (128 bits)
MIN_KEY_SIZE = 16  # bytes: a shorter key is refused
MAX_T_NS = 2**31 * 10**9  # a sample time must fit the message stamp (int32 seconds)


def load_key(path: str, what: str = "udp_key_file") -> bytes | None:
    """The shared key in the file at ``path`` (its bytes without surrounding whitespace), or None for an empty
    path (no authentication); DriverError naming the file if it cannot be read or holds fewer than
    :data:`MIN_KEY_SIZE` bytes. The key stays in its file: the parameters, stored in every bag, hold the path."""
    if not path:
        return None
    try:
        with open(path, "rb") as f:
            key = f.read(1 << 16).strip()
    except OSError as e:
        raise DriverError(f"{what} = {path!r}: cannot read the key: {e.strerror}") from None
    if len(key) < MIN_KEY_SIZE:
        raise DriverError(
            f"{what} = {path!r}: the key has {len(key)} bytes, at least {MIN_KEY_SIZE} are needed "
            "(e.g. head -c 32 /dev/urandom | base64 > FILE)"
        )
    return key


_KEYED: dict[bytes, hmac.HMAC] = {}  # key -> HMAC-SHA256 with the key's pads computed once


def _tag(key: bytes, body: bytes) -> bytes:
    """HMAC-SHA256 of ``body`` with ``key``, its first TAG_SIZE bytes (a copy of the keyed state: about 1.6x
    faster than hmac.digest, which derives the pads again for every packet)."""
    keyed = _KEYED.get(key)
    if keyed is None:
        keyed = _KEYED.setdefault(key, hmac.new(key, digestmod="sha256"))
    h = keyed.copy()
    h.update(body)
    return h.digest()[:TAG_SIZE]


def _seal(body: bytes, key: bytes | None) -> bytes:
    """``body`` as sent: with a key, the flag FLAG_AUTH set (flags at offset 6) and the tag appended."""
    if key is None:
        return body
    flags = int.from_bytes(body[6:8], "little") | FLAG_AUTH
    body = body[:6] + flags.to_bytes(2, "little") + body[8:]
    return body + _tag(key, body)


def _open(data: bytes, size: int, key: bytes | None) -> bytes | None | bool:
    """The datagram's body of ``size`` bytes; with a key, False unless its tag is valid (None: wrong size)."""
    if key is None:
        return data if len(data) == size else None
    if len(data) != size + TAG_SIZE:
        return False if len(data) == size else None  # a plain datagram: unauthenticated
    body = data[:size]
    if not hmac.compare_digest(_tag(key, body), data[size:]):
        return False
    return body


def pack_state(
    seq: int, t_ns: int, enc1: int, enc2: int, applied: float, cmd_seq: int, flags: int = 0, key: bytes | None = None
) -> bytes:
    body = STATE.pack(STATE_MAGIC, VERSION, flags, seq & 0xFFFFFFFF, t_ns, enc1, enc2, applied, cmd_seq & 0xFFFFFFFF)
    return _seal(body, key)


def pack_command(seq: int, t_ns: int, force: float, enable: bool = True, key: bytes | None = None) -> bytes:
    body = COMMAND.pack(COMMAND_MAGIC, VERSION, FLAG_ENABLE if enable else 0, seq & 0xFFFFFFFF, t_ns, force)
    return _seal(body, key)


def unpack_state(data: bytes, key: bytes | None = None):
    """(flags, seq, t_ns, enc1, enc2, applied, cmd_seq), None if not a version-1 state packet, or False if a key
    is given and the packet has no valid tag (unauthenticated)."""
    body = _open(data, STATE.size, key)
    if body is None or body is False:
        return body
    magic, version, flags, seq, t_ns, e1, e2, applied, cmd_seq = STATE.unpack(body)
    if magic != STATE_MAGIC or version != VERSION:
        return None
    return flags, seq, t_ns, e1, e2, applied, cmd_seq


def unpack_command(data: bytes, key: bytes | None = None):
    """(flags, seq, t_ns, force), None if not a version-1 command packet, or False if a key is given and the
    packet has no valid tag (unauthenticated)."""
    body = _open(data, COMMAND.size, key)
    if body is None or body is False:
        return body
    magic, version, flags, seq, t_ns, force = COMMAND.unpack(body)
    if magic != COMMAND_MAGIC or version != VERSION:
        return None
    return flags, seq, t_ns, force


def sequence_window(timeout: float, sample_period: float) -> int:
    """The largest plausible step of a sequence number (either direction's): the packets of ``timeout`` s
    (``udp_timeout``: no peer loses more without the other end timing out) at one per sample period, plus 16."""
    return int(math.ceil(timeout / sample_period)) + 16


def loopback_address(host: str, port: int, what: str) -> tuple[str, int]:
    """Only loopback addresses: these tools never send anywhere else."""
    try:
        ip = socket.gethostbyname(host)
    except OSError as e:
        raise DriverError(f"{what} = {host!r}: {e}") from None
    if not ip.startswith("127."):
        raise DriverError(f"{what} = {host!r} ({ip}): only loopback addresses (127.x.x.x) are allowed")
    if not 0 <= port <= 65535:
        raise DriverError(f"{what} port {port}: not a UDP port")
    return ip, port


class UdpDriver(Driver):
    """The host side of the UDP protocol (docs/udp-protocol.md); parameters in :attr:`PARAMS`."""

    name = "udp"
    synchronous = False
    PARAMS = {
        # the encoders' resolution, shared with the sim (the same declaration): the target sends counts
        "encoder_counts_per_meter": SIMULATED_PLANT["encoder_counts_per_meter"],
        "udp_target_host": Param("127.0.0.1", "udp driver: the real-time target's address (loopback only)"),
        "udp_target_port": Param(47101, "udp driver: the target's UDP port", "positive", high=65535),
        "udp_local_port": Param(
            47100, "udp driver: this node's UDP port, where the target sends states", "positive", high=65535
        ),
        "udp_force_gain": Param(1.0, "udp driver: target force units per N", "positive"),
        "udp_timeout": Param(
            0.5,
            "udp driver: no acceptable state packet for this long (s) is a fault (and ends the run); the "
            "target's own watchdog zeroes the force much sooner",
            "positive",
            high=10.0,
        ),
        "udp_max_position": Param(
            1.0, "udp driver: a cart position beyond this (m) is implausible: the packet is refused", "positive"
        ),
        "udp_key_file": Param(
            "",
            "udp driver: file holding a key shared with the target (at least 16 bytes); set, every datagram "
            "both ways carries an HMAC-SHA256 tag and one without a valid tag is refused; empty = none",
        ),
    }

    def on_configure(self, params: dict) -> None:
        self.sample_period = self.context.sample_period
        self.counts_per_meter = params["encoder_counts_per_meter"]
        if not self.counts_per_meter > 0:
            raise DriverError("driver udp: encoder_counts_per_meter must be > 0 (the ECP's encoders: 226630.0)")
        self.gain = params["udp_force_gain"]
        self.timeout = params["udp_timeout"]
        self.max_position = params["udp_max_position"]
        self.max_force = 2.0 * self.context.force_limit
        self.h_ns = int(round(self.sample_period * 1e9))
        self.window = sequence_window(self.timeout, self.sample_period)  # largest plausible sequence step
        self.key = load_key(params["udp_key_file"])
        self.target = loopback_address(params["udp_target_host"], params["udp_target_port"], "udp_target_host")
        local = loopback_address(params["udp_target_host"], params["udp_local_port"], "udp_local_port")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(local)
        except OSError as e:
            self.sock.close()
            raise DriverError(f"driver udp: cannot bind {local[0]}:{local[1]}: {e.strerror}") from None
        self.sock.setblocking(False)
        self.seq = None  # last accepted state sequence number
        self.cmd_seq = 0
        self.last = None  # (t, x1, x2) of the last delivered sample, for the velocities
        self.answer_ns = 0  # sample time of the last delivered sample
        self.heard = time.monotonic()
        self.counters = dict(packets=0, lost=0, duplicate_or_late=0, malformed=0, target_faults=0)
        self.counters.update(foreign=0, implausible=0, unauthenticated=0)
        self.last_t_ns = None  # sample time of the last accepted state
        self.refused = 0  # refused since the last accepted state
        self.refusal = ""  # why the last one was refused
        self.queue: collections.deque = collections.deque()
        self.target_fault = False

    def _send(self, force: float, enable: bool) -> None:
        self.cmd_seq += 1
        try:
            packet = pack_command(self.cmd_seq, self.answer_ns, force * self.gain, enable, self.key)
            self.sock.sendto(packet, self.target)
        except OSError:
            self.counters["send_errors"] = self.counters.get("send_errors", 0) + 1

    def on_activate(self) -> None:
        self.heard = time.monotonic()
        self._send(0.0, True)

    def on_deactivate(self) -> None:
        for _ in range(3):  # UDP: say it more than once
            self._send(0.0, False)

    def on_shutdown(self) -> None:
        self.sock.close()

    def on_write(self, force: float) -> None:
        self._send(force, True)

    def _drain(self) -> None:
        """Take every packet waiting on the socket; queue the acceptable states in sequence order."""
        while True:
            try:
                data, sender = self.sock.recvfrom(2048)
            except (BlockingIOError, OSError):
                return
            if sender != self.target:
                self._refuse("foreign", f"a datagram from {sender[0]}:{sender[1]}, not the target")
                continue
            packet = unpack_state(data, self.key)
            if packet is False:
                self._refuse("unauthenticated", "a datagram without a valid authentication tag (udp_key_file)")
                continue
            if packet is None:
                self.counters["malformed"] += 1
                continue
            flags, seq, t_ns, e1, e2, applied, _cmd_seq = packet
            self.counters["packets"] += 1
            ahead = 1
            if self.seq is not None:
                ahead = (seq - self.seq) & 0xFFFFFFFF
                if ahead == 0 or ahead >= 0x80000000:
                    self.counters["duplicate_or_late"] += 1
                    continue
            why = self._implausible(ahead, t_ns, e1, e2, applied)
            if why:
                self._refuse("implausible", why)
                continue
            if self.seq is not None:
                self.counters["lost"] += ahead - 1
            self.seq = seq
            self.last_t_ns = t_ns
            self.refused = 0
            self.heard = time.monotonic()
            self.queue.append((flags, t_ns, e1, e2, applied))

    def _refuse(self, counter: str, why: str) -> None:
        self.counters[counter] += 1
        self.refused += 1
        self.refusal = why

    def _implausible(self, ahead: int, t_ns: int, e1: int, e2: int, applied: float) -> str:
        """Why a state packet cannot be the target's next sample ("" if it can)."""
        if ahead > self.window:
            return f"a sequence jump of {ahead} (at most {self.window} plausible)"
        if not 0 <= t_ns < MAX_T_NS:
            return f"sample time {t_ns} ns out of range"
        if self.last_t_ns is not None:
            expected = self.last_t_ns + ahead * self.h_ns
            if abs(t_ns - expected) > self.h_ns // 4:
                return f"sample time {t_ns} ns, expected {expected} ns"
        for name, counts in (("x1", e1), ("x2", e2)):
            if abs(counts / self.counts_per_meter) > self.max_position:
                return f"{name} = {counts / self.counts_per_meter:.4g} m beyond udp_max_position"
        force = applied / self.gain
        if not (math.isfinite(force) and abs(force) <= self.max_force):
            return f"applied force {force} N"
        return ""

    def on_read(self, timeout: float) -> Sample | None:
        self._drain()
        if not self.queue and timeout > 0:
            select.select([self.sock], [], [], timeout)
            self._drain()
        if not self.queue:
            if time.monotonic() - self.heard > self.timeout:
                where = f"{self.target[0]}:{self.target[1]}"
                if self.refused:
                    raise DriverError(
                        f"driver udp: no acceptable state from {where} for {self.timeout} s: "
                        f"{self.refused} refused (the last: {self.refusal})"
                    )
                raise DriverError(f"driver udp: no packet from {where} for {self.timeout} s")
            return None
        return self._deliver(self.queue.popleft())

    def on_read_inactive(self) -> Sample | None:
        """The newest state the target sent while the actuator is not enabled (the target applies zero force and
        may keep sending: the reference target does after a deactivation, and sends nothing before the first
        enabling command). Every waiting state is taken in order (velocities, counters); silence is no fault
        here: nothing is actuated (``udp_timeout`` applies while active)."""
        self._drain()
        newest = None
        while self.queue:
            newest = self._deliver(self.queue.popleft())
        return newest

    def _deliver(self, entry) -> Sample:
        flags, t_ns, e1, e2, applied = entry
        if flags & FLAG_FAULT and not self.target_fault:
            self.counters["target_faults"] += 1
        self.target_fault = bool(flags & FLAG_FAULT)
        t = t_ns * 1e-9
        x1, x2 = e1 / self.counts_per_meter, e2 / self.counts_per_meter
        v1 = v2 = 0.0
        if self.last is not None and t > self.last[0]:
            dt = t - self.last[0]
            v1, v2 = (x1 - self.last[1]) / dt, (x2 - self.last[2]) / dt
        self.last = (t, x1, x2)
        self.answer_ns = t_ns
        force = applied / self.gain if self.gain else math.nan
        return Sample(t, CartState(x1, v1, x2, v2), force)
