"""Benchmark of the node graph: real-time loop latency, lockstep speed, and the executors compared.

Runs the four processes (recorder, identifier, controller, plant) through
avc_ros.graph.run_graph, once per case, all in one session so that the cases
share the machine's conditions. Prints a table and writes
bench/results/graph_bench.json. One run on a noisy machine: compare the cases
with each other; do not read the absolute numbers as guarantees.

    .venv/bin/python bench/graph_bench.py [--realtime-seconds 60] [--lockstep-seconds 20]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from avc_ros import analysis, bag  # noqa: E402
from avc_ros.config import load_config  # noqa: E402
from avc_ros.graph import run_graph  # noqa: E402


def case(name, mode, executor, duration, workdir):
    cfg = load_config(None, [f"all.timing_mode={mode}", f"all.executor={executor}", f"plant_node.duration={duration}"])
    out = Path(workdir) / name
    run = run_graph(cfg, out, out / "bag", timeout=120 + 20 * duration)
    rec = bag.read_recording(out / "bag")
    stats = analysis.plant_statistics(rec)
    series = analysis.load_series(rec)
    metrics, _ = analysis.metrics_of(series, cfg)
    wall = run.wall_time
    cpu = {n: (s / wall if s is not None else None) for n, s in run.cpu_seconds.items()}
    cpu["plant_node"] = stats["cpu_seconds"] / wall if stats.get("cpu_seconds") is not None else None
    return {
        "case": name,
        "mode": mode,
        "executor": executor,
        "sim_seconds": duration,
        "wall_seconds": wall,
        "wall_over_sim": wall / duration,
        "achieved_rate_hz": stats.get("achieved_rate_hz"),
        "latency_p50_ms": 1e3 * stats["loop_latency_p50"],
        "latency_p99_ms": 1e3 * stats["loop_latency_p99"],
        "latency_max_ms": 1e3 * stats["loop_latency_max"],
        "late_command_fraction": stats.get("late_command_fraction"),
        "stale_zero_force": stats.get("stale_zero_force"),
        "cpu_fraction": cpu,
        "omega_rel_err_0.2": metrics.get("omega_rel_err", {}).get("0.2"),
        "tracking_err_max_steady": metrics.get("tracking_err_max_steady"),
        "recorded_messages": sum(len(v) for v in rec.messages.values()),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realtime-seconds", type=float, default=60.0)
    ap.add_argument("--lockstep-seconds", type=float, default=20.0)
    ap.add_argument("--short-seconds", type=float, default=5.0, help="duration of the single-executor cases")
    args = ap.parse_args()
    cases = [
        ("realtime-events", "realtime", "events", args.realtime_seconds),
        ("realtime-single", "realtime", "single", args.short_seconds),
        ("lockstep-events", "lockstep", "events", args.lockstep_seconds),
        ("lockstep-single", "lockstep", "single", args.short_seconds),
    ]
    results = []
    with tempfile.TemporaryDirectory(prefix="avc-graph-bench-") as work:
        for name, mode, executor, duration in cases:
            print(f"running {name} ({duration:g} s of sample time) ...", flush=True)
            results.append(case(name, mode, executor, duration, work))

    from rich.console import Console
    from rich.table import Table

    table = Table(title="node graph benchmark (one run; h = 0.000884 s, 1131 Hz)")
    cols = ("case", "wall/sim", "rate Hz", "p50 ms", "p99 ms", "max ms", "late", "CPU plant/ident/ctrl/rec")
    for col in cols:
        table.add_column(col, justify="right")

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    for r in results:
        cpu = r["cpu_fraction"]
        table.add_row(
            r["case"],
            f(r["wall_over_sim"], ".2f"),
            f(r["achieved_rate_hz"], ".0f"),
            f(r["latency_p50_ms"], ".3f"),
            f(r["latency_p99_ms"], ".3f"),
            f(r["latency_max_ms"], ".2f"),
            f(r["late_command_fraction"], ".2%"),
            "/".join(
                f(cpu.get(n), ".0%") for n in ("plant_node", "identifier_node", "controller_node", "recorder_node")
            ),
        )
    Console(width=140).print(table)
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "graph_bench.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out / 'graph_bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
