"""The graph and slow tests N times back to back with a CPU hog on one core: does any test fail by chance?

Each run is one ``pytest -m "graph or slow"`` (or ``--marker``) with a JUnit XML report; beside it a busy
loop pinned to core 0 (``--no-hog`` leaves it out) takes one of the machine's cores, as another job on a CI
host would. The table lists every test that failed in any run, then the slowest tests by their slowest time
over the runs (where the suite's timeouts should come from); the JSON keeps every test's outcome and time in
every run, with the command, commit and date.

    .venv/bin/python bench/suite_stress.py [--runs 3] [--marker "graph or slow"] [--no-hog] [-- PYTEST ARGS]

Exit status 1 if any test failed or errored in any run.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the hog: pinned to one core, and it ends with this script however the script ends (PR_SET_PDEATHSIG = SIGKILL)
HOG = (
    "import ctypes, os, signal\n"
    "ctypes.CDLL(None).prctl(1, signal.SIGKILL, 0, 0, 0)\n"
    "if os.getppid() == 1:\n    raise SystemExit\n"
    "os.sched_setaffinity(0, {%d})\n"
    "while True:\n    pass\n"
)


def start_hog(core: int) -> subprocess.Popen:
    """A busy loop pinned to ``core``: one core of the machine taken for the whole stress run."""
    return subprocess.Popen([sys.executable, "-c", HOG % core], stdin=subprocess.DEVNULL)


def outcomes(report: Path) -> dict[str, tuple[str, float, str]]:
    """``{test id: (outcome, seconds, message)}`` of one JUnit XML report (outcome: passed, failed, error,
    skipped)."""
    found = {}
    for case in ET.parse(report).getroot().iter("testcase"):
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        outcome, message = "passed", ""
        for kind in ("failure", "error", "skipped"):
            el = case.find(kind)
            if el is not None:
                outcome = "failed" if kind == "failure" else kind
                message = (el.get("message") or "").splitlines()[0][:300] if el.get("message") else ""
                break
        found[name] = (outcome, float(case.get("time", 0.0)), message)
    return found


def commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True).stdout
    return (r.stdout.strip() or "unknown") + ("+changes" if dirty.strip() else "")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--marker", default="graph or slow", help="pytest -m expression (default: graph or slow)")
    ap.add_argument("--no-hog", action="store_true", help="no busy loop beside the runs")
    ap.add_argument("--core", type=int, default=0, help="the core the hog is pinned to (default 0)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "suite_stress.json")
    ap.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --), e.g. test/test_graph.py")
    args = ap.parse_args()
    if args.runs < 1:
        ap.error(f"--runs must be at least 1, got {args.runs}")
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    hog = None if args.no_hog else start_hog(args.core)
    runs = []
    try:
        with tempfile.TemporaryDirectory(prefix="suite_stress_") as tmp:
            for i in range(args.runs):
                report = Path(tmp) / f"run{i}.xml"
                cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", args.marker]
                cmd += [f"--junitxml={report}", *(args.pytest_args or ["test"])]
                t0 = time.monotonic()
                r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
                wall = time.monotonic() - t0
                tail = (r.stdout.strip().splitlines() or [""])[-1]
                print(f"run {i + 1}/{args.runs}: {wall:.0f} s, pytest exit {r.returncode}: {tail}", flush=True)
                if not report.exists():
                    print(r.stdout[-3000:] + r.stderr[-3000:], file=sys.stderr)
                    return 1
                runs.append({"seconds": wall, "exit": r.returncode, "summary": tail, "tests": outcomes(report)})
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    names = sorted({n for run in runs for n in run["tests"]})
    per_test = {}
    for n in names:
        seen = [run["tests"][n] for run in runs if n in run["tests"]]
        times = [s for _, s, _ in seen]
        per_test[n] = {
            "runs": len(seen),
            "failures": sum(o in ("failed", "error") for o, _, _ in seen),
            "skipped": sum(o == "skipped" for o, _, _ in seen),
            "max_s": max(times),
            "median_s": statistics.median(times),
            "messages": [m for o, _, m in seen if o in ("failed", "error")],
        }
    failing = [n for n in names if per_test[n]["failures"]]
    print(f"\n{len(names)} tests, {args.runs} runs, hog {'off' if hog is None else f'on core {args.core}'}")
    print("\n| test | failures | slowest s | median s |\n|---|---|---|---|")
    slowest = sorted(names, key=lambda n: -per_test[n]["max_s"])[:15]
    for n in failing + [n for n in slowest if n not in failing]:
        t = per_test[n]
        print(f"| {n} | {t['failures']} of {t['runs']} | {t['max_s']:.1f} | {t['median_s']:.1f} |")
    for n in failing:
        for m in per_test[n]["messages"]:
            print(f"  {n}: {m}")
    total = sum(t["failures"] for t in per_test.values())
    times = ", ".join(f"{r['seconds']:.0f}" for r in runs)
    print(f"\nfailures in all runs: {total}; run times {times} s")
    result = {
        "command": shlex.join([Path(sys.executable).name, "bench/suite_stress.py", *sys.argv[1:]]),
        "commit": commit(),
        "date": datetime.date.today().isoformat(),
        "marker": args.marker,
        "hog_core": None if hog is None else args.core,
        "runs": [{k: v for k, v in r.items() if k != "tests"} for r in runs],
        "failures": total,
        "tests": per_test,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
