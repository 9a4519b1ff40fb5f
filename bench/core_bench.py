"""Benchmark of the core (issue: core numerics): accuracy targets, rule comparison, cost per sample.

Prints a table and writes bench/results/core_bench.json. Timings are distributions
from one run on a noisy machine: read ratios and medians, not single numbers.

    .venv/bin/python bench/core_bench.py
"""

from __future__ import annotations

import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from avc_ros.config import load_config  # noqa: E402
from avc_ros.core import scenario as sc  # noqa: E402
from avc_ros.core.simulation import control_step  # noqa: E402
from avc_ros.offline.scenarios import run_identify_msd, run_sim  # noqa: E402

ECP = "226630.0"


def sim(sets):
    metrics, _, _ = run_sim(load_config(None, sets), 20.0)
    return metrics


def msd(sets):
    cfg = load_config(None, sets)
    return run_identify_msd(cfg.section("msd"))[0]


def per_sample_cost(samples=3000):
    """Microseconds per sample of identifier + controller, while identifying and once latched."""
    defaults = load_config(None)
    plant_p, ctrl_p = defaults.section("plant_node"), defaults.section("controller_node")
    h = plant_p["sample_period"]
    out = {}
    for label, sets in (("identifying", ["identifier_node.frequency_window=10.0"]), ("latched", [])):
        cfg = load_config(None, sets)
        ident = sc.build_identifier(cfg.section("identifier_node"), h)
        ctrl, traj = sc.build_controller(ctrl_p), sc.build_trajectory(ctrl_p)
        plant, sensor = sc.build_plant(plant_p), sc.build_sensor(plant_p)
        costs = []
        for k in range(samples + 400):
            t = k * h
            meas = sensor.measure(*plant.state)
            t0 = time.perf_counter()
            ident.update(t, *meas)
            u = control_step(ctrl, traj.evaluate(t), ident.feedforward(t), meas)
            dt = time.perf_counter() - t0
            if label == "identifying" or k >= 400:
                costs.append(dt * 1e6)
            plant.step(u, h)
        costs.sort()
        out[label] = {
            "median_us": statistics.median(costs),
            "p90_us": costs[int(0.9 * len(costs))],
            "p99_us": costs[int(0.99 * len(costs))],
        }
    return out


def main() -> int:
    rows = []
    results = {}

    def row(name, value, target, ok):
        rows.append((name, value, target, "yes" if ok else "NO"))

    base = sim([])
    trap = sim(
        [
            "identifier_node.quadrature=trapezoidal",
            "identifier_node.form=velocity",
            "identifier_node.estimator=pointwise",
        ]
    )
    simp = sim(
        ["identifier_node.quadrature=simpson", "identifier_node.form=velocity", "identifier_node.estimator=pointwise"]
    )
    results["section6_default"] = base
    results["section6_trapezoidal_chapter"] = trap
    results["section6_simpson"] = simp
    for key, limit in (("0.05", 1e-4), ("0.1", 1e-6)):
        v = base["omega_rel_err"][key]
        row(f"omega_e rel err @ {key} s (default)", f"{v:.2e}", f"<= {limit:g}", v <= limit)
        row(f"omega_e rel err @ {key} s (trapezoidal, chapter)", f"{trap['omega_rel_err'][key]:.2e}", "-", True)
        row(f"omega_e rel err @ {key} s (simpson)", f"{simp['omega_rel_err'][key]:.2e}", "-", True)
    v = base["amplitude_rel_err"]["0.3"]
    row("F0_e rel err @ 0.3 s", f"{v:.2e}", "<= 1e-4", v <= 1e-4)
    row("F0_e rel err @ 0.3 s (trapezoidal, chapter)", f"{trap['amplitude_rel_err']['0.3']:.2e}", "-", True)
    phase = sim(["plant_node.disturbance_phase=1.0"])
    results["section6_phase_1rad"] = phase
    row("phase abs err, phase 1 rad", f"{phase['phase_abs_err']:.2e} rad", "<= 1e-4", phase["phase_abs_err"] <= 1e-4)
    v = base["tracking_err_max_steady"]
    row("steady tracking error max", f"{v * 1e6:.3f} um", "<= 2 um", v <= 2e-6)
    v = base["attenuation_db"]
    row("attenuation vs uncontrolled", f"{v:.1f} dB", ">= 60 dB", v >= 60)
    row("tracking error max (trapezoidal, chapter)", f"{trap['tracking_err_max_steady'] * 1e6:.3f} um", "-", True)

    quant = sim(
        [
            f"plant_node.encoder_counts_per_meter={ECP}",
            "plant_node.velocity_from_positions=true",
        ]
    )
    results["section6_encoder_positions_only"] = quant
    v = abs(quant["omega_est"] - 12.0) / 12.0
    row("quantized: omega_e rel err (latched at 0.2 s)", f"{v:.2e}", "<= 1e-2", v <= 1e-2)
    row("quantized: F0_e rel err", f"{abs(quant['amplitude_est'] - 2) / 2:.2e}", "-", True)
    row("quantized: steady tracking error max", f"{quant['tracking_err_max_steady'] * 1e6:.1f} um", "-", True)
    row("quantized: attenuation", f"{quant['attenuation_db']:.1f} dB", "-", True)

    phases = []
    for i in range(12):
        ph = -math.pi + (i + 0.5) * 2 * math.pi / 12
        cfg = load_config(
            None,
            [
                f"plant_node.disturbance_phase={ph}",
                f"plant_node.encoder_counts_per_meter={ECP}",
                "plant_node.velocity_from_positions=true",
            ],
        )
        m, _, _ = run_sim(cfg, 0.35)
        phases.append(abs(m["omega_est"] - 12.0) / 12.0)
    results["quantized_omega_err_over_phase"] = phases
    row("quantized: omega err, worst of 12 phases", f"{max(phases):.2e}", "(report)", True)
    row("quantized: omega err, median of 12 phases", f"{statistics.median(phases):.2e}", "(report)", True)

    m_clean = msd([])
    m_quant = msd([f"msd.encoder_counts_per_meter={ECP}"])
    m_trap = msd(["msd.quadrature=trapezoidal"])
    results["msd_clean"], results["msd_quantized"], results["msd_trapezoidal"] = m_clean, m_quant, m_trap
    for name in ("m", "c", "k"):
        v = m_clean[f"{name}_rel_err"]["0.3"]
        row(f"msd {name} rel err @ 0.3 s", f"{v:.2e}", "<= 1e-3", v <= 1e-3)
        row(f"msd {name} rel err @ 0.3 s (trapezoidal)", f"{m_trap[f'{name}_rel_err']['0.3']:.2e}", "-", True)
        v = m_quant[f"{name}_rel_err"]["0.3"]
        row(f"msd {name} rel err @ 0.3 s, quantized", f"{v:.2e}", "<= 1e-2", v <= 1e-2)
    row("msd first zero of det A", f"{m_clean['det_first_zero_time']:.3f} s", "~1.02 s (Fig. 1)", True)

    cost = per_sample_cost()
    results["per_sample_cost"] = cost
    row(
        "identifier+controller, identifying (median)",
        f"{cost['identifying']['median_us']:.1f} us",
        "<= 20 us",
        cost["identifying"]["median_us"] <= 20,
    )
    row("identifier+controller, identifying (p99)", f"{cost['identifying']['p99_us']:.1f} us", "-", True)
    row(
        "identifier+controller, latched (median)",
        f"{cost['latched']['median_us']:.1f} us",
        "<= 20 us",
        cost["latched"]["median_us"] <= 20,
    )
    rtfs = [sim([])["realtime_factor"] for _ in range(3)]
    results["realtime_factor_runs"] = rtfs
    row(
        "offline 20 s real-time factor (median of 3)",
        f"{statistics.median(rtfs):.1f}x",
        ">= 50x",
        statistics.median(rtfs) >= 50,
    )

    from rich.console import Console
    from rich.table import Table

    table = Table(title="avc_ros core benchmark")
    for col in ("quantity", "measured", "target", "met"):
        table.add_column(col)
    for r in rows:
        table.add_row(*r)
    Console(width=120).print(table)
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    results["table"] = [dict(zip(("quantity", "measured", "target", "met"), r, strict=True)) for r in rows]
    (out / "core_bench.json").write_text(json.dumps(results, indent=2, default=str))
    print(f"wrote {out / 'core_bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
