"""Development sweep of the peers' tuning (issue 16): NOT the benchmark's data.

Development set: the uncontrolled plant of Table 1 with f = 1 N sin(omega t + 0.7)
for omega = 8 and 18 rad/s (the benchmark uses 2 N, 12 rad/s, phase 0), ECP
encoders (226,630 counts/m), 3 s. Score: the mean over both sets of the median
log10 relative omega error over 0.3-3 s (which charges slow convergence as well
as the floor). Prints the best grid point per method; the docstrings quote them.

    PYTHONPATH=. .venv/bin/python bench/peers_tune.py [method ...]
"""

from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from avc_ros.core.estimator import estimator_class  # noqa: E402
from avc_ros.core.measurement import Sensor  # noqa: E402
from avc_ros.core.params import defaults  # noqa: E402
from avc_ros.core.plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant  # noqa: E402
from avc_ros.core.state import CartState  # noqa: E402

H = 0.000884
P = TwoDofParameters()
DEV = ((8.0, 1.0, 0.7), (18.0, 1.0, 0.7))
DURATION = 3.0

GRIDS = {
    "anf": {
        "anf_bandwidth": [4.0, 8.0, 16.0, 32.0],
        "anf_bandwidth_initial": [20.0, 40.0],
        "anf_memory": [0.3, 1.0, 2.0, 4.0],
    },
    "rls_ar": {"rls_lag": [0.01, 0.02, 0.05, 0.1, 0.15], "rls_memory": [0.1, 0.2, 0.5, 1.0, 2.0]},
    "sdft": {"sdft_periods": [1.0, 2.0, 3.0, 4.0, 8.0]},
    "ekf": {"ekf_omega_walk": [0.01, 0.1, 1.0], "ekf_force_walk": [0.01, 0.1, 1.0]},
    "common": {"peer_reconstruction_bandwidth": [30.0, 60.0, 120.0]},
}


def dev_data(omega, amplitude, phase):
    plant = TwoDofPlant(P, HarmonicDisturbance(amplitude, omega, phase))
    sensor = Sensor(H, counts_per_meter=226630.0, seed=100)
    out = []
    for k in range(int(round(DURATION / H)) + 1):
        m = sensor.measure(*plant.state)
        out.append((k * H, CartState(m.x1, None, m.x2, None)))
        plant.step(0.0, H)
    return out


def score(name, overrides, sets) -> float:
    cls = estimator_class(name)
    scores = []
    for (omega, _, _), data in sets:
        params = {**defaults(cls.PARAMS), **overrides}
        est = cls(P, H, params)
        errs = []
        for t, s in data:
            est.update(t, s, 0.0)
            if t >= 0.3:
                errs.append(max(abs(est.status().omega - omega) / omega, 1e-12))
        scores.append(float(np.median(np.log10(errs))))
    return float(np.mean(scores))


def cancellers() -> None:
    """AFC and FxLMS time constant: steady rms tracking error in the closed loop on the development set."""
    from avc_ros.core.flatness import FlatnessController
    from avc_ros.core.trajectory import BezierTrajectory
    from avc_ros.evaluation.cancellers import AdaptiveFeedforward, FilteredXLms
    from avc_ros.evaluation.closed_loop import simulate_with_canceller

    for cls in (AdaptiveFeedforward, FilteredXLms):
        for tau in (0.5, 1.0, 2.0, 4.0):
            rms = []
            for omega, amplitude, phase in DEV:
                plant = TwoDofPlant(P, HarmonicDisturbance(amplitude, omega, phase))
                sensor = Sensor(H, counts_per_meter=226630.0, velocity_from_positions=True, seed=100)
                c = cls(P, H, omega=omega, time_constant=tau)
                s = simulate_with_canceller(
                    plant, sensor, c, FlatnessController(P), BezierTrajectory(0.01, 1.0, 3.0), H, 10.0
                )
                e = (s["x1_true"] - s["reference"])[s["t"] >= 5.0]
                rms.append(float(np.sqrt(np.mean(e**2))))
            print(
                cls.name,
                f"tau {tau:g} s: rms",
                " ".join(f"{v:.2e}" for v in rms),
                f"score {np.mean(np.log10(rms)):.2f}",
            )


def main(argv) -> int:
    if argv == ["cancellers"]:
        cancellers()
        return 0
    methods = argv or ["anf", "rls_ar", "sdft", "ekf"]
    sets = [(d, dev_data(*d)) for d in DEV]
    for name in methods:
        grid = GRIDS[name]
        keys = list(grid)
        results = []
        for values in itertools.product(*(grid[k] for k in keys)):
            over = dict(zip(keys, values, strict=True))
            results.append((score(name, over, sets), over))
        results.sort(key=lambda r: r[0])
        print(name, "best:", results[0][1], f"score {results[0][0]:.2f}")
        for s, over in results[1:4]:
            print("   next:", over, f"{s:.2f}")
        best = results[0][1]
        rb = []
        for w in GRIDS["common"]["peer_reconstruction_bandwidth"]:
            rb.append((score(name, {**best, "peer_reconstruction_bandwidth": w}, sets), w))
        print("   reconstruction bandwidth:", ", ".join(f"{w:g} -> {s:.2f}" for s, w in rb))
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
