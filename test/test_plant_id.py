"""avc identify-plant (issue 27): the 2-DOF plant identified from its positions and the applied force.

The independent expectation is the simulated plant's own parameters (core/plant.py's TwoDofPlant, which the
identifier's numba simulation does not share), and for the standard errors the spread over noise seeds.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from avc_ros.app import cli
from avc_ros.app.identify_plant import excitation_config, excite_offline, write_results
from avc_ros.config import load_config
from avc_ros.core import plant_id as pid
from avc_ros.core.plant import TwoDofParameters, TwoDofPlant

#: a plant away from Table 1 (within its +-30 %), with dampers, Coulomb friction and cubic springs
TRUE = dict(m1=11.3, m2=1.7, k1=870.0, k2=236.0, k1p=120.0, k2p=40.0, c1=1.2, c2=0.4, coulomb1=0.9, coulomb2=0.6)
ECP = 226630.0


def _record(extra=(), duration=25.0, truth=TRUE):
    sets = [f"plant_node.{k}={v!r}" for k, v in truth.items()] + list(extra)
    cfg = excitation_config(None, sets, duration)
    return excite_offline(cfg, duration)[0]


def _errors(values: dict, truth: dict) -> dict:
    return {k: (values[k] - truth[k]) / truth[k] if k[0] in "mk" else values[k] - truth[k] for k in pid.NAMES}


def test_coulomb_friction_dissipates_as_a_constant_force():
    """A free oscillation of one cart with Coulomb friction F only loses 4 F / k of amplitude per period
    (the classical result for dry friction); the smooth model gives that to 1 %."""
    p = TwoDofParameters(m1=10.0, m2=2.0, k1=1000.0, k2=1e-9, k1p=0.0, k2p=1e-12, coulomb1=1.0)
    plant = TwoDofPlant(p, state=(0.02, 0.0, 0.0, 0.0))
    h, period = 1e-4, 2 * math.pi / math.sqrt(1000.0 / 10.0)
    peaks, last = [], []
    for _ in range(int(4.5 * period / h)):
        x = plant.state.x1
        last = (last + [x])[-3:]
        if len(last) == 3 and last[1] > last[0] and last[1] >= last[2]:
            peaks.append(last[1])
        plant.step(0.0, h)
    drops = np.diff(peaks)
    assert len(drops) >= 2
    np.testing.assert_allclose(drops, -4 * 1.0 / 1000.0, rtol=0.01)


def test_reweighting_puts_the_excitation_where_the_absorber_stays_still():
    """A stiff primary and a soft absorber (k1 / k2 = 8.6): after the first period the strongest line is at the
    primary's clamped frequency sqrt((k1 + k2) / m1), where x2 / x1 = (k1 + k2 - m1 w^2) / k2 vanishes (eq. 8,
    undamped, linear), within two lines; and x1 then reaches 20 mm or more (it stayed at 10 mm before)."""
    plant = dict(m1=7.05, m2=1.86, k1=1238.0, k2=143.5, k1p=100.0, k2p=50.0, c1=0.1, c2=0.05)
    sets = [f"plant_node.{k}={v!r}" for k, v in plant.items()]
    rec, law = excite_offline(excitation_config(None, sets, 25.0), 25.0)
    assert law.weighted
    strongest = law.omegas[int(np.argmax(law.amplitudes))]
    spacing = law.omegas[1] - law.omegas[0]
    assert abs(strongest - math.sqrt((plant["k1"] + plant["k2"]) / plant["m1"])) <= 2 * spacing
    assert np.max(np.abs(rec.x1)) >= 0.02


def test_exact_to_rounding_on_noise_free_data():
    rec = _record(duration=10.0)
    ident = pid.identify(rec, 50.0)
    err = _errors(ident.values, TRUE)
    for k, e in err.items():
        assert abs(e) < 1e-8, (k, e)
    assert ident.residual_rms < 1e-12


def test_lost_samples_are_left_out_of_the_fit_and_bridged_in_the_algebraic_stage():
    """1 % of the samples lost at random (as over UDP): the fit leaves them out and is still exact to rounding; the
    algebraic stage bridges runs of up to GAP_FILL samples (a cubic spline) and gives what the complete record
    gives."""
    rec = _record(duration=10.0)
    lost = np.random.default_rng(5).random(len(rec.x1)) < 0.01
    lost[0] = False
    assert pid.fill_gaps(np.where(lost, np.nan, rec.x1)) == pytest.approx(rec.x1, abs=1e-8)  # a line: 1e-6
    gappy = pid.Record(rec.h, np.where(lost, np.nan, rec.x1), np.where(lost, np.nan, rec.x2), rec.u)
    ident = pid.identify(gappy, 50.0)
    for k, e in _errors(ident.values, TRUE).items():
        assert abs(e) < 1e-8, (k, e)
    bridged, complete = pid.algebraic_estimate(gappy), pid.algebraic_estimate(rec)
    for k in ("m1", "m2", "k1", "k2"):
        assert bridged[k] == pytest.approx(complete[k], rel=1e-7), k  # a straight line: 1.1e-5


def test_friction_and_cubic_springs_with_encoders_within_the_targets():
    rec = _record([f"plant_node.encoder_counts_per_meter={ECP}"])
    assert rec.seconds <= 30.0
    ident = pid.identify(rec, 50.0)
    err = _errors(ident.values, TRUE)
    for k in ("m1", "m2", "k1", "k2"):
        assert abs(err[k]) <= 0.01, (k, err[k])
    for k in ("k1p", "k2p"):
        assert abs(err[k]) <= 0.10, (k, err[k])
    for k in ("c1", "c2", "coulomb1", "coulomb2"):
        assert abs(err[k]) <= 0.05, (k, err[k])
    assert 1e-6 < ident.residual_rms < 2e-6  # about the encoder's quantization, 4.4 um / sqrt(12)
    # the excitation stays within the overshoot its docstring states: 1.3 times the travel it may use
    # (excitation_x1_max, excitation_x2_max defaults), inside the travel limits (0.05, 0.1 m)
    assert np.nanmax(np.abs(rec.x1)) < 0.03 * 1.3 and np.nanmax(np.abs(rec.x2)) < 0.06 * 1.3


@pytest.mark.slow
def test_standard_errors_agree_with_the_spread_over_seeds():
    """20 noise seeds (Gaussian position noise 1.5 um, about the encoder's, 12 s, the excitation without its brake:
    open loop): the standard deviation of each estimate over the seeds and the mean of its reported standard error
    agree within 30 % (measured 0.89-1.14; with the brake's feedback, 10 N s/m, the reported errors are larger than
    the spread: ratios 0.64-1.04)."""
    est, std = [], []
    for seed in range(20):
        noise = [f"plant_node.position_noise_std={1.5e-6}", f"plant_node.noise_seed={seed}"]
        rec = _record([*noise, "controller_node.excitation_brake=0.0"], duration=12.0)
        ident = pid.identify(rec, 50.0)
        est.append([ident.values[k] for k in pid.NAMES])
        std.append([ident.std[k] for k in pid.NAMES])
    spread = np.std(np.array(est), axis=0, ddof=1)
    reported = np.mean(np.array(std), axis=0)
    for k, ratio in zip(pid.NAMES, spread / reported, strict=True):
        assert 0.7 <= ratio <= 1.3, (k, ratio)


def test_refuses_too_little_travel_naming_the_parameter():
    """With Coulomb friction, an excitation of 1 N moves the carts by about 2.6 mm: too little for the cubic
    springs, and the refusal names the one not identified; 0.1 N hardly moves them (about 0.05 mm)."""
    enc = f"plant_node.encoder_counts_per_meter={ECP}"
    for force, match in ((1.0, r"k2p: .*standard error"), (0.1, "too little travel")):
        small = [f"controller_node.excitation_max_force={force}", f"controller_node.excitation_start_force={force}"]
        rec = _record([enc, *small], duration=10.0)
        with pytest.raises(pid.IdentificationError, match=match) as e:
            pid.identify(rec, 50.0)
        assert "\n" not in str(e.value)


def test_refuses_a_saturated_force_and_no_travel():
    h, n = 0.000884, 4000
    t = np.arange(n) * h
    x = 0.01 * np.sin(10 * t)
    with pytest.raises(pid.IdentificationError, match="saturated"):
        pid.check_record(pid.Record(h, x, 2 * x, np.where(np.sin(10 * t) > 0, 50.0, -50.0)), force_limit=50.0)
    with pytest.raises(pid.IdentificationError, match="too little travel"):
        pid.check_record(pid.Record(h, 0 * x, 0 * x, np.zeros(n)), force_limit=50.0)


def test_physical_clips_rounding_and_refuses_a_significant_negative():
    values = {**TRUE, "c2": -1e-15, "coulomb2": -0.01}
    std = {k: 0.01 for k in pid.NAMES}
    out = pid.physical(values, std)
    assert out["c2"] == 0.0 and out["coulomb2"] == 0.0
    with pytest.raises(pid.IdentificationError, match="coulomb2"):
        pid.physical({**TRUE, "coulomb2": -0.2}, std)
    with pytest.raises(pid.IdentificationError, match="k2p"):
        pid.physical({**TRUE, "k2p": 0.0}, std)


def test_parameter_file_round_trips_through_avc_sim(tmp_path):
    rec = _record(duration=6.0)
    ident = pid.identify(rec, 50.0)
    write_results(tmp_path, ident, rec, rec.seconds, "test")
    doc = json.loads((tmp_path / "identification.json").read_text())
    assert set(doc["parameters"]) == set(pid.NAMES) and doc["excitation_seconds"] == pytest.approx(6.0, abs=0.001)
    cfg = load_config(tmp_path / "identified.yaml")
    for section in ("plant_node", "identifier_node", "controller_node"):
        got = cfg.section(section)
        for k in pid.NAMES:
            if k in got:
                assert got[k] == pytest.approx(ident.values[k], rel=1e-12, abs=1e-15), (section, k)
    out = tmp_path / "sim"
    assert cli.main(["sim", "--params-file", str(tmp_path / "identified.yaml"), "--duration", "0.5",
                     "--out", str(out), "--quiet"]) == 0  # fmt: skip
    assert (out / "metrics.json").exists()


def test_excitation_travel_must_be_inside_the_limits(capsys, tmp_path):
    code = cli.main(["identify-plant", "--set", "controller_node.excitation_x1_max=0.06", "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "excitation_x1_max = 0.06" in err[0] and "x1_limit" in err[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.graph
def test_identify_plant_through_the_node_graph_then_from_its_bag(tmp_path):
    """avc identify-plant on the sim driver in lockstep (the node graph, recorded to a bag): the plant's values to
    rounding; the same again from the bag (--from-bag); the identified file then drives avc sim."""
    from helpers import avc

    truth = {k: TRUE[k] for k in pid.NAMES}
    sets = [a for k, v in truth.items() for a in ("--set", f"plant_node.{k}={v!r}")]
    out = tmp_path / "graph"
    r = avc("identify-plant", "--duration", "4", "--out", str(out), *sets, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "identification.json").read_text())
    for k, v in truth.items():
        got = doc["parameters"][k]["value"]
        assert got == pytest.approx(v, rel=1e-8, abs=1e-9), (k, got)
    assert doc["excitation_seconds"] == pytest.approx(4.0, abs=0.001)
    again = tmp_path / "again"
    r = avc("identify-plant", "--from-bag", str(out / "bag"), "--out", str(again), timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((again / "identification.json").read_text())["parameters"] == doc["parameters"]
    r = avc("sim", "--params-file", str(out / "identified.yaml"), "--duration", "0.3", "--out", str(tmp_path / "s"))
    assert r.returncode == 0, r.stderr[-3000:]


@pytest.mark.graph
def test_a_bag_with_a_disturbance_is_refused_with_one_line(lockstep_run, tmp_path):
    """The default avc run has f = 2 sin 12 t on the primary: not a record the identification can use."""
    from helpers import avc

    run_dir, run = lockstep_run
    assert run.returncode == 0
    r = avc("identify-plant", "--from-bag", str(run_dir / "bag"), "--out", str(tmp_path / "o"), timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "refused" in lines[0] and "disturbance_amplitude = 2.0" in lines[0], lines
    assert not (tmp_path / "o" / "identified.yaml").exists()
