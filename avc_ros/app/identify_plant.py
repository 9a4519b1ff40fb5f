"""``avc identify-plant``: the excitation run, the record it gives, and the files the identified model goes to.

Library code (no printing): the CLI, the tests and the benchmark call these. The numerics are in
:mod:`avc_ros.core.plant_id` (identification) and :mod:`avc_ros.core.excitation` (the excitation law).

A run is ``avc run`` with the controller's law switched to ``scheme: excitation`` and the disturbance off
(:func:`excitation_config`): the node graph on whichever driver is selected, in lockstep or real time,
recorded to a bag, behind the plant's safety limits. The record is then read from that bag
(:func:`record_from_bag`), as ``--from-bag`` does for any bag with the state topic.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml

from ..config import WILDCARD, Config, ConfigError, load_config
from ..core import plant_id
from ..core.plant_id import NAMES, Identification, IdentificationError, Record

#: The excitation's travel may be at most this fraction of the travel limits: its governor overshoots its target by up
#: to 30 % (measured: 39 mm for excitation_x1_max = 30 mm, 78 mm for x2_max = 60 mm, over 12 plants).
OVERSHOOT_MARGIN = 0.7
#: m: a fit residual above this is more than the ECP's encoder (1.3 um rms) or a lost packet's held force explain.
RESIDUAL_WARNING = 20e-6

__all__ = ["IdentificationError", "excitation_config", "excite_offline", "record_from_bag", "write_results"]


def excitation_config(path, overrides, duration: float) -> Config:
    """The configuration of an excitation run: the user's file and ``--set`` items, then the controller's law
    ``excitation``, no disturbance, the plant's ``duration``. The excitation's parameters are set with
    ``--set controller_node.excitation_...`` (or in a file whose controller_node has ``scheme: excitation``).
    Its travel (``excitation_x1_max``, ``excitation_x2_max``) must be at most :data:`OVERSHOOT_MARGIN` of the
    plant's travel limits."""
    forced = [
        "controller_node.scheme=excitation",
        "plant_node.disturbance_amplitude=0.0",
        "plant_node.disturbance_second_amplitude=0.0",
        f"plant_node.duration={duration}",
    ]
    cfg = load_config(path, [*overrides, *forced])  # the scheme is selected first: --set excitation_* apply
    plant, ctrl = cfg.section("plant_node"), cfg.section("controller_node")
    for i in (1, 2):
        limit, travel = plant[f"x{i}_limit"], ctrl[f"excitation_x{i}_max"]
        if limit and travel > OVERSHOOT_MARGIN * limit:
            raise ConfigError(
                f"controller_node.excitation_x{i}_max = {travel!r} m: must be at most {OVERSHOOT_MARGIN:.0%} of "
                f"plant_node.x{i}_limit = {limit!r} m (the excitation's governor may overshoot it by 30 %)"
            )
    return cfg


def excite_offline(cfg: Config, duration: float) -> tuple[Record, object]:
    """The excitation run in the core loop (:func:`avc_ros.core.simulation.simulate_closed_loop`, what the
    lockstep graph computes with the sim driver, without the safety layer's slew limit): (record, law)."""
    from ..core import scenario as sc
    from ..core.control import build_law
    from ..core.simulation import simulate_closed_loop
    from ..core.trajectory import BezierTrajectory

    plant = cfg.simulated_plant()
    h = plant["sample_period"]
    law = build_law(cfg.section("controller_node"), h)
    plant_model, sensor = sc.build_plant(plant), sc.build_sensor(plant)
    res = simulate_closed_loop(plant_model, sensor, None, law, BezierTrajectory(), h, duration)
    s = res.series
    return Record(h, s["x1"], s["x2"], s["u"], float(s["t"][0])), law


def record_from_bag(path) -> tuple[Record, Config]:
    """The uniformly sampled record of a bag's loop states (positions and the applied force each reports) and
    the run's configuration stored in it. A missing sample is NaN; the force over an interval whose state was
    lost is the previous one (a target holds its newest command; the command recorded for that sample may not
    be what it applied: in real time it applies the commands that have arrived)."""
    from .. import bag
    from ..analysis.analyze import config_of, load_series

    rec = bag.read_recording(path)
    cfg, _stored = config_of(rec)
    series = load_series(rec)
    plant = cfg.simulated_plant()
    if plant["disturbance_amplitude"] != 0.0 and plant["driver"] == "sim":
        raise IdentificationError(
            f"{path}: the run had a disturbance (plant_node.disturbance_amplitude = "
            f"{plant['disturbance_amplitude']} N): the identification needs f = 0; record one with avc identify-plant"
        )
    h = plant["sample_period"]
    t = series["t"]
    k = np.round((t - t[0]) / h).astype(np.int64)
    n = int(k[-1]) + 1
    x1, x2, u = (np.full(n, math.nan) for _ in range(3))
    x1[k], x2[k] = series["x1"], series["x2"]
    u[k] = series["u_applied"]
    for i in range(1, n - 1):  # a force not reported (its state lost): the previous one held, as a target does
        if not math.isfinite(u[i]):
            u[i] = u[i - 1] if math.isfinite(u[i - 1]) else 0.0
    if n > 1 and not math.isfinite(u[0]):
        u[0] = 0.0
    return Record(h, x1, x2, u, float(t[0])), cfg


def identified_params(values: dict[str, float]) -> dict:
    """The ROS 2 parameter-file document of an identified model: its ``/**`` section."""
    return {WILDCARD: {"ros__parameters": {name: float(values[name]) for name in NAMES}}}


def write_results(out: Path, ident: Identification, rec: Record, seconds: float, source: str) -> list[str]:
    """``identified.yaml`` (the ``/**`` section), ``identification.json`` and ``identification.png`` in
    ``out``; returns the names written."""
    from ..analysis.output import write_metrics
    from ..bag import writing

    text = (
        f"# plant model identified by avc identify-plant from {source}\n"
        "# (m1, m2, k1, k2, k1p, k2p, c1, c2, coulomb1, coulomb2; SI units; see identification.json for the\n"
        "# standard errors). Use it with avc run / avc sim --params-file.\n"
    )
    text += yaml.safe_dump(identified_params(ident.values), sort_keys=False, default_flow_style=False)
    with writing(out / "identified.yaml"):
        (out / "identified.yaml").write_text(text)
    doc = {
        "parameters": {n: {"value": ident.values[n], "std": ident.std[n], "unit": plant_id.UNITS[n]} for n in NAMES},
        "residual_rms": ident.residual_rms,
        "excitation_seconds": seconds,
        "std_method": "Fisher information of the output-error fit (Gauss-Newton, white residuals)",
        "algebraic_stage": ident.algebraic,
        "initial_state": ident.initial_state,
        "source": source,
    }
    write_metrics(out / "identification.json", doc)
    figure(out / "identification.png", rec, ident)
    return ["identified.yaml", "identification.json", "identification.png"]


def figure(path: Path, rec: Record, ident: Identification) -> Path:
    """Measured against simulated positions (identified model, the recorded force) and their residual."""
    from ..analysis.plotting import _save, _subplots

    t = rec.t0 + np.arange(len(rec.x1)) * rec.h
    fig, axes = _subplots(3, 1, figsize=(8, 8), sharex=True)
    for ax, meas, model, name in ((axes[0], rec.x1, ident.x1_model, "x1"), (axes[1], rec.x2, ident.x2_model, "x2")):
        ax.plot(t, meas * 1e3, lw=0.8, label=f"{name} measured")
        ax.plot(t, model * 1e3, lw=0.8, ls="--", label=f"{name} identified model")
        ax.set_ylabel(f"{name} [mm]")
        ax.legend(loc="upper right")
    axes[2].plot(t, (rec.x1 - ident.x1_model) * 1e6, lw=0.6, label="x1")
    axes[2].plot(t, (rec.x2 - ident.x2_model) * 1e6, lw=0.6, label="x2")
    axes[2].set_ylabel("residual [um]")
    axes[2].set_xlabel("t [s]")
    axes[2].legend(loc="upper right")
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle(f"avc identify-plant: residual rms {ident.residual_rms * 1e6:.3g} um")
    fig.tight_layout()
    _save(fig, path)
    return path


def command(args, out: Path, run_graph_fn=None) -> int:
    """``avc identify-plant``: the excitation run through the node graph (or ``--from-bag``), the
    identification, the files; 0 identified, 2 refused (one line naming what the record cannot identify,
    nothing written as identified). ``run_graph_fn`` is :func:`avc_ros.app.graph.run_graph` (a test may pass
    another)."""
    import sys

    from ..interfaces import EXIT_FAILURE, EXIT_USAGE

    source = args.from_bag
    seconds = None
    if source is None:
        overrides = list(args.set)
        if args.driver:
            overrides.append(f"plant_node.driver={args.driver}")
        if args.mode:
            overrides.append(f"all.timing_mode={args.mode}")
        cfg = excitation_config(args.params_file, overrides, args.duration)
        bag_path = out / "bag"
        if bag_path.exists():
            raise ConfigError(f"--out {out}: {bag_path} exists already; choose a new output directory or remove it")
        if run_graph_fn is None:
            from .graph import run_graph as run_graph_fn
        from .graph import GraphError

        try:
            run_graph_fn(cfg, out, bag_path, 60.0 + 10.0 * args.duration, layout=args.layout,
                         announce=lambda text: print(f"avc identify-plant: {text}"))  # fmt: skip
        except GraphError as e:
            print(f"avc identify-plant: the excitation run failed: {e}", file=sys.stderr)
            if bag_path.exists():
                print(f"avc identify-plant: what was recorded is in {bag_path}; logs in {out}/logs", file=sys.stderr)
            return EXIT_FAILURE
        source = str(bag_path)
    try:
        rec, run_cfg = record_from_bag(source)
        seconds = rec.seconds
        ident = plant_id.identify(rec, run_cfg.section("plant_node")["force_limit"])
    except IdentificationError as e:
        print(f"avc identify-plant: refused: {source}: {e}", file=sys.stderr)
        return EXIT_USAGE
    written = write_results(out, ident, rec, seconds, source)
    if ident.residual_rms > RESIDUAL_WARNING:
        print(f"avc identify-plant: WARNING: residual rms {ident.residual_rms * 1e6:.3g} um: more than the sensor "
              "explains (ECP encoder: 1.3 um); a force outside eq. (8) acted (a disturbance, stiction, a "
              "force applied late); see identification.png", file=sys.stderr)  # fmt: skip
    width = max(len(n) for n in NAMES)
    print(f"avc identify-plant: {seconds:.2f} s of excitation from {source}, residual rms "
          f"{ident.residual_rms * 1e6:.3g} um")  # fmt: skip
    for n in NAMES:
        print(f"  {n:{width}s} {ident.values[n]:14.6g} +- {ident.std[n]:.2g} {plant_id.UNITS[n]}")
    print(f"wrote {out}/" + ", ".join(written))
    return 0
