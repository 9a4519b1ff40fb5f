"""The package builds with colcon (ament_python) and its executables are where ros2 run looks."""

from __future__ import annotations

import json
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

    # the installed plug-ins are exactly the one built-in table (drivers, estimators, control laws)
    listed = subprocess.run(
        [sys.executable, "-c", "import json, importlib.metadata as m; d = m.distribution('avc_ros'); "
         "print(d.locate_file('')); print(json.dumps(sorted([e.group, e.name, e.value] for e in d.entry_points)))"],
        capture_output=True, text=True, env=e, cwd=tmp_path,
    )  # fmt: skip
    assert listed.returncode == 0, listed.stderr
    where, eps = listed.stdout.splitlines()
    assert Path(where).resolve().is_relative_to(Path(found.stdout.strip()).resolve()), where  # the colcon install's
    from avc_ros.core.plugins import BUILTINS

    installed = [tuple(x) for x in json.loads(eps) if x[0] != "console_scripts"]
    assert installed == sorted((g, n, t) for g, table in BUILTINS.items() for n, t in table.items())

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
