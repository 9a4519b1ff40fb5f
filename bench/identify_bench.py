"""Benchmark of ``avc identify-plant`` (issue 27): plants drawn from a seed, identified from the excitation run,
then controlled by the default robust path with the identified model.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python bench/identify_bench.py --seed S [--plants N] [--duration 25]
        [--no-closed-loop] [--workers 1] [--out bench/results/identify_bench_S.json]

Each plant: every parameter of Table 1 times U(0.7, 1.3), c1 ~ U(0, 3), c2 ~ U(0, 1.5) N s/m, coulomb1, coulomb2 ~
U(0, 1.5) N. Each plant is identified twice, with exact positions and with the ECP's encoders (226,630
counts/m), from the excitation run in the core loop (what the lockstep graph computes with the sim driver).
Reported per parameter: the worst error over the plants (relative for m, k, k1p, k2p; absolute for c and the
Coulomb forces) and the worst ratio |error| / std. Compared on the same records: ``lsq_diff``, a least-squares
fit of eq. (8) on positions differentiated twice (central differences, 5-sample moving average), the common
alternative; and on the same plants ``ecp_manual``, the ECP manual's procedure (:func:`ecp_manual`: free
oscillations with the other cart clamped, with and without brass weights, periods and log decrement).

Closed loop (unless --no-closed-loop): the robustness benchmark's nominal case (f = 2 sin 12 t, L* of eq. 24,
20 s; bench/robustness_bench.py ``run_case``, variant ``default``) on the true plant, with the identified
model and, for comparison, with the true one and with Table 1's, scored by the steady tracking error and the
attenuation of the true x1 (exact sensing, and encoders with velocities from positions). Prints a table and
writes the JSON with the command, the commit and the date.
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
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parent.parent
ECP = 226630.0
TABLE1 = dict(m1=10.0, m2=2.0, k1=1000.0, k2=200.0, k1p=100.0, k2p=50.0)
NAMES = ("m1", "m2", "k1", "k2", "k1p", "k2p", "c1", "c2", "coulomb1", "coulomb2")
RELATIVE = ("m1", "m2", "k1", "k2", "k1p", "k2p")
#: the issue's targets: (exact, encoders); relative for RELATIVE, absolute (N s/m, N) for the rest
TARGETS = dict(m1=(0.005, 0.01), m2=(0.005, 0.01), k1=(0.005, 0.01), k2=(0.005, 0.01), k1p=(None, 0.10))
TARGETS.update(k2p=(None, 0.10), c1=(0.05, 0.05), c2=(0.05, 0.05), coulomb1=(0.05, 0.05), coulomb2=(0.05, 0.05))
CLOSED = {"exact": (5e-6, 60.0), "encoders": (25e-6, 50.0)}  # steady max true (m), attenuation (dB)


def draw_plants(seed: int, n: int, coulomb_max: float = 1.5) -> list[dict]:
    """n plants: Table 1 times U(0.7, 1.3), c1 ~ U(0, 3), c2 ~ U(0, 1.5) N s/m, each Coulomb force U(0,
    coulomb_max) N (the issue's ranges with the default)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = {k: float(v * rng.uniform(0.7, 1.3)) for k, v in TABLE1.items()}
        p.update(c1=float(rng.uniform(0, 3)), c2=float(rng.uniform(0, 1.5)))
        p.update(coulomb1=float(rng.uniform(0, 1.5)), coulomb2=float(rng.uniform(0, 1.5)))
        if coulomb_max != 1.5:  # the same draw, the friction rescaled
            p.update(coulomb1=p["coulomb1"] * coulomb_max / 1.5, coulomb2=p["coulomb2"] * coulomb_max / 1.5)
        out.append(p)
    return out


def error(name: str, est: float, true: float) -> float:
    return (est - true) / true if name in RELATIVE else est - true


def lsq_diff(rec) -> dict:
    """Eq. (8) fitted in least squares with velocities and accelerations from differentiated positions."""
    import numpy as np

    h = rec.h

    def smooth(x, w=5):
        return np.convolve(x, np.ones(w) / w, mode="same")

    x1, x2 = smooth(rec.x1), smooth(rec.x2)
    v1, v2 = np.gradient(x1, h), np.gradient(x2, h)
    a1, a2 = np.gradient(v1, h), np.gradient(v2, h)
    sl = slice(20, -20)
    r, dr = (x2 - x1)[sl], (v2 - v1)[sl]
    u = 0.5 * (rec.u[:-1] + np.concatenate(([rec.u[0]], rec.u[:-2])))  # force at the sample: mean of two
    u = np.concatenate((u, [u[-1]]))[sl]
    # absorber: [m2, c2, k2, k2p, F2] . [a2, dr, r, r^3, sgn v2] = u
    A2 = np.column_stack((a2[sl], dr, r, r**3, np.sign(v2[sl])))
    m2, c2, k2, k2p, f2 = np.linalg.lstsq(A2, u, rcond=None)[0]
    X1 = x1[sl]
    A1 = np.column_stack((a1[sl], v1[sl], X1, X1**3, np.sign(v1[sl])))
    b1 = k2 * r + k2p * r**3 + c2 * dr
    m1, c1, k1, k1p, f1 = np.linalg.lstsq(A1, b1, rcond=None)[0]
    vals = dict(m1=m1, m2=m2, k1=k1, k2=k2, k1p=k1p, k2p=k2p, c1=c1, c2=c2, coulomb1=f1, coulomb2=f2)
    return {k: float(v) for k, v in vals.items()}


def _free_oscillation(p: dict, cart: int, added: float, cpm: float, h: float = 0.000884, x0: float = 0.02):
    """(natural frequency rad/s, damping ratio) of one cart released from x0 (m) with the other clamped and
    ``added`` kg on it, from the measured positions (encoder ``cpm`` counts/m, 0 = exact): the period of the
    zero crossings and the log decrement of the peaks over up to 5 cycles, as the ECP manual does."""
    import numpy as np

    from avc_ros.core.plant import TwoDofParameters, TwoDofPlant

    q = dict(p)
    big = 1e12  # a clamped cart: its mass so large that it does not move
    if cart == 1:
        q.update(m1=p["m1"] + added, m2=big)
        state = (x0, 0.0, 0.0, 0.0)
    else:
        q.update(m2=p["m2"] + added, m1=big)
        state = (0.0, 0.0, x0, 0.0)
    plant = TwoDofPlant(TwoDofParameters(**q), state=state)
    n = int(8.0 / h)
    x = np.empty(n)
    for k in range(n):
        x[k] = plant.state.x1 if cart == 1 else plant.state.x2
        plant.step(0.0, h)
    if cpm:
        x = np.round(x * cpm) / cpm
    t = np.arange(n) * h
    s = np.sign(x)
    idx = np.where((s[:-1] > 0) & (s[1:] <= 0))[0]  # downward zero crossings, linearly interpolated
    cross = t[idx] + h * x[idx] / (x[idx] - x[idx + 1])
    if len(cross) < 2:
        return None
    keep = 2  # the crossings of the free oscillation (not a late creep of a cart that friction stopped)
    while keep < min(len(cross), 6) and abs(cross[keep] - cross[keep - 1] - (cross[1] - cross[0])) < 0.3 * (
        cross[1] - cross[0]
    ):
        keep += 1
    cross = cross[:keep]
    period = float(np.mean(np.diff(cross)))
    peaks = [float(np.max(x[(t >= a) & (t < b)])) for a, b in zip(cross[:-1], cross[1:], strict=True)]
    peaks = [v for v in peaks if v > 0]
    delta = math.log(peaks[0] / peaks[-1]) / (len(peaks) - 1) if len(peaks) > 1 else 0.0
    zeta = delta / math.sqrt(4 * math.pi**2 + delta**2)
    return 2 * math.pi / period / math.sqrt(1 - zeta**2), zeta


def ecp_manual(p: dict, cpm: float, added=(2.0, 1.0)) -> dict:
    """The ECP manual's procedure on the plant ``p``: each cart's free oscillation with the other clamped, with
    and without ``added`` brass weights (kg, cart 1, cart 2); mass and stiffness from the two frequencies,
    damping from the log decrement. Its model is linear and viscous: k1p, k2p and the Coulomb forces are 0."""
    out = {}
    w = {}
    for cart, dm in ((1, added[0]), (2, added[1])):
        a, b = _free_oscillation(p, cart, 0.0, cpm), _free_oscillation(p, cart, dm, cpm)
        if a is None or b is None:
            return {k: math.nan for k in NAMES}
        (w0, z0), (w1, _) = a, b
        m = dm * w1**2 / (w0**2 - w1**2)
        w[cart] = (m, m * w0**2, 2 * z0 * w0 * m)  # mass, stiffness to ground (k1 + k2 / k2), damping (c1 + c2 / c2)
    m1, kk1, cc1 = w[1]
    m2, k2, c2 = w[2]
    out.update(m1=m1, m2=m2, k1=kk1 - k2, k2=k2, k1p=0.0, k2p=0.0, c1=cc1 - c2, c2=c2, coulomb1=0.0, coulomb2=0.0)
    return out


def identify_case(job: dict) -> dict:
    """One plant, one sensing: the excitation, the identification, the comparison fit."""
    from avc_ros.app.identify_plant import excitation_config, excite_offline
    from avc_ros.core.plant_id import IdentificationError, identify

    truth, sensing, duration = job["plant"], job["sensing"], job["duration"]
    sets = [f"plant_node.{k}={v!r}" for k, v in truth.items()]
    if sensing == "encoders":
        sets.append(f"plant_node.encoder_counts_per_meter={ECP}")
    cfg = excitation_config(None, sets, duration)
    t0 = time.perf_counter()
    rec, law = excite_offline(cfg, duration)
    import numpy as np

    out = {
        "plant": truth,
        "sensing": sensing,
        "peak_x1": float(np.nanmax(np.abs(rec.x1))),
        "peak_x2": float(np.nanmax(np.abs(rec.x2))),
        "peak_u": float(np.nanmax(np.abs(rec.u))),
        "excitation_seconds": rec.seconds,
    }
    try:
        ident = identify(rec, cfg.section("plant_node")["force_limit"])
    except IdentificationError as e:
        out["refused"] = str(e)
        return out
    out["wall_s"] = time.perf_counter() - t0
    out["values"], out["std"], out["residual_rms"] = ident.values, ident.std, ident.residual_rms
    out["error"] = {k: error(k, ident.values[k], truth[k]) for k in NAMES}
    out["error_over_std"] = {k: abs(ident.values[k] - truth[k]) / ident.std[k] if ident.std[k] > 0 else None
                             for k in NAMES}  # fmt: skip
    out["algebraic_error"] = {k: error(k, ident.algebraic[k], truth[k]) for k in NAMES}
    lsq = lsq_diff(rec)
    out["lsq_diff_error"] = {k: error(k, lsq[k], truth[k]) for k in NAMES}
    manual = ecp_manual(truth, ECP if sensing == "encoders" else 0.0)
    out["ecp_manual_error"] = {k: error(k, manual[k], truth[k]) for k in NAMES}
    return out


def closed_case(job: dict) -> dict:
    """The robustness benchmark's nominal case on the true plant with the given model."""
    sys.path.insert(0, str(ROOT / "bench"))
    import robustness_bench as rb

    plant = dict(job["plant"])
    if job["sensing"] == "encoders":
        plant.update(encoder_counts_per_meter=ECP, velocity_from_positions=True)
    model = {k: job["model"][k] for k in NAMES}
    r = rb.run_case({"variant": "default", "plant": plant, "model": model, "duration": 20.0})
    m = r["metrics"]
    return {
        "steady_true": m.get("tracking_err_max_steady_true"),
        "attenuation_db_true": m.get("attenuation_db_true"),
    }


def _commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    dirty = subprocess.run(["git", "status", "--porcelain", "avc_ros", "bench"], cwd=ROOT, capture_output=True,
                           text=True).stdout.strip()  # fmt: skip
    return r.stdout.strip() + ("-dirty" if dirty else "")


def _f(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, required=True, help="seed of the plant draw")
    ap.add_argument("--plants", type=int, default=8)
    ap.add_argument("--duration", type=float, default=25.0, help="s of excitation (plant time)")
    ap.add_argument("--no-closed-loop", action="store_true")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--coulomb-max", type=float, default=1.5, help="N, upper end of the Coulomb forces' draw")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    out = Path(args.out or ROOT / "bench" / "results" / f"identify_bench_{args.seed}.json")
    plants = draw_plants(args.seed, args.plants, args.coulomb_max)
    jobs = [{"plant": p, "sensing": s, "duration": args.duration} for p in plants for s in ("exact", "encoders")]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, min(2, args.workers))) as pool:
        results = list(pool.map(identify_case, jobs))
        if not args.no_closed_loop:
            closed_jobs = []
            for r in results:
                if "values" in r:
                    for model in (r["values"], r["plant"], {**TABLE1, **{k: 0.0 for k in NAMES[6:]}}):
                        closed_jobs.append({"plant": r["plant"], "sensing": r["sensing"], "model": model})
            closed = list(pool.map(closed_case, closed_jobs))
            it = iter(closed)
            for r in results:
                if "values" in r:
                    r["closed_identified"], r["closed_true"], r["closed_table1"] = next(it), next(it), next(it)
    wall = time.perf_counter() - start

    print(f"identify_bench: seed {args.seed}, {len(plants)} plants, {args.duration} s excitation, {wall:.0f} s wall")
    refused = [r for r in results if "refused" in r]
    for r in refused:
        print(f"REFUSED ({r['sensing']}): {r['refused']}")
    summary = {}
    for sensing, col in (("exact", 0), ("encoders", 1)):
        rs = [r for r in results if r["sensing"] == sensing and "values" in r]
        if not rs:
            continue
        print(f"\n== {sensing}: worst over {len(rs)} plants (relative for m, k, k1p, k2p; N s/m or N for c, coulomb)")
        print(f"{'param':10s}{'identify':>12s}{'target':>10s}{'met':>6s}{'|err|/std':>11s}{'algebraic':>12s}"
              f"{'lsq_diff':>12s}{'ecp_manual':>12s}")  # fmt: skip
        summary[sensing] = {}
        for k in NAMES:
            worst = max(abs(r["error"][k]) for r in rs)
            ratio = max((r["error_over_std"][k] or 0.0) for r in rs)
            alg = max(abs(r["algebraic_error"][k]) for r in rs)
            lsq = max(abs(r["lsq_diff_error"][k]) for r in rs)
            manual = max(abs(r["ecp_manual_error"][k]) for r in rs)
            target = TARGETS[k][col]
            met = "-" if target is None else ("yes" if worst <= target else "NO")
            summary[sensing][k] = dict(worst=worst, target=target, met=met, worst_err_over_std=ratio,
                                       algebraic_worst=alg, lsq_diff_worst=lsq, ecp_manual_worst=manual)  # fmt: skip
            print(f"{k:10s}{_f(worst):>12s}{_f(target):>10s}{met:>6s}{_f(ratio):>11s}{_f(alg):>12s}{_f(lsq):>12s}"
                  f"{_f(manual):>12s}")  # fmt: skip
        rms = max(r["residual_rms"] for r in rs)
        peak1 = min(r["peak_x1"] for r in rs)
        print(f"residual rms worst {rms * 1e6:.3g} um; smallest peak |x1| {peak1 * 1e3:.1f} mm; "
              f"excitation {rs[0]['excitation_seconds']:.1f} s")  # fmt: skip
        if not args.no_closed_loop:
            lim_s, lim_a = CLOSED[sensing]
            for which in ("closed_identified", "closed_true", "closed_table1"):
                st = [r[which]["steady_true"] for r in rs]
                at = [r[which]["attenuation_db_true"] for r in rs]
                ok = all(s is not None and s <= lim_s for s in st) and all(a is not None and a >= lim_a for a in at)
                worst_st = max((s for s in st if s is not None), default=None)
                worst_at = min((a for a in at if a is not None), default=None)
                summary[sensing][which] = dict(steady_worst=worst_st, attenuation_worst=worst_at, met=ok)
                print(f"{which:18s} steady max true worst {_f(worst_st and worst_st * 1e6)} um (<= {lim_s * 1e6:g}), "
                      f"attenuation worst {_f(worst_at)} dB (>= {lim_a:g}): {'met' if ok else 'NOT met'}")  # fmt: skip
    doc = {
        "coulomb_max": args.coulomb_max,
        "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
        "commit": _commit(),
        "date": datetime.date.today().isoformat(),
        "seed": args.seed,
        "duration": args.duration,
        "summary": summary,
        "refused": [r["refused"] for r in refused],
        "cases": results,
        "wall_s": wall,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
