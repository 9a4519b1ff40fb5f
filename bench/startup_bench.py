"""Benchmark of a whole ``avc run`` as a user runs it: start-up, run, teardown, analysis and figures.

Issue 28's cases: ``avc run --mode lockstep`` of 1 s and of 20 s, with the figures and without
(``--no-figures``), each ``--repeat`` times (default 5), interleaved so that they share the machine's
conditions. Every command runs as a new process, exactly as typed at a shell; its wall time is the whole
command's. One run of each case also gives its phases, from the nodes' log stamps: the process start to
the plant's first line, the nodes built (the plant configured), the graph connected, the loop's end, the
bag written, the command's exit. Prints a table, writes bench/results/startup_bench.json and the
"startup_bench" section of docs/benchmarks.md (with the command, the commit and the date).

    .venv/bin/python bench/startup_bench.py [--repeat 5] [--cases lockstep-1,lockstep-20,...]

The machine is noisy: compare medians and spreads of one session, and the phases with each other.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import shutil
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

CASES = {  # name: (duration s, figures, target s for the whole command)
    "lockstep-1": (1.0, True, 3.0),
    "lockstep-1-nofig": (1.0, False, None),
    "lockstep-20": (20.0, True, 5.0),
    "lockstep-20-nofig": (20.0, False, None),
}
PHASES = (  # (name, the log line that ends it)
    ("processes started", r"\[plant_node\]: lockstep plant"),
    ("nodes built", r"\[plant_node\]: configured"),
    ("graph connected", r"\[plant_node\]: graph connected"),
    ("loop ended", r"\[plant_node\]: run complete"),
    ("bag written", r"\[recorder_node\]: wrote "),
)
STAMP = re.compile(r"^\[\w+\] \[(\d+\.\d+)\] (.*)$")


def run_case(name: str, work: Path) -> dict:
    duration, figures, _ = CASES[name]
    out = work / name
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "avc_ros", "run", "--mode", "lockstep", "--duration", str(duration)]
    cmd += ["--out", str(out), *([] if figures else ["--no-figures"])]
    start_wall, start = time.time(), time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.monotonic() - start
    result = {"case": name, "wall_s": wall, "status": r.returncode}
    if r.returncode != 0:
        result["error"] = r.stderr.strip().splitlines()[-1:] or ["?"]
        return result
    lines = []
    for log in (out / "logs").glob("*.log"):
        for line in log.read_text(errors="replace").splitlines():
            m = STAMP.match(line)
            if m:
                lines.append((float(m.group(1)) - start_wall, m.group(2)))
    lines.sort()
    phases = {}
    for phase, pattern in PHASES:
        at = next((t for t, text in lines if re.search(pattern, text)), None)
        phases[phase] = at
    phases["command ended"] = wall
    result["phases_s"] = phases
    return result


def page_section(rows: list[dict], command: str) -> str:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    dirty = subprocess.run(["git", "status", "--porcelain"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    head = commit.stdout.strip() + (" (with uncommitted changes)" if dirty else "")
    date = datetime.date.today().isoformat()
    out = [
        "## Start-up: a whole `avc run` (bench/startup_bench.py)",
        "",
        f"`{command}`, commit {head}, {date}; 2-core machine, medians of the repeats (min-max).",
        "",
        "| case | whole command, s | target | phases of one run: s from the command's start |",
        "|---|---|---|---|",
    ]
    for row in rows:
        target = f"<= {row['target_s']:.1f} s" if row.get("target_s") else "reported"
        phases = ", ".join(f"{k} {v:.2f}" for k, v in (row.get("phases_s") or {}).items() if v is not None)
        out.append(
            f"| {row['case']} | {row['median_s']:.2f} ({row['min_s']:.2f}-{row['max_s']:.2f}) | {target} | {phases} |"
        )
    return "\n".join(out) + "\n"


def write_page(section: str, name: str = "startup_bench") -> Path:
    """Replace (or add) this bench's section of docs/benchmarks.md, between its markers."""
    page = ROOT / "docs" / "benchmarks.md"
    text = page.read_text() if page.exists() else "# Benchmarks\n\nWritten by the scripts under bench/.\n"
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    block = f"{begin}\n{section}{end}"
    if begin in text and end in text:
        text = text[: text.index(begin)] + block + text[text.index(end) + len(end) :]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    page.write_text(text)
    return page


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "startup_bench.json"))
    ap.add_argument("--no-page", action="store_true", help="do not write docs/benchmarks.md")
    args = ap.parse_args()
    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [n for n in names if n not in CASES]
    if unknown or args.repeat < 1:
        ap.error(f"--cases: unknown {', '.join(unknown)}" if unknown else "--repeat must be >= 1")
    runs: dict[str, list[dict]] = {n: [] for n in names}
    with tempfile.TemporaryDirectory(prefix="avc_startup_") as tmp:
        for i in range(args.repeat):
            for name in names:
                r = run_case(name, Path(tmp))
                runs[name].append(r)
                print(f"  {name} #{i + 1}: {r['wall_s']:.2f} s" + (f" FAILED {r['error']}" if r["status"] else ""))
    rows = []
    for name in names:
        ok = [r for r in runs[name] if r["status"] == 0]
        walls = [r["wall_s"] for r in ok]
        if not walls:
            rows.append({"case": name, "error": runs[name][0].get("error")})
            continue
        median = statistics.median(walls)
        typical = min(ok, key=lambda r: abs(r["wall_s"] - median))  # the phases of the run nearest the median
        rows.append(
            {
                "case": name,
                "duration_s": CASES[name][0],
                "figures": CASES[name][1],
                "target_s": CASES[name][2],
                "median_s": median,
                "min_s": min(walls),
                "max_s": max(walls),
                "runs_s": walls,
                "failed": len(runs[name]) - len(ok),
                "phases_s": typical.get("phases_s"),
            }
        )
    print(f"\n{'case':<20} {'median s':>9} {'min-max s':>13} {'target':>8}")
    for row in rows:
        if "error" in row:
            print(f"{row['case']:<20} failed: {row['error']}")
            continue
        target = f"<= {row['target_s']:.1f}" if row["target_s"] else "-"
        print(f"{row['case']:<20} {row['median_s']:>9.2f} {row['min_s']:>6.2f}-{row['max_s']:<6.2f} {target:>8}")
        print("    " + ", ".join(f"{k} {v:.2f}" for k, v in row["phases_s"].items() if v is not None))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"repeat": args.repeat, "cases": rows}, indent=2) + "\n")
    print(f"wrote {out}")
    if not args.no_page and all("error" not in r for r in rows):
        command = "bench/startup_bench.py " + " ".join(sys.argv[1:])
        print(f"wrote {write_page(page_section(rows, command.strip()))}")
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
