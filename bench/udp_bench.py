"""Benchmark of the closed loop over the UDP bridge: the sim driver and the udp driver in one session.

Runs ``avc run --mode realtime`` (plant, identifier, controller, recorder) for each case, the
udp cases against the reference target (``avc ecp-target``) with 0 %, 1 % and 5 % of the
packets dropped in each direction. Every case uses the ECP's encoder resolution
(226630 counts/m), so the sim case differs from the udp ones only by the transport. Reports
the state-to-command latency at the plant (median, p99), the late-command share, the
section 6 metrics, and the largest force. Prints a table and writes bench/results/udp_bench.json.
One run on a noisy machine: compare the cases with each other.

    .venv/bin/python bench/udp_bench.py [--seconds 15]
"""

from __future__ import annotations

import argparse
import json
import os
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
sys.path.insert(0, str(ROOT / "test"))

from helpers import free_ports  # noqa: E402  (test/helpers.py)

from avc_ros.app.graph import graph_environment  # noqa: E402

COUNTS = "plant_node.encoder_counts_per_meter=226630.0"
CASES = [("sim", None), ("udp", 0.0), ("udp", 0.01), ("udp", 0.05)]


def case(driver: str, drop: float | None, seconds: float, work: Path) -> dict:
    name = driver if drop is None else f"udp-drop-{drop:g}"
    out = work / name
    host_port, port = free_ports()
    sets = [COUNTS, f"plant_node.driver={driver}", f"plant_node.udp_target_port={port}",
            f"plant_node.udp_local_port={host_port}"]  # fmt: skip
    target = None
    if drop is not None:
        cmd = [sys.executable, "-m", "avc_ros", "ecp-target", "--drop", str(drop), "--seed", "1"]
        for s in sets:
            cmd += ["--set", s]
        target = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=graph_environment()
        )
        time.sleep(0.5)
    args = [sys.executable, "-m", "avc_ros", "run", "--mode", "realtime", "--duration", str(seconds),
            "--out", str(out), "--quiet"]  # fmt: skip
    for s in sets:
        args += ["--set", s]
    try:
        r = subprocess.run(args, capture_output=True, text=True, env=graph_environment(), cwd=ROOT)
    finally:
        if target is not None:
            target.terminate()
            target_out, _ = target.communicate(timeout=10)
    if r.returncode != 0:
        raise SystemExit(f"{name}: avc run failed:\n{r.stderr}")
    m = json.loads((out / "metrics.json").read_text())
    return {
        "case": name,
        "drop": drop,
        "achieved_rate_hz": m.get("achieved_rate_hz"),
        "latency_p50_ms": 1e3 * m["loop_latency_p50"] if m.get("loop_latency_p50") is not None else None,
        "latency_p99_ms": 1e3 * m["loop_latency_p99"] if m.get("loop_latency_p99") is not None else None,
        "late_command_fraction": m.get("late_command_fraction"),
        "omega_rel_err_0.2": (m.get("omega_rel_err") or {}).get("0.2"),
        "amplitude_rel_err_0.3": (m.get("amplitude_rel_err") or {}).get("0.3"),
        "tracking_err_max_steady": m.get("tracking_err_max_steady"),
        "attenuation_db": m.get("attenuation_db"),
        "u_max_abs": m.get("u_max_abs"),
        "target": target_out.strip().splitlines()[-1] if target is not None else "",
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="s of sample time per case (> 12 for tracking)")
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory(prefix="avc-udp-bench-") as tmp:
        for driver, drop in CASES:
            print(f"running {driver} drop {drop} ...", flush=True)
            results.append(case(driver, drop, args.seconds, Path(tmp)))

    from rich.console import Console
    from rich.table import Table

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    t = Table(title=f"closed loop, realtime, {args.seconds:g} s per case, ECP encoders (one run)")
    for col in ("case", "rate Hz", "p50 ms", "p99 ms", "late", "omega err 0.2 s", "F0 err 0.3 s",
                "track err max", "atten. dB", "max |u| N"):  # fmt: skip
        t.add_column(col, justify="right")
    for r in results:
        t.add_row(
            r["case"],
            f(r["achieved_rate_hz"], ".0f"),
            f(r["latency_p50_ms"], ".3f"),
            f(r["latency_p99_ms"], ".3f"),
            f(r["late_command_fraction"], ".1%"),
            f(r["omega_rel_err_0.2"], ".2e"),
            f(r["amplitude_rel_err_0.3"], ".2e"),
            f(r["tracking_err_max_steady"], ".2e"),
            f(r["attenuation_db"], ".1f"),
            f(r["u_max_abs"], ".2f"),
        )
    Console(width=150).print(t)
    for r in results:
        if r["target"]:
            print(f"{r['case']}: {r['target']}")
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "udp_bench.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out / 'udp_bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
