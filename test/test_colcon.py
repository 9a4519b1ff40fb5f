"""The package builds with colcon (ament_python) and its executables are where ros2 run looks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import Probe, params_file, processes

EXECUTABLES = (
    "plant_node", "identifier_node", "controller_node", "recorder_node", "loop_container", "live_node", "avc"
)  # fmt: skip


@pytest.mark.graph
def test_colcon_build_installs_ros2_run_executables(tmp_path, colcon_install):
    r = colcon_install.build
    assert r.returncode == 0, r.stdout + r.stderr
    e = colcon_install.env
    # where ros2run looks: ament_index_python's package prefix + lib/<package>
    found = subprocess.run(
        [sys.executable, "-c", "from ament_index_python.packages import get_package_prefix as p; print(p('avc_ros'))"],
        capture_output=True,
        text=True,
        env=e,
        cwd=tmp_path,
    )
    assert found.returncode == 0, found.stderr
    lib = Path(found.stdout.strip()) / "lib" / "avc_ros"
    for name in EXECUTABLES:
        assert os.access(lib / name, os.X_OK), name
    share = Path(found.stdout.strip()) / "share" / "avc_ros"
    assert (share / "package.xml").is_file() and (share / "config" / "avc.yaml").is_file()
    assert (share / "launch" / "avc.launch.py").is_file()

    # one of them starts from the install (not the source tree) and answers
    params = params_file(tmp_path, "all.timing_mode=realtime")
    with processes() as procs:
        log = open(tmp_path / "controller.log", "w")
        procs.append(
            subprocess.Popen(
                [str(lib / "controller_node"), "--ros-args", "--params-file", str(params), "-p", "feedforward:=false"],
                env=e,
                cwd=tmp_path,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        )
        probe = Probe()
        try:
            probe.spin(20, until=lambda: probe.pub.get_subscription_count() > 0)
            probe.spin(0.3)
            probe.state(0, x1=0.002)
            probe.spin(5, until=lambda: probe.commands)
            assert len(probe.commands) == 1
        finally:
            probe.close()
    imported = subprocess.run(
        [str(lib / "avc"), "--help"], capture_output=True, text=True, env=e, cwd=tmp_path, timeout=60
    )
    assert imported.returncode == 0 and "analyze" in imported.stdout
