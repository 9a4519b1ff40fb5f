"""Benchmark of the node graph: real-time loop latency per layout and scheduling, lockstep speed.

The cases of the real-time issue, all in one session so that they share the
machine's conditions: composed (plant and controller in loop_container) without
and with SCHED_FIFO, composed with SCHED_FIFO while a CPU hog (a bounded busy
loop per core, started and stopped by the bench) runs, the process layout for
comparison, and lockstep composed against the offline simulation. Prints a
table and writes bench/results/graph_bench.json. Numbers on a loaded machine are
not the targets' numbers: compare the cases with each other.

    .venv/bin/python bench/graph_bench.py [--seconds 60] [--lockstep-seconds 20] [--priority 50] [--cases a,b]

The ``-robust`` cases run issue 11's robust path on the ECP's encoders (controller_node.scheme=robust,
identifier_node.method=algebraic_ekf): what its cost per sample does to the real-time loop.

The ``-live`` cases run the live node too (``avc run --live``) with one Foxglove client subscribed to every
channel and reading (in this process, foxglove.websocket.v1): what the live view costs the loop. Compare
them side by side with their cases without it; ``--repeat N`` runs the chosen cases N times, interleaved.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from avc_ros.net.domains import ensure_session_domain  # noqa: E402

ensure_session_domain()  # a ROS domain of this benchmark's own, unless ROS_DOMAIN_ID is set

import numpy as np  # noqa: E402

from avc_ros import bag  # noqa: E402
from avc_ros.analysis import analyze as analysis  # noqa: E402
from avc_ros.app.graph import run_graph  # noqa: E402
from avc_ros.config import load_config  # noqa: E402

TARGETS = {
    "composed": "p99 <= 0.30 ms, late <= 0.01 %, max <= 1 ms",
    "composed-fifo": "p99 <= 0.25 ms, at most 1 late sample in 67,860",
    "composed-fifo-hog": "late <= 0.1 %, the recorder loses nothing",
    "composed-identifier": "reported (the identifier hosted in the loop process too, as in lockstep)",
    "composed-robust": "as composed (issue 11: the robust path's cost keeps the deadline); ECP encoders",
    "composed-fifo-robust": "as composed-fifo; ECP encoders",
    "composed-live": "late <= composed's + 0.05 % (issue 29: the live node and a client on)",
    "composed-fifo-live": "late <= composed-fifo's + 0.05 %",
    "composed-fifo-live-idle": "reported: the live node on, no client",
    "composed-fifo-live-100": "reported: the live node's default rate limit (100 Hz per topic) and a client",
    "processes": "reported",
    "lockstep-composed": ">= 5x faster than real time, = offline to 1e-9",
    "floor": "reported: two bare rclpy nodes in one process (bench/rclpy_floor.py), the machine's floor",
    "floor-fifo": "reported: the same with SCHED_FIFO",
}

#: the live node's topics (its default ``topics``)
LIVE_TOPICS = [t for t in load_config(None).section("live_node")["topics"].split(",") if t]

HOG = "import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end:\n    pass\n"


@contextlib.contextmanager
def cpu_hog(seconds: float, n: int | None = None):
    """One busy loop per core at normal priority, each ending by itself after ``seconds`` (and stopped at the
    end of the block in any case)."""
    n = n or os.cpu_count() or 1
    procs = [subprocess.Popen([sys.executable, "-c", HOG.format(seconds=seconds)]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


@contextlib.contextmanager
def hosting_identifier(on: bool):
    """The loop process hosts the identifier too, in real time as in lockstep (graph_plan.composed_nodes)."""
    from avc_ros.app import graph_plan

    before = graph_plan.COMPOSED_NODES
    if on:
        graph_plan.COMPOSED_NODES = graph_plan.COMPOSED_NODES_LOCKSTEP
    try:
        yield
    finally:
        graph_plan.COMPOSED_NODES = before


#: The robust path of issue 11 on the ECP's encoders (docs/robustness.md, "The robust path"): the controller runs the
#: observers and the flatness law, the identifier the fit and the EKF.
ROBUST = [
    "controller_node.scheme=robust",
    "identifier_node.method=algebraic_ekf",
    "plant_node.encoder_counts_per_meter=226630.0",
    "plant_node.velocity_from_positions=true",
]


class LiveClient:
    """A Foxglove client in a thread: subscribes to every channel advertised and counts the message frames."""

    def __init__(self, port: int):
        import threading

        self.port, self.frames, self.error = port, 0, None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        import asyncio

        try:
            asyncio.run(self._main())
        except Exception as e:  # noqa: BLE001 - reported in the results
            self.error = repr(e)

    async def _main(self):
        import asyncio
        import time

        import websockets

        deadline = time.monotonic() + 120
        while True:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.websocket.v1"],
                                              max_size=None)  # fmt: skip
                break
            except OSError:
                if time.monotonic() > deadline or self.stop.is_set():
                    raise
                await asyncio.sleep(0.1)
        async with ws:
            sid = 0
            while not self.stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except asyncio.TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(frame, bytes):
                    self.frames += frame[:1] == b"\x01"
                    continue
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        sid += 1
                        subs.append({"id": sid, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def case(name, mode, layout, duration, workdir, priority=0, hog=False):
    overrides = [f"all.timing_mode={mode}", f"plant_node.duration={duration}"]
    if name.endswith("-robust"):
        overrides += ROBUST
    # the -fifo cases ask for their priority; the others run at normal scheduling (realtime_priority=0, as before
    # SCHED_FIFO became the realtime default), so that each pair still compares the two
    overrides += [f"loop_container.realtime_priority={priority}", f"loop_container.lock_memory={bool(priority)}"]
    cfg = load_config(None, overrides)
    out = Path(workdir) / name
    shutil.rmtree(out, ignore_errors=True)  # (--repeat)
    timeout = 120 + 20 * duration
    live_port = free_port() if "-live" in name else None
    client = LiveClient(live_port) if live_port and not name.endswith("-idle") else None
    if name.endswith("-live-100"):
        overrides.append("live_node.rate_limits=" + ",".join(f"{t}=100" for t in LIVE_TOPICS))
        cfg = load_config(None, overrides)
    try:
        with hosting_identifier(name == "composed-identifier"), cpu_hog(timeout) if hog else contextlib.nullcontext():
            run = run_graph(cfg, out, out / "bag", timeout=timeout, layout=layout, live_port=live_port)
    finally:
        if client is not None:
            client.close()
    rec = bag.read_recording(out / "bag")
    stats = analysis.plant_statistics(rec)
    series = analysis.load_series(rec)
    metrics, _ = analysis.metrics_of(series, cfg)
    wall = run.wall_time
    loop = "loop_container" if layout == "composed" else "plant_node"
    cpu = {n: (s / wall if s is not None else None) for n, s in run.cpu_seconds.items()}
    cpu[loop] = stats["cpu_seconds"] / wall if stats.get("cpu_seconds") is not None else None
    latency = analysis.plant_latency(rec)
    container = analysis.node_statistics(rec, "loop_container") if layout == "composed" else {}
    result = {
        "case": name,
        "target": TARGETS[name],
        "mode": mode,
        "layout": layout,
        "executor": cfg.section("plant_node")["executor"],
        "realtime_priority": stats.get("realtime_priority"),
        "cpu_hog": hog,
        "sim_seconds": duration,
        "wall_seconds": wall,
        "wall_over_sim": wall / duration,
        "achieved_rate_hz": stats.get("achieved_rate_hz"),
        # the loop's own speed (start-up excluded): sample time per wall time while it ran
        "speed_over_realtime": (stats["achieved_rate_hz"] or 0) * cfg.section("plant_node")["sample_period"],
        # the exact distribution, from the plant's per-sample latencies in the bag (its diagnostics summarise a
        # histogram, within 0.25 %)
        "latency_p50_ms": 1e3 * float(np.percentile(latency, 50)),
        "latency_p99_ms": 1e3 * float(np.percentile(latency, 99)),
        "latency_max_ms": 1e3 * float(latency.max()),
        "late_commands": stats.get("late_commands"),
        "samples": stats.get("samples"),
        "late_command_fraction": stats.get("late_command_fraction"),
        "stale_zero_force": stats.get("stale_zero_force"),
        "recorded_latencies": int(len(latency)),
        "intra_process": container.get("intra_process"),
        "recording_gaps": analysis.recording_gaps(rec),
        "cpu_fraction": cpu,
        "omega_rel_err_0.2": metrics.get("omega_rel_err", {}).get("0.2"),
        "recorded_messages": sum(len(v) for v in rec.messages.values()),
    }
    if live_port is not None:
        live = analysis.node_statistics(rec, "live_node")
        result["live_client_frames"] = client.frames if client else None
        result["live_client_error"] = client.error if client else None
        result["live_node"] = {k: live.get(k) for k in ("received", "sent_to_clients", "due_to_clients", "clients")}
        cpu["live_node"] = run.cpu_seconds.get("live_node", 0) / wall if run.cpu_seconds.get("live_node") else None
    if mode == "lockstep":
        from avc_ros.offline.scenarios import run_sim

        _, offline, _ = run_sim(load_config(None), duration)
        o = offline.series
        n = min(len(o["t"]), len(series["t"]))
        result["max_abs_diff_vs_offline"] = max(
            float(np.nanmax(np.abs(series[k][:n] - o[k][:n]))) for k in ("x1", "x2", "v1", "v2", "u", "omega_e")
        )
        result["same_length_as_offline"] = len(o["t"]) == len(series["t"])
    return result


def floor_case(name, duration, priority=0):
    """The bare rclpy loop (bench/rclpy_floor.py) in a process of its own, in the same session."""
    script = Path(__file__).resolve().parent / "rclpy_floor.py"
    cmd = [sys.executable, str(script), "--seconds", str(duration), "--priority", str(priority)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120 + 2 * duration, check=True)
    floor = json.loads(r.stdout.strip().splitlines()[-1])
    return {
        "case": name,
        "target": TARGETS[name],
        "mode": "realtime",
        "layout": "bare",
        "sim_seconds": duration,
        "cpu_fraction": {"floor": floor.pop("cpu_fraction")},
        "recording_gaps": {},
        **floor,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="sample time of each real-time case (s)")
    ap.add_argument("--lockstep-seconds", type=float, default=20.0)
    ap.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority of the FIFO cases")
    ap.add_argument("--cases", default="", help="comma-separated case names, run in the bench's order (default: all)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "graph_bench.json"))
    ap.add_argument("--repeat", type=int, default=1, help="run the chosen cases this many times, interleaved")
    args = ap.parse_args()
    cases = [
        ("composed", "realtime", "composed", args.seconds, 0, False),
        ("composed-robust", "realtime", "composed", args.seconds, 0, False),
        ("composed-fifo", "realtime", "composed", args.seconds, args.priority, False),
        ("composed-fifo-robust", "realtime", "composed", args.seconds, args.priority, False),
        ("composed-fifo-hog", "realtime", "composed", args.seconds, args.priority, True),
        ("composed-identifier", "realtime", "composed", args.seconds, 0, False),
        ("composed-live", "realtime", "composed", args.seconds, 0, False),
        ("composed-fifo-live", "realtime", "composed", args.seconds, args.priority, False),
        ("composed-fifo-live-idle", "realtime", "composed", args.seconds, args.priority, False),
        ("composed-fifo-live-100", "realtime", "composed", args.seconds, args.priority, False),
        ("processes", "realtime", "processes", args.seconds, 0, False),
        ("lockstep-composed", "lockstep", "composed", args.lockstep_seconds, 0, False),
    ]
    floors = (("floor", 0), ("floor-fifo", args.priority))
    if args.cases:
        chosen = [c.strip() for c in args.cases.split(",") if c.strip()]
        unknown = sorted(set(chosen) - set(TARGETS))
        if unknown:
            ap.error(f"--cases: unknown {', '.join(unknown)}; choose from {', '.join(TARGETS)}")
        cases = [c for c in cases if c[0] in chosen]
        floors = tuple(f for f in floors if f[0] in chosen)
    if args.repeat < 1:
        ap.error(f"--repeat {args.repeat}: must be >= 1")
    cases = cases * args.repeat
    results = []
    with tempfile.TemporaryDirectory(prefix="avc-graph-bench-") as work:
        for name, mode, layout, duration, priority, hog in cases:
            print(f"running {name} ({duration:g} s of sample time) ...", flush=True)
            try:
                results.append(case(name, mode, layout, duration, work, priority, hog))
            except Exception as e:  # noqa: BLE001 - a failed case is reported, the others still run
                kept = Path(args.out).resolve().parent / f"failed-{name}"
                shutil.rmtree(kept, ignore_errors=True)
                if (Path(work) / name / "logs").exists():
                    shutil.copytree(Path(work) / name / "logs", kept)
                print(f"{name} failed: {e} (its logs: {kept})", flush=True)
                results.append({"case": name, "target": TARGETS[name], "mode": mode, "layout": layout, "error": str(e)})
        for name, priority in floors:
            print(f"running {name} ({args.seconds:g} s) ...", flush=True)
            results.append(floor_case(name, args.seconds, priority))

    from rich.console import Console
    from rich.table import Table

    table = Table(title="node graph benchmark (one run; h = 0.000884 s, 1131 Hz)")
    cols = ("case", "target", "wall/sim", "x real time", "p50 ms", "p99 ms", "max ms", "late", "gaps")
    cols += ("CPU loop/ident/rec",)
    for col in cols:
        table.add_column(col, justify="right")

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    for r in results:
        if "error" in r:
            table.add_row(r["case"], r["target"], *(["-"] * 7), "failed: " + r["error"].splitlines()[0][:40])
            continue
        if r["layout"] == "bare":
            late = f"{f(r['late_command_fraction'], '.3%')} ({r['late_commands']})"
            p50, p99, mx = (f(r[k], ".3f") for k in ("latency_p50_ms", "latency_p99_ms", "latency_max_ms"))
            cpu = f(r["cpu_fraction"]["floor"], ".0%")
            table.add_row(r["case"], r["target"], "-", "-", p50, p99, mx, late, "-", cpu)
            continue
        cpu = r["cpu_fraction"]
        loop = "loop_container" if r["layout"] == "composed" else "plant_node"
        late = f"{f(r['late_command_fraction'], '.3%')} ({f(r['late_commands'], '.0f')})"
        if r["mode"] == "lockstep":
            late = f"diff {r['max_abs_diff_vs_offline']:.1e}"
        gaps = sum(r["recording_gaps"].values()) if r["recording_gaps"] else 0
        table.add_row(
            r["case"],
            r["target"],
            f(r["wall_over_sim"], ".2f"),
            f(r["speed_over_realtime"], ".2f"),
            f(r["latency_p50_ms"], ".3f"),
            f(r["latency_p99_ms"], ".3f"),
            f(r["latency_max_ms"], ".2f"),
            late,
            str(gaps),
            "/".join(
                f(cpu.get(n), ".0%") if n in cpu else "in loop" for n in (loop, "identifier_node", "recorder_node")
            ),
        )
    Console(width=160).print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
