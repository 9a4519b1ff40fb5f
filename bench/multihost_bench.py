"""Benchmark of the graph across two "hosts": plant + recorder in one network namespace, identifier +
controller in another, joined by a veth pair, in realtime, with packet loss and delay each way (root only).

Cases: loss 0 / 1 / 5 % each way (iptables statistic match) times delay 0 / 0.5 ms each way (the kernel has
no sch_netem: an NFQUEUE program, avc_ros/net/netdelay.py, holds the packets; it runs at SCHED_FIFO priority 10
unless --delay-priority 0). Before each run a ping across the pair measures the round trip the case gives
(rtt_ms, its mean: about 2 x delay plus the user-space program's overhead). Prints a table and writes
bench/results/multihost_bench.json. One run on a noisy machine.

    .venv/bin/python bench/multihost_bench.py [--duration 5] [--loss 0 0.01 0.05] [--delay 0 0.0005]
        [--actuation-delay 0 1]   # 1: the plant's one-sample actuation delay, in the delayed cases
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
from avc_ros.net.domains import ensure_session_domain  # noqa: E402

ensure_session_domain()  # a ROS domain of this benchmark's own, unless ROS_DOMAIN_ID is set

from avc_ros import bag  # noqa: E402
from avc_ros.net import netns  # noqa: E402


def case(loss: float, delay: float, duration: float, work: Path, index: int, priority: int = 0, lag: int = 0) -> dict:
    """One run; ``lag``: the plant's ``actuation_delay`` (samples: 1 gives a remote controller two periods)."""
    out = work / f"case{index}"
    tag = f"b{os.getpid() % 10000}{index}"
    with netns.hosts(tag, loss, loss, subnet=100 + index, delay_a_to_b=delay, delay_b_to_a=delay,
                     delay_priority=priority) as h:  # fmt: skip
        ping = h.ping(50)
        env = h.env()
        cmd = h.exec_prefix(h.a) + [
            sys.executable, "-m", "avc_ros", "run", "--mode", "realtime", "--duration", str(duration),
            "--out", str(out), "--place", f"identifier={h.b},controller={h.b}",
            "--set", f"plant_node.actuation_delay={lag}", "--set", f"controller_node.actuation_delay={lag}",
        ]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=120 + 20 * duration)
        packets = (h.packets(h.a), h.packets(h.b))
    # exit 3: the run completed with faults (the command watchdog zeroed samples whose command came late):
    # that is a result of the case, counted below, not a failure of the run
    if r.returncode not in (0, 3) or not (out / "metrics.json").exists():
        return {"loss": loss, "delay_ms": delay * 1e3, "actuation_delay": lag, "error": (r.stderr or r.stdout)[-400:]}
    m = json.loads((out / "metrics.json").read_text())
    faults = {f["fault"]: f["count"] for f in m.get("faults") or []}
    rec = bag.read_recording(out / "bag")
    return {
        "loss": loss,
        "delay_ms": delay * 1e3,
        "actuation_delay": lag,
        "rtt_ms": ping["rtt_avg_s"] * 1e3 if ping["rtt_avg_s"] is not None else None,
        "ping": ping,
        "delay_programs": h.delay_stats,
        "rate_hz": m.get("achieved_rate_hz"),
        "latency_p50_ms": (m.get("loop_latency_p50") or 0) * 1e3,
        "latency_p99_ms": (m.get("loop_latency_p99") or 0) * 1e3,
        "late": m.get("late_command_fraction"),
        "omega_err_0.2": (m.get("omega_rel_err") or {}).get("0.2"),
        "attenuation_db": m.get("attenuation_db"),
        "watchdog_zero": faults.get("command_watchdog", 0),  # samples at zero force: no fresh command
        "faults": faults,
        "recording_gaps": m.get("recording_gaps") or {},
        "commands_recorded": len(rec.messages.get("/avc/force_command", [])),
        "states_recorded": len(rec.messages.get("/avc/state", [])),
        "packets_a_to_b": packets[0],
        "packets_b_to_a": packets[1],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.01, 0.05])
    ap.add_argument("--delay", type=float, nargs="+", default=[0.0, 0.0005], help="s, each way")
    # a link's delay does not wait for a CPU: at normal scheduling the programs' wake-ups queue behind the
    # graph's processes (held 0.66-0.82 ms on average for 0.5 ms on a loaded machine, 0.54 ms at priority 10)
    ap.add_argument("--delay-priority", type=int, default=10, help="SCHED_FIFO priority of the delay programs")
    ap.add_argument(
        "--actuation-delay", type=int, nargs="+", default=[0, 1], choices=[0, 1],
        help="the plant's actuation_delay (samples); 1 is run with the link delay only",
    )  # fmt: skip
    args = ap.parse_args()
    why = netns.available()
    if why:
        raise SystemExit(f"multihost_bench: {why}")
    # the one-sample actuation delay matters where the link delays: it is run there only
    cases = [(p, d, lag) for p in args.loss for d in args.delay for lag in args.actuation_delay if d > 0 or lag == 0]
    with tempfile.TemporaryDirectory(prefix="avc-multihost-") as tmp:
        rows = [
            case(p, d, args.duration, Path(tmp), i, args.delay_priority, lag) for i, (p, d, lag) in enumerate(cases)
        ]
    cols = ["loss", "delay_ms", "actuation_delay", "rtt_ms", "rate_hz", "latency_p50_ms", "latency_p99_ms", "late",
            "watchdog_zero", "omega_err_0.2", "attenuation_db", "commands_recorded", "packets_a_to_b",
            "packets_b_to_a"]  # fmt: skip
    print(" | ".join(cols))
    for r in rows:
        if "error" in r:
            print(f"{r['loss']:.0%} | {r['delay_ms']:.3g} | {r['actuation_delay']} | failed: {r['error']}")
            continue
        print(" | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    res = ROOT / "bench" / "results"
    res.mkdir(exist_ok=True)
    doc = {"duration": args.duration, "delay_priority": args.delay_priority, "cases": rows}
    (res / "multihost_bench.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {res / 'multihost_bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
