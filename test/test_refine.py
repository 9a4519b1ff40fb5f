"""The model-based refinement (avc_ros.core.refine, method algebraic_ekf) against independent expectations:
the true parameters of a simulated plant, the Cramer-Rao bound of avc_ros.evaluation.crb (finite differences of
the RK4 plant, a second method), the filter's own consistency, and the model-free path it falls back to."""

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from avc_ros.core.estimator import estimator_class
from avc_ros.core.params import defaults
from avc_ros.core.plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant
from avc_ros.core.refine import HarmonicPlantEKF, ModelTrackingEstimator, output_error_polish
from avc_ros.core.state import CartState
from avc_ros.evaluation.crb import disturbance_crb

H = 0.000884
P = TwoDofParameters()
Q = 1.0 / 226630.0
SIGMA = Q / math.sqrt(12.0)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


def _open_loop(n, omega=11.3, amplitude=2.0, phase=0.7, state=(1e-3, -0.02, 4e-3, 0.05), params=P):
    """Positions of the open-loop plant under a known, non-trivial force; returns (x1, x2, u, final state)."""
    plant = TwoDofPlant(params, HarmonicDisturbance(amplitude, omega, phase), state=state)
    x1, x2 = np.empty(n), np.empty(n)
    u = 1.5 * np.sin(7.0 * np.arange(n - 1) * H) + 0.5
    for k in range(n):
        x1[k], _, x2[k], _ = plant.state
        if k < n - 1:
            plant.step(float(u[k]), H)
    return x1, x2, u, plant.state


def test_polish_recovers_omega_and_the_state_from_exact_positions():
    x1, x2, u, final = _open_loop(340)
    res = output_error_polish(P, H, x1, x2, u, 11.3 * 1.04, SIGMA)
    assert res is not None
    assert abs(res.omega - 11.3) / 11.3 < 1e-5  # what is left is the cubic springs' linearisation
    assert np.allclose(res.state[:4], final, rtol=0, atol=[1e-7, 1e-5, 1e-7, 1e-5])
    # f = p at the last sample
    t_end = 339 * H
    assert res.state[4] == pytest.approx(2.0 * math.sin(11.3 * t_end + 0.7), abs=1e-3)


def test_polish_linearises_about_the_operating_point():
    """Held far from the origin (x1 at 10 mm needs the absorber spring at 50 mm), the cubic springs' tangent
    stiffness is 0.19 % above k2. Linearised about the buffer's mean, with what the tangents leave out as known
    forces evaluated on the positions, the fit is exact to rounding on exact positions. The tangents alone leave
    the spring's second-order term while the absorber swings by 15 mm: 2.1e-5 in omega over 0.35 s, and over 1 s
    a residual above 3 times the encoder's noise, which the estimator's model gate would take for a wrong model.
    (The fit's own standard deviation at the encoder's noise is 6e-4 over 0.35 s.)"""

    def positions(n):
        plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 15.0, 0.2), state=(0.01, 0.0, 0.06, 0.0))
        u = 10.0 + 1.5 * np.sin(7.0 * np.arange(n - 1) * H)  # 10 N holds x1 at 10 mm through the absorber spring
        x1, x2 = np.empty(n), np.empty(n)
        for k in range(n):
            x1[k], _, x2[k], _ = plant.state
            if k < n - 1:
                plant.step(float(u[k]), H)
        return x1, x2, u

    x1, x2, u = positions(400)
    res = output_error_polish(P, H, x1, x2, u, 15.3, SIGMA)
    assert abs(res.omega - 15.0) / 15.0 < 1e-7 and res.rms < 1e-3 * SIGMA
    tangent = output_error_polish(P, H, x1, x2, u, 15.3, SIGMA, remainders=False)
    assert 5e-6 < abs(tangent.omega - 15.0) / 15.0 < 5e-5 and tangent.rms < 0.2 * SIGMA
    linear_only = TwoDofParameters(k1p=0.0, k2p=0.0)  # a model without the cubic terms misses by far more
    res0 = output_error_polish(linear_only, H, x1, x2, u, 15.3, SIGMA)
    assert abs(res0.omega - 15.0) / 15.0 > 10 * abs(tangent.omega - 15.0) / 15.0
    x1, x2, u = positions(1132)
    assert output_error_polish(P, H, x1, x2, u, 15.3, SIGMA).rms < 1e-3 * SIGMA
    assert output_error_polish(P, H, x1, x2, u, 15.3, SIGMA, remainders=False).rms > 3.0 * SIGMA


def test_polish_covariance_is_the_cramer_rao_bound_and_the_scatter_agrees():
    n = 340
    x1, x2, u, _ = _open_loop(n)
    bound = disturbance_crb(
        P, 11.3, 2.0, 0.7, SIGMA, H, (n - 1) * H, [(n - 1) * H], forces=u, state=(1e-3, -0.02, 4e-3, 0.05)
    )
    crb_omega = bound[(n - 1) * H][0] * 11.3
    rng = np.random.default_rng(5)
    errors, reported = [], []
    for _ in range(24):
        res = output_error_polish(P, H, x1 + rng.normal(0, SIGMA, n), x2 + rng.normal(0, SIGMA, n), u, 11.6, SIGMA)
        errors.append(res.omega - 11.3)
        reported.append(math.sqrt(res.covariance[6, 6]))
    assert np.median(reported) == pytest.approx(crb_omega, rel=0.15)
    # 24 draws: the sample standard deviation is within +-35 % of the true one with high probability
    assert float(np.std(errors)) == pytest.approx(crb_omega, rel=0.4)


def test_polish_refuses_what_cannot_carry_a_fit():
    x1, x2, u, _ = _open_loop(100)
    assert output_error_polish(P, H, x1[:10], x2[:10], u[:9], 11.0, SIGMA) is None
    bad = x1.copy()
    bad[50] = math.nan
    assert output_error_polish(P, H, bad, x2, u, 11.0, SIGMA) is None
    assert output_error_polish(P, H, x1, x2, u, 5000.0, SIGMA) is None  # outside [omega_min, omega_max]


def _filter_on(plant_params, model, omega=12.0):
    """The filter on ``model``, started at the truth with a matching covariance, on 3.5 s of the plant ``plant_params``
    under a known force, positions with white noise SIGMA: (normalised innovations, omega errors in its own standard
    deviations, the filter)."""
    rng = np.random.default_rng(3)
    plant = TwoDofPlant(plant_params, HarmonicDisturbance(2.0, omega, 0.0))
    ekf = HarmonicPlantEKF(model, H, SIGMA, 1e-4, 1e-3, 1e-4, 3e-3, 0.1)
    start_cov = np.diag([1e-12, 1e-8, 1e-12, 1e-8, 1e-4, 1e-4, 0.012**2])
    ekf.start((0.0, 0.0, 0.0, 0.0, 0.0, 2.0), omega * 1.001, start_cov)
    nis = []
    z_err = []
    for k in range(1, 4000):
        u = 0.3 * math.sin(3.0 * k * H)
        plant.step(u, H)
        ekf.predict(u)
        x1, _, x2, _ = plant.state
        nis.append(ekf.correct(x1 + rng.normal(0, SIGMA), x2 + rng.normal(0, SIGMA)))
        z_err.append((ekf.z[6] - omega) / math.sqrt(ekf.p[6, 6]))
    return nis, z_err, ekf


def test_filter_is_consistent_on_the_plant_it_models():
    """Started at the truth with a matching covariance, the normalised innovations average 2 (two positions) and the
    omega error stays within its own standard deviation's bounds."""
    omega = 12.0
    nis, z_err, ekf = _filter_on(P, P, omega)
    assert 1.6 < float(np.mean(nis[500:])) < 2.4
    assert float(np.max(np.abs(z_err[500:]))) < 4.5
    assert abs(ekf.z[6] - omega) / omega < 1e-4  # from 1e-3


#: Coulomb friction on both carts (N), within identify-plant's range (0 .. 1.5 N)
FRICTION = replace(P, coulomb1=0.8, coulomb2=0.6)


def test_polish_with_the_models_friction_is_as_exact_as_without_friction():
    """The plant with Coulomb friction on both carts, open loop (the carts move at 10-60 mm/s): with the friction in
    the model (as forces at the positions' differenced velocity) the fit is as close as the friction-free fit of
    the test above (its linearisation's 1e-5) and explains the positions to far below the noise; the same fit
    without it is 25 % off and 600 encoder sigmas from the positions."""
    x1, x2, u, _ = _open_loop(340, params=FRICTION)
    exact = 1e-9  # m: the positions' noise the fit is told (exact positions: the one-sample velocity difference)
    res = output_error_polish(FRICTION, H, x1, x2, u, 11.3 * 1.04, exact)
    assert res is not None and abs(res.omega - 11.3) / 11.3 < 3e-5 and res.rms < 0.01 * SIGMA
    blind = output_error_polish(P, H, x1, x2, u, 11.3 * 1.04, exact)
    assert abs(blind.omega - 11.3) / 11.3 > 0.1 and blind.rms > 100 * SIGMA


@pytest.mark.parametrize("knows_friction", [True, False])
def test_filter_with_the_models_friction_is_consistent_on_a_plant_with_friction(knows_friction):
    """The consistency test above on a plant with Coulomb friction: a filter whose model has it averages 2 in its
    normalised innovations and tracks omega to 1e-4; one without it is far past the innovation limit (20), the
    hand-over to the model-free refinement that biased omega by 3-10 % in the closed loop."""
    nis, _, ekf = _filter_on(FRICTION, FRICTION if knows_friction else P)
    if knows_friction:
        assert 1.6 < float(np.mean(nis[500:])) < 2.4
        assert abs(ekf.z[6] - 12.0) / 12.0 < 1e-4
    else:
        assert float(np.mean(nis[500:])) > 100.0


def _loop(variant, plant, duration):
    import robustness_bench as rb

    return rb.run_case({"variant": variant, "plant": plant, "duration": duration})["metrics"]


def test_encoder_targets_at_0_3_and_1_s_in_the_loop():
    """Issue 11's encoder targets (omega <= 1e-2 at 0.3 s, <= 1e-4 at 1 s; F0 <= 1e-3 at 1 s) on one of the hard
    cases (omega 8 rad/s, near the plant's mode), where the model-free refinement is 5x and 40x off them."""
    enc = {"encoder_counts_per_meter": 226630.0, "velocity_from_positions": True}
    plant = dict(enc, disturbance_frequency=8.0, disturbance_phase=2.618)
    m = _loop("default", plant, 1.2)
    assert m["omega_rel_err"]["0.3"] <= 1e-2
    assert m["omega_rel_err"]["1.0"] <= 1e-4
    assert m["amplitude_rel_err"]["1.0"] <= 1e-3
    t = _loop("tracking", plant, 1.2)
    assert t["omega_rel_err"]["0.3"] > 1e-2 and t["omega_rel_err"]["1.0"] > 1e-4


def test_the_refit_at_1_s_brings_the_encoder_case_the_filter_misses_near_the_bound():
    """The benchmark's worst encoder case for omega at 1 s (8 rad/s, phase pi/3): the filter from the latch's
    polish ends 1.1e-4 off, above the target of 1e-4; the polish run again on the whole second (refit_time), to
    which the filter's mean moves, is 1.6e-5 off (the bound of bench/encoder_bound.py there: 1.5e-5). The case is
    that of the feed-forward switched on at once (feedforward_ramp = 0); with the default ramp the filter alone
    is 9.6e-5 off here and the refit 3.1e-6. The refit here fits no constant forces (``polish_constant_forces``
    false): with the count grid centred at rest there is no offset for them to take, and the two extra unknowns
    cost (7.7e-5 with them); on an encoder reset at rest they are what holds the refit (the next test)."""
    import robustness_bench as rb

    from avc_ros.core import scenario as sc
    from avc_ros.core.simulation import simulate_closed_loop
    from avc_ros.core.trajectory import BezierTrajectory

    plant = {**rb.PLANT_DEFAULTS, **rb.NOMINAL, "encoder_counts_per_meter": 226630.0, "velocity_from_positions": True}
    plant.update(disturbance_frequency=8.0, disturbance_phase=math.pi / 3)
    errors, counters = {}, {}
    for refit in (1.0, 0.0):
        variant = {
            "law": "robust",
            "method": "algebraic_ekf",
            "estimator": {"refit_time": refit, "polish_constant_forces": False},
            "controller": {"feedforward_ramp": 0.0},
        }
        est, ctrl = rb.build_loop({"variant": variant}, P)
        traj = BezierTrajectory(0.01, 5.0, 10.0)
        res = simulate_closed_loop(sc.build_plant(plant), sc.build_sensor(plant), est, ctrl, traj, H, 1.05)
        t, omega = res.series["t"], res.series["omega_e"]
        errors[refit] = abs(omega[np.searchsorted(t, 1.0)] - 8.0) / 8.0
        counters[refit] = est.counters
    assert counters[1.0]["refits"] == 1 and counters[0.0]["refits"] == 0
    assert counters[1.0]["polishes"] == counters[0.0]["polishes"] == 1
    assert errors[1.0] <= 1e-4 < errors[0.0]
    assert errors[1.0] < errors[0.0] / 3.0


@pytest.mark.parametrize("offset", [-0.4, 0.3])
def test_the_fits_constant_forces_recover_an_encoders_grid_offset_to_a_tenth_of_a_count(offset):
    """Both positions read through encoders whose count grid sits ``offset`` counts off the rest position (each reads
    round(x c + offset) / c): on average offset q too high. On the linear plant a static shift b of both positions
    is the constant forces d1 = (k1 + k2) b1 - k2 b2 = k1 b and d2 = k2 (b2 - b1) = 0, so the fit's forces must give
    b = d1 / k1 = offset q, to a tenth of a count, and d2 / k2 within a tenth of a count of zero; omega stays within
    5 sigma of its own standard error, where the fit without the forces is off by more than that."""
    from avc_ros.core.measurement import Sensor

    plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 12.0, 0.9))
    sensor = Sensor(H, counts_per_meter=1.0 / Q, grid_offset=offset)
    n = int(round(1.0 / H)) + 1
    x1, x2 = np.empty(n), np.empty(n)
    for k in range(n):
        x1[k], _, x2[k], _ = sensor.measure(*plant.state)
        if k < n - 1:
            plant.step(0.0, H)
    u = np.zeros(n - 1)
    res = output_error_polish(P, H, x1, x2, u, 12.0 * 1.002, SIGMA, constant_forces=True)
    d1, d2 = res.forces
    assert d1 / P.k1 / Q == pytest.approx(offset, abs=0.1)
    assert abs(d2 / P.k2 / Q) < 0.1
    std = math.sqrt(res.covariance[6, 6])
    assert abs(res.omega - 12.0) < 5.0 * std
    plain = output_error_polish(P, H, x1, x2, u, 12.0 * 1.002, SIGMA)
    assert plain.forces is None and abs(plain.omega - 12.0) > 5.0 * std


def test_the_refit_holds_on_an_encoder_reset_at_rest():
    """The same worst case, with the default ramp and the count grid 0.4 counts off the rest position (an encoder
    reset with the cart at rest): the default refit, which fits the constant forces, is within 2.5x the bound on the
    case at 1 s (bench/encoder_bound.py: 1.36e-5; measured 2.1e-5); without them the refit is more than 10x off
    (7.2e-4)."""
    BOUND = 1.36e-5
    import robustness_bench as rb

    from avc_ros.core import scenario as sc
    from avc_ros.core.simulation import simulate_closed_loop
    from avc_ros.core.trajectory import BezierTrajectory

    plant = {**rb.PLANT_DEFAULTS, **rb.NOMINAL, "encoder_counts_per_meter": 226630.0, "velocity_from_positions": True}
    plant.update(disturbance_frequency=8.0, disturbance_phase=math.pi / 3, encoder_grid_offset=0.4)
    errors = {}
    for forces in (True, False):
        variant = {"law": "robust", "method": "algebraic_ekf", "estimator": {"polish_constant_forces": forces}}
        est, ctrl = rb.build_loop({"variant": variant}, P)
        traj = BezierTrajectory(0.01, 5.0, 10.0)
        res = simulate_closed_loop(sc.build_plant(plant), sc.build_sensor(plant), est, ctrl, traj, H, 1.05)
        t, omega = res.series["t"], res.series["omega_e"]
        errors[forces] = abs(omega[np.searchsorted(t, 1.0)] - 8.0) / 8.0
        assert est.counters["refits"] == 1
    assert errors[True] <= 2.5 * BOUND < 10 * BOUND < errors[False]


def test_a_model_the_positions_refute_falls_back_to_the_model_free_refinement_exactly():
    """With the absorber 10 % lighter than the model the polish's residual is 60 times the encoder's noise: the model
    is rejected and the estimate is that of algebraic_tracking, to the last bit."""
    import robustness_bench as rb

    from avc_ros.core import scenario as sc
    from avc_ros.core.simulation import simulate_closed_loop
    from avc_ros.core.trajectory import BezierTrajectory

    runs = {}
    for variant in ("default", "tracking"):
        sec = {**rb.PLANT_DEFAULTS, **rb.NOMINAL, "m2": 1.8}
        est, ctrl = rb.build_loop({"variant": variant}, P)
        res = simulate_closed_loop(
            sc.build_plant(sec), sc.build_sensor(sec), est, ctrl, BezierTrajectory(0.01, 5.0, 10.0), H, 2.0
        )
        runs[variant] = (res.series, est)
    ekf_est = runs["default"][1]
    assert isinstance(ekf_est, ModelTrackingEstimator)
    assert ekf_est.counters["model_rejections"] == 1 and ekf_est.polish_rms > 30 * SIGMA
    for key in ("omega_e", "amplitude_e", "u", "x1"):
        assert np.array_equal(runs["default"][0][key], runs["tracking"][0][key]), key


def test_no_disturbance_latches_nothing_and_never_publishes_nan():
    cls = estimator_class("algebraic_ekf")
    est = cls(P, H, defaults(cls.PARAMS))
    plant = TwoDofPlant(P, HarmonicDisturbance(0.0, 12.0, 0.0))
    for k in range(3000):
        x1, v1, x2, v2 = plant.state
        est.update(k * H, CartState(x1, v1, x2, v2), 0.0)
        s = est.status()
        assert all(math.isfinite(v) for v in (s.omega, s.amplitude, s.phase))
        plant.step(0.0, H)
    assert est.status().latched is None and not est.status().valid
    assert est.counters["polishes"] == 0


def test_lost_samples_are_bridged_and_their_forces_are_unknowns_of_the_fit():
    """5 % of the states never arrive (a lossy link), and with each the force it reported for its interval: the
    force changes every sample (a loop's command), so no guess of it is right. The fit makes each lost force an
    unknown and stays at the sensor's noise, the filter predicts across the gaps, and omega converges; the same
    fit with the lost forces guessed as the next one reported is refuted by the positions."""
    rng = np.random.default_rng(11)
    cls = estimator_class("algebraic_ekf")
    est = cls(P, H, defaults(cls.PARAMS))
    plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 12.0, 0.4))
    n = int(2.0 / H)
    forces = 0.8 * np.sin(40.0 * np.arange(n) * H) + 0.4 * rng.standard_normal(n)
    lost = rng.random(n) < 0.05
    lost[0] = False
    x1s, x2s = np.empty(n), np.empty(n)
    for k in range(n):
        x1, v1, x2, v2 = plant.state
        x1s[k], x2s[k] = x1 + rng.normal(0, SIGMA), x2 + rng.normal(0, SIGMA)
        if not lost[k]:
            est.update(k * H, CartState(x1s[k], 0.0, x2s[k], 0.0), float(forces[k - 1]) if k else 0.0)
            s = est.status()
            assert math.isfinite(s.omega) and math.isfinite(s.amplitude)
        plant.step(float(forces[k]), H)
    assert est.counters["polishes"] == 1 and est.counters["model_rejections"] == 0
    assert abs(est.status().omega - 12.0) / 12.0 < 1e-4
    assert est.status().amplitude == pytest.approx(2.0, rel=1e-3)
    # the fit on [0, 0.3] s: lost forces as unknowns against lost forces guessed
    m = int(0.3 / H) + 1
    u = forces[: m - 1].copy()
    unknown = u.copy()
    unknown[lost[1:m]] = np.nan  # the force over [k-1, k] was reported by state k
    guessed = u.copy()
    for k in np.flatnonzero(lost[1:m]) + 1:  # the next reported force instead
        j = k + 1
        while lost[j]:
            j += 1
        guessed[k - 1] = forces[j - 1]
    fit = output_error_polish(P, H, x1s[:m], x2s[:m], unknown, 12.1, SIGMA, present=~lost[:m])
    bad = output_error_polish(P, H, x1s[:m], x2s[:m], guessed, 12.1, SIGMA, present=~lost[:m])
    assert fit.rms < 1.2 * SIGMA and abs(fit.omega - 12.0) / 12.0 < 1e-2
    assert bad.rms > 3.0 * SIGMA  # what the model gate refuses


@pytest.mark.parametrize("seed", range(8))
def test_the_polish_covariance_is_positive_definite_with_a_burst_of_lost_states_at_the_latch(seed):
    """A recorded UDP run lost 34 states (and the forces they reported) just before the latch: inverting the
    fit's normal matrix gave a covariance with a negative eigenvalue and a negative variance of x2, and the
    filter started from it diverged to 224 rad/s. The same burst on encoder-quantized positions of the plant
    under a loop-like force: every eigenvalue of the covariance (a covariance, so none may be negative) is
    positive. Inverting the normal matrix failed this for 5 of these 8 seeds."""
    rng = np.random.default_rng(seed)
    n = 380
    plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 12.0, rng.uniform(0.0, 2.0 * math.pi)))
    forces = -0.15 + 0.05 * rng.standard_normal(n)
    x1s, x2s = np.empty(n), np.empty(n)
    for k in range(n):
        x1, _, x2, _ = plant.state
        x1s[k], x2s[k] = np.round(x1 / Q) * Q, np.round(x2 / Q) * Q
        plant.step(float(forces[k]), H)
    lost = np.zeros(n, dtype=bool)
    lost[n - 40 : n - 6] = True
    u = forces[: n - 1].copy()
    u[lost[1:]] = np.nan  # the force over [k-1, k] was reported by state k
    res = output_error_polish(P, H, x1s, x2s, u, 12.2, SIGMA, present=~lost)
    assert abs(res.omega - 12.0) < 0.1
    assert np.array_equal(res.covariance, res.covariance.T)
    assert np.linalg.eigvalsh(res.covariance)[0] > 0.0 and np.all(np.diag(res.covariance) > 0.0)


def test_a_filter_whose_covariance_stops_being_one_is_not_finite():
    """A covariance whose position block is not positive definite makes the innovation's covariance degenerate:
    the update cannot be made, and the filter says so (``finite`` False, which withdraws the estimate and
    acquires afresh) instead of predicting on with its last omega."""
    ekf = HarmonicPlantEKF(P, H, SIGMA, 1e-4, 1e-3, 1e-4, 3e-3, 0.1)
    cov = np.eye(7) * 1e-8
    ekf.start((0.0, 0.0, 0.0, 0.0, 2.0, 0.0), 12.0, cov)
    assert math.isfinite(ekf.step(0.0, 0.0, 0.0)) and ekf.finite
    ekf.p[2, 2] = -1.0  # x2's "variance"
    assert math.isnan(ekf.step(0.0, 0.0, 0.0)) and not ekf.finite


def test_a_force_not_reported_is_held_not_propagated():
    """A state whose applied force is NaN (a driver that lost the field) must not reach the filter's mean: the
    estimate stays finite and on the open-loop plant's omega, and nothing restarts."""
    cls = estimator_class("algebraic_ekf")
    est = cls(P, H, defaults(cls.PARAMS))
    plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 12.0, 0.4))
    for k in range(int(1.0 / H)):
        x1, v1, x2, v2 = plant.state
        est.update(k * H, CartState(x1, 0.0, x2, 0.0), math.nan if k % 97 == 0 else 0.0)
        plant.step(0.0, H)
    s = est.status()
    assert est.counters["polishes"] == 1 and est.counters["restarts"] == 0
    assert abs(s.omega - 12.0) / 12.0 < 1e-6


def _responses_by_recursion(model, h, u, omega, x1_bar, r_bar):
    """The fit's responses sample by sample (the definition), against which the batched ones are checked."""
    from avc_ros.core.linsys import discretize
    from avc_ros.core.refine import augmented_matrices

    a, b, c = augmented_matrices(model, omega, x1_bar, r_bar)
    ad, bd, _ = discretize(a, np.column_stack((b, c)), h)
    n = len(u) + 1
    unknown = [int(k) for k in np.flatnonzero(~np.isfinite(u))]
    g = np.empty((n, 2, 7 + len(unknown)))
    z = np.zeros((6, 7 + len(unknown)))
    z[:, :6] = np.eye(6)
    for k in range(n):
        g[k] = z[(0, 2), :]
        if k < n - 1:
            z = ad @ z
            if k in unknown:
                z[:, 6 + unknown.index(k)] += bd[:, 0]
            else:
                z[:, -1] += bd[:, 0] * u[k]
            z[:, -1] += bd[:, 1]
    return g, z


@pytest.mark.parametrize("n,lost", [(340, 0), (340, 17), (1131, 40), (20, 3)])
def test_batched_responses_equal_the_recursion(n, lost):
    from avc_ros.core.refine import _responses

    rng = np.random.default_rng(n + lost)
    u = rng.normal(0.0, 1.0, n - 1)
    u[rng.choice(n - 1, lost, replace=False)] = np.nan
    model = TwoDofParameters(c1=0.5, c2=0.3)
    g, z = _responses(model, H, u, 12.3, 0.01, 0.05)
    g0, z0 = _responses_by_recursion(model, H, u, 12.3, 0.01, 0.05)
    assert g.shape == g0.shape and z.shape == z0.shape
    assert np.max(np.abs(g - g0)) <= 1e-12 * np.max(np.abs(g0))
    assert np.max(np.abs(z - z0)) <= 1e-12 * np.max(np.abs(z0))


def test_the_friction_velocity_window_spans_three_counts_at_the_friction_velocity_scale():
    """With the ECP's encoders (q = 4.41 um, h = 0.884 ms) three counts at 1 mm/s take 13.2 ms: 15 samples, w = 7;
    exact positions use the one-sample difference; and the central difference is exact for a quadratic."""
    from avc_ros.core.refine import friction_forces, friction_half_window

    assert friction_half_window(SIGMA, H) == 7 and friction_half_window(1e-9, H) == 0
    t = np.arange(200) * H
    x = 0.01 + 0.02 * t - 0.5 * t * t  # v = 0.02 - t crosses zero at t = 20 ms: the sign changes there
    model = replace(P, coulomb1=1.0)
    f1, f2 = friction_forces(model, H, x, x, np.ones(200, dtype=bool), 7)
    v_mid = 0.02 - (t[:-1] + 0.5 * H)
    assert np.allclose(f1, -np.tanh(v_mid / 1e-3), rtol=0, atol=1e-9) and not f2.any()
