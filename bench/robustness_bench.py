"""Robustness bench of issue 11: the sets of "What it must reach", for the chapter's scheme and the new default.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python bench/robustness_bench.py [--quick] [--workers 2] [--sets a,b]

Each case is one closed-loop run of the core (true plant apart from the model, sensor, estimator,
controller) plus its uncontrolled companion, scored with :mod:`avc_ros.core.metrics` (true x1 and true
disturbance). Prints worst / median per set and writes bench/results/robustness_bench.json.
``--quick`` subsamples the sets (corners, phases); the JSON says which cases ran.
"""

from __future__ import annotations

import argparse
import itertools
import json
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
SCHEMES = ("chapter", "robust")


def run_case(case: dict) -> dict:
    """One run: case = {scheme, plant (overrides), duration, [controller params], [estimator params]}."""
    from avc_ros.core import scenario as sc
    from avc_ros.core.estimator import load
    from avc_ros.core.flatness import FlatnessController
    from avc_ros.core.harmonic import PARAMS as APARAMS
    from avc_ros.core.metrics import identification_metrics, merge_metrics, tracking_metrics, truth_metrics
    from avc_ros.core.params import defaults
    from avc_ros.core.plant import TwoDofParameters
    from avc_ros.core.robust import RobustController
    from avc_ros.core.simulation import simulate_closed_loop
    from avc_ros.core.tracking import PARAMS as TPARAMS
    from avc_ros.core.trajectory import BezierTrajectory

    plant_sec = {**PLANT_DEFAULTS, **NOMINAL, **case.get("plant", {})}
    duration = case.get("duration", 20.0)
    model = TwoDofParameters(**NOMINAL)
    traj = BezierTrajectory(0.01, 5.0, 10.0)
    plant = sc.build_plant(plant_sec)
    sensor = sc.build_sensor(plant_sec)
    if case["scheme"] == "chapter":
        ident = load("algebraic", model, H, defaults(APARAMS))
        ctrl = FlatnessController(model, zeta=0.7071, omega_n=10.0, force_limit=50.0)
        result = simulate_closed_loop(plant, sensor, ident, ctrl, traj, H, duration)
    else:
        est = load("algebraic_tracking", model, H, {**defaults(TPARAMS), **case.get("estimator", {})})
        ctrl = RobustController(model, H, case.get("controller", {}), force_limit=50.0)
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


def build_sets(quick: bool) -> dict[str, list[dict]]:
    step = dict(disturbance_profile="step", disturbance_change_time=12.0, disturbance_frequency_final=15.0)
    worst = {k: NOMINAL[k] * f for k, f in dict(m1=1.1, m2=0.9, k1=1.1, k2=0.9, k1p=1.1, k2p=0.9).items()}
    cs = list(corners())
    if quick:
        cs = cs[::8]
    phases = [i * 2 * 3.141592653589793 / 12 for i in range(12)]
    if quick:
        phases = phases[::4]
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
            {"plant": dict(encoder_counts_per_meter=ECP, disturbance_frequency=w, disturbance_phase=ph)}
            for w in (8.0, 12.0, 16.0)
            for ph in phases
        ],
        "encoders_model_error_step": [
            {"plant": {**step, **worst, "c1": 2.0, "c2": 2.0, "encoder_counts_per_meter": ECP}, "duration": 22.0}
        ],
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


def cost_per_sample(samples: int = 3000) -> dict:
    """Median wall time (us) of estimator.update + controller.force per sample, single-threaded."""
    from avc_ros.core import scenario as sc
    from avc_ros.core.estimator import load
    from avc_ros.core.params import defaults
    from avc_ros.core.plant import TwoDofParameters
    from avc_ros.core.robust import RobustController
    from avc_ros.core.tracking import PARAMS as TPARAMS
    from avc_ros.core.trajectory import BezierTrajectory

    plant_sec = {**PLANT_DEFAULTS, **NOMINAL, "encoder_counts_per_meter": ECP}
    model = TwoDofParameters(**NOMINAL)
    plant, sensor = sc.build_plant(plant_sec), sc.build_sensor(plant_sec)
    est = load("algebraic_tracking", model, H, defaults(TPARAMS))
    ctrl = RobustController(model, H, {})
    traj = BezierTrajectory()
    times, applied, status = [], 0.0, est.status()
    for k in range(samples):
        t = k * H
        meas = sensor.measure(*plant.state)
        ref = traj.evaluate(t)
        t0 = time.perf_counter()
        u = ctrl.force(t, meas, ref, status, applied)
        est.update(t, meas, applied)
        status = est.status()
        times.append(time.perf_counter() - t0)
        plant.step(u, H)
        applied = u
    late = sorted(times[len(times) // 2 :])  # after acquisition: the tracking stage
    return {
        "median_us": statistics.median(times) * 1e6,
        "median_us_tracking": statistics.median(late) * 1e6,
        "p99_us_tracking": late[int(0.99 * len(late))] * 1e6,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="subsample corners (every 8th) and phases (every 4th)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sets", default="", help="comma-separated set names (default: all)")
    ap.add_argument("--schemes", default="chapter,robust")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "robustness_bench.json"))
    args = ap.parse_args(argv)
    sets = build_sets(args.quick)
    if args.sets:
        sets = {k: v for k, v in sets.items() if k in args.sets.split(",")}
    schemes = args.schemes.split(",")
    jobs = [
        (name, scheme, {**c, "scheme": scheme}) for name, cases in sets.items() for scheme in schemes for c in cases
    ]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(2, args.workers)) as pool:
        results = list(pool.map(run_case, [j[2] for j in jobs]))
    wall = time.perf_counter() - start
    table = {}
    for (name, scheme, _), r in zip(jobs, results, strict=True):
        table.setdefault(name, {}).setdefault(scheme, []).append(r)
    summary = {name: {s: summarize(rs) for s, rs in by.items()} for name, by in table.items()}
    cost = cost_per_sample()
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for name, by in summary.items():
        tab = Table(title=f"{name} ({len(sets[name])} cases)")
        tab.add_column("metric")
        for s in by:
            tab.add_column(f"{s} worst", justify="right")
            tab.add_column(f"{s} median", justify="right")
        for key, label, _ in SUMMARY_KEYS:
            row = [label]
            for s in by:
                for which in ("worst", "median"):
                    v = by[s][key][which]
                    row.append("-" if v is None else f"{v:.3g}")
            tab.add_row(*row)
        console.print(tab)
    console.print(f"cost per sample (estimator + controller, robust default): {cost}")
    console.print(f"{len(jobs)} runs in {wall:.0f} s")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"quick": args.quick, "summary": summary, "cost": cost, "runs": results}, fh, indent=1, default=str)
    console.print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
