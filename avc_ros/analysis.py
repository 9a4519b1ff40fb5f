"""Offline analysis of a recording: the time series of ``avc sim`` rebuilt from the bag, and its metrics.

No rclpy needed. Samples are aligned on the state stamps (the plant's sample
times); repeated stamps (lockstep retries, republished commands) count once.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from . import bag
from . import interfaces as ifc
from .config import Config, ConfigError
from .core import scenario
from .core.metrics import identification_metrics, tracking_metrics
from .core.simulation import simulate_closed_loop
from .interfaces import ESTIMATE_FIELDS

# the graph's topics as recorded (resolved in the root namespace)
STATE = ifc.absolute(ifc.STATE_TOPIC)
COMMAND = ifc.absolute(ifc.COMMAND_TOPIC)
DISTURBANCE = ifc.absolute(ifc.DISTURBANCE_TOPIC)
ESTIMATE = ifc.absolute(ifc.ESTIMATE_TOPIC)
DISTURBANCE_ESTIMATE = ifc.absolute(ifc.DISTURBANCE_ESTIMATE_TOPIC)
DIAGNOSTICS = ifc.DIAGNOSTICS_TOPIC
#: What :func:`analyze` reads of a recording (the other topics are skipped unread).
ANALYSIS_TOPICS = frozenset({STATE, COMMAND, DISTURBANCE, ESTIMATE, DISTURBANCE_ESTIMATE, DIAGNOSTICS})


def _first_by_stamp(stamps: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """values[k] of the first message whose stamp is ``at[i]``, per i (NaN where none has it)."""
    order = np.argsort(stamps, kind="stable")
    unique, first = np.unique(stamps[order], return_index=True)
    pick = order[first]
    where = np.searchsorted(unique, at)
    found = (where < len(unique)) & (unique[np.minimum(where, len(unique) - 1)] == at)
    out = np.full((len(at),) + values.shape[1:], math.nan)
    out[found] = values[pick[where[found]]]
    return out


def load_series(rec: bag.Recording) -> dict[str, np.ndarray]:
    """Columns t, x1, v1, x2, v2, u_applied and, where recorded, u, f, f_e, omega_e, amplitude_e, phase_e."""
    if STATE not in rec.types or not rec.messages[STATE]:
        raise bag.BagError(
            f"{rec.mcap_file}: no {STATE} messages; this recording has {sorted(rec.types) or 'no topics'}"
        )
    paths = ["position[0]", "velocity[0]", "position[1]", "velocity[1]", "effort[1]"]
    cols = bag.columns(rec, STATE, paths)
    ok = np.isfinite(np.column_stack([cols[p] for p in paths[:4]])).all(axis=1)  # both carts, both quantities
    raw = cols["stamp_ns"][ok]
    stamps = np.unique(raw)  # sorted; a repeated stamp (lockstep retry) counts once
    rows = _first_by_stamp(raw, np.column_stack([cols[p][ok] for p in paths]), stamps)
    series = {
        "t": stamps.astype(float) * 1e-9,
        "x1": rows[:, 0],
        "v1": rows[:, 1],
        "x2": rows[:, 2],
        "v2": rows[:, 3],
    }
    # the effort of sample k is the force held over [t_{k-1}, t_k]: shift it back to the interval's start
    applied = np.full(len(stamps), math.nan)
    applied[:-1] = rows[1:, 4]
    series["u_applied"] = applied

    for name, topic in (("u", COMMAND), ("f", DISTURBANCE), ("f_e", DISTURBANCE_ESTIMATE)):
        if topic in rec.types and rec.messages[topic]:
            c = bag.columns(rec, topic, ["wrench.force.x"])
            series[name] = _first_by_stamp(c["stamp_ns"], c["wrench.force.x"], stamps)
    if ESTIMATE in rec.types and rec.messages[ESTIMATE]:
        names = ("t", "omega_e", "amplitude_e", "phase_e")
        c = bag.columns(rec, ESTIMATE, [f"data[{ESTIMATE_FIELDS.index(n)}]" for n in names])
        est = np.column_stack([c[f"data[{ESTIMATE_FIELDS.index(n)}]"] for n in names])
        est = est[np.isfinite(est[:, 0])]
        answered = np.round(est[:, 0] * 1e9).astype(np.int64)  # the sample time the estimate answers
        series["omega_e"], series["amplitude_e"], series["phase_e"] = _first_by_stamp(answered, est[:, 1:], stamps).T
    return series


def plant_statistics(rec: bag.Recording) -> dict:
    """The plant node's last diagnostics (its whole-run loop statistics), values as numbers where they are."""
    if DIAGNOSTICS not in rec.types:
        return {}
    last = {}
    for m in rec.decode(DIAGNOSTICS):
        for status in m.status:
            if status.name == "avc_ros: plant_node":
                last = {kv.key: kv.value for kv in status.values}
    out = {}
    for k, v in last.items():
        try:
            out[k] = float(v) if v != "" else None
        except ValueError:
            out[k] = v
    return out


def config_of(rec: bag.Recording):
    """The run's Config from the parameters stored in the bag (defaults when it has none)."""
    stored = rec.parameters() or {}
    cfg = Config(str(rec.mcap_file))
    where = f"{rec.mcap_file} (stored parameters)"
    try:
        if not isinstance(stored, dict) or not all(isinstance(v, dict) for v in stored.values()):
            raise ConfigError(f"{where}: expected a mapping of node names to parameter mappings")
        cfg.apply(
            (section, key, value, where)
            for section, values in stored.items()
            for key, value in values.items()
            if key != "use_sim_time"
        )
        cfg.validate_cross()
    except ConfigError as e:
        raise bag.BagError(f"{rec.mcap_file}: stored parameters are not valid: {e}") from None
    return cfg, bool(stored)


def metrics_of(series: dict, cfg) -> tuple[dict, np.ndarray | None]:
    """The ``avc sim`` metrics for which the series has data; also returns the uncontrolled companion x1."""
    plant, ident, ctrl = cfg.section("plant_node"), cfg.section("identifier_node"), cfg.section("controller_node")
    metrics: dict = {}
    t = series["t"]
    if "omega_e" in series:
        ok = np.isfinite(series["omega_e"])
        sub = {k: series[k][ok] for k in ("t", "omega_e", "amplitude_e", "phase_e")}
        if ok.any():
            metrics.update(
                identification_metrics(
                    sub,
                    plant["disturbance_frequency"],
                    plant["disturbance_amplitude"],
                    plant["disturbance_phase"],
                    ident.get("start_time", 0.0),
                )
            )
    uncontrolled = None
    if "u" in series and len(t) > 1:
        h = plant["sample_period"]
        duration = float(t[-1] - t[0])
        unc = simulate_closed_loop(
            scenario.build_plant(plant, t0=float(t[0])), scenario.build_sensor(plant), None, None, None, h, duration
        )
        n = min(len(t), len(unc.series["x1"]))
        uncontrolled = unc.series["x1"][:n]
        tr = {k: v[:n] for k, v in series.items()}
        tr["reference"] = reference_of(tr["t"], ctrl)
        tr["u"] = np.nan_to_num(tr["u"], nan=0.0)
        metrics.update(tracking_metrics(tr, ctrl["reference_end"], uncontrolled))
    metrics["duration"] = float(t[-1] - t[0]) if len(t) else 0.0
    metrics["sample_period"] = plant["sample_period"]
    return metrics, uncontrolled


def reference_of(t: np.ndarray, controller: dict) -> np.ndarray:
    """L*(t) of eq. (24) for the recorded sample times."""
    traj = scenario.build_trajectory(controller)
    return np.array([traj.evaluate(float(x))[0] for x in t])


def recorded_latency(rec: bag.Recording) -> np.ndarray | None:
    """Per sample: receive time of the command minus that of its state at the recorder (s)."""
    if STATE not in rec.messages or COMMAND not in rec.messages:
        return None
    seen: dict[int, int] = {}
    for log, pub, _ in rec.messages[STATE]:
        seen.setdefault(pub, log)
    out = []
    done = set()
    for log, pub, _ in rec.messages[COMMAND]:
        if pub in seen and pub not in done:
            done.add(pub)
            out.append((log - seen[pub]) * 1e-9)
    return np.array(out)


def analyze(
    path, out: Path, fallback_params: str | None = None, extra: dict | None = None, figures: bool = True
) -> tuple[dict, list[str]]:
    """``avc analyze``: read a bag, write metrics.json and the figures to ``out``; returns (metrics, the file
    names written). Raises BagError (and ConfigError for a bad ``fallback_params``)."""
    from . import bagscan

    drawer = FigureProcess() if figures else None  # imports matplotlib while the bag is read
    try:
        return _analyze(bagscan.read(path, topics=ANALYSIS_TOPICS), path, out, fallback_params, extra, drawer)
    finally:
        if drawer is not None:
            drawer.close()


def _analyze(rec, path, out: Path, fallback_params, extra, drawer) -> tuple[dict, list[str]]:
    from .config import load_config
    from .output import write_metrics

    cfg, stored = config_of(rec)
    if not stored and fallback_params:
        cfg = load_config(fallback_params)
    series = load_series(rec)
    jobs = [] if drawer is None else figure_jobs(rec, series, cfg, out, Path(path).name)
    if drawer is not None:
        drawer.submit(jobs)  # drawn in the other process while the metrics are computed here
    metrics, _uncontrolled = metrics_of(series, cfg)
    stats = plant_statistics(rec)
    for key in (
        "achieved_rate_hz",
        "loop_latency_p50",
        "loop_latency_p99",
        "loop_latency_max",
        "late_command_fraction",
    ):
        metrics[key] = stats.get(key)
    if rec.truncated:
        metrics["truncated"] = True
    metrics.update(extra or {})
    metrics["bag"] = str(path)
    write_metrics(out / "metrics.json", metrics)
    if drawer is not None:
        drawer.wait()
    return metrics, ["metrics.json"] + [Path(args[1]).name for _, args, _ in jobs]


def figure_jobs(rec, series: dict, cfg, out: Path, name: str) -> list[tuple]:
    """The figures of a recording, for the topics it has: (plotting function, args, kwargs) each."""
    plant = cfg.section("plant_node")
    omega, amp = plant["disturbance_frequency"], plant["disturbance_amplitude"]
    jobs = []
    if {"u", "f", "f_e", "omega_e"} <= set(series):
        fig = {k: series[k] for k in ("t", "x1", "x2", "u", "f", "f_e", "omega_e", "amplitude_e")}
        fig["reference"] = reference_of(series["t"], cfg.section("controller_node"))
        jobs.append(("figure4", (fig, out / "fig4.png", omega, amp), {"title": f"Fig. 4 from {name}"}))
        start = cfg.section("identifier_node").get("start_time", 0.0)
        jobs.append(("identification_error", (fig, out / "identification_error.png", omega, amp, start), {}))
    latency = recorded_latency(rec)
    if latency is not None and len(latency):
        jobs.append(("latency_histogram", (latency, out / "latency.png"), {}))
    return jobs


def _figures(rec, series: dict, cfg, out: Path, name: str) -> list[str]:
    """The figures of a recording drawn in this process; returns the file names written."""
    from . import plotting

    jobs = figure_jobs(rec, series, cfg, out, name)
    for fn, args, kwargs in jobs:
        getattr(plotting, fn)(*args, **kwargs)
    return [Path(args[1]).name for _, args, _ in jobs]


class FigureProcess:
    """:mod:`avc_ros.plot_worker` as a child process: started at once, sent its figures later.

    Where it cannot be started, or dies, the figures are drawn in this process
    instead; an error while drawing is raised here.
    """

    def __init__(self):
        import subprocess
        import sys

        root = str(Path(__file__).resolve().parents[1])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
        self.jobs: list = []
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "avc_ros.plot_worker"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=env,
            )
        except OSError:
            self.proc = None

    def submit(self, jobs: list) -> None:
        import pickle

        self.jobs = jobs
        if self.proc is None:
            return
        try:
            pickle.dump(jobs, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.close()
        except OSError:  # it died: draw here
            self.close()

    def wait(self) -> None:
        """Until the figures are written; raises what stopped the drawing."""
        import pickle

        result, here = None, self.proc is None
        if not here:
            try:
                result = pickle.load(self.proc.stdout)
            except (EOFError, pickle.UnpicklingError, OSError):
                here = True  # it died before answering
            self.close()
        if here:
            from . import plotting

            for fn, args, kwargs in self.jobs:
                getattr(plotting, fn)(*args, **kwargs)
        elif result is not None:
            raise result

    def close(self) -> None:
        proc, self.proc = self.proc, None
        if proc is None:
            return
        for stream in (proc.stdin, proc.stdout):
            try:
                stream.close()
            except OSError:
                pass
        try:
            proc.wait(timeout=30)
        except Exception:  # noqa: BLE001 -- never leave it behind
            proc.kill()
            proc.wait()
