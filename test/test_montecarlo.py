"""bench/montecarlo.py: the random benches it draws and the force bound it scores against."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import montecarlo as mc  # noqa: E402


def test_cases_follow_the_issue_distributions_and_the_seed():
    """The same seed draws the same benches; every parameter lies in its range; about half use encoders and a
    third a step (binomial, 600 cases: within 4 standard deviations)."""
    a, b = mc.draw_cases(5, 600), mc.draw_cases(5, 600)
    assert a == b and a != mc.draw_cases(6, 600)
    for c in a:
        p = c["plant"]
        for k, v in mc.NOMINAL.items():
            assert abs(p[k] / v - 1.0) <= 0.12
        assert 0.0 <= p["c1"] <= 2.0 and 0.0 <= p["c2"] <= 1.0
        assert 7.0 <= p["disturbance_frequency"] <= 18.0 and 0.5 <= p["disturbance_amplitude"] <= 3.0
        assert 0.0 <= p["disturbance_phase"] <= 2.0 * math.pi
        assert c["encoders"] == (p.get("encoder_counts_per_meter") == mc.ECP)
        if c["step"]:
            assert abs(p["disturbance_frequency_final"] / p["disturbance_frequency"] - 1.0) <= 0.25
    n = len(a)
    for share, frac in ((sum(c["encoders"] for c in a), 0.5), (sum(c["step"] for c in a), 1.0 / 3.0)):
        assert abs(share - n * frac) <= 4.0 * math.sqrt(n * frac * (1.0 - frac))


def test_needed_force_is_what_the_exact_cancellation_applies():
    """The chapter's scheme on the nominal plant with exact sensing holds x1 at the set-point to 1.5 um: its
    steady max |u| is the force the cancellation needs, which needed_force computes from the plant alone
    (static k1 L + k1p L^3 plus the harmonic F0 |m2 omega^2 / (k2t + j omega c2) - 1|): within 0.5 %."""
    from avc_ros.config import load_config
    from avc_ros.offline.scenarios import run_sim

    cfg = load_config(mc.ROOT / "config" / "avc.yaml", ["controller_node.scheme=chapter"])
    _, result, _ = run_sim(cfg, 14.0)
    t, u = result.series["t"], result.series["u"]
    steady = float(np.max(np.abs(u[t >= 12.0])))
    plant = {**mc.NOMINAL, "c2": 0.0, "disturbance_frequency": 12.0, "disturbance_amplitude": 2.0}
    assert mc.needed_force(plant) == pytest.approx(steady, rel=5e-3)
    # the harmonic part alone is about 0.87 N at 12 rad/s, the rest the static hold
    assert mc.needed_force(plant) - 10.0 == pytest.approx(2.0 * (2.0 * 144.0 / 200.375 - 1.0), rel=1e-3)
