"""Issue 11's core numerics, each against an independent expectation (closed form, second method, bound)."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from avc_ros.core import scenario as sc
from avc_ros.core.linsys import current_observer_gain, dare_filter, discretize, foh_input_matrix
from avc_ros.core.metrics import truth_metrics
from avc_ros.core.observers import CartObservers, extended_model
from avc_ros.core.plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant, VaryingDisturbance
from avc_ros.core.tracking import position_fit_matrices, position_window_weights
from avc_ros.core.velocity import AlgebraicVelocity, KalmanVelocity, algebraic_derivative_weights, linear_model

H = 0.000884
P = TwoDofParameters()
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


# -- disturbances ---------------------------------------------------------------------------------
def test_constant_profile_builds_todays_disturbance_and_agrees_bit_for_bit():
    sec = {"disturbance_amplitude": 2.0, "disturbance_frequency": 12.0, "disturbance_phase": 0.3}
    assert type(sc.build_disturbance(sec)) is HarmonicDisturbance
    v = VaryingDisturbance(2.0, 12.0, 0.3)
    h = HarmonicDisturbance(2.0, 12.0, 0.3)
    assert all(v.force(t) == h.force(t) for t in np.linspace(0, 20, 101))


def test_step_is_phase_continuous_and_chirp_derivatives_match_finite_differences():
    d = VaryingDisturbance(2.0, 12.0, 0.0, "step", 12.0, 15.0, 3.0)
    theta = 12.0 * 12.0
    assert d.force(12.0) == pytest.approx(3.0 * math.sin(theta))  # the amplitude jumps, the phase does not
    assert d.force(12.0 - 1e-12) == pytest.approx(2.0 * math.sin(theta))
    assert d.true_omega(11.9) == 12.0 and d.true_omega(12.1) == 15.0
    c = VaryingDisturbance(2.0, 10.0, 0.4, "chirp", 20.0, 14.0, 3.0)
    assert c.true_omega(10.0) == pytest.approx(12.0) and c.true_amplitude(10.0) == pytest.approx(2.5)
    for t in (1.0, 7.3, 19.0):
        e = 1e-5
        f, df, ddf = c.derivatives(t)
        assert df == pytest.approx((c.force(t + e) - c.force(t - e)) / (2 * e), rel=1e-6)
        assert ddf == pytest.approx((c.derivatives(t + e)[1] - c.derivatives(t - e)[1]) / (2 * e), rel=1e-5)


# -- linear-systems helpers -----------------------------------------------------------------------
def test_discretization_and_observer_poles_against_scipy():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    a, b = extended_model(12.0)
    ad, bd, _ = discretize(a, b, H)
    big = scipy_linalg.expm(np.block([[a, b], [np.zeros((1, 6))]]) * H)
    assert np.allclose(ad, big[:5, :5], rtol=0, atol=1e-14) and np.allclose(bd, big[:5, 5:], rtol=0, atol=1e-16)
    # first-order hold: compare with a fine quadrature of int expm(A (h - s)) B s / h ds
    s = np.linspace(0, H, 2001)
    vals = np.array([scipy_linalg.expm(a * (H - si)) @ b[:, 0] * si / H for si in s])
    assert np.allclose(foh_input_matrix(a, b, H)[:, 0], np.trapezoid(vals, s, axis=0), rtol=1e-6, atol=1e-16)
    c = np.array([1.0, 0, 0, 0, 0])
    gain = current_observer_gain(a, c, H, 40.0)
    err = (np.eye(5) - gain @ c[None, :]) @ ad
    # all five poles at exp(-40 h): the characteristic polynomial is (z - z0)^5
    assert np.allclose(np.poly(err), np.poly([math.exp(-40 * H)] * 5), rtol=0, atol=1e-9)


def test_doubling_dare_matches_scipy():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    a, b = linear_model(P)
    ad, bd, _ = discretize(a, b, H)
    c = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    q = bd @ bd.T * 0.05**2
    r = np.eye(2) * 1.3e-6**2
    mine = dare_filter(ad, c, q, r)
    ref = scipy_linalg.solve_discrete_are(ad.T, c.T, q, r)
    scale = float(np.max(np.abs(ref)))
    assert np.allclose(mine, ref, rtol=0, atol=1e-6 * scale)

    def residual(x):
        s = c @ x @ c.T + r
        return ad @ x @ ad.T - ad @ x @ c.T @ np.linalg.solve(s, c @ x @ ad.T) + q - x

    assert float(np.max(np.abs(residual(mine)))) < 1e-9 * scale


# -- velocity ------------------------------------------------------------------------------------------
def test_algebraic_derivative_is_exact_for_quadratics_and_has_the_moment_conditions():
    w = algebraic_derivative_weights(12, 2, H)
    s = (np.arange(12) - 11) * H
    assert abs(w.sum()) < 1e-9 / H and w @ s == pytest.approx(1.0) and abs(w @ s**2) < 1e-12
    est = AlgebraicVelocity(H, 12, 2)
    for k in range(30):
        t = k * H
        v1, v2 = est.update(0.3 + 2.0 * t - 7.0 * t * t, -1.0 * t + 4.0 * t * t)
    assert v1 == pytest.approx(2.0 - 14.0 * t, rel=1e-9) and v2 == pytest.approx(-1.0 + 8.0 * t, rel=1e-9)


def test_kalman_velocity_converges_on_the_linear_plant_with_known_inputs():
    lin = TwoDofParameters(k1p=0.0, k2p=0.0)
    plant = TwoDofPlant(lin, HarmonicDisturbance(2.0, 12.0, 0.0), state=(0.002, 0.05, -0.001, 0.0))
    kf = KalmanVelocity(lin, H)
    applied = 0.0
    for k in range(int(1.0 / H)):
        t = k * H
        x1, v1, x2, v2 = plant.state
        e1, e2 = kf.update(x1, x2, applied, plant.disturbance.force(t - H) if k else 0.0)
        u = math.sin(5 * t)
        plant.step(u, H)
        applied = u
    # exact positions and exactly known inputs (f held is the only model error): the error is tiny
    assert abs(e1 - v1) < 1e-5 and abs(e2 - v2) < 1e-5


# -- observers -------------------------------------------------------------------------------------
def _observer_error(true: TwoDofParameters, c1: float):
    plant = TwoDofPlant(true, HarmonicDisturbance(2.0, 12.0, 0.7))
    obs = CartObservers(P, H, {"observer_omega_initial": 12.0})
    worst = damping = 0.0
    for k in range(int(2.0 / H)):
        t = k * H
        x1, v1, x2, v2 = plant.state
        u = 0.5 * math.sin(7.0 * t)
        obs.update(x1, x2, 0.5 * math.sin(7.0 * (t - H)) if k else 0.0)
        if t > 1.0:
            worst = max(worst, abs(obs.primary.lumped_force()[0] - (plant.disturbance.force(t) - c1 * v1)))
            damping = max(damping, abs(c1 * v1))
        plant.step(u, H)
    return worst, damping


def test_lumped_force_observer_recovers_the_disturbance_and_a_model_error():
    worst, _ = _observer_error(P, 0.0)
    assert worst < 5e-4  # of a 2 N disturbance: exact model, exact positions
    # unmodelled damping: the lumped force is f - c1 v1 (v1 also carries the plant's own modes, which the
    # internal model does not have, so the bound is relative to the damping force it must absorb)
    worst, damping = _observer_error(TwoDofParameters(c1=1.5), 1.5)
    assert damping > 0.05 and worst < 0.05 * damping


def _observer_through_a_step(boost: float, counts_per_meter: float = 0.0, change: float = 3.0, duration: float = 4.0):
    """Open loop, internal model held at 12 rad/s while the disturbance steps (phase-continuous) to 15 rad/s at
    ``change``; positions exact or quantized. Returns the primary observer, when it first ran boosted, and its
    worst lumped-force error over [change + 0.05, change + 0.5] s."""
    plant = TwoDofPlant(P, VaryingDisturbance(2.0, 12.0, 0.7, "step", change, 15.0, 2.0))
    obs = CartObservers(P, H, {"observer_omega_initial": 12.0, "observer_boost_bandwidth": boost})
    first, worst = None, 0.0
    for k in range(int(duration / H)):
        t = k * H
        x1, _v1, x2, _v2 = plant.state
        if counts_per_meter:
            x1, x2 = round(x1 * counts_per_meter) / counts_per_meter, round(x2 * counts_per_meter) / counts_per_meter
        obs.update(x1, x2, 0.5 * math.sin(7.0 * (t - H)) if k else 0.0)
        if first is None and obs.primary.boosted:
            first = t
        if change + 0.05 <= t <= change + 0.5:
            worst = max(worst, abs(obs.primary.lumped_force()[0] - plant.disturbance.force(t)))
        plant.step(0.5 * math.sin(7.0 * t), H)
    return obs.primary, first, worst


def test_the_boost_fires_at_a_change_the_internal_model_misses_and_follows_it_closer():
    plain, never, slow = _observer_through_a_step(0.0)
    boosted, first, fast = _observer_through_a_step(180.0)
    assert never is None and plain.boosts == 0
    # nothing before the change (the first 2 s learn the level), then within a few samples of it
    assert first is not None and 3.0 <= first < 3.03 and boosted.boosts >= 1
    # a lumped force at a frequency the internal model lacks: the error falls steeply with the error poles'
    # bandwidth (5-fold poles at 180 against 60 rad/s; measured 21x)
    assert slow > 0.02 and fast < 0.2 * slow


def test_the_boost_never_fires_on_encoder_quantization():
    # ECP encoders (226,630 counts/m): the innovations stay within a count, with or without the change
    for change in (3.0, 100.0):
        primary, first, _ = _observer_through_a_step(180.0, 226630.0, change=change, duration=6.0)
        assert first is None and primary.boosts == 0 and primary.boosted_samples == 0


def test_one_encoder_count_after_seconds_inside_one_count_is_not_a_change():
    """The regulated x1 can sit inside one encoder count for seconds (the innovations, and the learnt level,
    fall to rounding); the first count it then moves is quantization, not a change: the observer reads the
    sensor's resolution from its output (the smallest step between samples) and floors the innovations at it
    (in the closed loop the boost fired on such a count, and one count at 180 rad/s saturated u at 50 N)."""
    q = 1.0 / 226630.0
    obs = CartObservers(P, H, {"observer_omega_initial": 12.0})
    n = int(round(1.0 / H))
    for k in range(int(round(8.0 / H))):
        t = k * H
        if k < n:  # moving across counts (single-count steps among them)
            x = q * round(20.0 * math.sin(12.0 * t))
        else:  # then still inside one count, and one count up at 7 s
            x = q * (2266 if t < 7.0 else 2267)
        obs.update(x, x, 0.0)
    assert obs.primary.boosts == 0 and obs.primary.resolution == pytest.approx(q)


def _lumped_force_noise(omega: float, bandwidth: float) -> float:
    """The lumped acceleration's (c + p) error std of the observer per unit white measurement noise: the sum of
    its squared impulse response through the error dynamics (I - L C) A_d driven by L."""
    a, _ = extended_model(omega)
    ad, _, _ = discretize(a, np.zeros((5, 1)), H)
    c = np.array([1.0, 0, 0, 0, 0])
    gain = current_observer_gain(a, c, H, bandwidth).reshape(5)
    f = (np.eye(5) - np.outer(gain, c)) @ ad
    e, total = gain.copy(), 0.0
    for _ in range(int(40.0 / (bandwidth * H))):  # 40 time constants
        total += (e[2] + e[3]) ** 2
        e = f @ e
    return math.sqrt(total)


def test_a_coarser_sensor_lowers_the_primary_observers_bandwidth_by_the_noise_rule():
    """With a quantized sensor coarser than observer_resolution_reference the primary observer's bandwidth is
    scaled by (reference / resolution)^0.4, which holds its lumped force's noise (~ sigma bandwidth^2.5)."""
    from avc_ros.core.observers import RESOLUTION_EXPONENT, quantized_bandwidth

    q = 1.0 / 226630.0
    assert quantized_bandwidth(60.0, q, 3.4e-6) == 54.0  # 60 (3.4e-6 / 4.41e-6)^0.4 = 54.06, to 0.5 rad/s
    assert quantized_bandwidth(60.0, 1e-7, 3.4e-6) == 60.0  # finer than the reference
    assert quantized_bandwidth(60.0, q, 0.0) == 60.0 and quantized_bandwidth(60.0, math.inf, 3.4e-6) == 60.0
    # the exponent is the noise law's: the error's std against the bandwidth, independently summed
    for omega in (8.0, 16.0):
        slope = math.log(_lumped_force_noise(omega, 80.0) / _lumped_force_noise(omega, 40.0)) / math.log(2.0)
        assert slope == pytest.approx(1.0 / RESOLUTION_EXPONENT, abs=0.15)
    # the resolution is learnt from the sensor's output over the first 2 s: encoders then run at 54 rad/s,
    # exact positions stay at 60
    quantized, _, _ = _observer_through_a_step(180.0, 226630.0, change=100.0, duration=3.0)
    exact, _, _ = _observer_through_a_step(180.0, 0.0, change=100.0, duration=3.0)
    assert quantized.bandwidth == 54.0 and exact.bandwidth == 60.0
    off = CartObservers(P, H, {"observer_resolution_reference": 0.0})
    for k in range(int(3.0 / H)):
        x = q * round(20.0 * math.sin(12.0 * k * H))
        off.update(x, x, 0.0)
    assert off.primary.resolution == pytest.approx(q) and off.primary.bandwidth == 60.0


def test_with_encoders_the_scaled_bandwidth_takes_the_noise_out_of_u_and_keeps_the_target():
    """The nominal plant with the ECP's encoders, F0 = 1.3 N at 10.7 rad/s (near the absorber's own frequency, so
    that the harmonic part of u is small and its noise shows): u's residual about a constant plus the harmonic
    over [12, 20] s falls with the bandwidth 60 -> 54 rad/s at least as the noise law says ((54 / 60)^2.5 = 0.77,
    within 10 %), and the steady error stays within the encoder target."""
    from avc_ros.config import load_config
    from avc_ros.offline.scenarios import run_sim

    sets = [
        "plant_node.encoder_counts_per_meter=226630.0",
        "plant_node.velocity_from_positions=true",
        "plant_node.disturbance_amplitude=1.3",
        "plant_node.disturbance_frequency=10.67",
    ]
    noise = {}
    for reference in (0.0, 3.4e-6):
        cfg = load_config(None, [*sets, f"controller_node.observer_resolution_reference={reference}"])
        m, result, _ = run_sim(cfg, 20.0)
        s = result.series
        k = s["t"] >= 12.0
        t, u = s["t"][k], s["u"][k]
        basis = np.c_[np.ones_like(t), np.sin(10.67 * t), np.cos(10.67 * t)]
        noise[reference] = float(np.std(u - basis @ np.linalg.lstsq(basis, u, rcond=None)[0]))
        assert m["tracking_err_max_steady_true"] <= 25e-6 and m["attenuation_db_true"] >= 50.0
    assert noise[3.4e-6] < 1.1 * (54.0 / 60.0) ** 2.5 * noise[0.0]


# -- the tracking estimator -----------------------------------------------------------------------------
def _synthetic_window(n, omega, x_amp=1e-3, x_omega=9.0):
    """x1 with an arbitrary free motion and phi = y - m1 x1'' for y = 0.4 + sin(omega tau + 0.7) (exact)."""
    tau = np.arange(n) * H
    x1 = x_amp * np.sin(x_omega * tau + 0.2) + 2e-3 * tau
    y = 0.4 + np.sin(omega * tau + 0.7)
    phi = y + P.m1 * x_amp * x_omega**2 * np.sin(x_omega * tau + 0.2)
    return tau, x1, phi


@pytest.mark.parametrize("omega", [8.0, 12.0, 16.0])
def test_position_form_window_equation_and_fit_recover_the_lumped_harmonic(omega):
    # closed form: y = m1 x1'' + phi is a constant plus a harmonic however x1 moves; only positions enter
    n = int(round(0.5 / H)) + 1
    T = (n - 1) * H
    tau, x1, phi = _synthetic_window(n, omega)
    px, pp, qx, qp = position_window_weights(n, 7, T, P.m1)
    big_p, big_q = px @ x1 + pp @ phi, qx @ x1 + qp @ phi
    assert math.sqrt(-big_q / big_p) == pytest.approx(omega, rel=2e-6)
    mx, mp = position_fit_matrices(n, 7, T, H, P.m1, omega)
    c, a, b = mx @ x1 + mp @ phi
    assert c == pytest.approx(0.4, abs=1e-5)
    assert a == pytest.approx(math.cos(0.7), abs=1e-5) and b == pytest.approx(math.sin(0.7), abs=1e-5)


def test_position_form_needs_a_weight_smooth_enough_for_its_quadrature():
    with pytest.raises(ValueError, match="minimum of 6"):
        position_window_weights(100, 5, 99 * H, P.m1)


def _closed_loop(plant_section, duration, controller=None, estimator=None, variant="default"):
    from robustness_bench import NOMINAL, PLANT_DEFAULTS, VARIANTS, build_loop

    from avc_ros.core.simulation import simulate_closed_loop
    from avc_ros.core.trajectory import BezierTrajectory

    spec = dict(VARIANTS[variant])
    spec["controller"] = {**spec.get("controller", {}), **(controller or {})}
    spec["estimator"] = {**spec.get("estimator", {}), **(estimator or {})}
    sec = {**PLANT_DEFAULTS, **NOMINAL, **plant_section}
    plant = sc.build_plant(sec)
    est, law = build_loop({"variant": spec}, P)
    res = simulate_closed_loop(plant, sc.build_sensor(sec), est, law, BezierTrajectory(0.01, 5.0, 10.0), H, duration)
    return res, est, law


def test_tracking_estimator_refines_and_follows_a_frequency_step_in_the_loop():
    step = dict(disturbance_profile="step", disturbance_change_time=3.0, disturbance_frequency_final=15.0)
    res, est, _ = _closed_loop(step, 5.0)
    om, amp = res.series["omega_e"], res.series["amplitude_e"]

    def at(when):
        return int(round(when / H))

    assert om[at(0.31)] == pytest.approx(12.0, rel=1e-6)  # the chapter's latch (exact sensing, exact model)
    assert om[at(2.9)] == pytest.approx(12.0, rel=1e-6) and amp[at(2.9)] == pytest.approx(2.0, rel=1e-5)
    assert est.counters["changes"] == 1  # one change, detected once; re-acquired at the new frequency
    assert om[at(4.9)] == pytest.approx(15.0, rel=1e-4) and amp[at(4.9)] == pytest.approx(2.0, rel=1e-3)
    # and the loop re-converges: below 10 um 1.5 s after the step (3 um measured; feedback alone: 1.4 mm)
    t, err = res.series["t"], np.abs(res.series["x1_true"] - res.series["reference"])
    assert err[(t > 2.0) & (t < 3.0)].max() < 5e-6 and err[t > 4.5].max() < 1e-5


def test_a_re_acquisition_takes_the_static_model_error_off_the_lumped_force():
    """k1 10 % stiffer than the model, held at 10 mm: the lumped primary force carries a constant -dk1 x1 = -1 N.
    A frequency step re-acquired by eq. (16), which annihilates the harmonic only, is then far off; the
    re-acquirer takes the constant of the last fit before the change off phi and latches the new frequency.
    (Here the filter has handed over before the change, so the constant is the receding windows' fit's c.)"""
    from robustness_bench import NOMINAL, PLANT_DEFAULTS, build_loop

    from avc_ros.core.simulation import simulate_closed_loop
    from avc_ros.core.trajectory import BezierTrajectory

    sec = {**PLANT_DEFAULTS, **NOMINAL, "k1": 1100.0}
    sec |= dict(disturbance_profile="step", disturbance_change_time=4.0, disturbance_frequency_final=15.0)
    latched = {}
    for offset in (True, False):
        variant = {"law": "robust", "method": "algebraic_ekf", "estimator": {"reacquire_offset": offset}}
        est, law = build_loop({"variant": variant}, P)
        traj = BezierTrajectory(0.01, 0.5, 1.5)
        simulate_closed_loop(sc.build_plant(sec), sc.build_sensor(sec), est, law, traj, H, 4.6)
        assert est.counters["changes"] == 1 and est.identifier.latches == 1  # re-acquired once, after the step
        latched[offset] = est.identifier.estimate.omega
        if offset:
            assert est.identifier.force_offset == pytest.approx(-100.0 * 0.01, rel=0.01)
    assert latched[True] == pytest.approx(15.0, rel=0.01)  # (measured: 0.45 %)
    assert abs(latched[False] / 15.0 - 1.0) > 0.3  # (measured: 31.6 rad/s)


def test_no_disturbance_latches_nothing_and_the_loop_is_feedback_alone():
    res, est, law = _closed_loop({"disturbance_amplitude": 0.0}, 6.0)
    status = est.status()
    assert status.latched is None and not status.valid
    ref, _, _ = _closed_loop({"disturbance_amplitude": 0.0}, 6.0, controller={"disturbance_feedforward": "none"})
    assert np.array_equal(res.series["u"], ref.series["u"])


def test_observer_design_table_matches_the_exact_design():
    from avc_ros.core.observers import DesignTable, exact_design

    table = DesignTable.get(H, 40.0, 4.0, 40.0, 0.1)
    for omega in (5.13, 9.87, 12.0, 14.97, 33.3):
        d, e = table.design(omega), exact_design(omega, H, 40.0)
        scale = [max(abs(v), 1e-12) for v in e]
        assert max(abs(a - b) / s for a, b, s in zip(d, e, scale, strict=True)) < 1e-6
    assert table.design(3.0) is None and table.design(100.0) is None  # outside: designed on the spot


def test_feedforward_error_path_matches_the_peers_secondary_path_and_seeding_reproduces_the_estimate():
    from avc_ros.core.estimator import HarmonicEstimate
    from avc_ros.core.robust import ResonantRefinement, feedforward_error_path
    from avc_ros.evaluation.cancellers import frequency_response, secondary_path

    for omega in (0.0, 8.0, 12.0, 16.0):
        assert feedforward_error_path(P, 0.7071, 10.0, omega) == pytest.approx(
            frequency_response(*secondary_path(P, 0.7071, 10.0), omega), rel=1e-12
        )
    res = ResonantRefinement(P, H, 1.0, 0.7071, 10.0)
    res.theta = 0.37
    est = HarmonicEstimate(12.0, 1.3, -0.4, 2.5)
    res.seed(est, 3.1)
    f, df, ddf = res.force(0.0, 12.0, adapt=False, integrate=False)  # theta advances one sample
    assert (f, df, ddf) == pytest.approx(est.derivatives(3.1 + H), rel=1e-9)


# -- metrics ---------------------------------------------------------------------------------------------
def test_truth_metrics_reconvergence_times():
    t = np.arange(0, 22, 0.01)
    d = VaryingDisturbance(2.0, 12.0, 0.0, "step", 12.0, 15.0, 2.0)
    err = np.where(t < 12.0, 1e-6, 1e-3 * np.exp(-(t - 12.0) / 0.2))
    series = {
        "t": t,
        "x1_true": err,
        "reference": np.zeros_like(t),
        "omega_e": np.full_like(t, 12.0),
        "amplitude_e": np.full_like(t, 2.0),
    }
    m = truth_metrics(series, 10.0, d)
    assert m["reconverge_time_50um"] == pytest.approx(0.2 * math.log(1e-3 / 50e-6), abs=0.011)
    assert m["reconverge_time_10um"] == pytest.approx(0.2 * math.log(1e-3 / 10e-6), abs=0.011)
    assert m["omega_rel_err"]["1.0"] == 0.0 and m["omega_rel_err"]["end"] == pytest.approx(0.2)


# -- the chapter's reproduction and the new default, nominal ---------------------------------------------
def test_chapter_reproduction_unchanged_and_new_default_nominal():
    from robustness_bench import run_case

    chapter = run_case({"variant": "chapter", "plant": {}})["metrics"]
    assert chapter["omega_rel_err"]["0.05"] < 2e-10
    assert chapter["tracking_err_max_steady"] == pytest.approx(1.51e-6, abs=0.01e-6)
    assert chapter["attenuation_db"] == pytest.approx(78.9, abs=0.05)
    robust = run_case({"variant": "default", "plant": {}})["metrics"]
    assert robust["tracking_err_max_steady_true"] <= 1.6e-6 and robust["attenuation_db_true"] >= 78.0


@pytest.mark.parametrize("omega", [8.0, 16.0])
def test_the_resonant_term_removes_what_the_observer_feed_forward_leaves_at_omega(omega):
    """Exact model, exact sensing: the observer feeds the lumped force forward exactly, but the flatness law's
    own discretisation leaves a residual at omega (1-2 um) that no observer sees. An internal model at omega on
    the tracking error itself (the resonant term) drives it to zero. An integral action on e besides the
    observers' constant state is a second integrator on the same constant: it leaves a residual, and with the
    former 0.3 s holdoff the two drifted apart."""
    from robustness_bench import run_case

    def steady(**controller):
        variant = {"law": "robust", "method": "algebraic_ekf", "controller": controller}
        case = {"variant": variant, "plant": {"disturbance_frequency": omega}}
        return run_case(case)["metrics"]["tracking_err_max_steady_true"]

    without = steady(resonant=False)
    assert 1e-6 < without < 4e-6  # (measured: 1.8 um at 8 rad/s, 2.9 um at 16)
    default = steady()
    assert default < 1e-8  # (measured: 1.1 nm, 2.0 nm)
    assert steady(integral_time=0.3) > 20.0 * default  # (measured: 0.85 um, 0.16 um)
    if omega == 8.0:
        assert steady(integral_time=0.3, resonant_holdoff=0.3) > 1e-4  # (measured: 0.47 mm)


@pytest.mark.parametrize("method", ["algebraic_tracking", "algebraic_ekf"])
def test_tracking_over_a_lossy_link_keeps_its_windows_on_the_sample_grid(method):
    """The identifier sees 95 % of the states (a lossy link), the loop runs with encoders. The receding windows
    assume one sample per h: lost samples are interpolated into them (up to gap_fill) so that the window's
    length stays what it is. Without that, omega at 6 s was 6e-2 off for algebraic_tracking (measured); with it,
    about 1e-5, as without loss."""
    import robustness_bench as rb

    from avc_ros.core.trajectory import BezierTrajectory

    rng = np.random.default_rng(3)
    sec = {**rb.PLANT_DEFAULTS, **rb.NOMINAL, "encoder_counts_per_meter": rb.ECP, "velocity_from_positions": True}
    plant, sensor = sc.build_plant(sec), sc.build_sensor(sec)
    est, ctrl = rb.build_loop({"variant": {"law": "robust", "method": method}}, P)
    traj = BezierTrajectory(0.01, 5.0, 10.0)
    status, applied = est.status(), 0.0
    for k in range(int(6.0 / H)):
        t = k * H
        meas = sensor.measure(*plant.state)
        u = ctrl.force(t, meas, traj.evaluate(t), status, applied)
        if rng.random() > 0.05:
            est.update(t, meas, applied)
            status = est.status()
        plant.step(u, H)
        applied = u
    assert est.counters["changes"] == 0
    assert abs(est.status().omega - 12.0) / 12.0 < 1e-4


@pytest.mark.parametrize("overrides", [["controller_node.scheme=chapter"],
                                       ["controller_node.scheme=chapter", "all.actuation_delay=1"],
                                       ["controller_node.scheme=robust"]])  # fmt: skip
def test_new_poles_at_run_time_give_the_law_built_with_them(overrides):
    """``set_poles`` (controller_node.zeta / omega_n set while it runs) against the second method: a law built
    with the new poles. Both take the same 6,000 samples (a state wandering about the reference, a latched
    estimate from sample 100 on, so that the robust law's resonant term starts after its 1.5 s holdoff) and give
    the same force at every one, bit for bit."""
    from avc_ros.config import load_config
    from avc_ros.core.control import build_law
    from avc_ros.core.estimator import EstimatorStatus, HarmonicEstimate
    from avc_ros.core.state import CartState

    root = Path(__file__).resolve().parents[1]
    p = load_config(root / "config" / "avc.yaml", overrides).section("controller_node")
    changed = build_law(p, H)
    changed.set_poles(0.5, 20.0)
    built = build_law({**p, "zeta": 0.5, "omega_n": 20.0}, H)
    unchanged = build_law(p, H)
    trajectory = sc.build_trajectory(p)
    rng = np.random.default_rng(11)
    est = HarmonicEstimate(12.0, 1.5, 0.5, 0.0)
    differs = 0
    for k in range(6000):
        t = 5.0 + k * H
        x1, x2 = 0.01 + 1e-3 * math.sin(12 * t) + 1e-5 * rng.standard_normal(), 2e-3 * math.cos(12 * t)
        state = CartState(x1, 0.012 * math.cos(12 * t), x2, -0.024 * math.sin(12 * t))
        status = EstimatorStatus(latched=est if k >= 100 else None)
        ref = trajectory.evaluate(t + changed.lead)
        a = changed.force(t, state, ref, status, 0.0)
        b = built.force(t, state, ref, status, 0.0)
        assert a == b, (k, a, b)
        differs += a != unchanged.force(t, state, ref, status, 0.0)
    assert differs > 5900  # the poles matter: the old law gives another force


def test_the_absorbers_friction_in_the_model_is_compensated_and_kept_out_of_its_observer():
    """Coulomb friction of 1.5 N (identify-plant's largest) on the absorber's slide, the nominal case with exact
    positions: told of it by the model, the robust law adds F2(v2) to u and tells the absorber's observer of it, and
    the steady error is 54 nm (146 dB without friction; 105 dB here). Left to the lumped observer alone (a model
    without it), the square wave's harmonics at 3 omega, 5 omega ... are outside its internal model: 4.9 um, 66 dB."""
    import robustness_bench as rb

    def run(model):
        case = {"variant": "default", "plant": {"coulomb2": 1.5}, "duration": 20.0, "model": model}
        return rb.run_case(case)["metrics"]

    told = run({**rb.NOMINAL, "coulomb2": 1.5})
    assert told["tracking_err_max_steady_true"] < 0.5e-6 and told["attenuation_db_true"] > 90.0
    blind = run(rb.NOMINAL)
    assert blind["tracking_err_max_steady_true"] > 2e-6 and blind["attenuation_db_true"] < 80.0
