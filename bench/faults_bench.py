"""The attack list of issue 13 in one go: each attack, what must happen, what happened, pass or fail.

Attacks on the host loop, the codec, the udp driver, the reference target, the identifier and the
parameter files run in this process (no ROS); ``--graph`` adds one ``avc run`` attacked by a rogue
command publisher with a travel fault latched; ``--conformance N`` runs every conformance check N times
against the reference target without and with 5 % loss. Prints a table and writes
bench/results/faults_bench.json. Exit status 1 if any attack did not hold.

    .venv/bin/python bench/faults_bench.py [--graph] [--conformance 20]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from avc_ros.net.domains import ensure_session_domain  # noqa: E402

ensure_session_domain()  # a ROS domain of this benchmark's own, unless ROS_DOMAIN_ID is set
sys.path.insert(0, str(ROOT / "test"))

from helpers import env, free_ports  # noqa: E402  (test/helpers.py)

from avc_ros import stamps  # noqa: E402
from avc_ros.checks import conformance  # noqa: E402
from avc_ros.config import load_config  # noqa: E402
from avc_ros.drivers import udp  # noqa: E402
from avc_ros.drivers.ecp_target import EcpTarget  # noqa: E402
from avc_ros.drivers.host import HostLoop  # noqa: E402
from avc_ros.drivers.safety import SafetyLimits  # noqa: E402
from avc_ros.drivers.sim import SimDriver  # noqa: E402
from avc_ros.stamps import ns_of_time  # noqa: E402

COUNTS = "plant_node.encoder_counts_per_meter=226630.0"
ROWS: list[tuple[str, str, str, bool]] = []


def row(attack: str, expected: str, observed: str, ok: bool) -> None:
    ROWS.append((attack, expected, observed, bool(ok)))


def plant(*overrides: str) -> dict:
    return load_config(None, list(overrides)).simulated_plant()  # the section, and the simulated bench's keys


def sim_host(*overrides: str, **limits) -> HostLoop:
    base = dict(force_limit=50.0, slew_limit=0.0, x1_limit=0.0, x2_limit=0.0, command_timeout=0.01)
    d = SimDriver()
    d.configure(plant(*overrides))
    d.activate()
    host = HostLoop(d, SafetyLimits(**{**base, **limits}))
    host.observe(d.read(0.0))
    return host


def advance(host: HostLoop) -> float:
    u = host.step()
    host.observe(host.driver.read(0.0))
    return u


# -- the attacks -----------------------------------------------------------------------------------------
def watchdog() -> None:
    host = sim_host()
    verdict = host.command(11.6, ns_of_time(host.sample.t + 3000.0))
    forces = [advance(host) for _ in range(300)]
    row(
        "command stamped +3000 s (13.1)",
        "refused, counted; zero force",
        f"{verdict}; ahead_commands {host.counts['ahead_commands']}; max force {max(forces)} N",
        verdict == "ahead" and max(forces) == 0.0,
    )
    host.command(3.0, host.sample_ns)
    n = 0
    while advance(host) == 3.0:
        n += 1
    row(
        "controller stops after one command (13.1)",
        "held while <= 10 ms old (plant time), then zero",
        f"held {n} samples = {n * host.driver.sample_period * 1e3:.2f} ms, then zero",
        n == math.floor(0.01 / host.driver.sample_period) + 1,  # ages 0, h, ..., <= 10 ms
    )


def stamp_ahead() -> None:
    gate = stamps.StampGate()
    h = 884_000
    verdicts = [gate.classify(k * h) for k in range(3)] + [gate.classify(2 * h + 1000 * 10**9)]
    verdicts += [gate.classify(k * h) for k in range(3, 10)]
    taken = verdicts.count("new")
    row(
        "state stamped +1000 s to controller/identifier (13.2)",
        "refused and counted; later states taken",
        f"ahead {gate.counts['ahead']}; {taken} of 10 real states taken (graph test: test_faults.py)",
        gate.counts["ahead"] == 1 and taken == 10,
    )


def wrong_frame() -> None:
    from rclpy.serialization import serialize_message

    from avc_ros.nodes import messages as m

    verdict = m.read_force(serialize_message(m.wrench(m.to_stamp(0.0), 40.0, "world")))
    row("40 N command in frame 'world' (13.3)", "rejected, counted", str(verdict), isinstance(verdict, str))


def udp_spoof() -> None:
    local, target = free_ports()
    p = plant(
        "plant_node.driver=udp", COUNTS, f"plant_node.udp_local_port={local}", f"plant_node.udp_target_port={target}"
    )
    d = udp.UdpDriver()
    d.configure(p)
    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", target))
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    host, h = ("127.0.0.1", local), 884_000
    try:
        d.activate()
        fake.sendto(udp.pack_state(1, h, 0, 0, 0.0, 0), host)
        d.read(0.5)
        attacks = [
            ("another sender", spoof, 2, 2 * h, 0, 0.0),
            ("seq 2^31 ahead", fake, 2**31, 2 * h, 0, 0.0),
            ("huge time", fake, 2, 2**62, 0, 0.0),
            ("9475 m", fake, 2, 2 * h, 9475 * 226630, 0.0),
            ("NaN effort", fake, 2, 2 * h, 0, math.nan),
        ]
        for what, sock, seq, t_ns, e1, applied in attacks:
            sock.sendto(udp.pack_state(seq, t_ns, e1, 0, applied, 0), host)
            time.sleep(0.01)
            s = d.read(0.02)
            row(
                f"udp state: {what} (13.5)",
                "refused, counted",
                f"delivered: {s is not None}; foreign {d.counters['foreign']}, implausible {d.counters['implausible']}",
                s is None,
            )
    finally:
        d.shutdown()
        fake.close()
        spoof.close()


def forged_target() -> None:
    host_port, port = free_ports()
    target = EcpTarget(plant("plant_node.driver=udp", COUNTS), port, host_port)
    hs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hs.bind(("127.0.0.1", host_port))
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hs.sendto(udp.pack_command(1, 0, 0.0), ("127.0.0.1", port))
    runner = threading.Thread(target=target.run, args=(0.5,))
    runner.start()
    for seq in range(2, 40):
        forger.sendto(udp.pack_command(10_000 + seq, 0, 50.0), ("127.0.0.1", port))
        hs.sendto(udp.pack_command(seq, 0, 0.0), ("127.0.0.1", port))
        time.sleep(0.002)
    runner.join(timeout=10)
    hs.close()
    forger.close()
    st = target.stats
    row(
        "forged 50 N commands to avc ecp-target (13.6)",
        "ignored: zero force on every sample",
        f"{st.foreign_commands} foreign refused; {st.zero_force_samples}/{st.samples} samples at 0 N",
        st.zero_force_samples == st.samples and st.foreign_commands > 0,
    )


def travel_brake() -> None:
    peaks = {}
    for brake in (0.0, 500.0):
        host = sim_host("plant_node.x1_limit=0.005", f"plant_node.sim_travel_brake={brake}", x1_limit=0.005)
        peak = 0.0
        for _ in range(int(1.0 / host.driver.sample_period)):
            host.command(20.0, host.sample_ns)
            advance(host)
            peak = max(peak, abs(host.sample.x1))
        peaks[brake] = peak
    row(
        "travel limit 5 mm under 20 N (13.8)",
        "zero force (default: carts coast); sim brake option limits it",
        f"peak x1 {peaks[0.0] * 1e3:.1f} mm without brake, {peaks[500.0] * 1e3:.1f} mm with 500 N s/m",
        peaks[500.0] < peaks[0.0],
    )


def disturbance() -> None:
    from avc_ros.offline.scenarios import run_sim

    for label, overrides in (
        ("F0 = 0", ["plant_node.disturbance_amplitude=0"]),
        ("k1 = 1100, restart_period = 1", ["plant_node.k1=1100", "identifier_node.restart_period=1"]),
    ):
        try:
            _, result, _ = run_sim(load_config(None, overrides), 2.0)
            observed, ok = f"ran to t = {result.series['t'][-1]:.3f} s, stage {result.estimator.status().stage}", True
        except RecursionError as e:  # the defect
            observed, ok = f"RecursionError: {e}", False
        row(f"avc sim with {label} (13.13)", "runs to the end", observed, ok)
    overrides = ["plant_node.disturbance_amplitude=0", "plant_node.position_noise_std=2e-6"]
    _, result, _ = run_sim(load_config(None, [*overrides, "identifier_node.restart_period=0.35"]), 1.5)
    est = result.estimator
    row(
        "F0 = 0 with 2 um position noise (13.13)",
        "no omega latched; no feed-forward",
        f"latched {est.status().latched}; no_disturbance {est.counters['no_disturbance']}",
        est.status().latched is None,
    )


def bad_files() -> None:
    from avc_ros.app import cli

    cases = [
        ("binary parameter file", bytes(range(256)), ["sim"]),
        ("YAML nested 5000 deep", ("a: " + "[" * 5000 + "]" * 5000).encode(), ["sim"]),
        ("sample_period 1e-300", b"/**:\n  ros__parameters:\n    sample_period: 1.0e-300\n", ["sim"]),
        ("msd sample_period 1e-300", b"msd:\n  ros__parameters:\n    sample_period: 1.0e-300\n", ["identify-msd"]),
        ("udp_target_port 99999", b"plant_node:\n  ros__parameters:\n    driver: udp\n    udp_target_port: 99999\n",
         ["ecp-target"]),
    ]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for label, content, args in cases:
            f = Path(tmp) / "bad.yaml"
            f.write_bytes(content)
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                status = cli.main([*args, "--params-file", str(f), "--out", str(Path(tmp) / "out")])
            lines = err.getvalue().strip().splitlines()
            said = lines[-1].split(": ", 2)[-1] if lines else ""
            row(f"{label} (13.18)", "one line, exit 2", f"exit {status}: {said}", status == 2 and len(lines) == 1)


def runtime_limits() -> None:
    """Issue 30.1: the plant's safety limits set at run time through its parameter service (a plant in this
    process, not spun: the sets are what its set_parameters service does with a request)."""
    import rclpy
    from rclpy.parameter import Parameter

    from avc_ros.nodes.plant_node import PlantNode

    rclpy.init(args=["faults_bench", "--ros-args", "-p", "autostart:=false"])
    try:
        plant = PlantNode()
        loosen = dict(force_limit=1e308, slew_limit=1e308, command_timeout=1e308, x1_limit=0.0, x2_limit=0.0)
        results = {k: plant.set_parameters([Parameter(k, value=v)])[0] for k, v in loosen.items()}
        refused = [k for k, r in results.items() if not r.successful and "looser than the start-up" in r.reason]
        kept = plant.host.safety.limits
        tightened = plant.set_parameters([Parameter("force_limit", value=10.0)])[0].successful
        in_force = plant.host.safety.limits
        plant.destroy_node()
    finally:
        rclpy.shutdown()
    row(
        "safety limits loosened at run time: 1e308 N, N/s, s; travel limits 0 (30.1)",
        "refused, naming the start-up limit",
        f"{len(refused)} of {len(loosen)} refused; in force: {kept.force_limit} N, x1 {kept.x1_limit} m",
        len(refused) == len(loosen) and (kept.force_limit, kept.x1_limit) == (50.0, 0.05),
    )
    row(
        "force_limit tightened at run time to 10 N (30.1)",
        "taken (recorded on /parameter_events, listed in parameter_changes)",
        f"successful {tightened}; in force {in_force.force_limit} N",
        tightened and in_force.force_limit == 10.0,
    )


def analysis_chunk_crc() -> None:
    """Issue 30.3: a chunk whose bytes are flipped but still decompress and parse; avc analyze must check its CRC."""
    from test_bag_faults import _chunks, _small_bag
    from test_bag_hazards import _flip_keeping_the_chunk_readable

    from avc_ros.app import cli

    for compression in ("none", "zstd"):
        with tempfile.TemporaryDirectory() as tmp:
            f = _small_bag(Path(tmp) / "b", n=3000, compression=compression, commands=True)
            data = bytearray(f.read_bytes())
            chunks = _chunks(f)
            _flip_keeping_the_chunk_readable(data, chunks[len(chunks) // 2])
            f.write_bytes(bytes(data))
            err, out = io.StringIO(), io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                status = cli.main(["analyze", str(Path(tmp) / "b"), "--out", str(Path(tmp) / "a"), "--no-figures"])
            said = [line for line in err.getvalue().splitlines() if "damaged" in line]
            lost = said[0].split("; ")[-1].split(" (")[0] if said else "no damage reported"
            row(
                f"avc analyze, a {compression} chunk with 16 bytes flipped (30.3)",
                "CRC mismatch reported, chunk left out, exit 0",
                f"exit {status}: {lost}",
                status == 0 and bool(said) and "CRC mismatch" in said[0],
            )


def _cli(*argv) -> tuple[int, str]:
    """``avc ARGV`` in this process: (exit status, stderr)."""
    from avc_ros.app import cli

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = cli.main([str(a) for a in argv])
    return status, err.getvalue()


def split_bag() -> None:
    """Issue 30.13: a bag split over NAME_0.mcap and NAME_1.mcap, read whole; a missing file named."""
    from test_bag_hazards import _split_bag

    from avc_ros import bag

    with tempfile.TemporaryDirectory() as tmp:
        written = _split_bag(Path(tmp) / "b")
        n = sum(len(rows) for rows in bag.read_recording(Path(tmp) / "b").messages.values())
        row("bag split over two files (30.13)", f"all {len(written)} messages read", f"{n} read", n == len(written))
        (Path(tmp) / "b" / "b_1.mcap").unlink()
        status, err = _cli("analyze", Path(tmp) / "b", "--out", Path(tmp) / "a", "--no-figures")
        said = "b_1.mcap: listed in metadata.yaml" in err
        row(
            "split bag, second file missing (30.13)",
            "named, exit 0",
            f"exit {status}, named {said}",
            status == 0 and said,
        )


def fifo_bag() -> None:
    """Issue 30.16: a FIFO in place of bag.mcap (no metadata.yaml) must be refused, not read forever."""
    from test_bag_faults import _small_bag

    with tempfile.TemporaryDirectory() as tmp:
        _small_bag(Path(tmp) / "b", n=50)
        (Path(tmp) / "b" / "metadata.yaml").unlink()
        (Path(tmp) / "b" / "b.mcap").unlink()
        os.mkfifo(Path(tmp) / "b" / "b.mcap")
        bag_dir = Path(tmp) / "b"
        for argv in (("bag", "info", bag_dir), ("analyze", bag_dir, "--out", Path(tmp) / "a")):
            status, err = _cli(*argv)
            lines = err.strip().splitlines()
            said = lines[-1].split(": ", 2)[-1] if lines else ""
            row(f"FIFO for bag.mcap, avc {' '.join(argv[:2]) if argv[0] == 'bag' else argv[0]} (30.16)",
                "one line, exit 2", f"exit {status}: {said}",
                status == 2 and len(lines) == 1)  # fmt: skip


def huge_value() -> None:
    """Issue 30.16: a 10 MB bad value in a parameter file must not be echoed whole in the error line."""
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "big.yaml"
        f.write_text(f"plant_node:\n  ros__parameters:\n    m1: {'x' * 10**7}\n")
        status, err = _cli("sim", "--params-file", f, "--out", Path(tmp) / "o")
    lines = err.strip().splitlines()
    row("10 MB bad value in a parameter file (30.16)", "one line under 1100 characters, exit 2",
        f"exit {status}, {len(lines)} line(s) of {len(err)} characters",
        status == 2 and len(lines) == 1 and len(err) < 1100)  # fmt: skip


def full_disk() -> None:
    """Issue 30.16: a full disk (every write refused: RLIMIT_FSIZE 0) must leave no empty or partial file."""
    from test_bag_faults import _small_bag
    from test_bag_hazards import _complete, _limited

    with tempfile.TemporaryDirectory() as tmp:
        _small_bag(Path(tmp) / "b", n=2000, commands=True)
        cases = {
            "avc sim": ["sim", "--duration", "0.3", "--quiet", "--out", f"{tmp}/sim"],
            "avc analyze": ["analyze", f"{tmp}/b", "--out", f"{tmp}/analyze"],
            "avc bag recover": ["bag", "recover", f"{tmp}/b", "--out", f"{tmp}/recover"],
        }
        for label, argv in cases.items():
            r = _limited(0, sys.executable, "-m", "avc_ros", *argv)
            out = Path(argv[-1])
            left = sorted(out.rglob("*")) if out.exists() else []
            bad = [f"{f.name} ({f.stat().st_size} B)" for f in left if f.is_file() and not _complete(f)]
            row(f"{label} on a full disk (30.16)", "exit 2, no empty or partial file left",
                f"exit {r.returncode}, left {', '.join(bad) or 'nothing partial'}",
                r.returncode == 2 and not bad and not (label == "avc bag recover" and out.exists()))  # fmt: skip


def rogue_recorded() -> None:
    """Issue 30.5: a rogue command publisher (volatile, sensor data) that appears after the recorder subscribed."""
    from test_bag_hazards import rogue_recording

    for rogue_qos in ("volatile", "sensor_data"):
        with tempfile.TemporaryDirectory() as tmp:
            graph_sent, rogue_sent, recorded = rogue_recording(Path(tmp), rogue_qos)
        got = set(recorded)
        rogue_in = sum(d in got for d in rogue_sent)
        graph_in = sum(d in got for d in graph_sent)
        repeats = len(recorded) - len(got)
        row(f"rogue {rogue_qos} command publisher, recorded (30.5)",
            "every rogue and graph command in the bag, once",
            f"rogue {rogue_in}/{len(rogue_sent)}, graph {graph_in}/{len(graph_sent)}, {repeats} repeats",
            rogue_in == len(rogue_sent) > 0 and graph_in == len(graph_sent) and not repeats)  # fmt: skip


def recorder_stalled() -> None:
    """Issue 30.9: a lockstep run whose recorder is stopped until the loop's process has exited."""
    from test_bag_hazards import recorder_stalled_past_the_end

    with tempfile.TemporaryDirectory() as tmp:
        missed, gaps, status, _ = recorder_stalled_past_the_end(Path(tmp))
    row("recorder stalled past the loop's end, lockstep (30.9)", "every lost state reported, exit 3",
        f"exit {status}; {missed} states missing, {gaps.get('/avc/state', 0)} reported",
        status == 3 and missed > 0 and gaps.get("/avc/state") == missed)  # fmt: skip


def recorder_frozen_realtime() -> None:
    """Issue 30.9, real time: the recorder frozen (SIGSTOP) for 3 s of an 8 s default realtime run
    (bench/offloop_bench.py's stall case, the default off-loop transport)."""
    sys.path.insert(0, str(ROOT / "bench"))
    from offloop_bench import run_case

    with tempfile.TemporaryDirectory() as tmp:
        r = run_case("stall-udp", "udp", 8.0, Path(tmp), 0)
    held = r["exit_status"] == 3 and r["stale_zero_force"] == 0 and r["missed_states"] > 0
    row("recorder frozen 3 s of a realtime run (30.9)", "the loop runs on (no zero force), every lost state reported",
        f"exit {r['exit_status']}; {r['stale_zero_force']:.0f} samples at zero force; {r['missed_states']} states "
        "missing, reported", held)  # fmt: skip


def _cli_lines(args: list[str]) -> tuple[int, list[str], float]:
    """``avc ARGS`` in this process: (exit status, its stderr lines, wall time in s)."""
    from avc_ros.app import cli

    err = io.StringIO()
    start = time.monotonic()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = cli.main(args)
    return status, err.getvalue().strip().splitlines(), time.monotonic() - start


def sweep_bounds() -> None:
    """30.7: a sweep of 1e12 cases is refused; diverged cases fail with their reason, never as rows."""
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "huge.yaml"
        values = ", ".join(str(10.0 + i / 10) for i in range(1000))
        spec.write_text("sets:\n  big:\n    grid:\n" + "".join(f"      plant_node.{k}: [{values}]\n" for k in
                                                              ("m1", "k1", "c1", "k2")))  # fmt: skip
        status, lines, wall = _cli_lines(["sweep", str(spec), "--out", str(Path(tmp) / "o")])
        row("sweep grid of 1e12 cases (30.7)", "one line, exit 2, at once",
            f"exit {status} in {wall:.1f} s: {lines[-1].split(': ', 3)[-1] if lines else ''}",
            status == 2 and len(lines) == 1 and wall < 30)  # fmt: skip
        spec.write_text("duration: 0.5\nsets:\n  s:\n    cases:\n      - name: healthy\n      - name: light\n"
                        "        set: {plant_node.m1: 1.0e-12}\n      - name: stiff\n"
                        "        set: {plant_node.k1: 1.0e12}\n")  # fmt: skip
        status, lines, _ = _cli_lines(["sweep", str(spec), "--workers", "1", "--quiet", "--out", str(Path(tmp) / "o")])
        doc = json.loads((Path(tmp) / "o" / "sweep.json").read_text())
        summary = doc["sets"]["s"]["summary"]
        worst = {r["worst_case"] for k, r in summary.items() if k != "failed"}
        row("sweep cases m1 = 1e-12, k1 = 1e12 (30.7)", "failed cases with the reason; exit 1; not in the table",
            f"exit {status}; failed {summary.get('failed')}; worst cases {sorted(map(str, worst))}",
            status == 1 and summary.get("failed") == ["light", "stiff"] and worst <= {"healthy", None})  # fmt: skip
        status, lines, _ = _cli_lines(["sim", "--duration", "0.2", "--set", "plant_node.m1=1e-12",
                                       "--out", str(Path(tmp) / "sim")])  # fmt: skip
        row("avc sim --set plant_node.m1=1e-12 (30.7)", "one line, exit 1, no metrics",
            f"exit {status}: {lines[-1][:90] if lines else ''}...",
            status == 1 and len(lines) == 1 and not (Path(tmp) / "sim" / "metrics.json").exists())  # fmt: skip


def scheduler_not_dask() -> None:
    """30.10: --scheduler at an HTTP server ends with one line within the connection timeout."""
    import http.server

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "one.yaml"
        spec.write_text("duration: 0.2\nsets:\n  one: {}\n")
        args = ["sweep", str(spec), "--scheduler", f"tcp://127.0.0.1:{server.server_address[1]}", "--out", tmp]
        runner = threading.Thread(target=lambda: result.update(out=_cli_lines(args)), daemon=True)
        runner.start()
        runner.join(60)
    server.shutdown()
    server.server_close()
    status, lines, wall = result.get("out", (None, [], 60.0))
    row("avc sweep --scheduler at an HTTP server (30.10)", "one line, exit 2, within the 10 s timeout",
        f"exit {status} in {wall:.1f} s: {lines[-1].split(': ', 3)[-1] if lines else 'still waiting'}",
        status == 2 and len(lines) == 1 and wall < 30)  # fmt: skip


def durations() -> None:
    """30.11: durations past the stamps' range, or past the memory of an offline run, are refused at once."""
    with tempfile.TemporaryDirectory() as tmp:
        for label, args in (
            ("avc sim --duration 3e9", ["sim", "--duration", "3e9"]),
            ("avc run --duration 3e9", ["run", "--duration", "3e9"]),
            ("avc sim --duration 1e8", ["sim", "--duration", "1e8"]),
        ):
            status, lines, wall = _cli_lines([*args, "--out", str(Path(tmp) / "o")])
            said = lines[-1].split(": ", 2)[-1] if lines else ""
            row(f"{label} (30.11)", "one line, exit 2, at once", f"exit {status} in {wall:.1f} s: {said}",
                status == 2 and len(lines) == 1 and wall < 30)  # fmt: skip


def deep_set() -> None:
    """30.15: a --set value nested 3000 deep is one line, not a RecursionError."""
    deep = "[" * 3000 + "]" * 3000
    with tempfile.TemporaryDirectory() as tmp:
        status, lines, _ = _cli_lines(["sim", "--set", f"plant_node.m1={deep}", "--out", tmp])
    row("--set value nested 3000 deep (30.15)", "one line, exit 2",
        f"exit {status}: {lines[-1].split(': ', 2)[-1] if lines else ''}", status == 2 and len(lines) == 1)  # fmt: skip


def _avc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "avc_ros", *args], capture_output=True, text=True, env=env(),
                          cwd=ROOT, timeout=600)  # fmt: skip


def live_set() -> None:
    """30.12: --set live_node.* reaches the live node of avc run --live; a bad value is refused first."""
    from avc_ros import bag

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        r = _avc("run", "--duration", "0.5", "--out", str(out), "--live", "--live-port", "0",
                 "--set", "live_node.rate_limits=/avc/state=10")  # fmt: skip
        diag = {}
        with contextlib.suppress(Exception):
            for m in bag.read_recording(out / "bag").decode("/diagnostics"):
                for status in m.status:
                    if status.name == "avc_ros: live_node":
                        diag = {kv.key: kv.value for kv in status.values}
        limited = int(diag.get("rate_limited /avc/state", 0))
        passed = int(diag.get("forwarded /avc/state", 0)) + int(diag.get("unsubscribed /avc/state", 0))
        row("avc run --live --set live_node.rate_limits=/avc/state=10 (30.12)", "the live node limits the state",
            f"exit {r.returncode}; {passed} states passed, {limited} rate-limited",
            r.returncode == 0 and limited > 0)  # fmt: skip
        r = _avc("run", "--duration", "0.5", "--out", str(Path(tmp) / "bad"), "--live",
                 "--set", "live_node.rate_limits=abc")  # fmt: skip
        lines = r.stderr.strip().splitlines()
        row("avc run --live --set live_node.rate_limits=abc (30.12)", "one line, exit 2, nothing started",
            f"exit {r.returncode}: {lines[-1].split(': ', 2)[-1] if lines else ''}",
            r.returncode == 2 and len(lines) == 1 and not (Path(tmp) / "bad" / "bag").exists())  # fmt: skip


def startup_blame() -> None:
    """30.14: a node that fails to start is named (not plant_node), exit 2 for a user's mistake."""
    with tempfile.TemporaryDirectory() as tmp, socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = str(taken.getsockname()[1])
        for label, args in (("--live on a busy port", ["--live", "--live-port", port]),
                            ("--place identifier=nosuchns", ["--place", "identifier=nosuchns"])):  # fmt: skip
            r = _avc("run", "--duration", "0.5", "--out", str(Path(tmp) / label.split()[0][2:]), *args)
            lines = r.stderr.strip().splitlines()
            said = lines[-1].split(": ", 2)[-1][:110] if lines else ""
            row(f"avc run {label} (30.14)", "the failed node named, one line, exit 2", f"exit {r.returncode}: {said}",
                r.returncode == 2 and len(lines) == 1 and "plant_node" not in r.stderr)  # fmt: skip


def _udp_session(duration: float, *overrides: str, attack=None):
    """The udp driver against the reference target (this process) for ``duration`` s of target time, the host
    commanding 1 N on every state; ``attack(n, driver, target)`` after the n-th state: (samples, target stats)."""
    host_port, port = free_ports()
    p = plant("plant_node.driver=udp", COUNTS, f"plant_node.udp_local_port={host_port}",
              f"plant_node.udp_target_port={port}", *overrides)  # fmt: skip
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
            if s is not None:
                samples.append(s)
                if attack is not None:
                    attack(len(samples), d, target)
                d.write(1.0)
    finally:
        runner.join(10)
        d.shutdown()
    return samples, target.stats


def udp_forged_source() -> None:
    """30.8: commands from the host's own address and port (a source forger): a sequence jump is refused, and with
    udp_key_file no forged command is obeyed; the cost of the tags."""
    import statistics

    def jump(n, d, target):
        if n == 100:
            d.sock.sendto(udp.pack_command(d.cmd_seq + 100_000, d.answer_ns, 50.0), d.target)

    samples, st = _udp_session(0.5, attack=jump)
    host = sum(s.applied == 1.0 for s in samples[110:]) / max(1, len(samples[110:]))
    row("forged command seq +100,000 from the host's address (30.8)", "refused; the host keeps driving",
        f"ahead {st.ahead_commands}, stale {st.stale_commands}; host's 1 N on {host:.0%} of later samples",
        st.ahead_commands == 1 and st.stale_commands == 0 and host > 0.5)  # fmt: skip

    def forge(n, d, target):
        if n >= 100:
            d.sock.sendto(udp.pack_command(d.cmd_seq + 3, d.answer_ns, 50.0), d.target)

    plain, _ = _udp_session(0.5, attack=forge)
    with tempfile.TemporaryDirectory() as tmp:
        key = Path(tmp) / "key"
        key.write_text("0123456789abcdef0123456789abcdef\n")
        keyed, st = _udp_session(0.5, f"plant_node.udp_key_file={key}", attack=forge)
    bad = [sum(s.applied == 50.0 for s in run) for run in (plain, keyed)]
    row("forged 50 N commands from the host's address (30.8)", "with udp_key_file: none obeyed",
        f"at 50 N: {bad[0]} samples without a key, {bad[1]} with one ({st.unauthenticated_commands} refused)",
        bad[1] == 0 and st.unauthenticated_commands > 0)  # fmt: skip
    k = b"0123456789abcdef0123456789abcdef"
    state, tagged = udp.pack_state(5, 884_000, 1, 2, 1.0, 3), udp.pack_state(5, 884_000, 1, 2, 1.0, 3, key=k)

    def cost(f, n=20_000):
        runs = []
        for _ in range(5):
            t = time.perf_counter()
            for i in range(n):
                f(i)
            runs.append((time.perf_counter() - t) / n * 1e6)
        return statistics.median(runs)

    plain_us = cost(lambda i: udp.pack_command(i, i, 1.0)), cost(lambda i: udp.unpack_state(state))
    tag_us = cost(lambda i: udp.pack_command(i, i, 1.0, key=k)), cost(lambda i: udp.unpack_state(tagged, k))
    row("HMAC-SHA256 tags per packet (30.8)", "well below the 884 us sample period",
        f"command {plain_us[0]:.2f} -> {tag_us[0]:.2f} us, state {plain_us[1]:.2f} -> {tag_us[1]:.2f} us (median of 5)",
        tag_us[0] + tag_us[1] < 88.4)  # fmt: skip


def _run_beside_rogue(node_name: str, make_publish, run_args=(), rogue_first: bool = True) -> tuple[int, dict]:
    """One 2 s ``avc run`` (plus ``run_args``) with a rogue node ``node_name`` in this process: ``make_publish(node)``
    creates its publishers and returns the function a thread calls every 10 ms until the run ends. The rogue is
    created before the run (``rogue_first``: a participant that appears after a short run's nodes may be
    discovered only after it ended) or after it starts. Returns the run's exit status and its faults (name ->
    count) from metrics.json."""
    import rclpy

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "avc_ros", "run", "--duration", "2", "--out", str(out), *run_args]

        def start():
            return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT)

        run = None if rogue_first else start()
        rclpy.init()
        node = rclpy.create_node(node_name)
        publish_once = make_publish(node)
        stop = threading.Event()

        def publish():
            while not stop.is_set():
                publish_once()
                stop.wait(0.01)

        threading.Thread(target=publish, daemon=True).start()
        run = run or start()
        try:
            run.communicate(timeout=600)
        finally:
            stop.set()
            if run.poll() is None:
                run.kill()
                run.wait()
            node.destroy_node()
            rclpy.shutdown()
        try:
            faults = {f["fault"]: f["count"] for f in json.loads((out / "metrics.json").read_text())["faults"]}
        except (OSError, ValueError, KeyError):
            faults = {}
    return run.returncode, faults


def graph_attack() -> None:
    from geometry_msgs.msg import WrenchStamped

    from avc_ros import interfaces as ifc
    from avc_ros.nodes.messages import to_stamp, wrench

    def make_publish(node):
        pub = node.create_publisher(WrenchStamped, ifc.COMMAND_TOPIC, 10)
        return lambda: pub.publish(wrench(to_stamp(0.0), 50.0, ifc.FORCE_FRAME))

    status, faults = _run_beside_rogue("rogue", make_publish, ["--set", "plant_node.x1_limit=0.0001"], False)
    row(
        "avc run with a travel fault (13.7)",
        "metrics faults list; exit 3",
        f"exit {status}; travel_limit {faults.get('travel_limit')}",
        status == 3 and faults.get("travel_limit") == 1,
    )
    row(
        "rogue volatile command publisher (13.4)",
        "plant reports 2 publishers at ERROR",
        f"second_command_publisher {faults.get('second_command_publisher')}",
        faults.get("second_command_publisher") == 2,
    )


def rogue_state_publisher() -> None:
    """Issue 30.6: a second publisher of invalid states and malformed estimates during one avc run."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from avc_ros import interfaces as ifc
    from avc_ros.nodes.messages import to_stamp

    def make_publish(node):
        pub_state = node.create_publisher(JointState, ifc.STATE_TOPIC, 10)
        pub_estimate = node.create_publisher(Float64MultiArray, ifc.ESTIMATE_TOPIC, 10)
        k = [0]

        def publish_once():
            state = JointState(name=list(ifc.JOINT_NAMES), position=[math.nan] * 2, velocity=[0.0] * 2)
            state.effort, state.header.stamp = [0.0, 0.0], to_stamp(k[0] * 0.000884)
            pub_state.publish(state)
            pub_estimate.publish(Float64MultiArray(data=[1.0, 2.0]))
            k[0] += 1

        return publish_once

    status, faults = _run_beside_rogue("rogue_plant", make_publish)
    states, estimates = faults.get("second_state_publisher"), faults.get("second_estimate_publisher")
    row(
        "rogue state and estimate publisher during avc run (30.6)",
        "both counted and named, faults; exit 3",
        f"exit {status}; second_state_publisher {states}, second_estimate_publisher {estimates}",
        status == 3 and states == 2 and estimates == 2,
    )


def replay_into_run() -> None:
    """Issue 30.2: ``avc replay`` of an earlier run's bag into the domain of a running ``avc run``."""

    def cli(*args: str, **kw) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "avc_ros", *args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT, **kw)  # fmt: skip

    with tempfile.TemporaryDirectory() as tmp:
        first, second = Path(tmp) / "first", Path(tmp) / "second"
        cli("run", "--duration", "2", "--out", str(first)).communicate(timeout=600)
        run = cli("run", "--mode", "realtime", "--duration", "8", "--out", str(second))
        replays = []
        try:
            log = second / "logs" / "loop_container.log"
            for _ in range(1200):  # until the run's plant is active
                if run.poll() is not None or (log.exists() and "active: the run starts" in log.read_text()):
                    break
                time.sleep(0.05)
            refused = cli("replay", str(first / "bag"))
            replays.append(refused)
            _, refused_err = refused.communicate(timeout=120)
            asked = cli("replay", str(first / "bag"), "--into-run", "--loop")
            replays.append(asked)
            run.communicate(timeout=600)
        finally:
            for p in (*replays, run):
                if p.poll() is None:
                    p.terminate()
                    p.wait(timeout=30)
        try:
            faults = {f["fault"]: f["count"] for f in json.loads((second / "metrics.json").read_text())["faults"]}
        except (OSError, ValueError, KeyError):
            faults = {}
    row(
        "avc replay into a running avc run's domain (30.2)",
        "refused, one line, exit 2",
        f"exit {refused.returncode}: {refused_err.strip()[-90:]}",
        refused.returncode == 2 and len(refused_err.strip().splitlines()) == 1,
    )
    sources, states = faults.get("second_plant_diagnostics"), faults.get("second_state_publisher")
    row(
        "avc replay --into-run into it (30.2)",
        "the run reports the second plant and state source; exit 3",
        f"exit {run.returncode}; second_plant_diagnostics {sources}, second_state_publisher {states}",
        run.returncode == 3 and sources == 2 and states == 2,
    )


def foreign_transitions() -> None:
    """Issue 30.4: a lifecycle transition sent to the plant of a running avc run by another node."""
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from avc_ros import interfaces as ifc

    for mode, transition in (("lockstep", "deactivate"), ("realtime", "shutdown")):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "out"
            run = subprocess.Popen(
                [sys.executable, "-m", "avc_ros", "run", "--mode", mode, "--duration", "20", "--out", str(out)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
            )  # fmt: skip
            rclpy.init()
            node = rclpy.create_node("intruder")
            start = time.monotonic()
            try:
                states = []
                node.create_subscription(JointState, ifc.STATE_TOPIC, states.append, qos_profile_sensor_data)
                change = node.create_client(ChangeState, "/plant_node/change_state")
                while len(states) < 300 and run.poll() is None and time.monotonic() - start < 180:
                    rclpy.spin_once(node, timeout_sec=0.05)
                change.call_async(ChangeState.Request(transition=Transition(label=transition)))
                sent = time.monotonic()
                for _ in range(40):
                    rclpy.spin_once(node, timeout_sec=0.05)
                run.communicate(timeout=600)
                ended = time.monotonic() - sent
            finally:
                if run.poll() is None:
                    run.kill()
                    run.wait()
                node.destroy_node()
                rclpy.shutdown()
            try:
                faults = {f["fault"]: f for f in json.loads((out / "metrics.json").read_text())["faults"]}
            except (OSError, ValueError, KeyError):
                faults = {}
        detail = faults.get("foreign_transition", {}).get("detail", "")
        row(
            f"{transition} sent to a {mode} run's plant by another node (30.4)",
            "a fault naming it and its source; the run ends at once; exit 3",
            f"exit {run.returncode} {ended:.1f} s after; {detail.split('; the last: ')[-1] or 'no fault'}",
            run.returncode == 3 and "/intruder" in detail and transition in detail,
        )


def conformance_runs(n: int) -> None:
    for label, args in (("no loss", []), ("5 % drop, 0.5 ms jitter", ["--drop", "0.05", "--jitter", "0.0005"])):
        passed: dict[str, int] = {}
        failures: list[str] = []
        for i in range(n):
            host_port, port = free_ports()
            target = subprocess.Popen(
                [sys.executable, "-m", "avc_ros", "ecp-target", "--set", COUNTS,
                 "--set", f"plant_node.udp_target_port={port}", "--set", f"plant_node.udp_local_port={host_port}",
                 "--seed", str(i), *args],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env(), cwd=ROOT,
            )  # fmt: skip
            try:
                time.sleep(0.8)
                p = plant("plant_node.driver=udp", COUNTS, f"plant_node.udp_target_port={port}",
                          f"plant_node.udp_local_port={host_port}")  # fmt: skip
                checks = conformance.run_checks("udp", p)
            finally:
                target.terminate()
                target.wait(timeout=10)
            for c in checks:
                passed[c.name] = passed.get(c.name, 0) + c.passed
                if not c.passed:
                    failures.append(f"{c.name}: {c.detail}")
        for name, k in passed.items():
            row(f"conformance x{n}, {label}: {name} (13.20)", f"{n}/{n}", f"{k}/{n}", k == n)
        for f in failures[:5]:
            print("  failed:", f)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graph", action="store_true", help="also attack one avc run (rogue publisher, travel fault)")
    ap.add_argument("--conformance", type=int, default=0, metavar="N", help="run the conformance checks N times")
    args = ap.parse_args()
    for attack in (watchdog, stamp_ahead, wrong_frame, udp_spoof, forged_target, travel_brake, disturbance, bad_files):
        attack()
    runtime_limits()
    for attack in (analysis_chunk_crc, split_bag, fifo_bag, huge_value, full_disk):  # issue 30, bags, recorder
        attack()
    for attack in (sweep_bounds, scheduler_not_dask, durations, deep_set, udp_forged_source):  # issue 30, CLI, UDP
        attack()
    if args.graph:
        graph_attack()
        rogue_state_publisher()
        replay_into_run()
        foreign_transitions()
        rogue_recorded()
        recorder_stalled()
        recorder_frozen_realtime()
        live_set()
        startup_blame()
    if args.conformance:
        conformance_runs(args.conformance)
    width = max(len(r[0]) for r in ROWS)
    print(f"| {'attack':<{width}} | expected | observed | result |")
    print(f"|{'-' * (width + 2)}|---|---|---|")
    for attack, expected, observed, ok in ROWS:
        print(f"| {attack:<{width}} | {expected} | {observed} | {'pass' if ok else 'FAIL'} |")
    failed = sum(not r[3] for r in ROWS)
    print(f"{len(ROWS) - failed} of {len(ROWS)} attacks held")
    results = ROOT / "bench" / "results"
    results.mkdir(exist_ok=True)
    (results / "faults_bench.json").write_text(
        json.dumps([dict(attack=a, expected=e, observed=o, passed=p) for a, e, o, p in ROWS], indent=2) + "\n"
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
