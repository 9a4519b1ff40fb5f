"""The reference real-time target: the simulated ECP plant on the far side of UDP (``avc ecp-target``).

It is the test double of the ``udp`` driver and the template for a real target
(docs/udp-protocol.md). It starts its sample clock at t = 0 on the host's first
enabling command (the driver's activation); then, every sample period, it:

1. takes the newest command packet (older sequence numbers are ignored, and so
   are numbers more than the sequence window ahead: ``udp_timeout / h + 16``,
   the driver's bound on the states' numbers; a forged jump cannot make the
   host's commands look old). Refused commands become the new base only as an
   uninterrupted run, :data:`REBASE_AFTER` samples long, consistent among
   themselves, with no command taken meanwhile: a host that lost more commands
   than the window is heard again, a forger cannot outpace a live host;
2. applies its force over the coming period, or zero force if the actuator is
   not enabled, no command arrived for ``target_timeout`` s (its own watchdog), or
   the newest command answers a state more than ``target_timeout`` s old (its
   ``t_ns`` against the target's clock: a command that waited in a queue or on
   the network is not applied as if it were fresh);
3. advances the plant one period (the core model, RK4) and quantizes the cart
   positions to encoder counts;
4. sends a state packet.

Commands are taken only from the host it is paired with: by default the
configured host address (``udp_target_host``:``udp_local_port``, where it sends
its states and from where the ``udp`` driver sends its commands); with
``pair="first"``, the address and port of the first enabling command. Any other
sender's datagrams are counted (``foreign_commands``) and ignored. With a key
(``udp_key_file``, shared with the host) every state it sends is tagged and
only commands with a valid tag are taken (the others: ``unauthenticated_commands``);
then a sender that forges the host's address and port cannot drive the actuator.

Fault injection for tests: each packet (both directions) is dropped with
probability ``drop``; state packets are delayed by ``delay`` plus a uniform
``jitter`` (which reorders them); after ``silent_after`` s the target stops
sending. Loopback only.
"""

from __future__ import annotations

import heapq
import random
import socket
import time
from dataclasses import dataclass

from ..core import scenario
from . import udp

#: samples of an uninterrupted run of refused, self-consistent commands after which they are the new base
REBASE_AFTER = 50


@dataclass
class Faults:
    drop: float = 0.0  # probability of dropping each packet, both directions
    delay: float = 0.0  # s added to every state packet
    jitter: float = 0.0  # s, uniform extra delay of each state packet (reorders them)
    silent_after: float = 0.0  # s of target time after which no state is sent; 0 = never
    seed: int = 0


@dataclass
class TargetStats:
    samples: int = 0
    sent: int = 0
    dropped_states: int = 0
    commands: int = 0
    dropped_commands: int = 0
    stale_commands: int = 0
    ahead_commands: int = 0  # refused: a sequence number beyond the window ahead of the last taken
    unauthenticated_commands: int = 0  # refused: no valid tag while a key is configured
    rebased_commands: int = 0  # times a run of refused commands became the new sequence base
    foreign_commands: int = 0
    zero_force_samples: int = 0
    late_stamped_samples: int = 0  # zero force: the newest command answers a state older than target_timeout
    overruns: int = 0


class EcpTarget:
    def __init__(
        self,
        params: dict,
        port: int,
        host_port: int,
        faults: Faults | None = None,
        target_timeout=0.05,
        pair: str = "configured",
    ):
        self.h = params["sample_period"]
        self.cpm = params["encoder_counts_per_meter"]
        self.grid_offset = params["encoder_grid_offset"]  # counts: as the sim's sensor (core.measurement.Sensor)
        if not self.cpm > 0:
            raise udp.DriverError(
                f"ecp-target: plant_node.encoder_counts_per_meter = {self.cpm!r}: the target sends encoder counts, so "
                "it must be > 0 (the ECP's: --set plant_node.encoder_counts_per_meter=226630.0)"
            )
        self.gain = params["udp_force_gain"]
        self.limit = params["force_limit"]
        self.window = udp.sequence_window(params["udp_timeout"], self.h)
        self.key = udp.load_key(params["udp_key_file"])
        self.plant = scenario.build_plant(params)
        self.faults = faults = faults or Faults()
        self.timeout = target_timeout
        self.rng = random.Random(faults.seed)
        host = params["udp_target_host"]
        self.local = udp.loopback_address(host, port, "ecp-target address")
        self.host = udp.loopback_address(host, host_port, "ecp-target host address")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(self.local)
        except OSError as e:
            self.sock.close()
            raise udp.DriverError(f"ecp-target: cannot bind {self.local[0]}:{self.local[1]}: {e.strerror}") from None
        self.sock.setblocking(False)
        if pair not in ("configured", "first"):
            raise udp.DriverError(f"ecp-target: pair = {pair!r}: expected configured or first")
        self.peer = self.host if pair == "configured" else None  # the only sender whose commands are taken
        self.stats = TargetStats()
        self.cmd_seq = None
        self.refused_run = None  # (newest seq, samples, target time) of refused commands consistent among themselves
        self.force = 0.0  # target units
        self.enabled = False
        self.cmd_time = -1.0  # target time of the newest command
        self.cmd_stamp = 0.0  # s: the sample time of the state the newest command answers (its t_ns)
        self.outbox: list = []  # (release wall time, order, bytes)

    def _receive(self, now_t: float) -> None:
        while True:
            try:
                data, sender = self.sock.recvfrom(2048)
            except (BlockingIOError, OSError):
                return
            if self.faults.drop and self.rng.random() < self.faults.drop:
                self.stats.dropped_commands += 1
                continue
            cmd = udp.unpack_command(data, self.key)
            if cmd is False:
                self.stats.unauthenticated_commands += 1
                continue
            if cmd is None:
                continue
            flags, seq, t_ns, force = cmd
            if self.peer is None and flags & udp.FLAG_ENABLE:
                self.peer = sender  # paired with the first enabling command's sender
            if sender != self.peer:
                self.stats.foreign_commands += 1
                continue
            if self.cmd_seq is not None:
                ahead = (seq - self.cmd_seq) & 0xFFFFFFFF
                stale, beyond = ahead >= 0x80000000, self.window < ahead < 0x80000000
                if (stale or beyond) and not self._rebase(seq, now_t):
                    self.stats.stale_commands += stale
                    self.stats.ahead_commands += beyond  # a forged jump: taken, the host's would look old
                    continue
            self.refused_run = None
            self.cmd_seq = seq
            self.stats.commands += 1
            self.enabled = bool(flags & udp.FLAG_ENABLE)
            self.force = force
            self.cmd_time = now_t
            self.cmd_stamp = t_ns * 1e-9

    def _rebase(self, seq: int, now_t: float) -> bool:
        """Count the refused command ``seq`` into the run of refused commands (each at most the window after the
        one before, at most one per sample); True once the run spans :data:`REBASE_AFTER` samples."""
        run = self.refused_run
        if run is not None and 0 < ((seq - run[0]) & 0xFFFFFFFF) <= self.window:
            run = (seq, run[1] + (now_t > run[2]), now_t)
        else:
            run = (seq, 1, now_t)
        self.refused_run = run
        if run[1] < REBASE_AFTER:
            return False
        self.stats.rebased_commands += 1
        return True

    def _send_due(self, wall: float) -> None:
        while self.outbox and self.outbox[0][0] <= wall:
            _, _, data = heapq.heappop(self.outbox)
            try:
                self.sock.sendto(data, self.host)
                self.stats.sent += 1
            except OSError:
                pass  # nobody listening yet: a real target does not care either

    def tick(self, k: int, wall: float) -> None:
        """Sample k -> k+1: apply the force over the period, advance, send the state of sample k+1."""
        t = k * self.h
        self._receive(t)
        fresh = self.enabled and t - self.cmd_time <= self.timeout
        if fresh and t - self.cmd_stamp > self.timeout:  # it answers a state long gone
            fresh = False
            self.stats.late_stamped_samples += 1
        u = max(-self.limit, min(self.limit, self.force / self.gain)) if fresh and self.gain else 0.0
        if u == 0.0:
            self.stats.zero_force_samples += 1
        self.plant.step(u, self.h)
        self.stats.samples += 1
        t_next = (k + 1) * self.h
        x1, _, x2, _ = self.plant.state
        packet = udp.pack_state(
            k + 1,
            int(round(t_next * 1e9)),
            int(round(x1 * self.cpm + self.grid_offset)),
            int(round(x2 * self.cpm + self.grid_offset)),
            u * self.gain,
            self.cmd_seq or 0,
            key=self.key,
        )
        f = self.faults
        if f.silent_after and t_next > f.silent_after:
            return
        if f.drop and self.rng.random() < f.drop:
            self.stats.dropped_states += 1
            return
        release = wall + f.delay + (self.rng.uniform(0.0, f.jitter) if f.jitter else 0.0)
        heapq.heappush(self.outbox, (release, k, packet))

    def run(self, duration: float, should_stop=lambda: False) -> TargetStats:
        """Wait for the host's first enabling command, then run the sample clock from t = 0 for ``duration`` s
        of target time (0 = until ``should_stop()``)."""
        while not self.enabled and not should_stop():
            time.sleep(0.001)
            self._receive(0.0)
        start = time.perf_counter()
        k = 0
        n_last = int(round(duration / self.h)) if duration > 0 else None
        try:
            while (n_last is None or k < n_last) and not should_stop():
                due = start + (k + 1) * self.h
                now = time.perf_counter()
                if now < due:
                    self._send_due(now)
                    time.sleep(min(due - now, 0.002))
                    continue
                if now - due > self.h:
                    self.stats.overruns += 1
                self.tick(k, now)
                self._send_due(now)
                k += 1
            end = time.perf_counter() + self.faults.delay + self.faults.jitter
            while self.outbox and time.perf_counter() < end + 0.01:
                self._send_due(time.perf_counter())
                time.sleep(0.0005)
        finally:
            self.sock.close()
        return self.stats
