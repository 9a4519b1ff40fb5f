"""The peers of issue 16 against independent expectations, and the benchmark's tables on a short run."""

import math

import numpy as np
import pytest

from avc_ros.core.estimator import available, estimator_class
from avc_ros.core.params import defaults
from avc_ros.core.peers.sdft import peak_frequency
from avc_ros.core.plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant
from avc_ros.core.state import CartState
from avc_ros.evaluation.cancellers import frequency_response, secondary_path

H = 0.000884
P = TwoDofParameters()
PEERS = ("anf", "rls_ar", "sdft", "ekf")


def peer(name, **over):
    cls = estimator_class(name)
    return cls(P, H, {**defaults(cls.PARAMS), **over})


def feed_sinusoid(est, omega, duration, phase=0.4):
    """A pure sinusoid on x1 (the method's x1 signal path: no plant, no reconstruction)."""
    for k in range(int(round(duration / H)) + 1):
        t = k * H
        est.update(t, CartState(1e-3 * math.sin(omega * t + phase), None, 0.0, None), 0.0)
    return est.status()


def test_peers_are_registered_built_ins():
    names = available()
    for n in ("algebraic", *PEERS):
        assert n in names
        assert estimator_class(n).name == n


@pytest.mark.parametrize("name", ["anf", "rls_ar"])
@pytest.mark.parametrize("omega", [9.0, 14.0])
def test_anf_and_rls_converge_to_the_frequency_of_a_pure_sinusoid(name, omega):
    """Both are unbiased on a pure sinusoid; the ANF converges geometrically (about 3x per second here)."""
    st = feed_sinusoid(peer(name, peer_signal="x1"), omega, 8.0)
    assert abs(st.omega - omega) / omega < 1e-4
    assert st.latched is not None


def _dft_bins(omega, m, phase):
    n = np.arange(m)
    return list(np.fft.fft(np.sin(omega * n * H + phase))[:30])


@pytest.mark.parametrize("periods", [3, 7])
def test_three_bin_interpolation_is_exact_for_an_integer_number_of_periods(periods):
    m = 1200
    omega = 2 * math.pi * periods / (m * H)
    for corr in (False, True):
        nu = peak_frequency(_dft_bins(omega, m, 0.9), m, corr)
        assert abs(nu - periods) < 1e-9


@pytest.mark.parametrize("offset", [0.13, 0.31, 0.47])
def test_three_bin_interpolation_within_its_bias_otherwise(offset):
    """Off the bin grid: Jacobsen/Candan is unbiased for a complex exponential; a real sinusoid's image
    biases it by about a 1 / (4 pi k) of a bin without the correction, and by far less with it."""
    m, k = 1200, 4
    omega = 2 * math.pi * (k + offset) / (m * H)
    for phase in (0.0, 1.1):
        bins = _dft_bins(omega, m, phase)
        raw = abs(peak_frequency(bins, m, False) - (k + offset))
        fixed = abs(peak_frequency(bins, m, True) - (k + offset))
        assert raw < 1.0 / (4 * math.pi * k) * 1.5
        assert fixed < 1e-5
    # a complex exponential: no image, the estimator alone (Candan 2011: bias O((pi/M)^2))
    from avc_ros.core.peers.sdft import jacobsen_candan

    n = np.arange(m)
    x = np.fft.fft(np.exp(1j * omega * n * H))
    assert abs(k + jacobsen_candan(x[k - 1], x[k], x[k + 1], m) - (k + offset)) < 1e-5


def test_sliding_dft_estimator_on_a_sinusoid():
    st = feed_sinusoid(peer("sdft", peer_signal="x1"), 11.0, 2.5)
    assert abs(st.omega - 11.0) / 11.0 < 1e-5


def test_ekf_converges_on_the_noise_free_plant():
    plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 12.0, 0.5))
    est = peer("ekf")
    for k in range(int(round(3.0 / H)) + 1):
        s = plant.state
        est.update(k * H, CartState(s.x1, None, s.x2, None), 0.0)
        plant.step(0.0, H)
    st = est.status()
    assert abs(st.omega - 12.0) / 12.0 < 1e-3
    assert st.amplitude == pytest.approx(2.0, rel=1e-2)
    assert abs(math.remainder(st.phase - 0.5, 2 * math.pi)) < 2e-2


@pytest.mark.parametrize("name", ["anf", "rls_ar", "sdft"])
def test_reconstructed_disturbance_gives_frequency_amplitude_and_phase(name):
    plant = TwoDofPlant(P, HarmonicDisturbance(2.0, 12.0, 0.5))
    est = peer(name)
    for k in range(int(round(5.0 / H)) + 1):
        s = plant.state
        est.update(k * H, CartState(s.x1, None, s.x2, None), 0.0)
        plant.step(0.0, H)
    st = est.status()
    assert abs(st.omega - 12.0) / 12.0 < 1e-3
    assert st.amplitude == pytest.approx(2.0, rel=2e-2)
    assert abs(math.remainder(st.phase - 0.5, 2 * math.pi)) < 3e-2


@pytest.mark.parametrize("name", PEERS)
def test_no_nan_under_zero_excitation(name):
    est = peer(name)
    for k in range(2000):
        est.update(k * H, CartState(0.0, None, 0.0, None), 0.0)
        st = est.status()
        assert all(math.isfinite(v) for v in (st.omega, st.amplitude, st.phase))
        assert all(math.isfinite(v) for v in est.feedforward(k * H))


def test_secondary_path_matches_the_nonlinear_closed_loop():
    """Feed-forward error delta = 0.5 sin(12 t): the tracking error's amplitude and phase are G(j12) delta."""
    from avc_ros.core.flatness import FlatnessController

    w = 12.0
    plant = TwoDofPlant(P, HarmonicDisturbance(0.0, 0.0, 0.0))
    ctrl = FlatnessController(P, force_limit=math.inf)
    ref = (0.0,) * 5
    ts, es = [], []
    for k in range(int(round(6.0 / H))):
        t = k * H
        s = plant.state
        # the controller believes f_e = -delta while f = 0: the error it leaves is G(s) delta
        d = 0.5 * math.sin(w * t)
        u = ctrl.force(s.x1, s.v1, s.x2, s.v2, ref, -d, -0.5 * w * math.cos(w * t), 0.5 * w * w * math.sin(w * t))
        if t > 3.0:
            ts.append(t)
            es.append(s.x1)
        plant.step(u, H)
    ts, es = np.array(ts), np.array(es)
    a = np.linalg.lstsq(np.column_stack((np.sin(w * ts), np.cos(w * ts))), es, rcond=None)[0]
    measured = complex(a[0], a[1]) / 0.5  # e = Im(G e^{jwt}) -> (Re G, Im G)
    g = frequency_response(*secondary_path(P, 0.7071, 10.0), w)
    assert abs(measured - g) / abs(g) < 2e-2


@pytest.mark.slow
def test_bench_tables_on_a_short_run(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import peers_bench

    r = peers_bench.run(short=True, figures=False, out_json=tmp_path / "p.json", echo=False)
    assert (tmp_path / "p.json").exists()
    assert set(r["accuracy"]) == set(peers_bench.CONDITIONS)
    noise_free = r["accuracy"]["noise_free"]
    # the chapter's identifier is exact noise-free: at 1e-4 by its latch (0.2 s)
    assert noise_free["algebraic"]["time_to"]["0.0001"] is not None
    assert noise_free["algebraic"]["time_to"]["0.0001"] <= 0.21
    assert all(v is not None and v > 0 for v in r["crb"]["at"].values())
    assert set(r["closed_loop"]["rows"]["encoder"]) >= {"feedback_only", "oracle", "algebraic", "afc(omega given)"}
    for rows in r["closed_loop"]["rows"].values():
        assert all(row.get("finite", True) for row in rows.values())
    for m, c in r["cost_per_sample_encoder"].items():
        assert c["median_us"] > 0, m
    # the bound comparison: RMS over realizations (3 in a short run), recomputed from the errors it stored
    real = r["realizations"]
    assert set(real["sets"]) == {"white", "grid"} and real["n"] == 3
    assert all(g == 0.0 for g in real["sets"]["white"]["grid_offsets"])
    assert all(-0.5 <= g <= 0.5 for g in real["sets"]["grid"]["grid_offsets"])
    for body in real["sets"].values():
        for m, row in body["methods"].items():
            errors = np.array(body["errors"][m])
            for j, (s, cell) in enumerate(row.items()):
                rms = float(np.sqrt(np.mean(errors[:, j] ** 2)))
                assert cell["rms"] == pytest.approx(rms, rel=1e-12)
                assert cell["ratio"] == pytest.approx(rms / body["bound"][s], rel=1e-12)
                assert body["bound"][s] > 0


@pytest.mark.slow
def test_the_bench_compares_the_methods_it_is_given(tmp_path, capsys, monkeypatch):
    """bench/peers_bench.py --methods: any registered estimator joins the comparison (a plug-in's too: the registry
    is the one the identifier node uses); an unknown one is one line and exit 2."""
    import sys
    from pathlib import Path

    from avc_ros.core import estimator

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import peers_bench

    monkeypatch.setitem(estimator.registry.builtins, "sdft_copy", "avc_ros.core.peers.sdft:SlidingDftEstimator")
    methods = ("algebraic", "sdft_copy")
    r = peers_bench.run(short=True, figures=False, out_json=tmp_path / "p.json", echo=False, methods=methods)
    for table in r["accuracy"].values():
        assert set(table) == set(methods)
    assert set(r["closed_loop"]["rows"]["encoder"]) >= set(methods)
    assert "sdft" not in r["closed_loop"]["rows"]["encoder"]
    assert peers_bench.main(["--short", "--no-figures", "--methods", "algebraic,nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such estimator 'nope'" in err
