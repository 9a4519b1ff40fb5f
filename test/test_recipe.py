"""The README's "Run single nodes" recipe records a complete run; ``avc analyze`` says what a recording misses."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import ROOT

from avc_ros import bag
from avc_ros.bag.recover import write_copy
from avc_ros.cli import main

SHIPPED = ROOT / "bags" / "section6"
H = 0.000884


def _analyze(capsys, path: Path, out: Path) -> tuple[int, list[str]]:
    status = main(["analyze", str(path), "--out", str(out), "--no-figures"])
    return status, [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def test_analyze_names_topics_that_start_late_and_the_metrics_it_could_not_compute(tmp_path, capsys):
    """What the issue observed of the recipe's bag: the first 0.57 s of the command and 2.63 s of the estimate
    missing. Before, `avc analyze` showed "-" for the identification errors and said nothing."""
    status, lines = _analyze(capsys, SHIPPED, tmp_path / "whole")
    assert status == 0 and lines == []  # the complete recording: nothing to say

    rec = bag.read_recording(SHIPPED)
    for topic, seconds in (("/avc/force_command", 0.57), ("/avc/harmonic_estimate", 2.63)):
        rec.messages[topic] = rec.messages[topic][round(seconds / H) :]
    write_copy(rec, tmp_path / "late")
    status, lines = _analyze(capsys, tmp_path / "late", tmp_path / "out")
    assert status == 0
    assert lines == [
        "avc analyze: /avc/force_command starts 0.570 s (645 samples) after /avc/state: "
        "the recording misses its first messages",
        "avc analyze: /avc/harmonic_estimate starts 2.630 s (2975 samples) after /avc/state: "
        "the recording misses its first messages",
        "avc analyze: not computed: omega_rel_err @ 0.02, 0.05, 0.1, 0.2, 0.3, 1.0, 2.0 s, "
        "amplitude_rel_err @ 0.2, 0.3, 0.5, 1.0 s: the recorded estimates start at t = 2.6299 s",
    ]


def test_a_start_a_sample_or_two_late_is_not_reported_and_a_short_bag_says_why(tmp_path, capsys):
    """Two samples late is within the rule (a realtime controller may miss its first state); a 1 s recording
    without diagnostics names the steady-window metrics and the loop statistics, each with its reason."""
    rec = bag.read_recording(SHIPPED)
    rec.messages["/avc/force_command"] = rec.messages["/avc/force_command"][2:]
    for topic in rec.messages:
        keep = 1132 if topic.startswith("/avc/") else 0  # 0 .. 0.9998 s; no /diagnostics
        rec.messages[topic] = rec.messages[topic][:keep]
    write_copy(rec, tmp_path / "short")
    status, lines = _analyze(capsys, tmp_path / "short", tmp_path / "out")
    assert status == 0
    assert lines == [
        "avc analyze: not computed: omega_rel_err @ 1.0, 2.0, 5.0 s, amplitude_rel_err @ 1.0 s: "
        "the recorded estimates end at t = 0.9998 s",
        "avc analyze: not computed: tracking_err_max_steady, tracking_err_rms_steady, x1_oscillation_rms_controlled, "
        "x1_oscillation_rms_uncontrolled, attenuation_db, tracking_err_max_steady_true, tracking_err_rms_steady_true, "
        "x1_oscillation_rms_controlled_true, attenuation_db_true: the recording ends at t = 0.9998 s, before the "
        "steady window (from t = 12.0 s)",
        "avc analyze: not computed: achieved_rate_hz, loop_latency_p50, loop_latency_p99, loop_latency_max, "
        "late_command_fraction: the recording has no plant_node diagnostics",
    ]

    rec.messages["/avc/force_command"] = rec.messages["/avc/force_command"][1:]  # three samples late now
    rec.messages.pop("/avc/harmonic_estimate")
    rec.types.pop("/avc/harmonic_estimate")
    write_copy(rec, tmp_path / "later")
    _status, lines = _analyze(capsys, tmp_path / "later", tmp_path / "out2")
    assert lines[0] == (
        "avc analyze: /avc/force_command starts 0.003 s (3 samples) after /avc/state: "
        "the recording misses its first messages"
    )
    assert lines[1] == (
        "avc analyze: not computed: omega_est, amplitude_est, phase_est, omega_rel_err, amplitude_rel_err "
        "(identification): no /avc/harmonic_estimate in the recording"
    )
