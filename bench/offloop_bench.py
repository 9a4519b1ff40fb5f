"""Benchmark of the off-loop transport (``avc run --off-loop-transport shm|udp``): what each costs the real-time
loop in normal operation, and what a recorder that freezes does to the loop with each.

Each case is a whole ``avc run --mode realtime`` with the defaults (composed layout, SCHED_FIFO as the machine
allows), run ``--repeat`` times interleaved so that both transports share the machine's conditions:

- ``normal-shm``, ``normal-udp``: ``--seconds`` s of sample time; the loop's latency (p50, p99, max, from the
  plant's per-sample latencies in the bag) and its late commands;
- ``stall-shm``, ``stall-udp``: an 8 s run whose recorder is stopped (SIGSTOP) for 3 s from 1 s after the graph
  connected; the samples the loop ran at zero force because its command was stale (the loop held up) and what
  the bag says it misses.

Prints a table of each case's median and range, and writes bench/results/offloop_bench.json with every run.
One run on a noisy machine: compare the cases with each other, not with a target's absolute numbers.

    .venv/bin/python bench/offloop_bench.py [--seconds 20] [--repeat 4]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from avc_ros.net.domains import ensure_session_domain  # noqa: E402

ensure_session_domain()  # a ROS domain of this benchmark's own, unless ROS_DOMAIN_ID is set

import numpy as np  # noqa: E402

from avc_ros import bag  # noqa: E402
from avc_ros.analysis import analyze as analysis  # noqa: E402

STALL_RUN, STALL_AT, STALL_FOR = 8.0, 1.0, 3.0  # s
RESULTS = ROOT / "bench" / "results"


def _children_with(out: Path, module: str) -> int | None:
    """The pid of the process running ``avc_ros.nodes.MODULE`` whose command line names ``out``."""
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        with contextlib.suppress(OSError):
            cmd = open(f"/proc/{pid}/cmdline").read()
            if f"avc_ros.nodes.{module}" in cmd and str(out) in cmd:
                return int(pid)
    return None


def _connected(out: Path) -> bool:
    log = out / "logs" / "loop_container.log"
    return log.exists() and "graph connected" in log.read_text(errors="replace")


def run_case(name: str, transport: str, seconds: float, work: Path, index: int) -> dict:
    out = work / f"{name}-{index}"
    stall = name.startswith("stall")
    duration = STALL_RUN if stall else seconds
    cmd = [sys.executable, "-m", "avc_ros", "run", "--mode", "realtime", "--duration", f"{duration:g}",
           "--off-loop-transport", transport, "--no-figures", "--quiet", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    stopped = None
    try:
        if stall:
            deadline = time.monotonic() + 120
            while not _connected(out) and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(STALL_AT)
            stopped = _children_with(out, "recorder_node")
            if stopped is None:
                raise RuntimeError(f"{name}: no recorder process found")
            os.kill(stopped, signal.SIGSTOP)
            try:
                time.sleep(STALL_FOR)
            finally:
                os.kill(stopped, signal.SIGCONT)
        _, stderr = proc.communicate(timeout=180 + 2 * duration)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode not in (0, 3):  # a run that failed: its logs and stderr are kept beside the results
        import shutil

        kept = RESULTS / f"offloop-failed-{name}-{index}"
        shutil.rmtree(kept, ignore_errors=True)
        if (out / "logs").exists():
            shutil.copytree(out / "logs", kept)
        kept.mkdir(parents=True, exist_ok=True)
        (kept / "avc_run.stderr").write_text(stderr)
    rec = bag.read_recording(out / "bag")
    stats = analysis.plant_statistics(rec)
    latency = analysis.plant_latency(rec)
    gaps = analysis.recording_gaps(rec)
    return {
        "case": name,
        "transport": transport,
        "run": index,
        "exit_status": proc.returncode,
        "sim_seconds": duration,
        "samples": stats.get("samples"),
        "late_commands": stats.get("late_commands"),
        "late_command_fraction": stats.get("late_command_fraction"),
        "stale_zero_force": stats.get("stale_zero_force"),
        "realtime_priority": stats.get("realtime_priority"),
        "latency_p50_ms": 1e3 * float(np.percentile(latency, 50)) if latency is not None and len(latency) else None,
        "latency_p99_ms": 1e3 * float(np.percentile(latency, 99)) if latency is not None and len(latency) else None,
        "latency_max_ms": 1e3 * float(latency.max()) if latency is not None and len(latency) else None,
        "missed_states": gaps.get("/avc/state", 0),
        "stderr_tail": stderr.strip().splitlines()[-3:],
    }


def _summary(rows: list[dict], key: str, scale: float = 1.0, fmt: str = "{:.3g}") -> str:
    vals = [r[key] * scale for r in rows if r.get(key) is not None]
    if not vals:
        return "-"
    med = float(np.median(vals))
    return f"{fmt.format(med)} ({fmt.format(min(vals))}-{fmt.format(max(vals))})"


def _commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True).stdout
    return (r.stdout.strip() or "unknown") + ("+changes" if dirty.strip() else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="sample time of each normal run (s)")
    ap.add_argument("--repeat", type=int, default=4, help="runs of each case, interleaved")
    ap.add_argument("--cases", default="normal-shm,normal-udp,stall-shm,stall-udp")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "offloop_bench.json")
    a = ap.parse_args(argv)
    known = {"normal-shm": "shm", "normal-udp": "udp", "stall-shm": "shm", "stall-udp": "udp"}
    cases = [c.strip() for c in a.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in known]
    if bad or a.repeat < 1 or not a.seconds > 0:
        ap.error(
            f"--cases {bad} / --repeat {a.repeat} / --seconds {a.seconds}: choose of {', '.join(known)}, >= 1, > 0"
        )
    rows = []
    with tempfile.TemporaryDirectory(prefix="avc-offloop-bench-") as tmp:
        for i in range(a.repeat):
            for name in cases:
                print(f"run {i + 1}/{a.repeat}: {name} ...", flush=True)
                try:
                    rows.append(run_case(name, known[name], a.seconds, Path(tmp), i))
                except Exception as e:  # noqa: BLE001 - a failed run is reported, the others still run
                    rows.append({"case": name, "transport": known[name], "run": i, "error": repr(e)})
                    print(f"  failed: {e!r}", flush=True)
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"off-loop transport, realtime defaults: median (range) of {a.repeat} runs per case")
    for col in ("case", "exit", "p50 ms", "p99 ms", "max ms", "late %", "zero-force samples", "states missed"):
        table.add_column(col)
    for name in cases:
        rs = [r for r in rows if r["case"] == name and "error" not in r]
        table.add_row(
            name,
            ",".join(str(r["exit_status"]) for r in rs) or "-",
            _summary(rs, "latency_p50_ms"),
            _summary(rs, "latency_p99_ms"),
            _summary(rs, "latency_max_ms"),
            _summary(rs, "late_command_fraction", 100.0),
            _summary(rs, "stale_zero_force", fmt="{:.0f}"),
            _summary(rs, "missed_states", fmt="{:.0f}"),
        )
    Console(width=160).print(table)
    meta = {
        "command": "bench/offloop_bench.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "commit": _commit(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "stall": {"run_s": STALL_RUN, "at_s_after_connected": STALL_AT, "for_s": STALL_FOR},
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"meta": meta, "runs": rows}, indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
