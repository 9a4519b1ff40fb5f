"""``avc conformance --law``: the built-in control laws against the checks any law must pass, and broken laws
caught by them."""

from __future__ import annotations

import pytest

from avc_ros.app import cli
from avc_ros.checks.law_conformance import run_law_checks
from avc_ros.config import load_config
from avc_ros.core import control
from avc_ros.core.control import CertaintyEquivalence

TRACKING = {
    "follows L* (eq. 24) with no disturbance",
    "cancels the section 6 disturbance with the true estimate fed forward",
}
LIMITS = {
    "section 6 with the true estimate fed: every command finite, within the force limit",
    "a force limit tightened at run time to 0.5 x holds",
    "ECP encoders: every command finite, within the force limit",
}
#: the identification excitation is no tracking law: it fails the tracking checks by design
KNOWN_FAILURES = {"excitation": TRACKING}


def _checks(scheme: str):
    section = load_config(None, [f"controller_node.scheme={scheme}"]).section("controller_node")
    return run_law_checks(scheme, section, section["sample_period"])


@pytest.mark.parametrize("scheme", ["chapter", "robust", "excitation"])
def test_the_built_in_laws_pass_the_conformance_checks(scheme):
    """robust's reset() was the base class's no-op: after a time-base move it commanded up to 50 N off a fresh
    law's; now it forgets."""
    checks = _checks(scheme)
    assert len(checks) == 7
    failed = {c.name for c in checks if not c.passed}
    assert failed == KNOWN_FAILURES.get(scheme, set()), [(c.name, c.detail) for c in checks if not c.passed]


class Kicking(CertaintyEquivalence):
    """The chapter's law with a 60 N kick at t = 1 s, past any limit it was given."""

    name = "kicking"

    def force(self, t, state, reference, status, applied):
        u = super().force(t, state, reference, status, applied)
        return u + 60.0 if 1.0 <= t < 1.001 else u


class Remembering(CertaintyEquivalence):
    """The chapter's law plus a count of the samples it has seen (0.1 uN each, up to 100), which reset() keeps."""

    name = "remembering"
    seen = 0

    def force(self, t, state, reference, status, applied):
        self.seen += 1
        return super().force(t, state, reference, status, applied) + 1e-7 * min(self.seen, 100)


def test_a_law_past_its_limit_and_one_that_does_not_forget_are_caught(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(control.registry.builtins, "kicking", "test_law_conformance:Kicking")
    monkeypatch.setitem(control.registry.builtins, "remembering", "test_law_conformance:Remembering")
    kicked = {c.name: c for c in _checks("kicking")}
    assert {n for n, c in kicked.items() if not c.passed} == LIMITS
    detail = kicked["a force limit tightened at run time to 0.5 x holds"].detail
    assert detail.startswith("u = ") and "at t = 1.00" in detail and "limit 25 N" in detail
    remembered = {c.name for c in _checks("remembering") if not c.passed}
    assert remembered == {"reset() forgets: a reset law commands what a fresh one does"}
    assert cli.main(["conformance", "--law", "remembering", "--out", str(tmp_path)]) == 1
    assert "6 of 7 checks passed; failed: reset() forgets" in capsys.readouterr().out
    assert cli.main(["conformance", "--law", "nope", "--out", str(tmp_path)]) == 2
    assert "--law nope: no such control law" in capsys.readouterr().err
