"""``avc conformance --estimator``: the built-in estimators against the checks any estimator must pass, and a
broken one caught by them."""

from __future__ import annotations

import math

import pytest

from avc_ros.checks.estimator_conformance import run_estimator_checks
from avc_ros.config import load_config
from avc_ros.core import scenario
from avc_ros.core.estimator import Estimator, EstimatorStatus, status_problem

#: the checks a built-in fails, measured: the adaptive notch converges slowly after a restart with the carts in
#: motion (omega 12.9 rad/s, 7.6 % off, 2 s after it; from rest it meets 1 % by 2 s)
KNOWN_FAILURES = {"anf": {"restart at 2 s: identifies again, accurate at 4 s"}}


def _checks(method: str, factory=None):
    section = load_config(None, [f"identifier_node.method={method}"]).section("identifier_node")
    return run_estimator_checks(method, scenario.model_parameters(section), section["sample_period"], section, factory)


@pytest.mark.parametrize("method", ["algebraic", "algebraic_tracking", "algebraic_ekf", "anf", "rls_ar", "sdft", "ekf"])
def test_the_built_in_estimators_pass_the_conformance_checks(method):
    checks = _checks(method)
    assert len(checks) == 7
    failed = {c.name for c in checks if not c.passed}
    assert failed == KNOWN_FAILURES.get(method, set()), [(c.name, c.detail) for c in checks if not c.passed]


class _NanAfterHalfASecond(Estimator):
    """Correct until 0.5 s (it reports the true disturbance), then omega NaN."""

    def __init__(self, model, sample_period, params):
        super().__init__(model, sample_period, params)
        self.t = 0.0

    def update(self, t, state, applied=None):
        self.t = t

    def status(self):
        if self.t > 0.5:
            return EstimatorStatus(math.nan, 2.0, 0.7, True, "locked", None, 0)
        return EstimatorStatus(12.0, 2.0, 0.7, True, "locked", None, 0)


def test_a_status_with_nan_fails_the_publishable_check_with_its_time():
    checks = {c.name: c for c in _checks("algebraic", factory=_NanAfterHalfASecond)}
    bad = checks["every status publishable (finite numbers, a known stage)"]
    assert not bad.passed and bad.detail.startswith("t = 0.50") and "omega = nan" in bad.detail


def test_status_problem_names_what_the_message_cannot_carry():
    assert status_problem(EstimatorStatus()) == ""
    assert "stage 'done'" in status_problem(EstimatorStatus(stage="done"))
    assert status_problem(EstimatorStatus(amplitude=math.inf)) == "amplitude = inf"
    assert status_problem(EstimatorStatus(restarts=-1)) == "restarts = -1"
