"""Development sweep for the robust default of issue 11 (not the benchmark's cases).

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python bench/robust_tune.py [--variants JSON] [--groups a,b]

The benchmark (bench/robustness_bench.py) scores the +-10 % corners, omega 8/12/16 x 12 phases, the step
12 -> 15 rad/s, the amplitude step 2 -> 3 N and the chirp 10 -> 14 rad/s. The defaults of
``algebraic_tracking``, of ``algebraic_ekf`` (its random walks and its x1 noise factor) and of the ``robust``
law were chosen on *this* set instead: corners at +-9.5 % with c1 = c2 = 1.5 N s/m and random sign patterns
(seed 7), interior random parameters (seed 11), each of m1, m2, k1, k2 alone at +-9.5 % and c1 = 1.5 N s/m
alone, encoders at omega 9, 10 and 14 rad/s with phases 0.5, 2.5, 4.5 rad, a step 11 -> 14 rad/s (nominal
and with four of those corners), an amplitude step 2 -> 2.8 N, a chirp 9 -> 13 rad/s and no disturbance. Prints
the worst case per group.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import robustness_bench as rb  # noqa: E402

KEYS = ("m1", "m2", "k1", "k2", "k1p", "k2p")
ENC = {"encoder_counts_per_meter": rb.ECP, "velocity_from_positions": True}


def dev_sets() -> dict[str, list[dict]]:
    rng = random.Random(7)
    corners = []
    for _ in range(6):
        corners.append({k: rb.NOMINAL[k] * (1 + 0.095 * rng.choice((-1, 1))) for k in KEYS} | {"c1": 1.5, "c2": 1.5})
    rng = random.Random(11)
    interior = [
        {k: rb.NOMINAL[k] * (1 + rng.uniform(-0.1, 0.1)) for k in KEYS}
        | {"c1": rng.uniform(0, 2), "c2": rng.uniform(0, 2)}
        for _ in range(4)
    ]
    step = dict(
        disturbance_profile="step",
        disturbance_change_time=12.0,
        disturbance_frequency=11.0,
        disturbance_frequency_final=14.0,
    )
    singles = [{k: rb.NOMINAL[k] * (1 + 0.095 * sgn)} for k in ("m1", "m2", "k1", "k2") for sgn in (-1, 1)]
    singles.append({"c1": 1.5})
    return {
        "model": [{"plant": p} for p in corners + interior],
        "singles": [{"plant": p} for p in singles],
        "encoders": [
            {"plant": ENC | {"disturbance_frequency": w, "disturbance_phase": ph}}
            for w in (9.0, 10.0, 14.0)
            for ph in (0.5, 2.5, 4.5)
        ],
        "step": [{"plant": step, "duration": 22.0}] + [{"plant": step | c, "duration": 22.0} for c in corners[:4]],
        "amp_chirp": [
            {
                "plant": dict(
                    disturbance_profile="step", disturbance_change_time=12.0, disturbance_amplitude_final=2.8
                ),
                "duration": 22.0,
            },
            {
                "plant": dict(
                    disturbance_profile="chirp",
                    disturbance_change_time=20.0,
                    disturbance_frequency=9.0,
                    disturbance_frequency_final=13.0,
                )
            },
        ],
        "enc_model_step": [{"plant": step | corners[1] | ENC, "duration": 22.0}],
        "zero": [{"plant": {"disturbance_amplitude": 0.0}}],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", default='{"default": "default"}', help="JSON name -> variant (name or dict)")
    ap.add_argument("--groups", default="")
    args = ap.parse_args(argv)
    variants = json.loads(args.variants)
    sets = dev_sets()
    if args.groups:
        sets = {k: v for k, v in sets.items() if k in args.groups.split(",")}
    jobs = [(v, g, {**c, "variant": spec}) for v, spec in variants.items() for g, cs in sets.items() for c in cs]
    with ProcessPoolExecutor(2) as pool:
        res = list(pool.map(rb.run_case, [j[2] for j in jobs]))
    for v in variants:
        print(f"== {v}")
        for g in sets:
            ms = [r["metrics"] for (vv, gg, _), r in zip(jobs, res, strict=True) if vv == v and gg == g]
            st = max(m["tracking_err_max_steady_true"] for m in ms)
            db = min((m["attenuation_db_true"] or -99) for m in ms)
            om = max((m["omega_rel_err"]["end"] or 0) for m in ms)
            o1 = max((m["omega_rel_err"]["1.0"] or 0) for m in ms)
            o5 = max((m["omega_rel_err"]["5.0"] or 0) for m in ms)
            u = max(m["u_max_abs"] for m in ms)
            rc = [m.get("reconverge_time_50um", -1) for m in ms]
            rc10 = [m.get("reconverge_time_10um", -1) for m in ms]
            osc = max(m["x1_oscillation_rms_controlled_true"] or 0 for m in ms)
            print(
                f"  {g:15s} steady {st:.2e} dB {db:6.1f} om_end {om:.1e} om1 {o1:.1e} om5 {o5:.1e} u {u:5.1f} "
                f"osc {osc:.1e} rc50 {rc} rc10 {rc10}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
