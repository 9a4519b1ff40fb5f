"""Monte-Carlo benchmark of random benches (issue 26): how the control paths hold on plants nobody tuned on.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python bench/montecarlo.py [--seed 1] [--cases 100] [--schemes robust,chapter]
        [--wide] [--workers 1] [--scheduler ADDRESS] [--duration 30] [--out FILE]

Each case is one ``avc sim`` run (:func:`avc_ros.offline.scenarios.run_sim`, on ``avc sweep``'s executor: a process
pool, or Dask with ``--scheduler``) of a bench drawn from the seed (:func:`draw_cases`): each plant parameter
of the true plant within +-12 % of the model (the model stays nominal), c1 in 0..2 and c2 in 0..1 N s/m, omega
7..18 rad/s, F0 0.5..3 N, a random phase, the ECP's encoders (positions only) in half the cases and a
frequency step of up to +-25 % at 12 s in a third (``--wide``: +-20 %, omega 5..25, F0 0.3..5, a step of up to
+-40 %). Every scheme runs the same benches.

A case passes (:func:`score`) when, on the true x1, the steady error is <= 5 um and the attenuation >= 60 dB
with exact sensing (<= 25 um and >= 50 dB with encoders, where a true x1 oscillation <= 1.5 um rms passes in
place of the 50 dB), a step re-converges to 50 um within 1.0 s (exact) / 1.5 s (encoders), max |u| stays within
the force the steady cancellation needs + 4 N (:func:`needed_force`) and the carts stay within the travel
limits (0.05 / 0.1 m). Prints the pass fractions per target and per subset (exact / encoders, step / none, F0
bands), the worst cases with their full parameters and the command that reproduces each, and writes
bench/results/montecarlo_<seed>.json (the command, commit and date, every case and its figures).

Seeds: :data:`DEVELOPMENT_SEEDS` are for tuning; :data:`REPORT_SEED` is the held-out one that nothing is ever
tuned on (the output says which one ran).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: Seeds the mechanisms may be tuned on.
DEVELOPMENT_SEEDS = (1, 2, 3)
#: The held-out seed of the report: never tuned on.
REPORT_SEED = 2026

ECP = 226630.0
NOMINAL = dict(m1=10.0, m2=2.0, k1=1000.0, k2=200.0, k1p=100.0, k2p=50.0)
REFERENCE = 0.01  # m, the set-point L-bar of config/avc.yaml
X1_LIMIT, X2_LIMIT = 0.05, 0.1  # m, the plant node's travel limits
CHANGE_TIME = 12.0  # s

#: The ranges of the issue's distributions, and wider ones (``--wide``).
RANGES = {
    False: dict(rel=0.12, c1=2.0, c2=1.0, omega=(7.0, 18.0), f0=(0.5, 3.0), step=0.25),
    True: dict(rel=0.20, c1=3.0, c2=2.0, omega=(5.0, 25.0), f0=(0.3, 5.0), step=0.40),
}

#: The control paths compared: ``NODE.PARAM=VALUE`` overrides on config/avc.yaml.
SCHEMES = {
    "robust": ["controller_node.scheme=robust", "identifier_node.method=algebraic_ekf"],
    "chapter": ["controller_node.scheme=chapter", "identifier_node.method=algebraic"],
}

#: Targets of the issue's table (per case).
STEADY_EXACT, DB_EXACT = 5e-6, 60.0  # m, dB
STEADY_ENC, DB_ENC, OSC_ENC = 25e-6, 50.0, 1.5e-6  # m, dB, m rms
RECONVERGE_EXACT, RECONVERGE_ENC = 1.0, 1.5  # s to 50 um
FORCE_MARGIN = 4.0  # N above the force the steady cancellation needs
F0_BANDS = ((0.0, 1.5), (1.5, 2.5), (2.5, math.inf))


def draw_cases(seed: int, n: int, wide: bool = False) -> list[dict]:
    """``n`` random benches from ``seed`` (module docstring): dicts of plant_node parameters and flags."""
    import numpy as np

    r = RANGES[bool(wide)]
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n):
        plant = {k: float(v * (1.0 + rng.uniform(-r["rel"], r["rel"]))) for k, v in NOMINAL.items()}
        plant["c1"] = float(rng.uniform(0.0, r["c1"]))
        plant["c2"] = float(rng.uniform(0.0, r["c2"]))
        omega = float(rng.uniform(*r["omega"]))
        plant.update(
            disturbance_frequency=omega,
            disturbance_amplitude=float(rng.uniform(*r["f0"])),
            disturbance_phase=float(rng.uniform(0.0, 2.0 * math.pi)),
        )
        encoders = bool(rng.random() < 0.5)
        step = bool(rng.random() < 1.0 / 3.0)
        ratio = float(rng.uniform(-r["step"], r["step"]))  # drawn in every case: the streams stay aligned
        if encoders:
            plant.update(encoder_counts_per_meter=ECP, velocity_from_positions=True)
        if step:
            plant.update(
                disturbance_profile="step",
                disturbance_change_time=CHANGE_TIME,
                disturbance_frequency_final=omega * (1.0 + ratio),
            )
        cases.append({"index": i, "plant": plant, "encoders": encoders, "step": step})
    return cases


def overrides(case: dict, scheme: str) -> list[str]:
    """The ``--set`` items of a case under a scheme."""
    return [*SCHEMES[scheme], *(f"plant_node.{k}={_scalar(v)}" for k, v in case["plant"].items())]


def _scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def needed_force(plant: dict) -> float:
    """N: the largest |u| that holds x1 at the set-point against the disturbance on this (true) plant.

    With x1 = L still, the primary cart's balance fixes the absorber's stretch z = x2 - x1: its static part
    k2 z_s + k2p z_s^3 = k1 L + k1p L^3, and its harmonic (k2t + j omega c2) z_h = -F (k2t = k2 + 3 k2p z_s^2
    the tangent at z_s). The absorber's balance then needs u = m2 x2'' + (spring and damper on z):
    u_s = k1 L + k1p L^3 and u_h = F (m2 omega^2 / (k2t + j omega c2) - 1). The bound is |u_s| + |u_h|, at
    the worse of the frequencies before and after a step.
    """
    m2, k1, k2, k1p, k2p = (plant[k] for k in ("m2", "k1", "k2", "k1p", "k2p"))
    c2 = plant.get("c2", 0.0)
    u_s = k1 * REFERENCE + k1p * REFERENCE**3
    z = u_s / k2
    for _ in range(50):  # Newton on k2 z + k2p z^3 = u_s
        z -= (k2 * z + k2p * z**3 - u_s) / (k2 + 3.0 * k2p * z * z)
    k2t = k2 + 3.0 * k2p * z * z
    amp = plant["disturbance_amplitude"]
    omegas = [plant["disturbance_frequency"]]
    if plant.get("disturbance_profile") == "step":
        omegas.append(plant["disturbance_frequency_final"])
    u_h = max(amp * abs(m2 * w * w / complex(k2t, w * c2) - 1.0) for w in omegas)
    return abs(u_s) + u_h


def evaluate(job: tuple) -> dict:
    """One case in a worker: ``avc sim``'s metrics plus the figures :func:`score` needs (JSON-safe)."""
    import numpy as np

    from avc_ros.analysis.output import _json_safe
    from avc_ros.offline.scenarios import run_sim

    cfg, duration = job
    start = time.perf_counter()
    m, result, _ = run_sim(cfg, duration)
    s = result.series
    t, err = s["t"], s["x1_true"] - s["reference"]
    steady = m.get("steady_window_start") or 0.0
    head = (t >= steady) & (t < steady + 2.0)
    tail = t >= t[-1] - 2.0
    extra = {
        "x1_max_abs": float(np.max(np.abs(s["x1"]))),
        "x2_max_abs": float(np.max(np.abs(s["x2"]))),
        "finite": bool(np.all(np.isfinite(s["u"])) and np.all(np.isfinite(s["x1_true"]))),
        # slow drift that a steady window of fixed length hides: the last 2 s against its first 2 s
        "steady_head_max": float(np.max(np.abs(err[head]))) if head.any() else None,
        "steady_tail_max": float(np.max(np.abs(err[tail]))),
        "u_peak_time": float(t[int(np.argmax(np.abs(s["u"])))]),
        "counters": dict(getattr(result.estimator, "counters", {}) or {}),
    }
    return {"metrics": _json_safe({**m, **extra}), "wall_time": time.perf_counter() - start}


def score(case: dict, m: dict) -> dict[str, bool | None]:
    """Pass / fail per target (None: the target does not apply, as re-convergence without a step)."""
    enc = case["encoders"]
    err = m.get("tracking_err_max_steady_true")
    db = m.get("attenuation_db_true")
    osc = m.get("x1_oscillation_rms_controlled_true")
    if enc:
        steady = (
            err is not None
            and err <= STEADY_ENC
            and ((db is not None and db >= DB_ENC) or (osc is not None and osc <= OSC_ENC))
        )
    else:
        steady = err is not None and err <= STEADY_EXACT and db is not None and db >= DB_EXACT
    reconverge = None
    if case["step"]:
        tr = m.get("reconverge_time_50um")
        reconverge = tr is not None and tr <= (RECONVERGE_ENC if enc else RECONVERGE_EXACT)
    force = m.get("u_max_abs") is not None and m["u_max_abs"] <= needed_force(case["plant"]) + FORCE_MARGIN
    travel = m.get("x1_max_abs", math.inf) <= X1_LIMIT and m.get("x2_max_abs", math.inf) <= X2_LIMIT
    ok = bool(m.get("finite")) and steady and reconverge is not False and force and travel
    return {"steady": steady, "reconverge": reconverge, "force": force, "travel": travel, "all": ok}


TARGETS = ("steady", "reconverge", "force", "travel", "all")


def subsets(case: dict) -> list[str]:
    """The subsets a case belongs to (the table's rows)."""
    f0 = case["plant"]["disturbance_amplitude"]
    band = next(f"F0 {lo:g}-{hi:g} N" if hi < math.inf else f"F0 >= {lo:g} N" for lo, hi in F0_BANDS if lo <= f0 < hi)
    sense = "encoders" if case["encoders"] else "exact"
    out = ["all", sense, "step" if case["step"] else "no step", band]
    if case["encoders"] and 0.5 <= f0 <= 1.5:
        out.append("encoders, F0 0.5-1.5 N")
    return out


def table(cases: list[dict], scored: list[dict]) -> dict[str, dict]:
    """{subset: {"cases": n, target: pass fraction or None}}."""
    rows: dict[str, dict] = {}
    for case, s in zip(cases, scored, strict=True):
        for name in subsets(case):
            row = rows.setdefault(name, {"cases": 0, **{k: [0, 0] for k in TARGETS}})
            row["cases"] += 1
            for k in TARGETS:
                if s[k] is not None:
                    row[k][0] += bool(s[k])
                    row[k][1] += 1
    order = ["all", "exact", "encoders", "step", "no step", *(subsets_band(b) for b in F0_BANDS)]
    order.append("encoders, F0 0.5-1.5 N")
    out = {}
    for name in order:
        if name in rows:
            r = rows[name]
            out[name] = {"cases": r["cases"], **{k: (r[k][0] / r[k][1] if r[k][1] else None) for k in TARGETS}}
            out[name]["passed"] = r["all"][0]
    return out


def subsets_band(band) -> str:
    lo, hi = band
    return f"F0 {lo:g}-{hi:g} N" if hi < math.inf else f"F0 >= {lo:g} N"


def badness(case: dict, m: dict) -> float:
    """How far a case is from passing (the worst cases first): the largest ratio of a figure to its target."""
    enc = case["encoders"]
    ratios = [(m.get("tracking_err_max_steady_true") or math.inf) / (STEADY_ENC if enc else STEADY_EXACT)]
    ratios.append((m.get("u_max_abs") or 0.0) / (needed_force(case["plant"]) + FORCE_MARGIN))
    if case["step"]:
        tr = m.get("reconverge_time_50um")
        ratios.append(math.inf if tr is None else tr / (RECONVERGE_ENC if enc else RECONVERGE_EXACT))
    return max(ratios)


def seed_role(seed: int) -> str:
    if seed == REPORT_SEED:
        return "report seed (held out: never tuned on)"
    if seed in DEVELOPMENT_SEEDS:
        return "development seed (tuned on)"
    return "unclassified seed"


def _commit() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True).stdout
        return rev.stdout.strip() + (" (uncommitted changes)" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _fmt(v) -> str:
    return "-" if v is None else f"{100.0 * v:5.1f} %"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=DEVELOPMENT_SEEDS[0])
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--schemes", default="robust,chapter", help=f"comma-separated, of {', '.join(SCHEMES)}")
    ap.add_argument("--params-file", default=str(ROOT / "config" / "avc.yaml"), help="the base parameter file")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE", help="applied to every run")
    ap.add_argument("--wide", action="store_true", help="wider distributions (module docstring)")
    ap.add_argument("--duration", type=float, default=30.0, help="s per run")
    ap.add_argument("--workers", type=int, default=1, help="process-pool workers (at most 2 on a shared machine)")
    ap.add_argument("--scheduler", default=None, help="a Dask scheduler address instead of the process pool")
    ap.add_argument("--worst", type=int, default=5, help="worst cases listed per scheme")
    ap.add_argument("--out", default=None, help="JSON (default bench/results/montecarlo_<seed>.json)")
    args = ap.parse_args(argv)

    from avc_ros.config import ConfigError, load_config
    from avc_ros.offline.sweep import SweepError, executor

    schemes = [s for s in args.schemes.split(",") if s]
    unknown = [s for s in schemes if s not in SCHEMES]
    if unknown or args.cases < 1 or not (args.duration > CHANGE_TIME + 8.0):
        what = (
            f"--schemes {unknown[0]!r}: choose of {', '.join(SCHEMES)}"
            if unknown
            else f"--cases {args.cases}: expected >= 1"
            if args.cases < 1
            else f"--duration {args.duration:g}: expected > {CHANGE_TIME + 8.0:g} s (the steady window after a step)"
        )
        print(f"montecarlo: {what}", file=sys.stderr)
        return 2
    cases = draw_cases(args.seed, args.cases, args.wide)
    try:
        jobs = [(s, c, load_config(args.params_file, [*overrides(c, s), *args.set])) for s in schemes for c in cases]
    except ConfigError as e:
        print(f"montecarlo: {e}", file=sys.stderr)
        return 2
    role = seed_role(args.seed)
    print(f"seed {args.seed}: {role}; {len(cases)} cases{' (wide)' if args.wide else ''}, schemes {', '.join(schemes)}")
    start = time.perf_counter()
    try:
        with executor(args.scheduler, max(1, args.workers)) as (pool, where):
            print(f"running {len(jobs)} runs of {args.duration:g} s on {where}", flush=True)
            futures = [pool.submit(evaluate, (cfg, args.duration)) for _, _, cfg in jobs]
            results = []
            for i, f in enumerate(futures):
                try:
                    results.append(f.result())
                except Exception as e:  # a case that fails is reported (and fails), the others go on
                    results.append({"error": f"{type(e).__name__}: {e}"})
                if (i + 1) % 50 == 0:
                    print(f"  {i + 1} / {len(jobs)} ({time.perf_counter() - start:.0f} s)", flush=True)
    except SweepError as e:
        print(f"montecarlo: {e}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - start
    doc = {
        "command": " ".join(["python bench/montecarlo.py", *(argv if argv is not None else sys.argv[1:])]),
        "commit": _commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "seed": args.seed,
        "seed_role": role,
        "wide": args.wide,
        "duration": args.duration,
        "cases": cases,
        "schemes": {},
        "wall_time": wall,
    }
    for scheme in schemes:
        runs = [(c, r) for (s, c, _), r in zip(jobs, results, strict=True) if s == scheme]
        scored = [score(c, r["metrics"]) if "metrics" in r else dict.fromkeys(TARGETS, False) for c, r in runs]
        tab = table([c for c, _ in runs], scored)
        ranked = sorted(
            (i for i, (_, r) in enumerate(runs) if "metrics" in r and not scored[i]["all"]),
            key=lambda i: -badness(runs[i][0], runs[i][1]["metrics"]),
        )
        errors = [i for i, (_, r) in enumerate(runs) if "error" in r]
        print(f"\n== {scheme}: pass fractions ({role})")
        print(f"{'subset':26s}{'cases':>6s}" + "".join(f"{k:>12s}" for k in TARGETS))
        for name, row in tab.items():
            print(f"{name:26s}{row['cases']:6d}" + "".join(f"{_fmt(row[k]):>12s}" for k in TARGETS))
        print(f"worst cases of {scheme}:")
        for i in [*errors, *ranked][: args.worst]:
            c, r = runs[i]
            m = r.get("metrics", {})
            print(
                f"  case {c['index']}: {r.get('error') or _worst_line(c, m)}\n    avc sim --duration {args.duration:g} "
                + " ".join(f"--set {o}" for o in overrides(c, scheme))
            )
        doc["schemes"][scheme] = {
            "table": tab,
            "worst": [runs[i][0]["index"] for i in ranked[: args.worst]],
            "errors": [runs[i][0]["index"] for i in errors],
            "runs": [
                {"index": c["index"], "score": s, "needed_force": needed_force(c["plant"]), **r}
                for (c, r), s in zip(runs, scored, strict=True)
            ],
        }
    print(f"\n{len(jobs)} runs in {wall:.0f} s")
    out = Path(args.out or ROOT / "bench" / "results" / f"montecarlo_{args.seed}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, default=str))
    print(f"wrote {out}")
    return 0


def _worst_line(c: dict, m: dict) -> str:
    p = c["plant"]
    params = ", ".join(f"{k} {p[k]:.6g}" for k in (*NOMINAL, "c1", "c2"))
    w = f"omega {p['disturbance_frequency']:.6g}"
    if c["step"]:
        w += f" -> {p['disturbance_frequency_final']:.6g} at {CHANGE_TIME:g} s"
    enc = "encoders" if c["encoders"] else "exact"
    err = m.get("tracking_err_max_steady_true")
    db = m.get("attenuation_db_true")
    tr = m.get("reconverge_time_50um")
    figs = (
        f"steady {err * 1e6:.3g} um" if err is not None else "steady -",
        f"{db:.3g} dB" if db is not None else "- dB",
        f"max |u| {m.get('u_max_abs', math.nan):.3g} N (needs {needed_force(p):.3g})",
        f"x2 {m.get('x2_max_abs', math.nan):.3g} m",
        f"changes {m.get('counters', {}).get('changes', '-')}",
    )
    if c["step"]:
        figs += ("reconverge " + (f"{tr:.3g} s" if tr is not None else "never"),)
    return (
        f"{params}; {w}, F0 {p['disturbance_amplitude']:.6g}, phase {p['disturbance_phase']:.6g}; {enc}: "
        + ", ".join(figs)
    )


if __name__ == "__main__":
    raise SystemExit(main())
