"""Benchmark of recording and analysis: recorder throughput without loss, analysis time, bag size.

1. Recorder throughput: this process publishes JointState-sized messages (the graph's
   state, 132 bytes of CDR) for a few seconds per case (:data:`CASES`: rate, publisher
   history depth, number of topics) to a ``recorder_node`` process; the messages in the
   bag are counted against those sent. Publishers are reliable and TRANSIENT_LOCAL, as in
   the graph. Also the BagWriter alone (no ROS), for the ceiling the file format sets.
2. Analysis of a 20 s recording (bags/section6 unless --bag): ``avc analyze`` as a new
   process, several times, and the in-process breakdown (read, series and metrics, figures).
3. Size of that recording on disk, and rewritten with each compression.

One run on a noisy machine: read ratios and distributions, not absolute times. Prints a
table and writes bench/results/recording_bench.json.

    .venv/bin/python bench/recording_bench.py [--seconds 3] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from avc_ros.net.domains import ensure_session_domain  # noqa: E402

ensure_session_domain()  # a ROS domain of this benchmark's own, unless ROS_DOMAIN_ID is set

from avc_ros import bag  # noqa: E402
from avc_ros.app.graph import cpu_seconds, graph_environment  # noqa: E402

TOPIC = "/bench/state"
#: (total msg/s or 0 = as fast as this process publishes, publisher history depth, topics). Depth 2000 is the
#: graph's publisher QoS: 1.8 s of history at the graph's 1131 Hz per topic, but only 0.1 s at 20k msg/s on one
#: topic, which is then the window in which DDS must repair a lost packet.
CASES = [
    (5000, 2000, 1),
    (10000, 2000, 1),
    (20000, 2000, 1),
    (20000, 2000, 5),
    (20000, 20000, 1),
    (40000, 20000, 1),
    (0, 20000, 1),
]


def _state_bytes(k: int) -> bytes:
    from avc_ros.core.state import CartState
    from avc_ros.nodes import messages

    sec, nsec = messages.stamp_of_ns(k * 884_000)
    return messages.encode_state(sec, nsec, CartState(1e-3 * k, 0.1, 2e-3, 0.2), 1.0)


def recorder_case(index: int, rate: float, depth: int, n_topics: int, seconds: float, work: Path) -> dict:
    """Publish ``rate`` msg/s in all (0 = as fast as possible) round-robin on ``n_topics`` topics, from
    publishers of history ``depth``, for ``seconds``; count what was recorded."""
    import rclpy
    from sensor_msgs.msg import JointState

    from avc_ros.nodes.process import ack_timeout
    from avc_ros.nodes.qos import stream_qos

    out = work / f"rec-{index}"
    topics = [f"{TOPIC}{i}" for i in range(n_topics)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "avc_ros.nodes.recorder_node", "--ros-args", "-p", f"output:={out}",
         "-p", f"topics:={','.join(topics)}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=graph_environment(), cwd=ROOT,
    )  # fmt: skip
    rclpy.init()
    node = rclpy.create_node("recording_bench")
    pubs = [node.create_publisher(JointState, t, stream_qos(depth, transient_local=True)) for t in topics]
    try:
        deadline = time.monotonic() + 30
        while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        payload = [_state_bytes(k) for k in range(1000)]
        cpu0 = cpu_seconds(proc.pid)
        sent = 0
        start = time.perf_counter()
        end = start + seconds
        while True:
            now = time.perf_counter()
            if now >= end:
                break
            due = int((now - start) * rate) + 1 if rate else sent + 100
            while sent < due:
                pubs[sent % n_topics].publish(payload[sent % 1000])
                sent += 1
            if rate:
                time.sleep(0.0005)
        elapsed = time.perf_counter() - start
        for p in pubs:
            p.wait_for_all_acked(ack_timeout())
        time.sleep(1.0)
        cpu1 = cpu_seconds(proc.pid)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        proc.send_signal(2)
        proc.wait(timeout=30)
    if proc.returncode != 0:
        raise SystemExit(f"recorder_node exited with status {proc.returncode}")
    rec = bag.read_recording(out)
    recorded = sum(len(rec.messages.get(t, [])) for t in topics)
    return {
        "target_rate": rate or None,
        "publisher_depth": depth,
        "topics": n_topics,
        "sent": sent,
        "achieved_rate": sent / elapsed,
        "recorded": recorded,
        "lost": sent - recorded,
        "recorder_cpu_fraction": (cpu1 - cpu0) / elapsed if cpu0 is not None and cpu1 is not None else None,
    }


def writer_only(n: int, work: Path) -> dict:
    """BagWriter alone: messages per second it writes (zstd), no ROS."""
    payload = [_state_bytes(k) for k in range(1000)]
    with bag.BagWriter(work / "writer-only") as w:
        topic = w.add_topic(TOPIC, "sensor_msgs/msg/JointState")
        start = time.perf_counter()
        for k in range(n):
            w.write(topic, 1_000_000_000 + k * 884_000, payload[k % 1000])
    return {"messages": n, "messages_per_s": n / (time.perf_counter() - start)}


#: The code before the analysis was made fast (issue 15): the baseline ``avc analyze`` is timed beside this one.
BASELINE = "91b0175"


def _baseline_tree(rev: str, work: Path) -> Path | None:
    """The avc_ros package of ``rev`` unpacked into ``work`` (git archive), or None where git cannot."""
    dst = work / "baseline"
    dst.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "avc_ros"], capture_output=True)
    if archive.returncode:
        return None
    subprocess.run(["tar", "-x", "-C", str(dst)], input=archive.stdout, check=True)
    return dst


def _analyze_wall(tree: Path, path: Path, out: Path) -> float:
    env = {**graph_environment(), "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "avc_ros", "analyze", str(path), "--out", str(out)],
        capture_output=True, text=True, env=env, cwd=tree,
    )  # fmt: skip
    wall = time.perf_counter() - start
    if r.returncode:
        raise SystemExit(f"avc analyze ({tree}) failed: {r.stderr}")
    return wall


def analysis_times(path: Path, repeats: int, work: Path, baseline: str = BASELINE) -> dict:
    """``avc analyze`` as a new process ``repeats`` times, alternating with the ``baseline`` revision's (the
    same bag, the same machine, the same minutes), and one in-process breakdown."""
    path = path.resolve()
    old_tree = _baseline_tree(baseline, work)
    walls, old_walls = [], []
    for i in range(repeats):
        walls.append(_analyze_wall(ROOT, path, work / f"analyze-{i}"))
        if old_tree is not None:
            old_walls.append(_analyze_wall(old_tree, path, work / f"analyze-old-{i}"))
    from avc_ros.analysis import analyze as analysis
    from avc_ros.analysis import plotting
    from avc_ros.bag import summary

    laps = {}
    t = time.perf_counter()
    rec = summary.read(path, topics=analysis.ANALYSIS_TOPICS)
    laps["read"] = time.perf_counter() - t
    t = time.perf_counter()
    series = analysis.load_series(rec)
    cfg, _ = analysis.config_of(rec)
    metrics, _ = analysis.metrics_of(series, cfg)
    laps["series_and_metrics"] = time.perf_counter() - t
    t = time.perf_counter()
    series["reference"] = analysis.reference_of(series["t"], cfg.section("controller_node"))
    plant = cfg.simulated_plant()  # the truth of a simulated plant, the far end's of a udp run
    plotting.figure4(series, work / "fig4.png", plant["disturbance_frequency"], plant["disturbance_amplitude"])
    plotting.identification_error(
        series, work / "ide.png", plant["disturbance_frequency"], plant["disturbance_amplitude"], 0.0
    )
    plotting.latency_histogram(analysis.recorded_latency(rec), work / "lat.png")
    laps["figures"] = time.perf_counter() - t
    messages = sum(len(m) for m in rec.messages.values())
    return {
        "bag": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
        "recorded_seconds": metrics["duration"],
        "messages": messages,
        "avc_analyze_seconds": walls,
        "avc_analyze_median": statistics.median(walls),
        "baseline": baseline if old_walls else None,
        "baseline_avc_analyze_seconds": old_walls,
        "baseline_avc_analyze_median": statistics.median(old_walls) if old_walls else None,
        "recording_over_analysis": metrics["duration"] / statistics.median(walls),
        "in_process": laps,
    }


def sizes(path: Path, work: Path) -> dict:
    rec = bag.read_recording(path)
    duration = max(r[0] for m in rec.messages.values() for r in m) - min(r[0] for m in rec.messages.values() for r in m)
    raw = sum(len(d) for m in rec.messages.values() for _, _, d in m)
    out = {"payload_bytes": raw, "bag_bytes": {}}
    out["bag_bytes"]["as shipped"] = sum(f.stat().st_size for f in Path(path).iterdir())
    for comp in ("none", "lz4", "zstd"):
        dst = work / f"size-{comp}"
        bag.write_copy(rec, dst, comp)
        out["bag_bytes"][comp] = sum(f.stat().st_size for f in dst.iterdir())
    out["recorded_wall_seconds"] = duration * 1e-9
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="publishing time per rate")
    ap.add_argument("--repeats", type=int, default=5, help="avc analyze runs")
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "section6")
    ap.add_argument("--baseline", default=BASELINE, help="git revision whose avc analyze is timed alongside")
    ap.add_argument("--analysis-only", action="store_true", help="skip the recorder and size parts")
    args = ap.parse_args()
    from rich.console import Console
    from rich.table import Table

    console = Console(width=120)
    result: dict = {}
    with tempfile.TemporaryDirectory(prefix="avc-recording-bench-") as tmp:
        work = Path(tmp)
        result["recorder"] = []
        for i, (rate, depth, n_topics) in enumerate([] if args.analysis_only else CASES):
            print(f"recorder at {rate or 'max'} msg/s, depth {depth}, {n_topics} topic(s) ...", flush=True)
            result["recorder"].append(recorder_case(i, rate, depth, n_topics, args.seconds, work))
        result["writer_only"] = writer_only(200_000 if not args.analysis_only else 1000, work)
        print("analysis ...", flush=True)
        result["analysis"] = analysis_times(args.bag, args.repeats, work, args.baseline)
        result["size"] = sizes(args.bag, work)

    t = Table(title=f"recorder: JointState (132 B), reliable, {args.seconds:g} s per case")
    for col in ("target msg/s", "publisher depth", "topics", "achieved msg/s", "sent", "recorded", "lost", "rec. CPU"):
        t.add_column(col, justify="right")
    for r in result["recorder"]:
        cpu = r["recorder_cpu_fraction"]
        t.add_row(
            f"{r['target_rate']:.0f}" if r["target_rate"] else "max",
            str(r["publisher_depth"]),
            str(r["topics"]),
            f"{r['achieved_rate']:.0f}",
            str(r["sent"]),
            str(r["recorded"]),
            str(r["lost"]),
            "-" if cpu is None else f"{cpu:.0%}",
        )
    console.print(t)
    lossless = [r["achieved_rate"] for r in result["recorder"] if r["lost"] == 0]
    result["sustained_lossless_msgs_per_s"] = max(lossless) if lossless else None
    console.print(
        f"highest rate recorded with zero loss: {result['sustained_lossless_msgs_per_s'] or 0:.0f} msg/s "
        f"(target 20000); BagWriter alone: {result['writer_only']['messages_per_s']:.0f} msg/s"
    )
    a = result["analysis"]
    walls = a["avc_analyze_seconds"]
    console.print(
        f"avc analyze of {a['bag']} ({a['recorded_seconds']:.0f} s, {a['messages']} messages), {len(walls)} runs: "
        f"median {a['avc_analyze_median']:.2f} s, min {min(walls):.2f}, max {max(walls):.2f} "
        f"(target 1.5 s); {a['recording_over_analysis']:.1f}x faster than the recording"
    )
    if a["baseline_avc_analyze_median"] is not None:
        old = a["baseline_avc_analyze_seconds"]
        console.print(
            f"  before (revision {a['baseline']}), runs interleaved: median {a['baseline_avc_analyze_median']:.2f} s, "
            f"min {min(old):.2f}, max {max(old):.2f}; ratio of the medians "
            f"{a['avc_analyze_median'] / a['baseline_avc_analyze_median']:.2f}"
        )
    console.print(
        "  in process: " + ", ".join(f"{k} {v:.2f} s" for k, v in a["in_process"].items()) + " (plus start-up)"
    )
    s = result["size"]
    console.print(
        f"size: payload {s['payload_bytes'] / 1e6:.2f} MB; bag "
        + ", ".join(f"{k} {v / 1e6:.2f} MB" for k, v in s["bag_bytes"].items())
    )
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "recording_bench.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out / 'recording_bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
