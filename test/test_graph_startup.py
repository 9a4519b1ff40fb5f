"""Issue 30: ``avc run`` passes ``--set live_node.*`` to the live node (30.12), and a node that fails to start is
named, with exit status 2 for a user's mistake, not blamed on plant_node (30.14)."""

from __future__ import annotations

import json
import socket

import pytest
from helpers import avc, leftovers

from avc_ros import bag

pytest.importorskip("foxglove")
STATE = "/avc/state"


def _live_diagnostics(rec: bag.Recording) -> dict:
    last = {}
    for m in rec.decode("/diagnostics"):
        for status in m.status:
            if status.name == "avc_ros: live_node":
                last = {kv.key: kv.value for kv in status.values}
    return last


@pytest.mark.graph
def test_set_live_node_values_reach_the_live_node_of_avc_run_live(tmp_path):
    r = avc("run", "--duration", "0.5", "--out", str(tmp_path), "--live", "--live-port", "0",
            "--set", f"live_node.rate_limits={STATE}=10", timeout=240)  # fmt: skip
    assert r.returncode == 0, r.stderr + r.stdout
    wall = json.loads((tmp_path / "metrics.json").read_text())["wall_time"]
    diag = _live_diagnostics(bag.read_recording(tmp_path / "bag"))
    passed = int(diag[f"forwarded {STATE}"]) + int(diag[f"unsubscribed {STATE}"])  # what the limit let through
    limited = int(diag[f"rate_limited {STATE}"])
    # 10 Hz: at most one state per 0.1 s of the run's wall time passes (main: the limit was ignored, 0 limited)
    assert limited > 0 and passed <= 10 * wall + 2, (passed, limited, wall)
    assert passed + limited >= int(0.5 / 0.000884)  # every state reached the live node
    assert not leftovers(str(tmp_path))


@pytest.mark.slow
def test_a_bad_live_node_value_is_refused_before_the_run(tmp_path):
    r = avc("run", "--duration", "0.5", "--out", str(tmp_path), "--live", "--set", "live_node.rate_limits=abc",
            timeout=240)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--set live_node.rate_limits=abc: rate_limits item 'abc': expected TOPIC=HZ" in r.stderr
    assert not (tmp_path / "bag").exists()


@pytest.mark.graph
def test_a_live_node_on_a_busy_port_is_named_and_the_run_exits_2(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = avc("run", "--duration", "0.5", "--out", str(tmp_path), "--live", "--live-port", str(port), timeout=240)
    # main: "plant_node exited before its lifecycle services appeared", exit 1
    assert r.returncode == 2, r.stderr + r.stdout
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert "avc run: cannot start: live_node exited with status 2" in r.stderr, r.stderr
    assert f"cannot serve on 127.0.0.1:{port}" in r.stderr and "plant_node" not in r.stderr
    assert not leftovers(str(tmp_path))


@pytest.mark.slow
def test_a_place_in_a_namespace_that_does_not_exist_is_named_and_exits_2(tmp_path):
    r = avc("run", "--duration", "0.5", "--out", str(tmp_path), "--place", "identifier=avc-no-such-ns", timeout=240)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr + r.stdout
    assert "--place identifier_node=avc-no-such-ns: no network namespace 'avc-no-such-ns'" in r.stderr
    assert "plant_node" not in r.stderr
    assert not leftovers(str(tmp_path))
