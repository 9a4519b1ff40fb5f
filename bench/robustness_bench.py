"""Robustness bench of issue 11: the sets of "What it must reach", for the chapter's scheme, the new default and
the options that matter.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python bench/robustness_bench.py [--full] [--variants a,b] [--sets a,b]
    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python bench/robustness_bench.py --cost-only [--cost-runs 5]

Each case is one closed-loop run of the core (true plant apart from the model, sensor, estimator, control law,
:data:`VARIANTS`) plus its uncontrolled companion, scored with :mod:`avc_ros.core.metrics` (true x1 and the
true disturbance at each time; for the chirp the window is [12, 20] s, during the sweep). Encoder cases measure
positions only (velocities differenced for the chapter's scheme, which needs them). Without ``--full`` the
+-10 % corners are subsampled (every 4th) and so are the phases (every 3rd); the JSON lists every case that
ran. Prints worst / median per set and variant, the cost per sample, and writes
bench/results/robustness_bench.json. The defaults were tuned on a different set (bench/robust_tune.py).
``--cost-only`` runs the cost loop alone ``--cost-runs`` times (one process, consecutive runs: on a noisy machine
the spread between runs is part of the result) and writes bench/results/robustness_cost.json.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

H = 0.000884
ECP = 226630.0
NOMINAL = dict(m1=10.0, m2=2.0, k1=1000.0, k2=200.0, k1p=100.0, k2p=50.0)
PLANT_DEFAULTS = dict(
    disturbance_amplitude=2.0,
    disturbance_frequency=12.0,
    disturbance_phase=0.0,
    integration_substeps=1,
    encoder_counts_per_meter=0.0,
    position_noise_std=0.0,
    velocity_from_positions=False,
    velocity_filter_cutoff=0.0,
    noise_seed=0,
    sample_period=H,
)
_ESTIMATE_FF = {
    "velocity": "kalman",
    "disturbance_feedforward": "estimate",
    "absorber_observer": False,
    "resonant": False,
}

_RESONANT_THEN = {"resonant": True, "integral_time": 0.3, "resonant_holdoff": 0.3}

#: The control paths compared. ``chapter`` is the chapter's scheme (algebraic identifier, latched estimate,
#: certainty equivalence, the sensor's velocities); every other one is the robust law
#: (:class:`~avc_ros.core.robust.RobustController`) with the estimator ``method`` and the parameters shown.
VARIANTS: dict[str, dict] = {
    "chapter": {"law": "chapter", "method": "algebraic"},
    # the new default: algebraic_ekf (the chapter's latch, an output-error polish, then the EKF with u known; the
    # model-free refinement of algebraic_tracking where the model fails) + the robust law with its defaults
    # (observer velocities, the primary observer's lumped force fed forward, the absorber observer's subtracted,
    # the resonant term on the tracking error)
    "default": {"law": "robust", "method": "algebraic_ekf"},
    # the default before the resonant term was on
    "no_resonant": {"law": "robust", "method": "algebraic_ekf", "controller": {"resonant": False}},
    # the previous default: the model-free receding-window refinement throughout
    "tracking": {"law": "robust", "method": "algebraic_tracking"},
    # the options of docs/robustness.md's table, as they were measured (before the resonant term was on by default;
    # the resonant term then had an integral action and a 0.3 s holdoff)
    "default_resonant": {"law": "robust", "method": "algebraic_tracking", "controller": _RESONANT_THEN},
    "velocity_kalman": {
        "law": "robust",
        "method": "algebraic_tracking",
        "controller": {"velocity": "kalman", "resonant": False},
    },
    "velocity_algebraic": {
        "law": "robust",
        "method": "algebraic_tracking",
        "controller": {"velocity": "algebraic", "resonant": False},
    },
    "no_absorber_observer": {
        "law": "robust",
        "method": "algebraic_tracking",
        "controller": {"absorber_observer": False, "resonant": False},
    },
    # the chapter's law fed the refined estimate (Kalman velocities), with and without the resonant term
    "estimate_ff": {
        "law": "robust",
        "method": "algebraic_tracking",
        "controller": _ESTIMATE_FF,
    },
    "estimate_ff_resonant": {
        "law": "robust",
        "method": "algebraic_tracking",
        "controller": {**_ESTIMATE_FF, **_RESONANT_THEN},
    },
    # the AFC harmonic seeded by each new estimate (no observers)
    "adaptive_ff": {
        "law": "robust",
        "method": "algebraic_tracking",
        "controller": {**_ESTIMATE_FF, **_RESONANT_THEN, "disturbance_feedforward": "adaptive"},
    },
    # the peers' continuously tracking estimator with the chapter's law (Kalman velocities)
    "rls_ar": {"law": "robust", "method": "rls_ar", "controller": _ESTIMATE_FF},
}
DEFAULT_VARIANTS = (
    "chapter",
    "default",
    "no_resonant",
    "tracking",
    "default_resonant",
    "velocity_kalman",
    "estimate_ff",
    "adaptive_ff",
    "rls_ar",
)


def build_loop(case: dict, model):
    """(estimator, control law) of a case's variant (``case["variant"]``, a name of :data:`VARIANTS`, or a dict)."""
    from avc_ros.core.estimator import estimator_class
    from avc_ros.core.flatness import FlatnessController
    from avc_ros.core.params import defaults
    from avc_ros.core.robust import RobustController

    spec = case["variant"]
    spec = VARIANTS[spec] if isinstance(spec, str) else spec
    cls = estimator_class(spec["method"])
    est = cls(model, H, {**defaults(cls.PARAMS), **spec.get("estimator", {})})
    if spec["law"] == "chapter":
        return est, FlatnessController(model, zeta=0.7071, omega_n=10.0, force_limit=50.0)
    return est, RobustController(
        model, H, spec.get("controller", {}), omega_n=spec.get("omega_n", 10.0), force_limit=50.0
    )


def run_case(case: dict) -> dict:
    """One run: case = {variant, plant (overrides), duration, model (optional, default Table 1: the parameters of
    TwoDofParameters the estimator and the law assume)}; the true plant may differ from the model."""
    from avc_ros.core import scenario as sc
    from avc_ros.core.metrics import identification_metrics, merge_metrics, tracking_metrics, truth_metrics
    from avc_ros.core.plant import TwoDofParameters
    from avc_ros.core.simulation import simulate_closed_loop
    from avc_ros.core.trajectory import BezierTrajectory

    plant_sec = {**PLANT_DEFAULTS, **NOMINAL, **case.get("plant", {})}
    duration = case.get("duration", 20.0)
    model = TwoDofParameters(**case.get("model", NOMINAL))
    traj = BezierTrajectory(0.01, 5.0, 10.0)
    plant = sc.build_plant(plant_sec)
    sensor = sc.build_sensor(plant_sec)
    est, ctrl = build_loop(case, model)
    result = simulate_closed_loop(plant, sensor, est, ctrl, traj, H, duration)
    un_plant = sc.build_plant(plant_sec)
    uncontrolled = simulate_closed_loop(un_plant, sc.build_sensor(plant_sec), None, None, None, H, duration)
    dist = plant.disturbance
    change = getattr(dist, "change_time", None)
    m = identification_metrics(
        result.series, plant_sec["disturbance_frequency"], plant_sec["disturbance_amplitude"], 0.0
    )
    m.update(tracking_metrics(result.series, 10.0, uncontrolled.series["x1"], change_time=change))
    merge_metrics(m, truth_metrics(result.series, 10.0, dist, uncontrolled.series["x1_true"]))
    if plant_sec.get("disturbance_profile") == "chirp":  # the sweep runs to the end: score it over [12, 20] s
        import numpy as np

        from avc_ros.core.metrics import oscillation_rms

        t = result.series["t"]
        sel = t >= 12.0
        err = result.series["x1_true"] - result.series["reference"]
        m["tracking_err_max_steady_true"] = float(np.max(np.abs(err[sel])))
        m["tracking_err_max_steady"] = float(np.max(np.abs((result.series["x1"] - result.series["reference"])[sel])))
        ctl = oscillation_rms(t, result.series["x1_true"], 12.0)
        unc = oscillation_rms(t, uncontrolled.series["x1_true"], 12.0)
        m["x1_oscillation_rms_controlled_true"] = ctl
        m["attenuation_db_true"] = 20.0 * math.log10(unc / ctl) if ctl and unc else None
        m["steady_window_start"] = 12.0
    status = est.status()
    m["latched_at_end"] = status.latched is not None
    m["wall_us_per_sample"] = result.wall_time / len(result.series["t"]) * 1e6
    return {"case": case, "metrics": m}


def corners():
    keys = ("m1", "m2", "k1", "k2", "k1p", "k2p")
    for signs in itertools.product((-1, 1), repeat=6):
        yield {k: NOMINAL[k] * (1 + 0.1 * s) for k, s in zip(keys, signs, strict=True)}


def singles():
    for k in ("m1", "m2", "k1", "k2", "k1p", "k2p"):
        for s in (-1, 1):
            yield {k: NOMINAL[k] * (1 + 0.1 * s)}
    yield {"c1": 2.0}
    yield {"c2": 2.0}


def build_sets(full: bool) -> dict[str, list[dict]]:
    """The sets of the issue's table; without ``full``: every 4th corner and every 3rd phase (the JSON lists the
    cases that ran)."""
    quick = not full
    step = dict(disturbance_profile="step", disturbance_change_time=12.0, disturbance_frequency_final=15.0)
    worst = {k: NOMINAL[k] * f for k, f in dict(m1=1.1, m2=0.9, k1=1.1, k2=0.9, k1p=1.1, k2p=0.9).items()}
    cs = list(corners())
    if quick:
        cs = cs[::4]
    phases = [i * 2 * 3.141592653589793 / 12 for i in range(12)]
    if quick:
        phases = phases[::3]
    enc = dict(encoder_counts_per_meter=ECP, velocity_from_positions=True)  # positions only, as on the ECP
    sets = {
        "nominal_exact": [{"plant": {}}],
        "model_error": [{"plant": p} for p in singles()] + [{"plant": {**c, "c1": 2.0, "c2": 2.0}} for c in cs],
        "frequency_step": [
            {"plant": step, "duration": 22.0},
            {"plant": {**step, **worst, "c1": 2.0, "c2": 2.0}, "duration": 22.0},
        ],
        "amplitude_step_chirp": [
            {
                "plant": dict(
                    disturbance_profile="step", disturbance_change_time=12.0, disturbance_amplitude_final=3.0
                ),
                "duration": 22.0,
            },
            {
                "plant": dict(
                    disturbance_profile="chirp",
                    disturbance_change_time=20.0,
                    disturbance_frequency=10.0,
                    disturbance_frequency_final=14.0,
                ),
                "duration": 20.0,
            },
        ],
        "encoders": [
            {"plant": dict(enc, disturbance_frequency=w, disturbance_phase=ph)}
            for w in (8.0, 12.0, 16.0)
            for ph in phases
        ],
        "encoders_model_error_step": [{"plant": {**step, **worst, "c1": 2.0, "c2": 2.0, **enc}, "duration": 22.0}],
        "zero_disturbance": [{"plant": dict(disturbance_amplitude=0.0)}],
    }
    return sets


SUMMARY_KEYS = (
    ("tracking_err_max_steady_true", "steady max true (m)", max),
    ("tracking_err_max_steady", "steady max meas (m)", max),
    ("attenuation_db_true", "atten true (dB)", min),
    ("omega_end", "omega err end", max),
    ("omega_0.3", "omega err 0.3 s", max),
    ("omega_1.0", "omega err 1 s", max),
    ("omega_5.0", "omega err 5 s", max),
    ("amplitude_1.0", "F0 err 1 s", max),
    ("reconverge_time_50um", "reconv 50um (s)", max),
    ("reconverge_time_10um", "reconv 10um (s)", max),
    ("u_max_abs", "max |u| (N)", max),
    ("x1_oscillation_rms_controlled_true", "x1 osc rms (m)", max),
    ("latched_at_end", "estimate latched at end", max),
)


def _value(m: dict, key: str):
    if key.startswith("omega_"):
        return m["omega_rel_err"].get(key[6:])
    if key.startswith("amplitude_"):
        return m["amplitude_rel_err"].get(key[10:])
    return m.get(key)


def summarize(results: list[dict]) -> dict:
    out = {}
    for key, _, worst_fn in SUMMARY_KEYS:
        vals = [_value(r["metrics"], key) for r in results]
        nums = [v for v in vals if v is not None]
        nones = len(vals) - len(nums)
        if not nums:
            out[key] = {"worst": None, "median": None, "none": nones}
            continue
        w = worst_fn(nums)
        if nones and key.startswith("reconverge"):
            w = None  # a case that never re-converged is the worst
        out[key] = {"worst": w, "median": statistics.median(nums), "none": nones}
    return out


def cost_loop(samples: int = 6000, method: str = "algebraic_ekf"):
    """The cost loop: the robust default's controller and the estimator ``method`` on the nominal plant with
    encoders, ``samples`` samples from t = 0 (acquisition, the polish and the first long windows included).
    Returns (rows, estimator), a row per sample: (u in N, the published omega in rad/s, the wall time of
    controller.force and of the estimator's update and status in s)."""
    from avc_ros.core import scenario as sc
    from avc_ros.core.estimator import estimator_class, load
    from avc_ros.core.params import defaults
    from avc_ros.core.plant import TwoDofParameters
    from avc_ros.core.robust import RobustController
    from avc_ros.core.trajectory import BezierTrajectory

    plant_sec = {**PLANT_DEFAULTS, **NOMINAL, "encoder_counts_per_meter": ECP, "velocity_from_positions": True}
    model = TwoDofParameters(**NOMINAL)
    plant, sensor = sc.build_plant(plant_sec), sc.build_sensor(plant_sec)
    est = load(method, model, H, defaults(estimator_class(method).PARAMS))
    ctrl = RobustController(model, H, {})
    traj = BezierTrajectory()
    rows, applied, status = [], 0.0, est.status()
    clock = time.perf_counter
    for k in range(samples):
        t = k * H
        meas = sensor.measure(*plant.state)
        ref = traj.evaluate(t)
        t0 = clock()
        u = ctrl.force(t, meas, ref, status, applied)
        t1 = clock()
        est.update(t, meas, applied)
        status = est.status()
        rows.append((u, status.omega, t1 - t0, clock() - t1))
        plant.step(u, H)
        applied = u
    return rows, est


def cost_per_sample(samples: int = 6000, method: str = "algebraic_ekf") -> dict:
    """Wall time (us) per sample of the robust default's controller.force and of the estimator ``method``'s update,
    single-threaded, in :func:`cost_loop`."""
    from avc_ros.core.compiled import COMPILED

    rows, _ = cost_loop(samples, method)

    def stats(v):
        v = sorted(x * 1e6 for x in v)
        return {"median": v[len(v) // 2], "p99": v[int(0.99 * len(v))], "max": v[-1]}

    return {
        "controller_us": stats([r[2] for r in rows]),
        "estimator_us": stats([r[3] for r in rows]),
        "total_us": stats([r[2] + r[3] for r in rows]),
        "compiled": COMPILED,
    }


def _cost_line(method: str, c: dict) -> str:
    parts = [f"{part} median {v['median']:.1f} p99 {v['p99']:.1f}" for part, v in c.items() if part != "compiled"]
    kernels = "compiled" if c["compiled"] else "interpreted"
    return f"cost per sample ({method} + robust default, encoders, us, kernels {kernels}): {', '.join(parts)}"


def cost_main(runs: int, out: str) -> int:
    """The cost loop alone, ``runs`` times for each estimator; prints each run and the median over the runs."""
    table = {m: [cost_per_sample(method=m) for _ in range(runs)] for m in ("algebraic_ekf", "algebraic_tracking")}
    for m, rs in table.items():
        for c in rs:
            print(_cost_line(m, c))
        medians = sorted(c["total_us"]["median"] for c in rs)
        mid = statistics.median(medians)
        print(f"{m}: total median over {runs} runs {mid:.1f} us (runs {medians[0]:.1f} - {medians[-1]:.1f})\n")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w") as fh:
        json.dump({"runs": runs, "cost": table}, fh, indent=1)
    print(f"wrote {out}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="every corner and phase (default: every 4th / 3rd)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sets", default="", help="comma-separated set names (default: all)")
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS), help=f"of {', '.join(VARIANTS)}")
    ap.add_argument("--out", default=None, help="JSON (default: bench/results/robustness_bench.json, or _cost.json)")
    ap.add_argument("--cost-only", action="store_true", help="only the cost per sample, --cost-runs times")
    ap.add_argument("--cost-runs", type=int, default=5, help="runs of the cost loop with --cost-only")
    args = ap.parse_args(argv)
    results_dir = Path(__file__).parent / "results"
    if args.cost_only:
        return cost_main(max(1, args.cost_runs), args.out or str(results_dir / "robustness_cost.json"))
    args.out = args.out or str(results_dir / "robustness_bench.json")
    sets = build_sets(args.full)
    if args.sets:
        sets = {k: v for k, v in sets.items() if k in args.sets.split(",")}
    variants = args.variants.split(",")
    jobs = [(name, v, {**c, "variant": v}) for name, cases in sets.items() for v in variants for c in cases]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(2, args.workers)) as pool:
        results = list(pool.map(run_case, [j[2] for j in jobs], chunksize=4))
    wall = time.perf_counter() - start
    table = {}
    for (name, v, _), r in zip(jobs, results, strict=True):
        table.setdefault(name, {}).setdefault(v, []).append(r)
    summary = {name: {v: summarize(rs) for v, rs in by.items()} for name, by in table.items()}
    cost = {m: cost_per_sample(method=m) for m in ("algebraic_ekf", "algebraic_tracking")}
    for name, by in summary.items():
        print(f"\n== {name} ({len(sets[name])} cases{'' if args.full else ', subsampled'}): worst / median")
        print(f"{'metric':26s}" + "".join(f"{v:>24s}" for v in by))
        for key, label, _ in SUMMARY_KEYS:
            row = f"{label:26s}"
            for v in by:
                w, m = by[v][key]["worst"], by[v][key]["median"]
                row += f"{_fmt(w) + ' / ' + _fmt(m):>24s}"
            print(row)
    for m, c in cost.items():
        print("\n" + _cost_line(m, c))
    print(f"{len(jobs)} runs in {wall:.0f} s")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(
            {
                "full": args.full,
                "variants": {v: VARIANTS[v] for v in variants},
                "summary": summary,
                "cost": cost,
                "runs": results,
            },
            fh,
            indent=1,
            default=str,
        )
    print(f"wrote {args.out}")
    return 0


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.3g}"


if __name__ == "__main__":
    raise SystemExit(main())
