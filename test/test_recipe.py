"""The README's "Run single nodes" recipe records a complete run; ``avc analyze`` says what a recording misses."""

from __future__ import annotations

import shlex
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, exit_status, processes

from avc_ros import bag
from avc_ros.app.cli import main
from avc_ros.bag.recover import write_copy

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
        "the recording has none of its messages for the first 645 samples",
        "avc analyze: /avc/harmonic_estimate starts 2.630 s (2975 samples) after /avc/state: "
        "the recording has none of its messages for the first 2975 samples",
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
        "the recording has none of its messages for the first 3 samples"
    )
    assert lines[1] == (
        "avc analyze: not computed: omega_est, amplitude_est, phase_est, omega_rel_err, amplitude_rel_err "
        "(identification): no /avc/harmonic_estimate in the recording"
    )


# -- the recipe, as a user follows it ----------------------------------------------------------------------
RECIPE = "Run single nodes as with any ROS package"
#: wall time (s) between one node being up and the next command, as between two terminals
PAUSE = 2.0


def recipe_commands() -> list[list[str]]:
    """The command lines of the README's recipe (its first sh block), continuations joined, comments dropped."""
    text = (ROOT / "README.md").read_text()
    block = text[text.index(RECIPE) :]
    block = block[block.index("```sh\n") + 6 :]
    block = block[: block.index("```")].replace("\\\n", " ")
    return [shlex.split(line, comments=True) for line in block.splitlines() if shlex.split(line, comments=True)]


def test_the_recipe_is_what_this_test_runs():
    """The parser reads the README as it is: four nodes, the analysis, and the launch line (skipped below)."""
    cmds = recipe_commands()
    assert [c[:3] for c in cmds[:4]] == [["ros2", "run", "avc_ros"]] * 4
    assert [c[3] for c in cmds[:4]] == ["plant_node", "identifier_node", "controller_node", "recorder_node"]
    assert cmds[4][:2] == ["avc", "analyze"] and cmds[5][:2] == ["ros2", "launch"]


@pytest.mark.slow
def test_the_single_node_recipe_records_a_complete_run_from_the_colcon_install(tmp_path, colcon_install):
    """Each `ros2 run` line of the README started as ros2 run starts it (the executable in the install's
    lib/avc_ros), in the README's order, each once the one before is up and PAUSE s later, as a user does in
    four terminals; the plant ends the run, the others are stopped with Ctrl-C, the recorder last; then the
    recipe's `avc analyze`. The bag must hold every sample of every per-sample topic from t = 0, and the
    analysis must have nothing to warn about. (Before, the plant started with the identifier and the
    controller, and the recorder, started last, missed the first seconds.)"""
    import rclpy

    assert colcon_install.build.returncode == 0, colcon_install.build.stderr
    ws = tmp_path / "ws"
    ws.mkdir()
    (ws / "config").symlink_to(colcon_install.prefix / "share" / "avc_ros" / "config")
    cmds = recipe_commands()
    nodes = [c for c in cmds if c[:3] == ["ros2", "run", "avc_ros"]]
    analyze = next(c for c in cmds if c[:2] == ["avc", "analyze"])
    # `ros2 launch` needs the launch packages, which these machines do not have (tested in test_launch.py)
    assert all(c[:2] in (["ros2", "run"], ["avc", "analyze"], ["ros2", "launch"]) for c in cmds), cmds

    logs = {c[3]: ws / f"{c[3]}.log" for c in nodes}

    def tails() -> str:
        return "\n".join(f"--- {n}\n{f.read_text()[-3000:]}" for n, f in logs.items() if f.exists())

    rclpy.init()
    watcher = rclpy.create_node("recipe_watcher")
    try:
        with processes() as procs:
            started = {}
            for c in nodes:
                name = c[3]
                started[name] = subprocess.Popen(
                    [str(colcon_install.lib / name), *c[4:]],
                    cwd=ws,
                    env=colcon_install.env,
                    stdout=open(logs[name], "w"),
                    stderr=subprocess.STDOUT,
                )
                procs.append(started[name])
                end = time.monotonic() + 60
                while time.monotonic() < end and name not in watcher.get_node_names():
                    rclpy.spin_once(watcher, timeout_sec=0.1)
                assert name in watcher.get_node_names(), tails()
                time.sleep(PAUSE)
            plant = started["plant_node"]
            assert exit_status(plant, 600, logs["plant_node"]) == 0, tails()
            for name in ("identifier_node", "controller_node", "recorder_node"):  # the recorder last
                started[name].send_signal(signal.SIGINT)
                assert exit_status(started[name], 30, logs[name]) == 0, tails()
    finally:
        watcher.destroy_node()
        rclpy.shutdown()

    run = subprocess.run(
        [str(colcon_install.lib / "avc"), *analyze[1:]],
        cwd=ws,
        env=colcon_install.env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    assert [line for line in run.stderr.splitlines() if line.startswith("avc analyze:")] == [], run.stderr

    rec = bag.read_recording(ws / analyze[2])
    n = round(20.0 / H) + 1  # the recipe's duration: samples 0 .. n - 1
    from avc_ros.analysis import analyze as analysis

    series = analysis.load_series(rec)
    assert len(series["t"]) == n and series["t"][0] == 0.0
    for column, topic in analysis.PER_SAMPLE:
        assert np.isfinite(series[column]).all(), f"{topic}: {np.count_nonzero(~np.isfinite(series[column]))} missing"
    assert not analysis.recording_gaps(rec)
    assert rec.parameters()  # the recipe's parameters are in the bag
