"""Offline analysis of a recording: the time series of ``avc sim`` rebuilt from the bag, and its metrics.

No rclpy needed. Samples are aligned on the state stamps (the plant's sample
times); repeated stamps (lockstep retries, republished commands) count once.
States the plant published while not actuating (``frame_id = "inactive"``,
:func:`avc_ros.interfaces.is_inactive_state`) are not loop samples: they are
left out of the series (:func:`loop_states`) and counted (``inactive_states``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .. import bag
from .. import interfaces as ifc
from ..config import Config, ConfigError
from ..core import scenario
from ..core.metrics import identification_metrics, merge_metrics, tracking_metrics, truth_metrics
from ..core.simulation import simulate_closed_loop
from ..drivers.host import faults_of
from ..interfaces import ESTIMATE_FIELDS
from ..stamps import ns_of

# the graph's topics as recorded (resolved in the root namespace)
STATE = ifc.absolute(ifc.STATE_TOPIC)
COMMAND = ifc.absolute(ifc.COMMAND_TOPIC)
DISTURBANCE = ifc.absolute(ifc.DISTURBANCE_TOPIC)
ESTIMATE = ifc.absolute(ifc.ESTIMATE_TOPIC)
DISTURBANCE_ESTIMATE = ifc.absolute(ifc.DISTURBANCE_ESTIMATE_TOPIC)
DIAGNOSTICS = ifc.DIAGNOSTICS_TOPIC
LATENCY = ifc.absolute(ifc.LATENCY_TOPIC)
#: What :func:`analyze` reads of a recording (the other topics are skipped unread).
PARAMETER_EVENTS = ifc.PARAMETER_EVENTS_TOPIC
ANALYSIS_TOPICS = frozenset(
    {STATE, COMMAND, DISTURBANCE, ESTIMATE, DISTURBANCE_ESTIMATE, DIAGNOSTICS, LATENCY, PARAMETER_EVENTS}
)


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


class Series(dict):
    """The columns of :func:`load_series` (a dict of arrays) and the state stamps it refused as outliers."""

    outliers: np.ndarray  # int64 ns, in receive order


#: A state stamp farther than this from the median of its neighbours (5 received before it, 5 after), and more
#: than OUTLIER_STEPS sample steps, is an outlier: a clock jump or a forged sample, not part of the stream (which is
#: sorted, with gaps only where samples were lost; a stalled recorder loses seconds, not more).
OUTLIER_S = 10.0
OUTLIER_STEPS = 1000


def stamp_outliers(stamps: np.ndarray) -> np.ndarray:
    """Which ``stamps`` (ns, in receive order) are isolated outliers: bool per stamp.

    The median of each stamp's 11-neighbourhood in receive order equals the
    stamp itself in a sorted stream, gaps and repeats included; a stamp far from
    it is one that does not belong (runs of more than 5 such stamps are not
    isolated and stay; their allocation is bounded in :func:`metrics_of`).
    """
    n = len(stamps)
    if n < 3:
        return np.zeros(n, dtype=bool)
    half = min(5, (n - 1) // 2)
    full = np.median(np.lib.stride_tricks.sliding_window_view(stamps, 2 * half + 1), axis=1)
    median = np.concatenate([np.full(half, full[0]), full, np.full(half, full[-1])])  # edges: the nearest window
    steps = np.diff(np.unique(stamps))
    step = float(np.median(steps)) if len(steps) else 0.0
    return np.abs(stamps - median) > max(OUTLIER_S * 1e9, OUTLIER_STEPS * step)


#: the metrics taken from the plant's own diagnostics (its final statistics)
PLANT_METRICS = (
    "achieved_rate_hz",
    "loop_latency_p50",
    "loop_latency_p99",
    "loop_latency_max",
    "late_command_fraction",
)


def loop_states(rec: bag.Recording) -> list:
    """The recording's state messages (log ns, publish ns, CDR) that are loop samples: those marked as not
    actuating (the plant's states while inactive) left out."""
    return [row for row in rec.messages.get(STATE, ()) if not ifc.is_inactive_state(row[2])]


def inactive_state_count(rec: bag.Recording) -> int:
    """How many of the recording's states the plant published while not actuating."""
    return sum(1 for row in rec.messages.get(STATE, ()) if ifc.is_inactive_state(row[2]))


def _loop_only(rec: bag.Recording) -> bag.Recording:
    """``rec`` itself if it holds no inactive state, else a shallow copy whose state topic has the loop samples
    only."""
    import copy

    loop = loop_states(rec)
    if len(loop) == len(rec.messages.get(STATE, ())):
        return rec
    view = copy.copy(rec)
    view.messages = {**rec.messages, STATE: loop}
    return view


def load_series(rec: bag.Recording) -> Series:
    """Columns t, x1, v1, x2, v2, u_applied and, where recorded, u, f, f_e, omega_e, amplitude_e, phase_e.

    State stamps far from their neighbours' (:func:`stamp_outliers`) are refused;
    they are in ``series.outliers``. States marked as not actuating are left out (:func:`loop_states`).
    """
    rec = _loop_only(rec)
    if STATE not in rec.types or not rec.messages[STATE]:
        raise bag.BagError(
            f"{rec.mcap_file}: no {STATE} messages; this recording has {sorted(rec.types) or 'no topics'}"
        )
    paths = ["position[0]", "velocity[0]", "position[1]", "velocity[1]", "effort[1]"]
    cols = bag.columns(rec, STATE, paths)
    ok = np.isfinite(np.column_stack([cols[p] for p in paths[:4]])).all(axis=1)  # both carts, both quantities
    far = stamp_outliers(cols["stamp_ns"])
    outliers = cols["stamp_ns"][far]
    ok &= ~far
    raw = cols["stamp_ns"][ok]
    stamps = np.unique(raw)  # sorted; a repeated stamp (lockstep retry) counts once
    rows = _first_by_stamp(raw, np.column_stack([cols[p][ok] for p in paths]), stamps)
    series = Series({
        "t": stamps.astype(float) * 1e-9,
        "x1": rows[:, 0],
        "v1": rows[:, 1],
        "x2": rows[:, 2],
        "v2": rows[:, 3],
    })  # fmt: skip
    series.outliers = outliers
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


def decoded(rec: bag.Recording, topic: str) -> list:
    """The messages of ``topic``: read by :mod:`avc_ros.bag.cdr` where it knows them all (it needs no
    rosbags, whose type store takes longer to build than the analysis to run), else by ``rec.decode``."""
    from ..bag import cdr

    msgs = cdr.decode_all(rec.types[topic], (data for _, _, data in rec.messages[topic]))
    return msgs if msgs is not None else rec.decode(topic)


def plant_statistics(rec: bag.Recording) -> dict:
    """The plant node's last diagnostics (its whole-run loop statistics), values as numbers where they are."""
    return node_statistics(rec, "plant_node")


def node_statistics(rec: bag.Recording, node: str) -> dict:
    """A node's last diagnostics (``avc_ros: NODE``) in the recording, values as numbers where they are.

    The statuses of that name may come from more than one source (``run_id`` and ``process`` differ: a replay
    into the run's domain, a foreign node of the name): then the last status of the run the recording belongs
    to (its :data:`avc_ros.interfaces.RUN_METADATA`) is taken, or the last of all when the bag names no run,
    and ``diagnostics_sources`` counts the sources (``diagnostics_source_list``: each with its statuses)."""
    if DIAGNOSTICS not in rec.types:
        return {}
    run_id = rec.metadata.get(ifc.RUN_METADATA, {}).get("run_id", "")
    last, own = {}, {}
    sources: dict = {}  # (run_id, process) -> statuses
    for m in decoded(rec, DIAGNOSTICS):
        for status in m.status:
            if status.name == f"avc_ros: {node}":
                last = {kv.key: kv.value for kv in status.values}
                source = (last.get("run_id", ""), last.get("process", ""))
                sources[source] = sources.get(source, 0) + 1
                if run_id and source[0] == run_id:
                    own = last
    out = {}
    for k, v in (own or last).items():
        try:
            out[k] = float(v) if v != "" else None
        except ValueError:
            out[k] = v
    if len(sources) > 1:
        out["diagnostics_sources"] = float(len(sources))
        out["diagnostics_source_list"] = "; ".join(
            f"{r or 'no run'}, {proc or 'no process'}: {n} statuses" for (r, proc), n in sources.items()
        )
    return out


def parameter_changes(rec: bag.Recording) -> list[dict]:
    """Every parameter set or deleted during the recording, from ``/parameter_events`` (declarations at a
    node's start are not changes): ``{"t", "node", "parameter", "value"}`` each, in recorded order, ``t`` in s
    after the recording's first message, ``value`` None for a deleted parameter."""
    if rec.types.get(PARAMETER_EVENTS) != ifc.PARAMETER_EVENT_TYPE or not rec.messages.get(PARAMETER_EVENTS):
        return []
    first = min(rows[0][0] for rows in rec.messages.values() if rows)
    out = []
    logs = [log for log, _pub, _data in rec.messages[PARAMETER_EVENTS]]
    for log, event in zip(logs, rec.decode(PARAMETER_EVENTS), strict=True):
        changed = [(p.name, _parameter_value(p.value)) for p in event.changed_parameters]
        changed += [(p.name, None) for p in event.deleted_parameters]
        for name, value in changed:
            out.append(dict(t=(log - first) * 1e-9, node=event.node, parameter=name, value=value))
    return out


def _parameter_value(v):
    """A ParameterValue's value as a plain number, string, bool or list (None when not set)."""
    fields = (None, "bool_value", "integer_value", "double_value", "string_value", "byte_array_value")
    fields += ("bool_array_value", "integer_array_value", "double_array_value", "string_array_value")
    field = fields[v.type] if 0 <= v.type < len(fields) else None
    if field is None:
        return None
    value = getattr(v, field)
    return value.tolist() if hasattr(value, "tolist") else list(value) if isinstance(value, (list, tuple)) else value


#: The plug-in selectors a recording made before they were stored ran with: the defaults of that time, the
#: chapter's scheme (the robust path became the default later; a recording now stores every selector).
LEGACY_SELECTORS = {"identifier_node": {"method": "algebraic"}, "controller_node": {"scheme": "chapter"}}


def config_of(rec: bag.Recording):
    """The run's Config from the parameters stored in the bag (defaults when it has none). A stored node section
    without its plug-in selector is from a recording that predates them: :data:`LEGACY_SELECTORS`."""
    stored = rec.parameters() or {}
    if isinstance(stored, dict):
        stored = {
            section: ({**LEGACY_SELECTORS.get(section, {}), **values} if isinstance(values, dict) else values)
            for section, values in stored.items()
        }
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


#: A replayed measurement farther than this from the recorded one (m) means the replay is not the recorded run.
REPLAY_TOLERANCE = 1e-9


def true_x1(series: dict, plant: dict) -> tuple[np.ndarray | None, str]:
    """The true x1 of a recording of the simulated plant, and where it comes from (or why there is none).

    The ``sim`` driver is deterministic: its true state follows from its parameters (stored in the bag) and the
    force it applied (the state's effort). The run is replayed through the same plant and sensor, from rest at
    t = 0, and accepted only if every replayed measurement equals the recorded one (to
    :data:`REPLAY_TOLERANCE`); a real plant's true state is unknown, and a recording with samples missing cannot
    be replayed. Returns (x1_true per sample or None, "replayed" or "unavailable: why").
    """
    if plant.get("driver", "sim") != "sim":
        return None, f"unavailable: driver {plant['driver']!r} (only the simulated plant's true state is known)"
    t, h = series["t"], plant["sample_period"]
    n = len(t)
    k = np.arange(n)
    if n < 2 or np.max(np.abs(t - k * h)) > 0.25 * h:
        return None, "unavailable: the recording does not hold every sample from t = 0"
    applied = series["u_applied"]
    if not np.isfinite(applied[:-1]).all():
        return None, "unavailable: the applied force of some sample is missing"
    sim = scenario.build_plant(plant)
    sensor = scenario.build_sensor(plant)
    x1t = np.empty(n)
    meas = np.empty((n, 2))
    for i in range(n):
        state = sim.state
        m = sensor.measure(*state)
        x1t[i] = state.x1
        meas[i] = m.x1, m.x2
        if i < n - 1:
            sim.step(float(applied[i]), h)
    recorded = np.column_stack((series["x1"], series["x2"]))
    if not np.max(np.abs(meas - recorded)) <= REPLAY_TOLERANCE:
        return None, "unavailable: replaying the recorded force does not give the recorded positions"
    return x1t, "replayed"


def metrics_of(series: dict, cfg) -> tuple[dict, np.ndarray | None]:
    """The ``avc sim`` metrics for which the series has data; also returns the uncontrolled companion x1."""
    plant, ident, ctrl = cfg.simulated_plant(), cfg.section("identifier_node"), cfg.section("controller_node")
    metrics: dict = {}
    t = series["t"]
    start_time = ident.get("start_time", 0.0)
    disturbance = scenario.build_disturbance(plant)
    change = getattr(disturbance, "change_time", None)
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
                    start_time,
                )
            )
            # against the true disturbance at each time; the tracking keys of the true x1 follow below
            sub["reference"] = np.zeros(len(sub["t"]))
            truth = truth_metrics(sub, ctrl["reference_end"], disturbance, None, start_time)
            merge_metrics(metrics, {k: truth[k] for k in ("omega_rel_err", "amplitude_rel_err")})
    uncontrolled = None
    if "u" in series and len(t) > 1:
        h = plant["sample_period"]
        # compared sample by sample below: never more samples than were recorded, whatever the stamps' span
        duration = min(float(t[-1] - t[0]), (len(t) - 1) * h)
        unc = simulate_closed_loop(
            scenario.build_plant(plant, t0=float(t[0])), scenario.build_sensor(plant), None, None, None, h, duration
        )
        n = min(len(t), len(unc.series["x1"]))
        uncontrolled = unc.series["x1"][:n]
        tr = {k: v[:n] for k, v in series.items()}
        tr["reference"] = reference_of(tr["t"], ctrl)
        tr["u"] = np.nan_to_num(tr["u"], nan=0.0)
        metrics.update(tracking_metrics(tr, ctrl["reference_end"], uncontrolled, change_time=change))
        x1t, source = true_x1(tr, plant)
        if x1t is not None:
            tr["x1_true"] = x1t
        tr.setdefault("omega_e", np.full(n, math.nan))
        tr.setdefault("amplitude_e", np.full(n, math.nan))
        truth = truth_metrics(tr, ctrl["reference_end"], disturbance, unc.series["x1_true"][:n], start_time)
        for key in ("omega_rel_err", "amplitude_rel_err"):
            truth.pop(key)  # from the estimates above
        metrics.update(truth)
        metrics["x1_true_source"] = source
    metrics["duration"] = float(t[-1] - t[0]) if len(t) else 0.0
    metrics["sample_period"] = plant["sample_period"]
    outliers = getattr(series, "outliers", ())
    if len(outliers):
        metrics["stamp_outliers"] = len(outliers)
    return metrics, uncontrolled


def reference_of(t: np.ndarray, controller: dict) -> np.ndarray:
    """L*(t) of eq. (24) for the recorded sample times."""
    return scenario.build_trajectory(controller).positions(t)


def recording_gaps(rec: bag.Recording, sent: dict[str, int] | None = None) -> dict[str, int]:
    """topic -> messages its publishers sent that the recording misses: the recorder's count at its end (from
    the sent counts of the diagnostics it received), or, where more, what ``sent`` (topic -> messages the
    nodes sent, from their own final counts: ``avc run``) says beyond what the bag holds or lost in damage.

    The recorder's count alone misses what a node sent after its last diagnostics that reached the recorder
    (a recorder stalled until the node had exited: issue 30.9)."""
    out = {}
    for topic, n in rec.metadata.get(bag.GAPS_METADATA, {}).items():
        try:
            out[topic] = int(n)
        except (TypeError, ValueError):
            continue
    lost: dict[str, int] = {}
    for d in rec.damage:
        for topic, n in d.lost.items():
            lost[topic] = lost.get(topic, 0) + n
    for topic, n in (sent or {}).items():
        if topic in rec.messages:  # the topics read (analysis reads ANALYSIS_TOPICS)
            out[topic] = max(out.get(topic, 0), n - len(rec.messages[topic]) - lost.get(topic, 0))
    return {t: n for t, n in out.items() if n > 0}


def plant_latency(rec: bag.Recording) -> np.ndarray | None:
    """The plant's own per-sample loop latency (s) from ``avc/loop_latency``: state publication to command
    arrival on the plant's monotonic clock, one value per answered sample (the first, for a retried one)."""
    if LATENCY not in rec.messages or rec.types.get(LATENCY) != ifc.ESTIMATE_TYPE:
        return None
    width = len(ifc.LATENCY_FIELDS)
    rows = [np.asarray(m.data, dtype=float) for m in decoded(rec, LATENCY)]
    rows = [r for r in rows if r.size % width == 0]
    if not rows:
        return np.empty(0)
    return np.concatenate(rows).reshape(-1, width)[:, 1]


def recorded_latency(rec: bag.Recording) -> np.ndarray | None:
    """Per sample: receive time of the command minus that of its state at the recorder (s). A different
    clock and a different path from the plant's measurement (it can be negative); for bags without it."""
    if STATE not in rec.messages or COMMAND not in rec.messages:
        return None
    # a command carries its state's stamp (the header, not the publish time: that is the send time)
    states, commands = loop_states(rec), rec.messages[COMMAND]
    state_log = np.fromiter((r[0] for r in states), np.int64, len(states))
    command_log = np.fromiter((r[0] for r in commands), np.int64, len(commands))
    state_stamp, stamped = header_stamps(rec.types[STATE], states)
    state_log, state_stamp = state_log[stamped], state_stamp[stamped]
    command_stamp, stamped = header_stamps(rec.types[COMMAND], commands)
    stamps, first_state = np.unique(state_stamp, return_index=True)  # sorted; the first state of each stamp
    command = np.flatnonzero(stamped)
    command = command[np.sort(np.unique(command_stamp[command], return_index=True)[1])]  # each stamp's first
    at = np.searchsorted(stamps, command_stamp[command])
    ok = at < len(stamps)
    ok[ok] = stamps[at[ok]] == command_stamp[command[ok]]  # the commands whose stamp a state has
    return (command_log[command[ok]] - state_log[first_state[at[ok]]]) * 1e-9


def header_stamps(msgtype: str, rows) -> tuple[np.ndarray, np.ndarray]:
    """(stamp ns, has one) per message (log, publish, CDR) of ``rows``: :func:`avc_ros.bag.source_time_ns`
    of each, in one pass over their first 12 bytes (None there is False here)."""
    n = len(rows)
    if msgtype not in ifc.STAMPED_TYPES or not n:
        return np.zeros(n, np.int64), np.zeros(n, bool)
    head = np.frombuffer(b"".join(r[2][:12].ljust(12, b"\0") for r in rows), np.uint8).reshape(n, 12)
    stamped = np.fromiter((len(r[2]) >= 12 for r in rows), bool, n)
    fields = np.ascontiguousarray(head[:, 4:12])
    little = fields.view([("sec", "<i4"), ("nsec", "<u4")]).ravel()
    big = fields.view([("sec", ">i4"), ("nsec", ">u4")]).ravel()
    is_little = head[:, 1] == 1
    sec = np.where(is_little, little["sec"], big["sec"]).astype(np.int64)
    nsec = np.where(is_little, little["nsec"], big["nsec"]).astype(np.int64)
    return ns_of(sec, nsec), stamped


#: A per-sample topic whose first message answers a state more than this many samples after the recording's
#: first state starts late: the recording lacks its first messages (a recorder that matched it late, or a node
#: that did not answer the first states).
LATE_START_SAMPLES = 2
#: The per-sample topics that answer (or accompany) each state: (column of :func:`load_series`, topic).
PER_SAMPLE = (("u", COMMAND), ("omega_e", ESTIMATE), ("f_e", DISTURBANCE_ESTIMATE), ("f", DISTURBANCE))


def late_starts(series: dict, h: float) -> dict[str, float | None]:
    """topic -> how much later (s of sample time) than the first state its first message is, for each recorded
    per-sample topic that starts more than :data:`LATE_START_SAMPLES` samples late (None: none of its
    messages is for a recorded state)."""
    t = series["t"]
    out: dict[str, float | None] = {}
    for column, topic in PER_SAMPLE:
        if column not in series or not len(t):
            continue
        have = np.flatnonzero(np.isfinite(series[column]))
        if not len(have):
            out[topic] = None
        elif t[have[0]] - t[0] > (LATE_START_SAMPLES + 0.5) * h:
            out[topic] = float(t[have[0]] - t[0])
    return out


def late_start_lines(late: dict, h: float) -> list[str]:
    """One warning line per topic of :func:`late_starts`."""
    lines = []
    for topic, dt in late.items():
        if dt is None:
            lines.append(f"{topic}: none of its messages is for a recorded {STATE} sample")
        else:
            n = round(dt / h)
            lines.append(
                f"{topic} starts {dt:.3f} s ({n} samples) after {STATE}: the recording has none of its messages "
                f"for the first {n} samples"
            )
    return lines


def _names(entries: list[tuple[str, str | None]]) -> str:
    """ "omega_rel_err @ 0.02, 0.05 s, tracking_err_max_steady" from (metric, time key or None) pairs."""
    subs: dict[str, list[str]] = {}
    for key, sub in entries:
        subs.setdefault(key, [])
        if sub is not None:
            subs[key].append(sub)
    out = []
    for key, times in subs.items():
        if not times:
            out.append(key)
            continue
        seconds = [x for x in times if x != "end"]
        at = ", ".join(seconds) + (" s" if seconds else "") + (", end" if "end" in times and seconds else "")
        out.append(f"{key} @ {at or 'end'}")
    return ", ".join(out)


def not_computed(metrics: dict, series: dict, cfg, stats: dict) -> list[tuple[str, str]]:
    """The metrics :func:`metrics_of` and the loop statistics could not give (null, or missing for want of a
    topic), grouped by the reason: ``[(reason, "metric, metric @ 0.02, 0.05 s, ..."), ...]``, in the order
    first met."""
    plant, ident = cfg.simulated_plant(), cfg.section("identifier_node")
    t = series["t"]
    start_time = ident.get("start_time", 0.0)
    reasons: dict[str, list] = {}

    def add(reason: str, name: str, sub: str | None = None) -> None:
        reasons.setdefault(reason, []).append((name, sub))

    # identification: the estimates against the true disturbance at fixed times after the start
    estimated = np.isfinite(series["omega_e"]) if "omega_e" in series else np.zeros(len(t), dtype=bool)
    if not estimated.any():
        why = f"no {ESTIMATE} in the recording" if "omega_e" not in series else f"no {ESTIMATE} for a recorded state"
        add(why, "omega_est, amplitude_est, phase_est, omega_rel_err, amplitude_rel_err (identification)")
    else:
        te = t[estimated]
        disturbance = scenario.build_disturbance(plant)
        for key, true in (("omega_rel_err", disturbance.true_omega), ("amplitude_rel_err", disturbance.true_amplitude)):
            for sub, value in (metrics.get(key) or {}).items():
                if value is not None:
                    continue
                when = float(te[-1]) if sub == "end" else start_time + float(sub)
                if when < te[0] - 1e-9:
                    add(f"the recorded estimates start at t = {te[0]:.4f} s", key, sub)
                elif when > te[-1] + 1e-9:
                    add(f"the recorded estimates end at t = {te[-1]:.4f} s", key, sub)
                elif true(when) == 0.0:
                    add("no relative error of a true value of 0", key, sub)
                else:
                    add("no estimate at that time", key, sub)
    # tracking: the steady window after the reference's end, and the true x1 where it is known
    if "u" not in series:
        add(f"no {COMMAND} in the recording", "tracking_err_*, attenuation_db, u_max_abs and the *_true (tracking)")
    else:
        window = metrics.get("steady_window_start")
        short = window is not None and np.count_nonzero(t >= window) < 2
        ends = f"the recording ends at t = {t[-1]:.4f} s, before the steady window (from t = {window} s)"
        source = str(metrics.get("x1_true_source", ""))
        for key, value in metrics.items():
            if value is not None or not (key.startswith(("tracking_err", "x1_oscillation", "attenuation", "reconv"))):
                continue
            if key.endswith("_true") and source.startswith("unavailable"):
                add(f"the true x1 is {source}", key)
            elif key.startswith("reconverge_time") and source.startswith("unavailable"):
                add(f"the true x1 is {source}", key)
            elif key.startswith("reconverge_time"):
                add("the true x1 does not settle within the bound after the change, up to the end", key)
            elif short:
                add(ends, key)
            else:
                add("x1 does not oscillate in the steady window (an rms of 0)", key)
    for key in PLANT_METRICS:
        if key in metrics and metrics[key] is None:
            add("the recording has no plant_node diagnostics" if not stats else "the plant does not report it", key)
    return [(why, _names(entries)) for why, entries in reasons.items()]


def analyze(
    path,
    out: Path,
    fallback_params: str | None = None,
    extra: dict | None = None,
    figures: bool = True,
    while_drawing=None,
    sent: dict[str, int] | None = None,
    drawer: FigureProcess | None = None,
) -> tuple[dict, list[str], list[str]]:
    """``avc analyze``: read a bag, write metrics.json and the figures to ``out``; returns (metrics, the file
    names written, warnings: damage found, stamps refused). Raises BagError (OutputError for what cannot be
    written) and ConfigError for a bad ``fallback_params``. ``while_drawing(metrics)``, if given, is called
    once metrics.json is written, while the figures are still being drawn in the other process (work that
    costs no time then, such as rendering the metrics table). ``sent``: the nodes' own final sent counts per
    topic (``avc run``), for :func:`recording_gaps`. ``drawer``: the figure process, started earlier by the caller
    (``avc run`` starts it with the run, so that it has imported matplotlib by the time the bag is read); it is
    closed here."""
    from ..bag import summary

    if drawer is None and figures:
        drawer = FigureProcess()  # imports matplotlib while the bag is read
    elif not figures and drawer is not None:
        drawer.close()
        drawer = None
    try:
        return _analyze(
            summary.read(path, topics=ANALYSIS_TOPICS), path, out, fallback_params, extra, drawer, while_drawing, sent
        )
    finally:
        if drawer is not None:
            drawer.close()


def _analyze(rec, path, out: Path, fallback_params, extra, drawer, while_drawing, sent=None) -> tuple[dict, list, list]:
    from ..config import load_config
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
    for key in PLANT_METRICS:
        metrics[key] = stats.get(key)
    if "u_applied" in series and np.isfinite(series["u_applied"]).any():
        # the force the plant applied (the state's effort), whoever commanded it: a rogue publisher's too
        metrics["u_applied_max_abs"] = float(np.nanmax(np.abs(series["u_applied"])))
    metrics["faults"] = faults_of(stats) if stats else []
    changes = parameter_changes(rec)
    if changes:  # every parameter set while recording (ros2 param set), whichever node took it
        metrics["parameter_changes"] = changes
    n_inactive = inactive_state_count(rec)
    if n_inactive:  # states of the plant while not actuating: recorded, not part of the series
        metrics["inactive_states"] = n_inactive
    if rec.truncated:
        metrics["truncated"] = True
    warnings = []
    if rec.damage:
        metrics["messages_lost"] = rec.messages_lost
        warnings += [f"{rec.mcap_file}: damaged: {d.describe()}" for d in rec.damage]
    if len(series.outliers):
        stamps = ", ".join(f"{s * 1e-9:.3f} s" for s in series.outliers[:5].tolist())
        warnings.append(f"refused {len(series.outliers)} state(s) whose stamp is far from its neighbours': {stamps}")
    gaps = recording_gaps(rec, sent)
    if gaps:
        metrics["recording_gaps"] = gaps
    h = cfg.section("plant_node")["sample_period"]
    warnings += late_start_lines(late_starts(series, h), h)
    warnings += [f"not computed: {names}: {why}" for why, names in not_computed(metrics, series, cfg, stats)]
    for key in ("realtime_priority", "cpu_affinity", "lock_memory"):
        if stats.get(key) is not None:
            metrics[key] = stats[key]
    metrics.update(extra or {})
    metrics["bag"] = str(path)
    write_metrics(out / "metrics.json", metrics)
    if while_drawing is not None:
        while_drawing(metrics)
    if drawer is not None:
        drawer.wait()
    return metrics, ["metrics.json"] + [Path(args[1]).name for _, args, _ in jobs], warnings


def figure_jobs(rec, series: dict, cfg, out: Path, name: str) -> list[tuple]:
    """The figures of a recording, for the topics it has: (plotting function, args, kwargs) each."""
    plant = cfg.simulated_plant()  # the truth of a simulated plant, the far end's of a udp run
    omega, amp = plant["disturbance_frequency"], plant["disturbance_amplitude"]
    jobs = []
    if {"u", "f", "f_e", "omega_e"} <= set(series):
        fig = {k: series[k] for k in ("t", "x1", "x2", "u", "f", "f_e", "omega_e", "amplitude_e")}
        fig["reference"] = reference_of(series["t"], cfg.section("controller_node"))
        jobs.append(("figure4", (fig, out / "fig4.png", omega, amp), {"title": f"Fig. 4 from {name}"}))
        start = cfg.section("identifier_node").get("start_time", 0.0)
        jobs.append(("identification_error", (fig, out / "identification_error.png", omega, amp, start), {}))
    # the plant's own per-sample measurement; older bags have only the recorder's receive times
    latency, at_plant = plant_latency(rec), True
    if latency is None or not len(latency):
        latency, at_plant = recorded_latency(rec), False
    if latency is not None and len(latency):
        jobs.append(("latency_histogram", (latency, out / "latency.png"), {"at_plant": at_plant}))
    return jobs


def _figures(rec, series: dict, cfg, out: Path, name: str) -> list[str]:
    """The figures of a recording drawn in this process; returns the file names written."""
    from . import plotting

    jobs = figure_jobs(rec, series, cfg, out, name)
    for fn, args, kwargs in jobs:
        getattr(plotting, fn)(*args, **kwargs)
    return [Path(args[1]).name for _, args, _ in jobs]


class FigureProcess:
    """:mod:`avc_ros.analysis.plot_worker` as a child process: started at once, sent its figures later.

    ``fork``: fork this process (:class:`avc_ros.analysis.plot_worker.Forked`) rather than start a new interpreter;
    by default where :func:`avc_ros.analysis.plot_worker.can_fork`. Where it cannot be started, or dies, the figures
    are drawn in this process instead; an error while drawing is raised here. ``niceness``: added to the child's
    (``avc run`` starts it with the run, whose nodes must not share their CPU with matplotlib's import).
    """

    def __init__(self, fork: bool | None = None, niceness: int = 0):
        import subprocess
        import sys

        from . import plot_worker

        self.jobs: list = []
        self.sender = None
        self.proc = None
        if plot_worker.can_fork() if fork is None else fork:
            try:
                self.proc = plot_worker.Forked()
            except OSError:
                pass
        if self.proc is not None:
            self._nice(niceness)
            return
        root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "avc_ros.analysis.plot_worker"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=env,
            )
        except OSError:
            self.proc = None
        self._nice(niceness)

    def _nice(self, niceness: int) -> None:
        if self.proc is not None and niceness > 0:
            try:  # (raising a child's niceness needs no privilege; only its main thread, before it starts others)
                os.setpriority(os.PRIO_PROCESS, self.proc.pid, os.getpriority(os.PRIO_PROCESS, 0) + niceness)
            except OSError:
                pass

    def submit(self, jobs: list) -> None:
        """Send the jobs; returns at once. The child reads them only once matplotlib is imported, and they do
        not fit in the pipe (2 MB): a thread writes them, while this one goes on with the metrics."""
        import pickle
        import threading

        self.jobs = jobs
        if self.proc is None:
            return
        data = pickle.dumps(jobs, protocol=pickle.HIGHEST_PROTOCOL)
        self.sender = threading.Thread(target=_send, args=(self.proc.stdin, data), daemon=True)
        self.sender.start()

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
        sender, self.sender = self.sender, None
        if sender is not None:
            sender.join(timeout=30)  # the child reads all it is sent before it draws
            if sender.is_alive():  # it hangs: the write fails once it is gone
                proc.kill()
                sender.join()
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


def _send(stream, data: bytes) -> None:
    """FigureProcess's sender thread: the jobs to the child's stdin, then end of file."""
    try:
        stream.write(data)
        stream.close()
    except OSError:  # it died: wait() finds no answer and draws in the parent
        pass
