"""The graph across two "hosts" over DDS: network namespaces joined by a veth pair (issue 15, part 2; root)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from helpers import ROOT, completed_run, leftovers

from avc_ros import bag, netns

WHY = netns.available()
DURATION = 3.0
SAMPLES = int(DURATION / 0.000884)


@pytest.mark.graph
@pytest.mark.slow
@pytest.mark.skipif(bool(WHY), reason=f"network namespaces unavailable: {WHY}")
@pytest.mark.parametrize("loss", [0.0, 0.01])
def test_plant_and_recorder_on_one_host_identifier_and_controller_on_the_other(tmp_path, loss):
    if loss and shutil.which("iptables") is None:
        pytest.skip("no iptables to inject loss with (.ci/run installs it)")
    with netns.hosts(f"{os.getpid() % 10000}{int(loss * 100)}", loss, loss, subnet=int(loss * 100)) as h:
        env = h.env()
        env["PYTHONUNBUFFERED"] = "1"
        cmd = h.exec_prefix(h.a) + [
            sys.executable, "-m", "avc_ros.cli", "run", "--mode", "realtime", "--duration", str(DURATION),
            "--out", str(tmp_path), "--place", f"identifier={h.b},controller={h.b}",
        ]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
        sent_a, sent_b = h.packets(h.a), h.packets(h.b)
    assert not subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.count(h.a)
    assert completed_run(r.returncode, tmp_path), r.stderr + r.stdout
    # the loop closed across the pair: the states went out of A, the estimates and commands out of B
    assert sent_a > SAMPLES and sent_b > SAMPLES, (sent_a, sent_b)
    rec = bag.read_recording(tmp_path / "bag")
    states = len(rec.messages["/avc/state"])
    commands = len(rec.messages["/avc/force_command"])
    assert states >= SAMPLES  # recorded beside the plant: every sample
    assert commands > SAMPLES // 2, commands  # from the other host, through the loss
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["achieved_rate_hz"] == pytest.approx(1 / 0.000884, rel=0.05)
    assert not leftovers(str(tmp_path))
