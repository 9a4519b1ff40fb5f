"""Is each encoder target of issue 11 physically reachable? The Cramer-Rao bound against target and achieved.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python bench/encoder_bound.py [--quick] [--variant default] [--workers 2]

For each case of the bench's encoder set (bench/robustness_bench.py: ECP encoders, 226630 counts/m, positions
only, omega 8 / 12 / 16 rad/s x 12 phases, F0 = 2 N; ``--quick``: every 3rd phase) it runs the closed loop of
``--variant`` for 5 s and computes, from the samples in [0, T], T = 0.3, 1 and 5 s:

* the bound on the relative omega error and on the relative F0 error (:mod:`avc_ros.evaluation.crb`), with
  the quantization of each position modelled as white noise of variance q^2 / 12, q = 1 / 226630 m, the
  initial state and (omega, a, b) unknown, the applied force u known (the identifier is given it). Which
  signal carries the information: with u known, the positions are the plant's response to u (known) plus its
  response to the disturbance; eliminating u between the two carts' equations gives the disturbance read from
  the positions, y = m1 x1'' + phi(x1, x2) = f (phi the spring forces on m1, which hold x2) and, on the
  absorber, m2 x2'' + coupling = u. Under control x1 is held within a few counts, so y is carried by x2 (the
  absorber moves by about F0 / k2 = 10 mm) through phi, and x1 contributes mainly before the feed-forward
  acts. The sensitivities of the positions to (omega, a, b, initial state) do not depend on u (the plant is
  linear up to its cubic springs, which are included along the real trajectory), so the bound is the same in
  closed loop; three bounds are given: both positions, x1 only, x2 only;
* a check of the white-noise model on the simulated run itself: the actual quantization error e = x_meas -
  x_true of each position over [0, 0.3], [0.3, 1] and [1, 5] s (its variance against q^2 / 12, its lag-1
  correlation, how many distinct counts the position visited, and its periodogram at the disturbance
  frequency relative to the periodogram's mean: about 1 for white noise), and the error an efficient
  estimator would make on this very realisation: the linearised least-squares (ML under white noise) error
  (J^T J)^-1 J^T e, next to the bound (for white noise the ratio is a standard normal);
* an output-error fit on the same samples: Gauss-Newton on the seven parameters (x1 up to 1 s and x2, u
  known) from the estimator's own omega, F0 and phase at T: whether an efficient estimator of these very
  samples, started where the loop's estimator is, gets there (an offline check, not a loop estimator);
* what the estimator achieved (the bench's omega_rel_err / amplitude_rel_err at T).

Prints, per window, the worst case of the set for the bound, for the achieved value and for the ratio, and
writes bench/results/encoder_bound.json (every case).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).parent))

import numpy as np  # noqa: E402
import robustness_bench as rb  # noqa: E402

WINDOWS = (0.3, 1.0, 5.0)
SEGMENTS = ((0.0, 0.3), (0.3, 1.0), (1.0, 5.0))
Q = 1.0 / rb.ECP
SIGMA = Q / math.sqrt(12.0)
#: Targets of issue 11 for the encoder set (relative errors).
OMEGA_TARGETS = {0.3: 1e-2, 1.0: 1e-4, 5.0: 2e-5}
F0_TARGETS = {1.0: 1e-3, 5.0: 1e-3}
#: The positions each bound uses: name -> (x1 until this time (s), x2 until this time). "conservative" drops x1
#: after 1 s, where the loop holds it within a few counts and its quantization error is no longer white (the
#: check below), so that it is the bound of the samples on which the white-noise model holds.
CHANNELS = {
    "both": (math.inf, math.inf),
    "conservative": (1.0, math.inf),
    "x2": (-1.0, math.inf),
    "x1": (math.inf, -1.0),
}


def cases(quick: bool, grid: str = "random", seed: int = 1) -> list[dict]:
    """omega 8 / 12 / 16 rad/s x 12 phases (every 3rd with ``quick``), F0 = 2 N; ``grid``: the encoders' count grid
    offset (``encoder_grid_offset``) ``centred`` (0, the rest position at the middle of a count) or ``random``
    (uniform over a count, drawn from ``seed``: an encoder reset with the cart at rest)."""
    phases = [i * 2 * math.pi / 12 for i in range(12)]
    if quick:
        phases = phases[::3]
    out = [{"omega": w, "phase": ph, "amplitude": 2.0} for w in (8.0, 12.0, 16.0) for ph in phases]
    rng = np.random.default_rng(seed)
    for c in out:
        c["grid_offset"] = float(rng.uniform(-0.5, 0.5)) if grid == "random" else 0.0
    return out


def rms_over_cases(results, t: float, channel: str = "conservative", omegas=None) -> dict:
    """RMS over the cases (each omega's phases, or all) of the achieved relative omega error at ``t`` against the
    RMS of the cases' bounds (``channel``), with the Monte-Carlo standard error of the achieved RMS (delta method):
    the bound holds case by case, so an unbiased estimator's mean square error is at least the mean squared bound."""
    key = f"{t:g}"
    sel = [r for r in results if omegas is None or r["case"]["omega"] in omegas]
    err = np.array([r["achieved"][key]["omega"] for r in sel])
    bound = math.sqrt(float(np.mean([r["bound"][channel][key]["omega"] ** 2 for r in sel])))
    rms = math.sqrt(float(np.mean(err**2)))
    se = float(np.std(err**2, ddof=1)) / math.sqrt(len(sel)) / (2.0 * rms) if len(sel) > 1 and rms > 0 else math.nan
    return {"n": len(sel), "rms": rms, "rms_se": se, "bound_rms": bound, "ratio": rms / bound, "ratio_se": se / bound}


def quantization_check(e: np.ndarray, x: np.ndarray, omega: float, h: float) -> dict:
    """Statistics of one segment's quantization error e of position x (see the module docstring)."""
    n = len(e)
    var = float(np.mean((e - e.mean()) ** 2))
    lag1 = float(np.corrcoef(e[:-1], e[1:])[0, 1]) if np.std(e) > 0 else math.nan
    ec = e - e.mean()
    spec = np.abs(np.fft.rfft(ec)) ** 2
    k = int(round(omega * n * h / (2 * math.pi)))
    at_omega = float(np.max(spec[max(1, k - 1) : k + 2])) if k + 2 <= len(spec) else math.nan
    counts = int(np.unique(np.round(x * rb.ECP)).size)
    return {
        "var_over_q2_12": var / (Q * Q / 12.0),
        "lag1_correlation": lag1,
        "periodogram_at_omega_over_mean": at_omega / float(np.mean(spec[1:])),
        "distinct_counts": counts,
    }


def output_error_fit(model, h, k, u, meas, mask, seed, iterations=5) -> np.ndarray:
    """Gauss-Newton output-error (ML under white noise) fit of (omega, a, b, x1, v1, x2, v2) to the measured
    positions 0..k, the applied force u known, from ``seed`` (the estimator's omega, F0 and phase at T, the
    state at rest): what an efficient estimator of the samples would give, not linearised about the truth."""
    from avc_ros.evaluation.crb import _positions, position_sensitivities

    theta = np.array(seed, dtype=float)
    m = mask[: k + 1]
    for _ in range(iterations):
        w, a, b = theta[:3]
        amp, ph = math.hypot(a, b), math.atan2(b, a)
        jac = position_sensitivities(model, w, amp, ph, h, k, forces=u, state=tuple(theta[3:]))
        sim = _positions(model, w, a, b, tuple(theta[3:]), h, k, forces=u)
        jj = (jac * m[:, :, None]).reshape(-1, 7)
        rr = ((meas[: k + 1] - sim) * m).reshape(-1)
        sc = np.sqrt(np.sum(jj * jj, axis=0))
        d, *_ = np.linalg.lstsq(jj / sc, rr, rcond=None)
        theta = theta + d / sc
    return theta


def run_case(c: dict, variant: str = "default") -> dict:
    from avc_ros.core import scenario as sc
    from avc_ros.core.plant import TwoDofParameters
    from avc_ros.core.simulation import simulate_closed_loop
    from avc_ros.core.trajectory import BezierTrajectory
    from avc_ros.evaluation.crb import cumulative_fisher, position_sensitivities, relative_bounds

    h, dur = rb.H, max(WINDOWS)
    w, ph, amp = c["omega"], c["phase"], c["amplitude"]
    plant_sec = {
        **rb.PLANT_DEFAULTS,
        **rb.NOMINAL,
        "encoder_counts_per_meter": rb.ECP,
        "velocity_from_positions": True,
        "disturbance_frequency": w,
        "disturbance_phase": ph,
        "disturbance_amplitude": amp,
        "encoder_grid_offset": c.get("grid_offset", 0.0),
    }
    model = TwoDofParameters(**rb.NOMINAL)
    plant, sensor = sc.build_plant(plant_sec), sc.build_sensor(plant_sec)
    est, ctrl = rb.build_loop({"variant": variant}, model)
    res = simulate_closed_loop(plant, sensor, est, ctrl, BezierTrajectory(0.01, 5.0, 10.0), h, dur)
    s = res.series
    n = len(s["t"]) - 1
    u = s["u"]
    out = {"case": c, "achieved": {}, "bound": {}, "ml_on_realisation": {}, "quantization": {}}
    # sensitivities along the real trajectory (the applied u held over each sample, the plant at rest at t = 0)
    jac = position_sensitivities(model, w, amp, ph, h, n, forces=u)
    a0, b0 = amp * math.cos(ph), amp * math.sin(ph)
    t_series = s["t"]
    for t in WINDOWS:  # the published estimate at the sample nearest T (as the bench's omega_rel_err)
        k = int(np.argmin(np.abs(t_series - t)))
        out["achieved"][f"{t:g}"] = {
            "omega": abs(float(s["omega_e"][k]) - w) / w,
            "amplitude": abs(float(s["amplitude_e"][k]) - amp) / amp,
        }
    # the true positions: the same plant replayed with the applied forces (x1 checked against the log)
    from avc_ros.evaluation.crb import _positions

    true = _positions(model, w, a0, b0, (0.0, 0.0, 0.0, 0.0), h, n, forces=u)
    replay_err = float(np.max(np.abs(true[:, 0] - s["x1_true"])))
    meas = np.stack((s["x1"], s["x2"]), axis=-1)
    e = meas - true
    out["replay_x1_max_abs_diff_m"] = replay_err
    for name, until in CHANNELS.items():
        mask = (t_series[:, None] <= np.asarray(until)[None, :]).astype(float)  # (n + 1, 2): sample used
        jm, em = jac * mask[:, :, None], e * mask
        fisher = cumulative_fisher(jm, SIGMA)
        out["bound"][name] = {}
        out["ml_on_realisation"][name] = {}
        for t in WINDOWS:
            k = min(n, int(round(t / h)))
            bo, ba = relative_bounds(fisher[k], w, a0, b0)
            out["bound"][name][f"{t:g}"] = {"omega": bo, "amplitude": ba}
            jj = jm[: k + 1].reshape(-1, 7)
            ee = em[: k + 1].reshape(-1)
            sc_ = np.sqrt(np.sum(jj * jj, axis=0))
            d, *_ = np.linalg.lstsq(jj / sc_, ee, rcond=None)
            d = d / sc_
            da = (a0 * d[1] + b0 * d[2]) / amp
            out["ml_on_realisation"][name][f"{t:g}"] = {"omega": abs(d[0]) / w, "amplitude": abs(da) / amp}
    out["output_error_fit"] = {}
    mask = (t_series[:, None] <= np.asarray(CHANNELS["conservative"])[None, :]).astype(float)
    for t in WINDOWS:
        k = min(n, int(round(t / h)))
        we, ae, pe = float(s["omega_e"][k]), float(s["amplitude_e"][k]), float(s["phase_e"][k])
        seed = (we, ae * math.cos(pe), ae * math.sin(pe), 0.0, 0.0, 0.0, 0.0)
        th = output_error_fit(model, h, k, u, meas, mask, seed)
        out["output_error_fit"][f"{t:g}"] = {
            "omega": abs(th[0] - w) / w,
            "amplitude": abs(math.hypot(th[1], th[2]) - amp) / amp,
        }
    for i, pos in enumerate(("x1", "x2")):
        out["quantization"][pos] = {}
        for t0, t1 in SEGMENTS:
            sel = slice(int(round(t0 / h)), int(round(t1 / h)) + 1)
            out["quantization"][pos][f"{t0:g}-{t1:g}"] = quantization_check(e[sel, i], true[sel, i], w, h)
    return out


def _case_name(c):
    return f"omega {c['omega']:g}, phase {c['phase']:.3f}"


def worst(results, path, over=None):
    """(worst value, its case, median) over the cases of r[path...] (divided by r[over...] when given)."""

    def get(r, keys):
        for k in keys:
            r = r[k]
        return r

    vals = [(get(r, path) / (get(r, over) if over else 1.0), r["case"]) for r in results if get(r, path) is not None]
    v, c = max(vals, key=lambda x: x[0])
    return v, c, statistics.median([x[0] for x in vals])


def summarize(results) -> dict:
    table = {}
    for qty, targets in (("omega", OMEGA_TARGETS), ("amplitude", F0_TARGETS)):
        for t, target in targets.items():
            key = f"{t:g}"
            row = {"target": target}

            def cell(path, over=None):
                v, c, med = worst(results, path, over)
                return {"worst": v, "worst_case": c, "median": med}

            for name in CHANNELS:
                row[f"bound_{name}"] = cell(("bound", name, key, qty))
            row["achieved"] = cell(("achieved", key, qty))
            row["output_error_fit"] = cell(("output_error_fit", key, qty))
            for name in ("both", "conservative"):
                row[f"ml_on_realisation_{name}"] = cell(("ml_on_realisation", name, key, qty))
            row["achieved_over_bound"] = cell(("achieved", key, qty), ("bound", "conservative", key, qty))
            # the bound at the case where the achieved value is worst
            r = next(r for r in results if r["case"] == row["achieved"]["worst_case"])
            row["bound_at_worst_achieved"] = {n: r["bound"][n][key][qty] for n in CHANNELS}
            row["reachable"] = bool(target >= row["bound_conservative"]["worst"])
            table[f"{qty} {key}"] = row
    return table


def quantization_summary(results) -> dict:
    out = {}
    for pos in ("x1", "x2"):
        for t0, t1 in SEGMENTS:
            seg = f"{t0:g}-{t1:g}"
            q = [r["quantization"][pos][seg] for r in results]
            out[f"{pos} {seg}"] = {
                k: {
                    "min": min(x[k] for x in q),
                    "median": statistics.median(x[k] for x in q),
                    "max": max(x[k] for x in q),
                }
                for k in q[0]
            }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="every 3rd phase (12 cases instead of 36)")
    ap.add_argument("--variant", default="default", help=f"of {', '.join(rb.VARIANTS)}")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--grid",
        choices=("random", "centred"),
        default="random",
        help="the encoders' count grid against the rest position: random per case (an encoder reset at rest, "
        "the default) or centred (the rest position at the middle of a count)",
    )
    ap.add_argument("--seed", type=int, default=1, help="seed of the random grid offsets (default 1)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "encoder_bound.json"))
    args = ap.parse_args(argv)
    cs = cases(args.quick, args.grid, args.seed)
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(2, args.workers)) as pool:
        results = list(pool.map(run_case, cs, [args.variant] * len(cs)))
    wall = time.perf_counter() - start
    table = summarize(results)
    qs = quantization_summary(results)
    print(f"encoder set ({len(cs)} cases), q = {Q:.3e} m, sigma = q/sqrt(12) = {SIGMA:.3e} m, h = {rb.H} s")
    print("worst over the set (median); relative errors; ach./CRB: worst ratio achieved / bound (x1<=1s+x2)")
    cols = (
        ("CRB x1+x2", "bound_both"),
        ("CRB x1<=1s+x2", "bound_conservative"),
        ("CRB x2 only", "bound_x2"),
        ("CRB x1 only", "bound_x1"),
        ("ML x1<=1s+x2", "ml_on_realisation_conservative"),
        ("OE fit x1<=1s+x2", "output_error_fit"),
        ("achieved", "achieved"),
    )
    print(f"{'quantity':12s}{'target':>8s}" + "".join(f"{c:>20s}" for c, _ in cols) + f"{'ach./CRB':>10s}  reachable")
    for name, row in table.items():
        line = f"{name:12s}{row['target']:8.0e}"
        for _, key in cols:
            line += f"{row[key]['worst']:.2e} ({row[key]['median']:.0e})".rjust(20)
        line += f"{row['achieved_over_bound']['worst']:10.3g}  {'yes' if row['reachable'] else 'NO'}"
        print(line)
        at = row["bound_at_worst_achieved"]
        print(
            f"{'':12s}worst bound (x1<=1s+x2) at {_case_name(row['bound_conservative']['worst_case'])}; worst achieved "
            f"at {_case_name(row['achieved']['worst_case'])}, where the bound is "
            f"{at['conservative']:.2e} (x1+x2: {at['both']:.2e})"
        )
    print("\nquantization error e = x_meas - x_true (min / median / max over the cases); white: var/(q^2/12) = 1,")
    print("lag-1 correlation 0, periodogram at omega / mean about 1 (exponentially distributed)")
    for seg, d in qs.items():
        print(
            f"  {seg:10s} var/(q^2/12) {d['var_over_q2_12']['min']:.2f}/{d['var_over_q2_12']['median']:.2f}/"
            f"{d['var_over_q2_12']['max']:.2f}  lag-1 {d['lag1_correlation']['min']:+.2f}/"
            f"{d['lag1_correlation']['median']:+.2f}/{d['lag1_correlation']['max']:+.2f}  periodogram at omega "
            f"{d['periodogram_at_omega_over_mean']['min']:.2g}/{d['periodogram_at_omega_over_mean']['median']:.2g}/"
            f"{d['periodogram_at_omega_over_mean']['max']:.2g}  counts {d['distinct_counts']['min']}/"
            f"{d['distinct_counts']['max']}"
        )
    rms = {
        f"{t:g}": {
            label: rms_over_cases(results, t, omegas=om)
            for label, om in (("all", None), *((f"omega {w:g}", (w,)) for w in (8.0, 12.0, 16.0)))
        }
        for t in WINDOWS
    }
    print(f"\nomega: RMS over the cases (grid {args.grid}) of the achieved error against the RMS bound (x1<=1s+x2):")
    print(f"{'window':8s}" + "".join(f"{label:>24s}" for label in rms[f"{WINDOWS[0]:g}"]))
    for key, row in rms.items():
        print(
            f"{key + ' s':8s}" + "".join(f"{c['ratio']:.3g} +- {c['ratio_se']:.2g} x".rjust(24) for c in row.values())
        )
    print(f"replay of x1 against the log: max |diff| {max(r['replay_x1_max_abs_diff_m'] for r in results):.1e} m")
    print(f"{len(cs)} cases in {wall:.0f} s")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(
            {
                "variant": args.variant,
                "grid": args.grid,
                "seed": args.seed,
                "omega_rms_over_cases": rms,
                "q_m": Q,
                "sigma_m": SIGMA,
                "sample_period_s": rb.H,
                "table": table,
                "quantization": qs,
                "cases": results,
            },
            fh,
            indent=1,
            default=str,
        )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
