"""The scenario runners behind ``avc sim`` and ``avc identify-msd``: the chapter's experiments, offline.

Library code (no printing, no files): the CLI, the tests and the benchmarks call these.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..config import Config, ConfigError
from ..core import scenario as sc
from ..core.control import build_law
from ..core.measurement import Sensor
from ..core.metrics import identification_metrics, merge_metrics, tracking_metrics, truth_metrics
from ..core.msd import MassSpringDamperIdentifier
from ..core.plant import MassSpringDamper, MassSpringDamperParameters
from ..core.simulation import SimulationResult, run_loop
from ..drivers.host import faults_of
from ..drivers.offline import FreeDriver, HostedDriver
from ..interfaces import MAX_STAMP_TIME

#: bytes of memory an offline run holds per sample: its closed loop and uncontrolled companion, every sample
#: kept until the end (tracemalloc's peak over ``run_sim``: about 550 B; twice that for the outputs)
BYTES_PER_SAMPLE = 1100


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux: MemAvailable of /proc/meminfo), or None."""
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def check_duration(duration, where: str, sample_period: float | None = None) -> float:
    """``duration`` (s) if a run can last that long, else a ConfigError naming ``where``: it must be a positive
    finite number of seconds within the stamps' range (:data:`~avc_ros.interfaces.MAX_STAMP_TIME`), and, for an
    offline run (``sample_period`` given, s), its samples must fit the available memory (every sample is
    kept: :data:`BYTES_PER_SAMPLE` each)."""
    if isinstance(duration, bool) or not isinstance(duration, (int, float)):
        raise ConfigError(f"{where} {duration!r}: must be a positive number of seconds")
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"{where} {duration}: must be a positive number of seconds")
    if duration > MAX_STAMP_TIME:
        raise ConfigError(f"{where} {duration}: beyond the {MAX_STAMP_TIME} s a message stamp holds (int32 seconds)")
    if sample_period is not None:
        samples = duration / sample_period + 1
        need, have = samples * BYTES_PER_SAMPLE, available_memory()
        if have is not None and need > have:
            raise ConfigError(
                f"{where} {duration}: an offline run keeps every sample in memory: {samples:.3g} samples of "
                f"{sample_period:g} s need about {need / 1e9:.3g} GB, {have / 1e9:.3g} GB are available"
            )
    return float(duration)


class SimulationDiverged(Exception):
    """An offline run whose numbers left the finite range (a too stiff or too light plant for its sample
    period): no metrics are computed from it; ``avc sim`` fails with this one line, a sweep counts a failed
    case."""


def check_finite(results: dict[str, SimulationResult], plant: dict) -> None:
    """SimulationDiverged naming the first series that is not finite, where and when, and the plant's fastest
    undamped mode against its sample period (RK4 is stable for omega h below about 2.8)."""
    for label, result in results.items():
        for name, values in result.series.items():
            bad = np.flatnonzero(~np.isfinite(values))
            if len(bad):
                t = result.series["t"][bad[0]]
                h = plant["sample_period"] / plant["integration_substeps"]
                k1, k2, m1, m2 = plant["k1"], plant["k2"], plant["m1"], plant["m2"]
                omega = math.sqrt(max((k1 + k2) / m1, k2 * (1 / m1 + 1 / m2)))
                raise SimulationDiverged(
                    f"the {label} run diverged: {name} is not finite from t = {t:.6g} s on (sample {bad[0]}); "
                    f"the plant's fastest mode is about {omega:.3g} rad/s, omega h = {omega * h:.3g} per RK4 step "
                    "(stable below about 2.8): check m1, m2, k1, k2 and sample_period"
                )


def closed_loop(cfg: Config, duration: float, law=None, progress=None) -> tuple[SimulationResult, SimulationResult]:
    """The closed loop of ``cfg`` for ``duration`` s (with ``law`` instead of the configured control law, if
    given) and its uncontrolled companion (u = 0): (result, uncontrolled).

    Both run the ``plant_node`` section's driver (``sim`` or a registered sample-synchronous one): the closed
    loop behind the plant node's safety limits, through :class:`~avc_ros.drivers.offline.HostedDriver` (what a
    lockstep ``avc run`` does, sample for sample), the companion at zero force
    (:class:`~avc_ros.drivers.offline.FreeDriver`). The plant's counts (clipped and slewed commands, a travel fault) are
    in ``result.meta["plant"]``."""
    plant, ident, ctrl = cfg.section("plant_node"), cfg.section("identifier_node"), cfg.section("controller_node")
    h = plant["sample_period"]
    runs = []
    for controlled in (True, False):
        port = HostedDriver.from_section(plant) if controlled else FreeDriver(plant)
        try:
            if controlled:
                result = run_loop(
                    port,
                    sc.build_estimator(ident, h),
                    build_law(ctrl, h) if law is None else law,
                    sc.build_trajectory(ctrl),
                    h,
                    duration,
                    progress=progress,
                )
            else:
                result = run_loop(port, None, None, None, h, duration)
        finally:
            port.close()
        result.meta["plant"] = port.statistics()
        runs.append(result)
    return runs[0], runs[1]


def run_sim(cfg: Config, duration: float, progress=None) -> tuple[dict, SimulationResult, SimulationResult]:
    """Section 6 offline (``avc sim``): the closed loop of ``cfg`` for ``duration`` s and its uncontrolled
    companion (u = 0), with the metrics of :mod:`avc_ros.core.metrics`; returns (metrics, result, uncontrolled).

    The plant is ``plant_node.driver`` behind the plant node's safety limits (:func:`closed_loop`): the metrics
    count its clipped and slewed commands, and ``faults`` lists what a graph run would report as faults (a travel
    fault latched, a refused command). ``progress(done, total)`` is called as the closed loop advances. Raises
    ConfigError for a driver that cannot run offline or a duration that
    cannot run (:func:`check_duration`) and SimulationDiverged for a run whose numbers are not finite."""
    plant, ident, ctrl = cfg.simulated_plant(), cfg.section("identifier_node"), cfg.section("controller_node")
    h = plant["sample_period"]
    check_duration(duration, "duration", h)
    result, uncontrolled = closed_loop(cfg, duration, progress=progress)
    check_finite({"closed-loop": result, "uncontrolled": uncontrolled}, plant)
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
    stats = result.meta["plant"]
    metrics["driver"] = stats["driver"]
    for key in ("clipped_commands", "slewed_commands"):
        metrics[key] = stats[key]
    # what makes a graph run a faulted one (a travel fault, a refused command), counted as the plant node does
    metrics["faults"] = faults_of(stats)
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
