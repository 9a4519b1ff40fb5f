"""Issue 30.8: spoofed-source UDP commands. A sender that uses the host's own address and port (here: the host's
socket itself, which is what a raw-socket forger achieves) must not lock the host out with a sequence jump, and
with a shared key (udp_key_file) cannot drive the target at all; forged states are refused the same way."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from helpers import avc, free_ports

from avc_ros.config import load_config
from avc_ros.drivers import ecp_target, udp
from avc_ros.drivers.base import DriverError
from avc_ros.drivers.ecp_target import EcpTarget

COUNTS = "plant_node.encoder_counts_per_meter=226630.0"
FORCE = 1.0  # N, the host's command on every sample
ATTACK_AT = 100  # samples


def _key(tmp_path, name="key", text="0123456789abcdef0123456789abcdef") -> str:
    f = tmp_path / name
    f.write_text(text + "\n")
    return str(f)


def _session(duration: float, *overrides: str, attack=None):
    """The udp driver against the reference target (in this process) for ``duration`` s of target time, the host
    commanding FORCE on every state; ``attack(n, driver, target)`` runs after the n-th state. Returns (samples,
    target stats, driver counters)."""
    host_port, port = free_ports()
    p = load_config(
        None,
        ["plant_node.driver=udp", COUNTS, f"plant_node.udp_local_port={host_port}",
         f"plant_node.udp_target_port={port}", *overrides],
    ).simulated_plant()  # fmt: skip
    target = EcpTarget(p, port, host_port)
    d = udp.UdpDriver()
    d.configure(p)
    runner = threading.Thread(target=target.run, args=(duration,), daemon=True)
    runner.start()
    samples = []
    try:
        d.activate()
        deadline = time.monotonic() + 30 * duration + 10
        while runner.is_alive() and time.monotonic() < deadline:
            s = d.read(0.05)
            if s is None:
                continue
            samples.append(s)
            if attack is not None:
                attack(len(samples), d, target)
            d.write(FORCE)
    finally:
        runner.join(10)
        d.shutdown()
    assert not runner.is_alive() and len(samples) > 2 * ATTACK_AT, len(samples)
    return samples, target.stats, d.counters


def _forge_command(d: udp.UdpDriver, seq: int, force: float, key: bytes | None = None) -> None:
    """A command from the host's own address and port (its socket), as a source-forging sender sends it."""
    packet = (
        udp.pack_command(seq, d.answer_ns, force) if key is None else udp.pack_command(seq, d.answer_ns, force, key=key)
    )
    d.sock.sendto(packet, d.target)


def _share(samples, force: float, start: int) -> float:
    after = samples[start:]
    return sum(1 for s in after if s.applied == force) / len(after)


def test_a_forged_sequence_jump_does_not_lock_the_host_out():
    def attack(n, d, target):
        if n == ATTACK_AT:
            _forge_command(d, d.cmd_seq + 100_000, 50.0)  # main: taken; the host's commands then all stale

    samples, stats, _ = _session(0.5, attack=attack)
    assert not any(s.applied == 50.0 for s in samples)
    # the host's force goes on being applied (main: 0 % after the jump, zero force once the target's watchdog
    # saw no command it could take; a loaded machine may zero a few samples on the watchdog)
    assert _share(samples, FORCE, ATTACK_AT + 10) > 0.5
    assert stats.ahead_commands == 1 and stats.stale_commands == 0, stats


def test_without_a_key_a_source_forger_drives_the_target_and_with_one_it_cannot(tmp_path):
    def plain_attack(n, d, target):
        if n >= ATTACK_AT:  # two ahead of the host's next number: in the window, newer than the host's
            _forge_command(d, d.cmd_seq + 3, 50.0)

    plain, stats, _ = _session(0.5, attack=plain_attack)
    assert any(s.applied == 50.0 for s in plain), "the forgery did not take: the test does not attack"
    key = _key(tmp_path)
    wrong = udp.load_key(_key(tmp_path, "other", "fedcba9876543210fedcba9876543210"))

    def forged(n, d, target):
        if n >= ATTACK_AT:
            _forge_command(d, d.cmd_seq + 3, 50.0)  # no tag
            _forge_command(d, d.cmd_seq + 4, 50.0, wrong)  # a tag of another key
            if n == ATTACK_AT:  # and a state from the target's address, the next one, x1 = 0.5 m, untagged
                forged_state = udp.pack_state(d.seq + 1, d.last_t_ns + d.h_ns, 113315, 0, 0.0, 0)
                target.sock.sendto(forged_state, d.sock.getsockname())

    samples, stats, counters = _session(0.5, f"plant_node.udp_key_file={key}", attack=forged)
    assert not any(s.applied == 50.0 for s in samples)
    assert stats.unauthenticated_commands >= 2 * (len(samples) - ATTACK_AT) - 4, stats
    assert counters["unauthenticated"] == 1 and not any(s.x1 == pytest.approx(0.5) for s in samples)
    assert _share(samples, FORCE, ATTACK_AT + 10) > 0.5  # the host, authenticated, drives it
    assert stats.commands > len(samples) // 2  # its commands are taken


def test_a_host_that_lost_more_commands_than_the_window_is_heard_again():
    def lost(n, d, target):
        if n == ATTACK_AT:
            d.cmd_seq += 10_000  # as if 10,000 commands had been lost on the way

    samples, stats, _ = _session(0.6, attack=lost)
    after = ecp_target.REBASE_AFTER
    assert stats.rebased_commands == 1 and after - 1 <= stats.ahead_commands <= after + 20, stats
    assert _share(samples, FORCE, ATTACK_AT + 3 * after) > 0.5


def test_packets_with_a_key_carry_a_tag_and_the_flag():
    key = b"k" * 16
    plain, tagged = udp.pack_command(7, 884_000, 2.5), udp.pack_command(7, 884_000, 2.5, key=key)
    assert len(plain) == udp.COMMAND.size and len(tagged) == udp.COMMAND.size + udp.TAG_SIZE == 40
    flags, seq, t_ns, force = udp.unpack_command(tagged, key)
    assert flags == udp.FLAG_ENABLE | udp.FLAG_AUTH and (seq, t_ns, force) == (7, 884_000, 2.5)
    assert udp.unpack_command(plain, key) is False and udp.unpack_command(tagged, b"x" * 16) is False
    assert udp.unpack_command(tagged) is None  # a receiver without a key: malformed
    flipped = bytearray(tagged)
    flipped[20] ^= 1  # the force
    assert udp.unpack_command(bytes(flipped), key) is False
    state = udp.pack_state(3, 2 * 884_000, 10, -10, 1.5, 7, key=key)
    assert len(state) == 52 and udp.unpack_state(state, key)[1:] == (3, 2 * 884_000, 10, -10, 1.5, 7)


@pytest.mark.slow
def test_a_missing_or_short_key_is_one_line(tmp_path):
    with pytest.raises(DriverError, match=r"udp_key_file = '.*none': cannot read the key: No such file"):
        udp.load_key(str(tmp_path / "none"))
    with pytest.raises(DriverError, match="the key has 5 bytes, at least 16 are needed"):
        udp.load_key(_key(tmp_path, "short", "12345"))
    r = avc("ecp-target", "--set", COUNTS, "--set", f"plant_node.udp_key_file={tmp_path / 'none'}", "--duration",
            "0.1", timeout=60)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "cannot read the key" in r.stderr, r.stderr


def test_a_command_that_answers_an_old_state_is_not_applied_as_if_it_were_fresh():
    """The target's watchdog looked only at when a command arrived: a command that had waited (in a socket
    queue behind a stalled host, on a slow network) and answered a state from long ago was applied as fresh
    (its force over the next samples). Now a command whose t_ns (the sample time of the state it answers) is
    more than target_timeout before the target's clock gives zero force; a fresh one is applied. The target is
    ticked by hand here, the host is a plain socket: nothing depends on the machine's timing."""
    host_port, port = free_ports()
    p = load_config(None, ["plant_node.driver=udp", COUNTS, f"plant_node.udp_local_port={host_port}"]).simulated_plant()
    target = EcpTarget(p, port, host_port, target_timeout=0.05)
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host.bind(("127.0.0.1", host_port))
    host.settimeout(5.0)
    h = p["sample_period"]
    applied = []
    try:
        for seq, (k, stamp_k) in enumerate(((0, 0), (1000, 1000), (1001, 1001 - 10), (1002, 1002 - 100), (1003, 1003))):
            host.sendto(udp.pack_command(seq + 1, round(stamp_k * h * 1e9), 3.0), ("127.0.0.1", port))
            time.sleep(0.01)  # (loopback: the datagram is there)
            target.tick(k, time.perf_counter())
            target._send_due(time.perf_counter() + 1.0)  # (the state of sample k + 1, now)
            data, _ = host.recvfrom(2048)
            applied.append(udp.unpack_state(data)[5])
    finally:
        host.close()
        target.sock.close()
    # fresh, fresh, 10 samples old (8.8 ms, within 50 ms), 100 samples old (88 ms: refused), fresh again
    assert applied == [3.0, 3.0, 3.0, 0.0, 3.0], applied
    assert target.stats.late_stamped_samples == 1 and target.stats.stale_commands == 0
