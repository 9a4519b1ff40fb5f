"""Offline analysis of a recording: the time series of ``avc sim`` rebuilt from the bag, and its metrics.

No rclpy needed. Samples are aligned on the state stamps (the plant's sample
times); repeated stamps (lockstep retries, republished commands) count once.
"""

from __future__ import annotations

import math

import numpy as np

from . import bag
from .config import Config, ConfigError
from .core import scenario
from .core.metrics import identification_metrics, tracking_metrics
from .core.simulation import simulate_closed_loop
from .nodes.common import ESTIMATE_FIELDS

STATE = "/avc/state"
COMMAND = "/avc/force_command"
DISTURBANCE = "/avc/disturbance_true"
ESTIMATE = "/avc/harmonic_estimate"
DISTURBANCE_ESTIMATE = "/avc/disturbance_estimate"
DIAGNOSTICS = "/diagnostics"


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _by_stamp(msgs, value) -> dict[int, float]:
    """stamp ns -> value, first occurrence wins."""
    out: dict[int, float] = {}
    for m in msgs:
        out.setdefault(_ns(m.header.stamp), value(m))
    return out


def load_series(rec: bag.Recording) -> dict[str, np.ndarray]:
    """Columns t, x1, v1, x2, v2, u_applied and, where recorded, u, f, f_e, omega_e, amplitude_e, phase_e."""
    if STATE not in rec.types or not rec.messages[STATE]:
        raise bag.BagError(
            f"{rec.mcap_file}: no {STATE} messages; this recording has {sorted(rec.types) or 'no topics'}"
        )
    states = {}
    for m in rec.decode(STATE):
        ns = _ns(m.header.stamp)
        if ns in states or len(m.position) != 2 or len(m.velocity) != 2:
            continue
        effort = m.effort[1] if len(m.effort) == 2 else math.nan
        states[ns] = (m.position[0], m.velocity[0], m.position[1], m.velocity[1], effort)
    stamps = np.array(sorted(states), dtype=np.int64)
    rows = np.array([states[s] for s in stamps], dtype=float)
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

    def column(topic, value):
        if topic not in rec.types or not rec.messages[topic]:
            return None
        table = _by_stamp(rec.decode(topic), value)
        return np.array([table.get(int(s), math.nan) for s in stamps])

    for name, topic in (("u", COMMAND), ("f", DISTURBANCE), ("f_e", DISTURBANCE_ESTIMATE)):
        col = column(topic, lambda m: m.wrench.force.x)
        if col is not None:
            series[name] = col
    if ESTIMATE in rec.types and rec.messages[ESTIMATE]:
        index = {name: i for i, name in enumerate(ESTIMATE_FIELDS)}
        table = {}
        for m in rec.decode(ESTIMATE):
            d = m.data
            if len(d) != len(ESTIMATE_FIELDS):
                continue
            table.setdefault(int(round(d[0] * 1e9)), d)
        est = np.full((len(stamps), 3), math.nan)
        for i, s in enumerate(stamps):
            d = table.get(int(s))
            if d is not None:
                est[i] = (d[index["omega_e"]], d[index["amplitude_e"]], d[index["phase_e"]])
        series["omega_e"], series["amplitude_e"], series["phase_e"] = est.T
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
    try:
        for section, values in stored.items():
            for key, value in values.items():
                if key != "use_sim_time":
                    cfg.set(section, key, value, f"{rec.mcap_file} (stored parameters)")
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
                    ident["start_time"],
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
