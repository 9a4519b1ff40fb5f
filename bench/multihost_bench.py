"""Benchmark of the graph across two "hosts": plant + recorder in one network namespace, identifier +
controller in another, joined by a veth pair, in realtime, with packet loss each way (root only).

Cases: loss 0 / 1 / 5 % each way (iptables statistic match). Delay is not injected: the kernel has no
sch_netem, and no user-space delay method is implemented yet (a "delay" column would need an NFQUEUE
program). Prints a table and writes bench/results/multihost_bench.json. One run on a noisy machine.

    .venv/bin/python bench/multihost_bench.py [--duration 5] [--loss 0 0.01 0.05]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))

from avc_ros import bag, netns  # noqa: E402


def case(loss: float, duration: float, work: Path, index: int) -> dict:
    out = work / f"loss{index}"
    with netns.hosts(f"b{os.getpid() % 10000}{index}", loss, loss, subnet=100 + index) as h:
        env = h.env()
        cmd = h.exec_prefix(h.a) + [
            sys.executable, "-m", "avc_ros.cli", "run", "--mode", "realtime", "--duration", str(duration),
            "--out", str(out), "--place", f"identifier={h.b},controller={h.b}",
        ]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=120 + 20 * duration)
        packets = (h.packets(h.a), h.packets(h.b))
    if r.returncode:
        return {"loss": loss, "error": (r.stderr or r.stdout)[-400:]}
    m = json.loads((out / "metrics.json").read_text())
    rec = bag.read_recording(out / "bag")
    return {
        "loss": loss,
        "rate_hz": m.get("achieved_rate_hz"),
        "latency_p50_ms": (m.get("loop_latency_p50") or 0) * 1e3,
        "latency_p99_ms": (m.get("loop_latency_p99") or 0) * 1e3,
        "late": m.get("late_command_fraction"),
        "omega_err_0.2": (m.get("omega_rel_err") or {}).get("0.2"),
        "attenuation_db": m.get("attenuation_db"),
        "commands_recorded": len(rec.messages.get("/avc/force_command", [])),
        "states_recorded": len(rec.messages.get("/avc/state", [])),
        "packets_a_to_b": packets[0],
        "packets_b_to_a": packets[1],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.01, 0.05])
    args = ap.parse_args()
    why = netns.available()
    if why:
        raise SystemExit(f"multihost_bench: {why}")
    with tempfile.TemporaryDirectory(prefix="avc-multihost-") as tmp:
        rows = [case(p, args.duration, Path(tmp), i) for i, p in enumerate(args.loss)]
    cols = ["loss", "rate_hz", "latency_p50_ms", "latency_p99_ms", "late", "omega_err_0.2", "attenuation_db",
            "commands_recorded", "packets_a_to_b", "packets_b_to_a"]  # fmt: skip
    print(" | ".join(cols))
    for r in rows:
        if "error" in r:
            print(f"{r['loss']:.0%} | failed: {r['error']}")
            continue
        print(" | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    res = ROOT / "bench" / "results"
    res.mkdir(exist_ok=True)
    (res / "multihost_bench.json").write_text(json.dumps({"duration": args.duration, "cases": rows}, indent=2) + "\n")
    print(f"wrote {res / 'multihost_bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
