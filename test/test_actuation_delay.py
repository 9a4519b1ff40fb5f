"""Issue 15 part 2: the one-sample actuation delay mode (``actuation_delay: 1``).

The plant applies the command of sample k over [t_{k+1}, t_{k+2}] (zero force over [t_0, t_1]); the controller
knows it and predicts the state at t_{k+1} (:class:`avc_ros.core.control.DelayCompensated`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import ROOT, avc, leftovers

from avc_ros import bag
from avc_ros.analysis import analyze as analysis
from avc_ros.config import ConfigError, load_config
from avc_ros.core import scenario as sc
from avc_ros.core.control import DelayCompensated, build_law
from avc_ros.core.estimator import EstimatorStatus, HarmonicEstimate
from avc_ros.core.metrics import tracking_metrics
from avc_ros.core.plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant
from avc_ros.core.simulation import simulate_closed_loop
from avc_ros.drivers.host import ACCEPTED, HostLoop
from avc_ros.drivers.safety import SafetyLimits
from avc_ros.drivers.sim import SimDriver
from avc_ros.drivers.udp import UdpDriver
from avc_ros.offline.scenarios import closed_loop, run_sim

CONFIG = ROOT / "config" / "avc.yaml"
DELAY = ["/**.actuation_delay=1"]
CHAPTER = ["controller_node.scheme=chapter", "identifier_node.method=algebraic"]  # (config/chapter.yaml's)
SECTION6 = 20.0  # s: the chapter's section 6 run (the steady window starts 2 s after T2 = 10 s)


# -- offline: the compensation is what makes the delay harmless ----------------------------------------------
def _uncompensated(duration: float) -> dict:
    """Delay 1 in the plant, the chapter's law unaware of it (built from a section with no delay)."""
    cfg = load_config(CONFIG, [*CHAPTER, *DELAY])
    ctrl = load_config(CONFIG, CHAPTER).section("controller_node")
    r, free = closed_loop(cfg, duration, law=build_law(ctrl, ctrl["sample_period"]))
    return tracking_metrics(r.series, ctrl["reference_end"], free.series["x1"])


def test_the_compensated_delay_attenuates_as_without_delay_and_the_unaware_law_does_not():
    """Section 6 (20 s): no delay gives 78.9 dB and 1.51 um of steady x1 error (test_robust's numbers). With the
    delay and the prediction the same to 0.01 dB (measured: 78.86 against 78.86 dB, 1.506 um both); with the
    delay and the chapter's law unaware of it 69.3 dB and 4.5 um (the feed-forward acts one sample late, a
    0.6 degree phase error at 12 rad/s). Fails if DelayCompensated is removed or predicts from the wrong force."""
    base, _, _ = run_sim(load_config(CONFIG, CHAPTER), SECTION6)
    comp, result, _ = run_sim(load_config(CONFIG, [*CHAPTER, *DELAY]), SECTION6)
    assert isinstance(result.controller, DelayCompensated)
    bare = _uncompensated(SECTION6)
    assert base["attenuation_db"] == pytest.approx(78.9, abs=0.05)
    assert comp["attenuation_db"] == pytest.approx(base["attenuation_db"], abs=0.05)
    assert comp["tracking_err_max_steady"] <= 1.02 * base["tracking_err_max_steady"]
    assert bare["attenuation_db"] < base["attenuation_db"] - 5.0
    assert bare["tracking_err_max_steady"] > 2.0 * base["tracking_err_max_steady"]


def test_the_delayed_plant_applies_each_command_one_sample_later_and_zero_first():
    """The offline loop itself: with the law replaced by a known force sequence, x after the run is that of a
    plant stepped by hand with (0, u_0, u_1, ...)."""

    class Sequence:
        lead = 0.0
        feedforward_used = 0.0
        saturated = False

        def __init__(self):
            self.k = 0

        def force(self, t, state, reference, status, applied):
            self.k += 1
            return math.sin(0.37 * self.k) * 5.0

    cfg = load_config(CONFIG)
    plant, trajectory = cfg.section("plant_node"), sc.build_trajectory(cfg.section("controller_node"))
    h, n = plant["sample_period"], 50
    r = simulate_closed_loop(
        sc.build_plant(plant), sc.build_sensor(plant), None, Sequence(), trajectory, h, n * h, actuation_delay=1
    )
    u = r.series["u"]
    hand = sc.build_plant(plant)
    x = [hand.state]
    for k in range(n):
        x.append(hand.step(u[k - 1] if k else 0.0, h))
    np.testing.assert_array_equal(r.series["x1"], [s.x1 for s in x])
    np.testing.assert_array_equal(r.series["v2"], [s.v2 for s in x])


# -- the predictor ------------------------------------------------------------------------------------------
MODEL = TwoDofParameters()  # Table 1
H = 0.000884


def _estimate_of(d: HarmonicDisturbance) -> HarmonicEstimate:
    """F0 sin(omega t + phase) = a sin(omega t) + b cos(omega t)."""
    return HarmonicEstimate(d.omega, d.amplitude * math.cos(d.phase), d.amplitude * math.sin(d.phase), 0.0)


def test_the_one_step_prediction_is_the_simulated_plants_next_state_when_the_model_matches():
    """The plant (the cubic springs excited well beyond the linear range by 30 N) stepped sample by sample;
    at each sample the predictor, given the state, the held force and an exact estimate of the disturbance,
    gives the plant's next state to rounding. With no estimate (zero disturbance in the prediction) it does
    not: the test can tell."""
    dist = HarmonicDisturbance(2.0, 12.0, 0.3)
    plant = TwoDofPlant(MODEL, dist, state=(0.02, -0.1, -0.03, 0.2))
    law = build_law(load_config(None, [*CHAPTER, *DELAY]).section("controller_node"), H)
    assert isinstance(law, DelayCompensated)
    worst = worst_without = 0.0
    for k in range(2000):
        u = 30.0 * math.sin(0.01 * k)
        t, x = plant.t, plant.state
        predicted = law.predict(t, x, u, _estimate_of(dist))
        without = law.predict(t, x, u, None)
        nxt = plant.step(u, H)
        scale = np.maximum(np.abs(nxt), 1e-3)
        worst = max(worst, float(np.max(np.abs(np.subtract(predicted, nxt)) / scale)))
        worst_without = max(worst_without, float(np.max(np.abs(np.subtract(without, nxt)) / scale)))
    assert worst < 1e-13
    assert worst_without > 1e-9


def test_the_compensated_law_is_the_undelayed_law_on_the_next_state():
    """DelayCompensated at sample k equals the chapter's law evaluated at t_{k+1} on the plant's true state
    there (reference and feed-forward at t_{k+1}), when the plant applies the wrapper's previous output (zero
    first) and the estimate is exact."""
    cfg = load_config(None, [*CHAPTER, *DELAY])
    section = cfg.section("controller_node")
    law = build_law(section, H)
    inner = build_law({**section, "actuation_delay": 0}, H)
    trajectory = sc.build_trajectory(section)
    dist = HarmonicDisturbance(2.0, 12.0, 0.0)
    status = EstimatorStatus(12.0, 2.0, 0.0, True, "locked", _estimate_of(dist), 0)
    plant = TwoDofPlant(MODEL, dist)
    t0 = 4.9  # the Bezier reference moves from 5 s: across its start
    plant.t = t0
    held = 0.0  # the force the plant applies over [t_k, t_{k+1}]
    assert law.lead == H
    for _ in range(400):
        t, x = plant.t, plant.state
        u = law.force(t, x, trajectory.evaluate(t + law.lead), status, 0.0)
        twin = TwoDofPlant(MODEL, dist, state=x, t0=t)
        expected = inner.force(t + H, twin.step(held, H), trajectory.evaluate(t + H), status, held)
        assert u == pytest.approx(expected, rel=1e-9, abs=1e-9)
        plant.step(held, H)
        held = u
    assert law.feedforward_used == pytest.approx(dist.force(plant.t), abs=1e-9)  # f_e at t_{k+1}


# -- the plant's host loop, in real time ----------------------------------------------------------------------
LIMITS = SafetyLimits(force_limit=50.0, slew_limit=0.0, x1_limit=0.0, x2_limit=0.0, command_timeout=0.01)


def _host(delay: int) -> HostLoop:
    d = SimDriver()
    d.configure(load_config(None).section("plant_node"))
    d.activate()
    host = HostLoop(d, LIMITS, delay)
    host.observe(d.read(0.0))
    return host


def _tick(host: HostLoop) -> float:
    """What the realtime plant does at a tick (PlantTiming.on_tick): count a late command, write the force
    for the interval from the current sample, observe the next; returns the force written."""
    host.count_late()
    u = host.step()
    host.observe(host.driver.read(0.0))
    return u


def test_with_the_delay_a_command_arriving_between_tick_k1_and_k2_is_applied_and_not_late():
    host = _host(1)
    stamps = [host.sample_ns]  # sample 0, published at tick 0
    assert _tick(host) == 0.0  # tick 1: [t_0, t_1] at zero force, whatever came
    stamps.append(host.sample_ns)
    # the command of sample 0 arrives only now, after tick 1 (and sample 1): in time for tick 2
    assert host.command(7.0, stamps[0]) == ACCEPTED
    assert _tick(host) == 7.0  # tick 2 writes [t_1, t_2] with the command of sample 0
    assert host.counts["late_commands"] == 0
    stamps.append(host.sample_ns)
    # the command of sample 1 never comes; that of sample 2 arrives before tick 3 (held back one sample)
    assert host.command(9.0, stamps[2]) == ACCEPTED
    assert _tick(host) == 7.0  # tick 3 writes [t_2, t_3]: sample 1's command is missing, sample 0's held
    assert host.counts["late_commands"] == 1
    assert _tick(host) == 9.0  # tick 4 writes [t_3, t_4] with the command of sample 2, held back one sample
    assert host.counts["late_commands"] == 1
    assert _tick(host) == 9.0  # sample 3 was never answered: late, the command of sample 2 held
    assert host.counts["late_commands"] == 2 and host.statistics()["actuation_delay"] == 1


def test_without_the_delay_the_same_command_is_late():
    """The same arrival (sample 0's command after tick 1) without the delay: late, and it acts from t_1."""
    host = _host(0)
    s0 = host.sample_ns
    assert _tick(host) == 0.0
    assert host.counts["late_commands"] == 1
    assert host.command(7.0, s0) == ACCEPTED
    assert _tick(host) == 7.0
    assert host.counts["late_commands"] == 2  # nor was sample 1's in


def test_in_lockstep_order_the_delayed_host_writes_zero_then_each_previous_command():
    """Lockstep: command k arrives before the plant steps sample k; the host writes 0, u_0, u_1, ..."""
    host = _host(1)
    written = []
    for k in range(6):
        assert host.command(float(k + 1), host.sample_ns) == ACCEPTED
        written.append(host.step())
        host.observe(host.driver.read(0.0))
    assert written == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    assert host.command(math.nan, host.sample_ns) == "refused"  # refused on arrival, not one sample later
    assert host.safety.counts["refused_commands"] == 1
    host.zero()  # deactivation drops the command held back too
    host.observe(host.driver.read(0.0))
    assert host.step() == 0.0


def test_the_delay_is_set_once_and_refused_where_it_cannot_hold():
    assert load_config(CONFIG, DELAY).section("controller_node")["actuation_delay"] == 1
    for overrides, words in (
        (["plant_node.actuation_delay=1"], "set actuation_delay once"),
        (["/**.actuation_delay=2"], "must be <= 1"),
        ([*DELAY, "controller_node.scheme=excitation"], "control law .excitation. is neither delay-compensated nor"),
        ([*DELAY, "plant_node.driver=udp"], "runs on its own clock"),
    ):
        with pytest.raises(ConfigError, match=words):
            load_config(CONFIG, overrides)
    with pytest.raises(ConfigError, match="runs on its own clock"):
        HostLoop(UdpDriver(), LIMITS, 1)


ROBUST = ["controller_node.scheme=robust", "identifier_node.method=algebraic_ekf"]


ENCODERS = ["plant_node.encoder_counts_per_meter=226630.0", "plant_node.velocity_from_positions=true"]


@pytest.mark.parametrize("sensing", ["exact", "encoders"])
def test_the_robust_law_takes_the_delay_unwrapped_and_holds_section_6(sensing):
    """The robust law is delay-tolerant: with actuation_delay 1 it runs as it is (not wrapped: its observers are
    told the force applied over each sample) and holds section 6 (20 s) about as without the delay, far inside
    the robust path's targets (5 um and 60 dB exact, 25 um and 50 dB with encoders, on the true x1). Measured:
    exact 0.0007 um / 146.5 dB without the delay, 0.0022 um / 136.9 dB with it; encoders 1.54 / 1.58 um and
    80.3 / 79.9 dB."""
    extra = ENCODERS if sensing == "encoders" else []
    base, _, _ = run_sim(load_config(CONFIG, [*ROBUST, *extra]), SECTION6)
    delayed, result, _ = run_sim(load_config(CONFIG, [*ROBUST, *extra, *DELAY]), SECTION6)
    assert not isinstance(result.controller, DelayCompensated) and result.controller.name == "robust"
    err, db = delayed["tracking_err_max_steady_true"], delayed["attenuation_db_true"]
    if sensing == "exact":
        assert err < 0.01e-6 and db > 120.0, (err, db)
    else:
        assert err < 2.0e-6 and db > 75.0, (err, db)
    assert err <= 4.0 * base["tracking_err_max_steady_true"] and db >= base["attenuation_db_true"] - 12.0


# -- the graph ----------------------------------------------------------------------------------------------
@pytest.mark.graph
@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["chapter", "robust"])
def test_the_lockstep_graph_with_the_delay_equals_the_offline_simulation(tmp_path, scheme):
    """avc run (composed layout, lockstep) with actuation_delay 1 against avc sim with it, to 1e-9, for the
    compensated chapter's law and the delay-tolerant robust one; the force the plant reports over
    [t_k, t_{k+1}] is the command of sample k-1, zero over [t_0, t_1]."""
    duration = 1.0
    overrides = [*DELAY, *(ROBUST if scheme == "robust" else CHAPTER)]
    sets = [a for o in overrides for a in ("--set", o)]
    r = avc("run", "--duration", str(duration), "--out", str(tmp_path), *sets, timeout=240)
    assert r.returncode == 0, r.stderr + r.stdout
    series = analysis.load_series(bag.read_recording(tmp_path / "bag"))
    _, offline, _ = run_sim(load_config(CONFIG, overrides), duration)
    o = offline.series
    assert len(series["t"]) == len(o["t"]) == int(round(duration / H)) + 1
    # f_e is not compared: the graph records the identifier's f_e(t_k), the offline column the law's f_e(t_k+1)
    for name in ("t", "x1", "v1", "x2", "v2", "u", "f", "omega_e", "amplitude_e", "phase_e"):
        np.testing.assert_allclose(series[name], o[name], rtol=0, atol=1e-9, err_msg=name)
    assert series["u_applied"][0] == 0.0
    np.testing.assert_allclose(series["u_applied"][1:-1], o["u"][:-2], rtol=0, atol=1e-12)
    assert np.max(np.abs(o["u"][:-2] - o["u"][1:-1])) > 1e-3  # the shift is visible: u changes per sample
    assert not leftovers(str(tmp_path))
