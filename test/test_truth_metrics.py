"""Metrics that tell the truth (issue 11): the true x1 next to the measured one, estimates against the true
disturbance at each time, re-convergence after a change, in ``avc sim`` and in ``avc analyze``."""

import math

import numpy as np
import pytest

from avc_ros import bag
from avc_ros import interfaces as ifc
from avc_ros.analysis import analyze as analysis
from avc_ros.app import cli
from avc_ros.config import ConfigError, load_config
from avc_ros.core import scenario as sc
from avc_ros.core.plant import HarmonicDisturbance, TwoDofPlant
from avc_ros.core.simulation import simulate_closed_loop
from avc_ros.offline.scenarios import run_sim

#: the chapter's scheme (config/chapter.yaml): these tests score its latched identifier and its law
CHAPTER = ["controller_node.scheme=chapter", "identifier_node.method=algebraic"]
ECP = ["plant_node.encoder_counts_per_meter=226630.0", "plant_node.velocity_from_positions=true"]
STEP = ["plant_node.disturbance_profile=step", "plant_node.disturbance_change_time=12.0"]


def _settle_brute_force(t, err, after, bound):
    """Seconds after ``after`` from which |err| stays below ``bound``: a plain backwards scan (None if never)."""
    last_above = None
    for k in range(len(t) - 1, -1, -1):
        if t[k] < after:
            break
        if abs(err[k]) >= bound:
            last_above = k
            break
    if last_above is None:
        return 0.0
    if last_above == len(t) - 1:
        return None
    return t[last_above + 1] - after


# -- the schema ------------------------------------------------------------------------------------------
def test_the_default_disturbance_is_todays_constant_one_bit_for_bit():
    cfg = load_config(None, CHAPTER)
    plant = cfg.section("plant_node")
    assert plant["disturbance_profile"] == "constant" and plant["disturbance_second_amplitude"] == 0.0
    assert sc.build_disturbance(plant) == HarmonicDisturbance(2.0, 12.0, 0.0)
    _, result, _ = run_sim(cfg, 1.0)
    # the loop with the disturbance object of before the schema knew profiles
    ident, ctrl = cfg.section("identifier_node"), cfg.section("controller_node")
    h = plant["sample_period"]
    by_hand = simulate_closed_loop(
        TwoDofPlant(sc.model_parameters(plant), HarmonicDisturbance(2.0, 12.0, 0.0)),
        sc.build_sensor(plant),
        sc.build_estimator(ident, h),
        sc.build_controller(ctrl),
        sc.build_trajectory(ctrl),
        h,
        1.0,
    )
    for name, column in by_hand.series.items():
        assert np.array_equal(result.series[name], column), name


@pytest.mark.parametrize(
    "override,needle",
    [
        ("plant_node.disturbance_profile=ramp", "plant_node.disturbance_profile = 'ramp': expected one of constant"),
        ("plant_node.disturbance_change_time=0", "plant_node.disturbance_change_time = 0: must be > 0"),
        ("plant_node.disturbance_frequency_final=fast", "plant_node.disturbance_frequency_final = 'fast'"),
        ("identifier_node.disturbance_profile=step", "unknown parameter identifier_node.disturbance_profile"),
    ],
)
def test_bad_disturbance_parameters_are_one_line_and_status_2(tmp_path, capsys, override, needle):
    with pytest.raises(ConfigError, match=None) as err:
        load_config(None, [override])
    assert needle in str(err.value)
    assert cli.main(["sim", "--set", override, "--duration", "0.1", "--out", str(tmp_path)]) == 2
    assert needle in capsys.readouterr().err


# -- avc sim -----------------------------------------------------------------------------------------------
def test_sim_with_exact_sensors_reports_the_true_keys_equal_to_the_measured_ones():
    m, _, _ = run_sim(load_config(None, CHAPTER), 20.0)
    assert m["tracking_err_max_steady_true"] == m["tracking_err_max_steady"]
    assert m["tracking_err_rms_steady_true"] == m["tracking_err_rms_steady"]
    assert m["attenuation_db_true"] == m["attenuation_db"]
    assert set(m["omega_rel_err"]) == {"0.02", "0.05", "0.1", "0.2", "0.3", "1.0", "2.0", "5.0", "end"}
    assert set(m["amplitude_rel_err"]) == {"0.2", "0.3", "0.5", "1.0", "end"}
    assert m["omega_rel_err"]["end"] < 1e-9 and m["amplitude_rel_err"]["1.0"] < 1e-9
    assert "reconverge_time_50um" not in m and m["steady_window_start"] == 12.0  # no change: T2 + 2 s


def test_sim_with_encoders_the_true_error_is_within_half_a_count_of_the_measured_one():
    """Quantization rounds to the nearest count: each measured x1 is within q/2 of the true one, so are the
    max and the rms of the error over the window (triangle inequality, Minkowski)."""
    m, result, _ = run_sim(load_config(None, ECP), 20.0)
    q = 1.0 / 226630.0
    s = result.series
    assert np.max(np.abs(s["x1"] - s["x1_true"])) <= q / 2 * (1 + 1e-9)
    assert abs(m["tracking_err_max_steady_true"] - m["tracking_err_max_steady"]) <= q / 2
    assert abs(m["tracking_err_rms_steady_true"] - m["tracking_err_rms_steady"]) <= q / 2
    assert m["tracking_err_max_steady_true"] != m["tracking_err_max_steady"]
    assert m["attenuation_db_true"] is not None and math.isfinite(m["attenuation_db_true"])


def test_frequency_step_scores_the_chapters_latch_against_the_new_frequency():
    """The chapter's identifier latches omega once and never again: after a 12 -> 15 rad/s step its error is
    |12 - 15| / 15 = 0.2, the steady window starts 8 s after the step, and the loop never re-converges
    (issue 11's measurement: mm tracking)."""
    m, result, _ = run_sim(load_config(None, [*CHAPTER, *STEP, "plant_node.disturbance_frequency_final=15.0"]), 22.0)
    assert m["omega_rel_err"]["5.0"] < 1e-9  # before the step
    assert m["omega_rel_err"]["end"] == pytest.approx(0.2, abs=1e-9)
    assert m["steady_window_start"] == 20.0
    assert m["tracking_err_max_steady_true"] > 1e-3
    assert m["reconverge_time_50um"] is None and m["reconverge_time_10um"] is None
    s = result.series
    err = s["x1_true"] - s["reference"]
    assert _settle_brute_force(s["t"], err, 12.0, 50e-6) is None


def test_amplitude_step_and_reconvergence_against_a_brute_force_scan():
    """2 -> 3 N at 12 s: the chapter's latched F0 stays 2 N, so amplitude_rel_err["end"] = |2 - 3| / 3. A case
    that re-converges (no feed-forward, the disturbance switched off at 12 s): the re-convergence times equal a
    plain backwards scan of the true error."""
    m, result, _ = run_sim(load_config(None, [*CHAPTER, *STEP, "plant_node.disturbance_amplitude_final=3.0"]), 22.0)
    assert m["amplitude_rel_err"]["end"] == pytest.approx(1.0 / 3.0, abs=1e-9)
    assert m["omega_rel_err"]["end"] < 1e-9  # the frequency did not change
    # a case that does re-converge: no feed-forward, and the disturbance switched off at 12 s
    cfg = load_config(
        None, [*CHAPTER, *STEP, "plant_node.disturbance_amplitude_final=0.0", "controller_node.feedforward=false"]
    )
    m, result, _ = run_sim(cfg, 16.0)
    s = result.series
    err = s["x1_true"] - s["reference"]
    for bound, key in ((50e-6, "reconverge_time_50um"), (10e-6, "reconverge_time_10um")):
        expect = _settle_brute_force(s["t"], err, 12.0, bound)
        assert expect is not None and 0.1 < expect < 3.0
        assert m[key] == pytest.approx(expect, abs=1e-12)
    assert m["reconverge_time_10um"] > m["reconverge_time_50um"]


# -- avc analyze -------------------------------------------------------------------------------------------
def _write_bag(path, cfg, result):
    """The graph's recording of a run, written from an offline result: what the plant, controller and
    identifier publish per sample (the state with the applied force as effort, the command, the estimate)."""
    ts = bag.typestore()
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    JointState, Wrench, WrenchStamped = (
        T["sensor_msgs/msg/JointState"],
        T["geometry_msgs/msg/Wrench"],
        T["geometry_msgs/msg/WrenchStamped"],
    )
    Vector3, Float64MultiArray, Layout = (
        T["geometry_msgs/msg/Vector3"],
        T["std_msgs/msg/Float64MultiArray"],
        T["std_msgs/msg/MultiArrayLayout"],
    )
    s = result.series
    with bag.BagWriter(path) as w:
        state = w.add_topic(analysis.STATE, ifc.STATE_TYPE)
        command = w.add_topic(analysis.COMMAND, ifc.WRENCH_TYPE)
        estimate = w.add_topic(analysis.ESTIMATE, ifc.ESTIMATE_TYPE)
        applied = 0.0
        for k in range(len(s["t"])):
            ns = int(round(s["t"][k] * 1e9))
            stamp = Time(ns // 1_000_000_000, ns % 1_000_000_000)
            js = JointState(
                Header(stamp, ""),
                list(ifc.JOINT_NAMES),
                np.array([s["x1"][k], s["x2"][k]]),
                np.array([s["v1"][k], s["v2"][k]]),
                np.array([0.0, applied]),
            )
            w.write(state, ns, bytes(ts.serialize_cdr(js, ifc.STATE_TYPE)))
            force = Wrench(Vector3(float(s["u"][k]), 0.0, 0.0), Vector3(0.0, 0.0, 0.0))
            cmd = WrenchStamped(Header(stamp, ifc.FORCE_FRAME), force)
            w.write(command, ns + 1000, bytes(ts.serialize_cdr(cmd, ifc.WRENCH_TYPE)))
            data = np.zeros(len(ifc.ESTIMATE_FIELDS))
            data[:4] = s["t"][k], s["omega_e"][k], s["amplitude_e"][k], s["phase_e"][k]
            est = Float64MultiArray(Layout([], 0), data)
            w.write(estimate, ns + 2000, bytes(ts.serialize_cdr(est, ifc.ESTIMATE_TYPE)))
            applied = float(s["u"][k])
        w.add_parameters({name: cfg.section(name) for name in ("plant_node", "identifier_node", "controller_node")})


TRUE_KEYS = ("tracking_err_max_steady_true", "tracking_err_rms_steady_true", "attenuation_db_true")


@pytest.mark.slow
def test_analyze_replays_the_true_x1_of_a_simulated_run_and_agrees_with_sim(tmp_path):
    """A 5 % heavier plant than the model, read through the ECP's encoders, with a frequency step: the true x1
    that ``avc analyze`` replays from the recorded force gives ``avc sim``'s truth metrics."""
    cfg = load_config(None, [*ECP, "plant_node.m1=10.5", *STEP, "plant_node.disturbance_frequency_final=15.0"])
    sim, result, _ = run_sim(cfg, 21.0)
    _write_bag(tmp_path / "run", cfg, result)
    rec = bag.read_recording(tmp_path / "run")
    series = analysis.load_series(rec)
    got, _ = analysis.metrics_of(series, analysis.config_of(rec)[0])
    assert got["x1_true_source"] == "replayed"
    for key in (*TRUE_KEYS, "tracking_err_max_steady", "reconverge_time_50um", "steady_window_start"):
        assert got[key] == (None if sim[key] is None else pytest.approx(sim[key], rel=1e-12, abs=0)), key
    for key in ("omega_rel_err", "amplitude_rel_err"):
        assert got[key] == pytest.approx(sim[key], rel=1e-12, abs=1e-15), key
    assert got["tracking_err_max_steady_true"] != got["tracking_err_max_steady"]  # the encoder's steps

    # a real plant's true state is unknown; a recording that is not the replayed run is refused
    for params, what in (
        (cfg.section("plant_node") | {"driver": "udp"}, "driver 'udp'"),
        (cfg.section("plant_node") | {"m1": 10.0}, "does not give the recorded positions"),
    ):
        x1, source = analysis.true_x1(dict(series), params)
        assert x1 is None and what in source
    tampered = analysis.Series(series)
    tampered["t"] = series["t"][100:]
    assert "every sample from t = 0" in analysis.true_x1(tampered, cfg.section("plant_node"))[1]


@pytest.mark.slow
def test_analyze_without_a_true_state_reports_null_truth_and_keeps_the_estimate_errors(tmp_path):
    cfg = load_config(None, ECP)
    sim, result, _ = run_sim(cfg, 13.0)
    _write_bag(tmp_path / "run", cfg, result)
    rec = bag.read_recording(tmp_path / "run")
    series = analysis.load_series(rec)
    other = load_config(None, [*ECP, "plant_node.position_noise_std=1e-6"])  # not the recorded plant
    got, _ = analysis.metrics_of(series, other)
    assert got["x1_true_source"].startswith("unavailable")
    assert all(got[k] is None for k in TRUE_KEYS)
    assert got["tracking_err_max_steady"] == pytest.approx(sim["tracking_err_max_steady"], rel=1e-12)
    assert got["omega_rel_err"]["end"] == pytest.approx(sim["omega_rel_err"]["end"], rel=1e-12)


@pytest.mark.slow
def test_the_shipped_graph_recording_replays_to_its_own_positions():
    """bags/section6 was recorded from the node graph (lockstep, exact sensors): its true x1 replays, and with
    exact sensors it is the measured one, so the *_true keys equal the measured keys."""
    from pathlib import Path

    rec = bag.read_recording(Path(__file__).resolve().parents[1] / "bags" / "section6")
    series = analysis.load_series(rec)
    got, _ = analysis.metrics_of(series, analysis.config_of(rec)[0])
    assert got["x1_true_source"] == "replayed"
    for key in ("tracking_err_max_steady", "tracking_err_rms_steady", "attenuation_db"):
        assert got[f"{key}_true"] == got[key]
    assert got["attenuation_db_true"] > 75
