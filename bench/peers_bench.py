"""Issue 16: the methods a user would pick instead, side by side on the same data.

One run simulates each condition once and feeds the same samples to every
method; it prints every table (rich) and writes bench/results/peers_bench.json
and one PNG per condition (bench/results/peers_<condition>.png: relative omega
error against time, log scale, every method; the Cramer-Rao bound on the
encoder and noise conditions).

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python bench/peers_bench.py [--short]

Data: the uncontrolled plant of Table 1 from rest, f = 2 sin(12 t) N (section
6), h = 0.884 ms, 5 s; estimators get positions only (x1, x2) and the applied
force. Horizons are short (5 s open loop, 10 s closed loop with the reference
moved to T1 = 1 s, T2 = 3 s) to keep the run to a few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from avc_ros.core.estimator import estimator_class  # noqa: E402
from avc_ros.core.flatness import FlatnessController  # noqa: E402
from avc_ros.core.measurement import Sensor  # noqa: E402
from avc_ros.core.params import defaults  # noqa: E402
from avc_ros.core.plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant, VaryingDisturbance  # noqa: E402
from avc_ros.core.state import CartState  # noqa: E402
from avc_ros.core.trajectory import BezierTrajectory  # noqa: E402
from avc_ros.evaluation.cancellers import (  # noqa: E402
    AdaptiveFeedforward,
    CertaintyEquivalence,
    FeedbackOnly,
    FilteredXLms,
    Oracle,
)
from avc_ros.evaluation.closed_loop import simulate_with_canceller  # noqa: E402
from avc_ros.evaluation.crb import omega_crb  # noqa: E402

H = 0.000884
MODEL = TwoDofParameters()
ECP_COUNTS = 226630.0
Q_SIGMA = 1.0 / ECP_COUNTS / math.sqrt(12.0)
OMEGA = 12.0
THRESHOLDS = (1e-2, 1e-3, 1e-4)
AT_TIMES = (0.3, 1.0, 5.0)
RESULTS = Path(__file__).resolve().parent / "results"

#: condition -> (counts per metre, Gaussian noise std in m); sigma for the CRB
CONDITIONS = {
    "noise_free": (0.0, 0.0),
    "encoder": (ECP_COUNTS, 0.0),
    "noise_1um": (0.0, 1e-6),
    "noise_3um": (0.0, 3e-6),
    "noise_10um": (0.0, 10e-6),
}
MISMATCH = {  # the true plant; every method keeps the nominal model (Table 1)
    "m1+10%": TwoDofParameters(m1=11.0),
    "k1-10%,k2+10%": TwoDofParameters(k1=900.0, k2=220.0),
    "all+10%,c1=2,c2=0.5": TwoDofParameters(m1=11.0, m2=2.2, k1=1100.0, k2=220.0, k1p=110.0, k2p=55.0, c1=2.0, c2=0.5),
    "all-10%,c1=c2=1": TwoDofParameters(m1=9.0, m2=1.8, k1=900.0, k2=180.0, k1p=90.0, k2p=45.0, c1=1.0, c2=1.0),
}
#: the chapter's identifier, its periodic restart, its refinement (issue 11), and the peers
METHODS = ("algebraic", "algebraic_restart", "algebraic_tracking", "algebraic_ekf", "anf", "rls_ar", "sdft", "ekf")


def sensor_sigma(counts: float, noise: float) -> float:
    return math.hypot(noise, (1.0 / counts / math.sqrt(12.0)) if counts else 0.0)


def make_estimator(method: str, sigma: float):
    """The method with its documented defaults; the EKF's R is the sensor's noise (its tuning rule)."""
    name = "algebraic" if method in ("algebraic", "algebraic_restart") else method
    cls = estimator_class(name)
    params = defaults(cls.PARAMS)
    if method == "algebraic_restart":
        params["restart_period"] = 0.5  # re-identify every 0.5 s: the existing option for changing disturbances
    if name == "ekf":
        params["ekf_position_noise"] = max(sigma, Q_SIGMA)
    return cls(MODEL, H, params)


def record(plant_params, disturbance, counts, noise, duration, seed=1, grid_offset=0.0):
    """Positions-only samples of the uncontrolled plant (u = 0) and the true omega at each sample."""
    plant = TwoDofPlant(plant_params, disturbance)
    sensor = Sensor(H, counts_per_meter=counts, noise_std=noise, seed=seed, grid_offset=grid_offset)
    n = int(round(duration / H))
    samples, omega = [], np.empty(n + 1)
    wfun = getattr(disturbance, "true_omega", None)  # (a changing disturbance's omega(t))
    for k in range(n + 1):
        t = k * H
        m = sensor.measure(*plant.state)
        samples.append((t, CartState(m.x1, None, m.x2, None)))
        omega[k] = wfun(t) if wfun is not None else disturbance.omega
        if k < n:
            plant.step(0.0, H)
    return samples, omega


def run_methods(samples, sigma, methods=METHODS):
    """omega_e per sample for every method on the same samples, and the cost per sample (us)."""
    out = {}
    for m in methods:
        est = make_estimator(m, sigma)
        w = np.empty(len(samples))
        cost = np.empty(len(samples))
        for i, (t, s) in enumerate(samples):
            c0 = time.perf_counter()
            est.update(t, s, 0.0)
            st = est.status()
            cost[i] = (time.perf_counter() - c0) * 1e6
            w[i] = st.omega
        if not np.all(np.isfinite(w)):
            raise AssertionError(f"{m} emitted a non-finite omega")
        out[m] = {"omega_e": w, "cost_us": cost}
    return out


def settle_time(t, err, threshold, after=0.0):
    """First time from which err stays below threshold to the end of the run (None if it never does)."""
    sel = t >= after - 1e-12
    tt, ee = t[sel], err[sel]
    above = np.nonzero(ee >= threshold)[0]
    if len(above) == 0:
        return float(tt[0]) - after
    last = above[-1]
    return None if last + 1 >= len(tt) else float(tt[last + 1]) - after


def at(t, err, when):
    if when > t[-1] + 0.5 * H:
        return None
    return float(err[int(np.argmin(np.abs(t - when)))])


def accuracy_table(t, omega_true, runs, thresholds=THRESHOLDS, times=AT_TIMES, after=0.0):
    """Per method: time to reach (and stay below) each threshold, and the error at the given times (after ``after``)."""
    rows = {}
    for m, r in runs.items():
        err = np.abs(r["omega_e"] - omega_true) / omega_true
        rows[m] = {
            "time_to": {f"{th:g}": settle_time(t, err, th, after) for th in thresholds},
            "error_at": {f"{s:g}": at(t, err, after + s) for s in times},
        }
    return rows


def tracking_table(t, omega_true, runs, start):
    rows = {}
    sel = t >= start
    for m, r in runs.items():
        err = np.abs(r["omega_e"] - omega_true) / omega_true
        rows[m] = {"rms": float(np.sqrt(np.mean(err[sel] ** 2))), "max": float(np.max(err[sel]))}
    return rows


def cost_table(runs):
    return {
        m: {"median_us": float(np.median(r["cost_us"])), "p99_us": float(np.percentile(r["cost_us"], 99))}
        for m, r in runs.items()
    }


def closed_loop(counts, duration, trajectory, cancellers=None, steady_delay=2.0, methods=METHODS):
    """Steady tracking error of x1 (true) and attenuation of its oscillation against the uncontrolled plant."""
    dist = HarmonicDisturbance(2.0, OMEGA, 0.0)
    steady = trajectory.t_end + steady_delay

    def sensor():
        return Sensor(H, counts_per_meter=counts, velocity_from_positions=counts > 0, seed=3)

    def anf():
        return make_estimator("anf", sensor_sigma(counts, 0.0))

    sigma = sensor_sigma(counts, 0.0)
    makers = cancellers or {
        "feedback_only": lambda: FeedbackOnly(),
        "oracle": lambda: Oracle(dist),
        **{m: (lambda m=m: CertaintyEquivalence(make_estimator(m, sigma), m)) for m in methods},
        "afc(omega given)": lambda: AdaptiveFeedforward(MODEL, H, omega=OMEGA),
        "afc(omega from anf)": lambda: AdaptiveFeedforward(MODEL, H, estimator=anf()),
        "fxlms(omega given)": lambda: FilteredXLms(MODEL, H, omega=OMEGA),
        "fxlms(omega from anf)": lambda: FilteredXLms(MODEL, H, estimator=anf()),
    }
    unc = simulate_with_canceller(TwoDofPlant(MODEL, dist), sensor(), None, None, trajectory, H, duration)
    sel = unc["t"] >= steady
    x = unc["x1_true"][sel]
    unc_rms = float(np.sqrt(np.mean((x - x.mean()) ** 2)))
    rows = {"uncontrolled": {"x1_oscillation_rms_m": unc_rms}}
    for name, make in makers.items():
        ctrl = FlatnessController(MODEL)
        s = simulate_with_canceller(TwoDofPlant(MODEL, dist), sensor(), make(), ctrl, trajectory, H, duration)
        e = (s["x1_true"] - s["reference"])[s["t"] >= steady]
        rms = float(np.sqrt(np.mean(e**2)))
        rows[name] = {
            "tracking_err_rms_m": rms,
            "tracking_err_max_m": float(np.max(np.abs(e))),
            "attenuation_db": 20.0 * math.log10(unc_rms / rms) if rms > 0 else None,
            "cost_median_us": float(np.median(s["cost_us"])),
            "cost_p99_us": float(np.percentile(s["cost_us"], 99)),
            "finite": bool(np.all(np.isfinite(s["u"]))),
        }
    return rows, steady


def figure(path, t, omega_true, runs, title, crb=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for m, r in runs.items():
        err = np.maximum(np.abs(r["omega_e"] - omega_true) / omega_true, 1e-12)
        ax.semilogy(t, err, label=m, lw=1)
    if crb:
        ts = sorted(crb)
        ax.semilogy(ts, [crb[x] for x in ts], "k--", lw=2, label="Cramer-Rao bound")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|omega_e - omega| / omega")
    ax.set_ylim(1e-10, 10)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fmt(v, unit=""):
    if v is None:
        return "never"
    return f"{v:.2e}{unit}" if isinstance(v, float) else str(v)


def run(
    short: bool = False,
    figures: bool = True,
    out_json: Path | None = None,
    echo=True,
    methods=METHODS,
    n_realizations: int | None = None,
    seed: int = 1,
    workers: int = 2,
) -> dict:
    """Every table; ``short`` runs tiny horizons (for the test that keeps this bench from rotting); ``methods``
    the estimators compared (registered names, a plug-in's included, and ``algebraic_restart``);
    ``n_realizations`` the realizations of the bound comparison (:func:`realizations`, 0 = none; default 100, 3
    when ``short``)."""
    if n_realizations is None:
        n_realizations = 3 if short else 100
    dur = 0.6 if short else 5.0
    cl_dur = 1.0 if short else 10.0
    traj = BezierTrajectory(0.01, 0.2, 0.4) if short else BezierTrajectory(0.01, 1.0, 3.0)
    times = tuple(s for s in AT_TIMES if s <= dur)
    results = {"meta": {"sample_period_s": H, "omega_rad_s": OMEGA, "amplitude_N": 2.0, "duration_s": dur}}
    RESULTS.mkdir(exist_ok=True)
    crb_times = [float(x) for x in np.geomspace(0.1, dur, 40)]
    crb_unit = omega_crb(MODEL, OMEGA, 2.0, 0.0, 1.0, H, dur, crb_times + [0.2, 0.3, 0.5, 1.0, 2.0, 5.0])
    results["crb"] = {
        "encoder_sigma_m": Q_SIGMA,
        "at": {f"{k:g}": v * Q_SIGMA for k, v in crb_unit.items() if k in (0.2, 0.3, 0.5, 1.0, 2.0, 5.0)},
    }
    accuracy, costs = {}, {}
    for cond, (counts, noise) in CONDITIONS.items():
        samples, wt = record(MODEL, HarmonicDisturbance(2.0, OMEGA, 0.0), counts, noise, dur)
        t = np.array([s[0] for s in samples])
        sigma = sensor_sigma(counts, noise)
        runs = run_methods(samples, sigma, methods)
        acc = accuracy_table(t, wt, runs, times=times)
        # the bound's curve on the figures only: one realization's error against a bound on the spread over
        # realizations says nothing (the RMS over realizations against it: :func:`realizations`)
        crb = {k: v * sigma for k, v in crb_unit.items()} if sigma > 0 else None
        accuracy[cond] = acc
        if cond == "encoder":
            costs = cost_table(runs)
        if figures:
            figure(RESULTS / f"peers_{cond}.png", t, wt, runs, f"{cond}: f = 2 sin(12 t), uncontrolled plant", crb)
    results["accuracy"] = accuracy
    results["cost_per_sample_encoder"] = costs

    changes = {}
    # the plant's own changing disturbance (core.plant, the one avc sim runs): a step and a linear chirp
    step = VaryingDisturbance(2.0, 12.0, 0.0, "step", 0.5 * dur if short else 2.0, 15.0, 2.0)
    chirp = VaryingDisturbance(2.0, 10.0, 0.0, "chirp", dur, 14.0, 2.0)
    for cond, dist in (("step_12_15", step), ("chirp_10_14", chirp)):
        samples, wt = record(MODEL, dist, ECP_COUNTS, 0.0, dur)
        t = np.array([s[0] for s in samples])
        runs = run_methods(samples, Q_SIGMA, methods)
        if cond.startswith("step"):
            changes[cond] = {
                "after_step": accuracy_table(t, wt, runs, times=(0.3, 1.0, 3.0), after=step.change_time),
                "before_step_error_at": {
                    m: at(t, np.abs(r["omega_e"] - wt) / wt, step.change_time - H) for m, r in runs.items()
                },
            }
        else:
            changes[cond] = tracking_table(t, wt, runs, start=min(1.0, 0.5 * dur))
        if figures:
            figure(RESULTS / f"peers_{cond}.png", t, wt, runs, f"{cond}, ECP encoders (error against omega(t))")
    results["changes"] = changes

    mism = {}
    for case, p in MISMATCH.items():
        samples, wt = record(p, HarmonicDisturbance(2.0, OMEGA, 0.0), ECP_COUNTS, 0.0, dur)
        t = np.array([s[0] for s in samples])
        runs = run_methods(samples, Q_SIGMA, methods)
        mism[case] = accuracy_table(t, wt, runs, times=times)
        if figures:
            safe = case.replace("%", "pc").replace(",", "_").replace("=", "").replace("+", "p").replace("-", "m")
            figure(RESULTS / f"peers_mismatch_{safe}.png", t, wt, runs, f"plant {case}, model nominal, encoders")
    results["mismatch"] = mism

    cl = {}
    for cond, counts in (("noise_free", 0.0), ("encoder", ECP_COUNTS)):
        rows, steady = closed_loop(counts, cl_dur, traj, steady_delay=0.3 if short else 2.0, methods=methods)
        cl[cond] = rows
    results["closed_loop"] = {
        "steady_window_start_s": steady,
        "duration_s": cl_dur,
        "reference": [traj.final_position, traj.t_start, traj.t_end],
        "rows": cl,
    }
    if n_realizations:
        results["realizations"] = realizations(n_realizations, seed, methods, dur, workers)
    if echo:
        print_tables(results)
    path = out_json or RESULTS / "peers_bench.json"
    path.write_text(json.dumps(results, indent=1, default=float))
    return results


#: the two kinds of realizations: name -> (what varies, counts per metre, Gaussian noise std m)
REALIZATION_SETS = {
    "white": ("the bound's own noise model: Gaussian position noise of q/sqrt(12), random phase", 0.0, Q_SIGMA),
    "grid": ("ECP encoders reset at rest: random phase, count grid offset uniform over a count", ECP_COUNTS, 0.0),
}
REALIZATION_TIMES = (0.3, 1.0, 2.0, 5.0)


def _one_realization(job):
    """The relative omega error of every method at REALIZATION_TIMES on one realization (a worker's job)."""
    kind, phase, grid_offset, seed, dur, methods = job
    _what, counts, noise = REALIZATION_SETS[kind]
    samples, wt = record(MODEL, HarmonicDisturbance(2.0, OMEGA, phase), counts, noise, dur, seed, grid_offset)
    t = np.array([s[0] for s in samples])
    runs = run_methods(samples, Q_SIGMA, methods)
    times = [s for s in REALIZATION_TIMES if s <= dur]
    return {m: [at(t, np.abs(r["omega_e"] - wt) / wt, s) for s in times] for m, r in runs.items()}


def _bound_at_phase(job):
    phase, dur, times = job
    return omega_crb(MODEL, OMEGA, 2.0, phase, Q_SIGMA, H, dur, list(times))


def phase_bound(dur: float, times, workers: int = 2, n_phases: int = 32):
    """The relative omega CRB (encoder sigma q/sqrt(12)) as a function of the disturbance's phase: a callable
    phase -> {time: bound}. The bound repeats every pi of phase (f and -f carry the same information), so it is
    computed at ``n_phases`` phases over [0, pi) and interpolated (periodic, linear in log): it varies by 5.6x
    over the phase at 0.3 s and by 1.5 % at 5 s."""
    from concurrent.futures import ProcessPoolExecutor

    grid = [math.pi * i / n_phases for i in range(n_phases)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        values = list(pool.map(_bound_at_phase, [(ph, dur, tuple(times)) for ph in grid]))
    logs = {s: np.log([v[s] for v in values]) for s in times}

    def at_phase(phase: float) -> dict[float, float]:
        x = (phase % math.pi) / math.pi * n_phases
        i = int(x) % n_phases
        w = x - int(x)
        return {s: float(np.exp((1 - w) * lg[i] + w * lg[(i + 1) % n_phases])) for s, lg in logs.items()}

    return at_phase


def realizations(n: int, seed: int, methods=METHODS, dur: float = 5.0, workers: int = 2) -> dict:
    """RMS over ``n`` realizations of each :data:`REALIZATION_SETS` set of every method's relative omega error,
    with its Monte-Carlo standard error, against the bound for the same realizations, sqrt(mean CRB(phase_i)^2)
    (:func:`phase_bound`; the bound holds at each phase, so the mean square error is at least the mean squared
    bound). An unbiased estimator's RMS error is below it only by chance, and the ratio's standard error says
    how far chance reaches; a biased one (a latch, a prior) may be below it where the data say little."""
    from concurrent.futures import ProcessPoolExecutor

    rng = np.random.default_rng(seed)
    times = [s for s in REALIZATION_TIMES if s <= dur]
    bound_of = phase_bound(dur, times, workers)
    out = {"n": n, "seed": seed, "duration_s": dur, "sets": {}}
    jobs = {}
    for kind in REALIZATION_SETS:
        phases = rng.uniform(0.0, 2.0 * math.pi, n)
        offsets = rng.uniform(-0.5, 0.5, n) if kind == "grid" else np.zeros(n)
        jobs[kind] = [(kind, float(ph), float(g), int(seed * 1000 + i), dur, tuple(methods)) for i, (ph, g) in
                      enumerate(zip(phases, offsets, strict=True))]  # fmt: skip
    with ProcessPoolExecutor(max_workers=workers) as pool:
        done = {kind: list(pool.map(_one_realization, js)) for kind, js in jobs.items()}
    for kind, rows in done.items():
        bounds = [bound_of(job[1]) for job in jobs[kind]]
        bound = {s: math.sqrt(sum(b[s] ** 2 for b in bounds) / n) for s in times}
        table = {}
        for m in methods:
            err = np.array([r[m] for r in rows], dtype=float)  # realization x time
            sq = err**2
            rms = np.sqrt(sq.mean(axis=0))
            se = sq.std(axis=0, ddof=1) / math.sqrt(n) / (2.0 * rms)  # delta method: se(sqrt(mean)) of a mean square
            table[m] = {
                f"{s:g}": {
                    "rms": float(rms[j]),
                    "se": float(se[j]),
                    "ratio": float(rms[j] / bound[s]),
                    "ratio_se": float(se[j] / bound[s]),
                }  # fmt: skip
                for j, s in enumerate(times)
            }
        out["sets"][kind] = {
            "what": REALIZATION_SETS[kind][0],
            "bound": {f"{s:g}": bound[s] for s in times},
            "methods": table,
            "phases": [job[1] for job in jobs[kind]],
            "grid_offsets": [job[2] for job in jobs[kind]],
            "errors": {m: [r[m] for r in rows] for m in methods},  # realization -> error at each time
        }
    return out


def realizations_rich_tables(r: dict):
    from rich.table import Table

    tabs = []
    for body in r["sets"].values():
        tab = Table(title=f"RMS over {r['n']} realizations ({body['what']}; seed {r['seed']}): x bound, +- 1 SE")
        tab.add_column("method")
        for s in body["bound"]:
            tab.add_column(f"@ {s} s")
        tab.add_row("bound (rel. omega)", *(f"{v:.2g}" for v in body["bound"].values()))
        for m, row in body["methods"].items():
            tab.add_row(m, *(f"{c['ratio']:.3g} +- {c['ratio_se']:.2g}" for c in row.values()))
        tabs.append(tab)
    return tabs


def accuracy_rich_table(title: str, acc: dict):
    """One method per row: times to each threshold and errors at each time (one realization)."""
    from rich.table import Table

    tab = Table(title=title)
    tab.add_column("method")
    first = next(iter(acc.values()))
    for th in first["time_to"]:
        tab.add_column(f"t to {th} (s)")
    for s in first["error_at"]:
        tab.add_column(f"err @ {s} s")
    for m, row in acc.items():
        cells = [fmt(v) for v in row["time_to"].values()] + [fmt(v) for v in row["error_at"].values()]
        tab.add_row(m, *cells)
    return tab


def print_tables(r):
    from rich.console import Console
    from rich.table import Table

    con = Console(width=200)
    con.print(
        f"CRB (encoder, sigma = q/sqrt(12) = {Q_SIGMA:.3g} m): "
        + ", ".join(f"{k} s: {v:.2g}" for k, v in r["crb"]["at"].items())
    )
    for cond, acc in r["accuracy"].items():
        title = f"omega accuracy, {cond} (uncontrolled plant, f = 2 sin 12t, {r['meta']['duration_s']} s)"
        con.print(accuracy_rich_table(title, acc))
    step = r["changes"]["step_12_15"]
    tab = Table(title="frequency step 12 -> 15 rad/s at 2 s (encoders): re-convergence after the step")
    tab.add_column("method")
    first = next(iter(step["after_step"].values()))
    for th in first["time_to"]:
        tab.add_column(f"t to {th} (s)")
    for s in first["error_at"]:
        tab.add_column(f"err step+{s} s")
    tab.add_column("err before step")
    for m, row in step["after_step"].items():
        tab.add_row(
            m,
            *[fmt(v) for v in row["time_to"].values()],
            *[fmt(v) for v in row["error_at"].values()],
            fmt(step["before_step_error_at"][m]),
        )
    con.print(tab)
    tab = Table(title="chirp 10 -> 14 rad/s over the run (encoders): relative error against omega(t) after 1 s")
    tab.add_column("method")
    tab.add_column("rms")
    tab.add_column("max")
    for m, row in r["changes"]["chirp_10_14"].items():
        tab.add_row(m, fmt(row["rms"]), fmt(row["max"]))
    con.print(tab)
    for case, acc in r["mismatch"].items():
        con.print(accuracy_rich_table(f"mismatched plant {case} (model nominal), encoders", acc))
    cl = r["closed_loop"]
    for cond, rows in cl["rows"].items():
        tab = Table(
            title=f"closed loop, {cond}: steady window from {cl['steady_window_start_s']} s to "
            f"{cl['duration_s']} s (reference T1, T2 = {cl['reference'][1]}, {cl['reference'][2]} s)"
        )
        for c in (
            "canceller",
            "track err rms (m)",
            "track err max (m)",
            "attenuation (dB)",
            "cost med (us)",
            "cost p99 (us)",
        ):
            tab.add_column(c)
        tab.add_row("uncontrolled x1 osc rms", fmt(rows["uncontrolled"]["x1_oscillation_rms_m"]), "", "", "", "")
        for m, row in rows.items():
            if m == "uncontrolled":
                continue
            att = row["attenuation_db"]
            tab.add_row(
                m,
                fmt(row["tracking_err_rms_m"]),
                fmt(row["tracking_err_max_m"]),
                "-" if att is None else f"{att:.1f}",
                f"{row['cost_median_us']:.1f}",
                f"{row['cost_p99_us']:.1f}",
            )
        con.print(tab)
    tab = Table(title="cost per sample, estimator update + status (encoder condition, single-threaded, us)")
    tab.add_column("method")
    tab.add_column("median")
    tab.add_column("p99")
    for m, row in r["cost_per_sample_encoder"].items():
        tab.add_row(m, f"{row['median_us']:.1f}", f"{row['p99_us']:.1f}")
    con.print(tab)
    if "realizations" in r:
        for tab in realizations_rich_tables(r["realizations"]):
            con.print(tab)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short", action="store_true", help="tiny horizons (smoke run)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="comma-separated estimators to compare: any registered in avc_ros.estimators (a plug-in's too) and "
        f"algebraic_restart (default: {','.join(METHODS)})",
    )
    ap.add_argument("--realizations", type=int, default=100, metavar="N",
                    help="realizations of the bound comparison per set (default 100; 0 = none)")  # fmt: skip
    ap.add_argument("--seed", type=int, default=1, help="seed of the realizations (default 1)")
    ap.add_argument("--workers", type=int, default=2, help="processes for the realizations (default 2)")
    a = ap.parse_args(argv)
    from avc_ros.core.estimator import available

    methods = tuple(m.strip() for m in a.methods.split(",") if m.strip())
    known = {*available(), "algebraic_restart"}
    unknown = [m for m in methods if m not in known]
    if unknown or not methods:
        print(f"--methods {a.methods!r}: no such estimator {unknown[0] if unknown else ''!r} "
              f"(registered: {', '.join(sorted(known))})", file=sys.stderr)  # fmt: skip
        return 2
    t0 = time.perf_counter()
    run(short=a.short, figures=not a.no_figures, methods=methods, n_realizations=a.realizations, seed=a.seed,
        workers=a.workers)  # fmt: skip
    print(f"wall time {time.perf_counter() - t0:.1f} s; results in {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
