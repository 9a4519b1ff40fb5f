"""The scenario runners behind ``avc sim`` and ``avc identify-msd``: the chapter's experiments, offline.

Library code (no printing, no files): the CLI, the tests and the benchmarks call these.
"""

from __future__ import annotations

import numpy as np

from .config import Config
from .core import scenario as sc
from .core.control import build_law
from .core.measurement import Sensor
from .core.metrics import identification_metrics, merge_metrics, tracking_metrics, truth_metrics
from .core.msd import MassSpringDamperIdentifier
from .core.plant import MassSpringDamper, MassSpringDamperParameters
from .core.simulation import SimulationResult, simulate_closed_loop


def closed_loop(cfg: Config, duration: float, law=None, progress=None) -> tuple[SimulationResult, SimulationResult]:
    """The closed loop of ``cfg`` for ``duration`` s (with ``law`` instead of the configured control law, if
    given) and its uncontrolled companion (u = 0): (result, uncontrolled)."""
    plant, ident, ctrl = cfg.section("plant_node"), cfg.section("identifier_node"), cfg.section("controller_node")
    h = plant["sample_period"]
    result = simulate_closed_loop(
        sc.build_plant(plant),
        sc.build_sensor(plant),
        sc.build_estimator(ident, h),
        build_law(ctrl, h) if law is None else law,
        sc.build_trajectory(ctrl),
        h,
        duration,
        progress=progress,
        actuation_delay=plant["actuation_delay"],
    )
    uncontrolled = simulate_closed_loop(sc.build_plant(plant), sc.build_sensor(plant), None, None, None, h, duration)
    return result, uncontrolled


def run_sim(cfg: Config, duration: float, progress=None) -> tuple[dict, SimulationResult, SimulationResult]:
    """Section 6 offline (``avc sim``): the closed loop of ``cfg`` for ``duration`` s and its uncontrolled
    companion (u = 0), with the metrics of :mod:`avc_ros.core.metrics`; returns (metrics, result, uncontrolled).

    ``progress(done, total)`` is called as the closed loop advances."""
    plant, ident, ctrl = cfg.section("plant_node"), cfg.section("identifier_node"), cfg.section("controller_node")
    h = plant["sample_period"]
    result, uncontrolled = closed_loop(cfg, duration, progress=progress)
    start = ident.get("start_time", 0.0)
    metrics = identification_metrics(
        result.series,
        plant["disturbance_frequency"],
        plant["disturbance_amplitude"],
        plant["disturbance_phase"],
        start,
    )
    disturbance = sc.build_disturbance(plant)
    change = getattr(disturbance, "change_time", None)
    metrics.update(
        tracking_metrics(result.series, ctrl["reference_end"], uncontrolled.series["x1"], change_time=change)
    )
    # the same from the true x1, and the estimates against the true disturbance at each time (issue 11)
    truth = truth_metrics(result.series, ctrl["reference_end"], disturbance, uncontrolled.series["x1_true"], start)
    merge_metrics(metrics, truth)
    status = result.estimator.status()
    metrics["identifier_stage"] = status.stage
    metrics["identifier_restarts"] = status.restarts
    metrics["realtime_factor"] = result.duration / result.wall_time
    metrics["duration"] = result.duration
    metrics["sample_period"] = h
    return metrics, result, uncontrolled


def run_identify_msd(msd: dict) -> tuple[dict, dict]:
    """Section 2.2 (``avc identify-msd``): m, c, k identified from a step response (Fig. 1); returns
    (metrics, series) for the ``msd`` section's parameters."""
    h = msd["sample_period"]
    true = MassSpringDamperParameters(msd["m"], msd["c"], msd["k"])
    plant = MassSpringDamper(true)
    sensor = Sensor(h, counts_per_meter=msd["encoder_counts_per_meter"])
    ident = MassSpringDamperIdentifier(
        h, msd["quadrature"], window=msd["window"], validity_threshold=msd["validity_threshold"]
    )
    u = msd["step_force"]
    n = int(round(msd["duration"] / h))
    rows = []
    for k in range(n + 1):
        t = k * h
        x = sensor.position(plant.state[0])
        ident.update(t, x, u)
        rows.append((t, x, *ident.theta, ident.det, ident.valid))
        if k < n:
            plant.step(u, h)
    data = np.array(rows, dtype=float)
    series = {name: data[:, i] for i, name in enumerate(("t", "x", "m_e", "c_e", "k_e", "det", "valid"))}
    t = series["t"]
    metrics: dict = {}
    final = ident.latched or ident.theta
    for i, (name, value) in enumerate((("m", true.m), ("c", true.c), ("k", true.k))):
        metrics[f"{name}_true"] = value
        metrics[f"{name}_est"] = final[i]
    for name, value in (("m", true.m), ("c", true.c), ("k", true.k)):
        errs = {}
        for s in (0.1, 0.2, 0.3):
            idx = int(np.argmin(np.abs(t - s)))
            errs[f"{s:g}"] = abs(series[f"{name}_e"][idx] - value) / value if s <= t[-1] + 1e-9 else None
        metrics[f"{name}_rel_err"] = errs
    # first zero of det A after the start-up (the chapter: about 1.02 s for Fig. 1)
    det = series["det"]
    later = np.where((t[1:] > 0.05) & (np.sign(det[1:]) != np.sign(det[:-1])))[0]
    metrics["det_first_zero_time"] = float(t[later[0] + 1]) if len(later) else None
    metrics["latched"] = ident.latched is not None
    return metrics, series
