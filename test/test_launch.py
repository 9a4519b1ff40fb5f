"""launch/avc.launch.py without the launch packages (not installable here): stand-ins record what the launch
file builds, which must be what `avc run` starts -- the same nodes, names, parameter files and overrides."""

from __future__ import annotations

import runpy
import sys
import types

import yaml
from helpers import ROOT


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context.launch_configurations[self.name]


def _stubs(share: str) -> dict:
    mods = {name: types.ModuleType(name) for name in ("launch", "launch.actions", "launch.substitutions")}
    mods.update({name: types.ModuleType(name) for name in ("launch_ros", "launch_ros.actions")})
    mods.update({name: types.ModuleType(name) for name in ("ament_index_python", "ament_index_python.packages")})
    mods["launch"].LaunchDescription = lambda actions: list(actions)
    for name in ("DeclareLaunchArgument", "OpaqueFunction", "SetEnvironmentVariable"):
        setattr(mods["launch.actions"], name, type(name, (_Recorder,), {}))
    mods["launch.substitutions"].LaunchConfiguration = _LaunchConfiguration
    mods["launch_ros.actions"].Node = type("Node", (_Recorder,), {})
    mods["ament_index_python.packages"].get_package_share_directory = lambda pkg: share
    return mods


def launched_nodes(monkeypatch, **args) -> list[dict]:
    for name, mod in _stubs("/opt/share/avc_ros").items():
        monkeypatch.setitem(sys.modules, name, mod)
    description = runpy.run_path(str(ROOT / "launch" / "avc.launch.py"))["generate_launch_description"]()
    declared = {
        a.args[0]: a.kwargs.get("default_value") for a in description if type(a).__name__ == "DeclareLaunchArgument"
    }
    context = types.SimpleNamespace(launch_configurations={**declared, **args})
    (opaque,) = [a for a in description if type(a).__name__ == "OpaqueFunction"]
    return [n.kwargs for n in opaque.kwargs["function"](context)]


def avc_run_nodes(tmp_path, params: str, bag: str, lockstep: bool) -> dict[str, tuple]:
    """What `avc run` starts: node -> (parameter files, overrides), from its command lines."""
    from avc_ros.graph import node_commands, run_specs

    out = {}
    for name, cmd in node_commands(run_specs(params, bag, lockstep), tmp_path).items():
        assert cmd[1:3] == ["-m", f"avc_ros.nodes.{name}"]
        files = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--params-file"]
        overrides = yaml.safe_load(open(files[-1]))[f"/**/{name}"]["ros__parameters"] if len(files) > 1 else {}
        out[name] = (files[:1], overrides)
    return out


def test_launch_file_starts_what_avc_run_starts(monkeypatch, tmp_path):
    for mode, record in (("lockstep", "true"), ("realtime", "true"), ("lockstep", "false")):
        launched = launched_nodes(monkeypatch, mode=mode, duration="7.5", record=record, bag="bags/x")
        assert all(n["name"] == n["executable"] for n in launched)  # name=: overrides go to the node, not /**
        params = "/opt/share/avc_ros/config/avc.yaml"
        expected = avc_run_nodes(tmp_path, params, "bags/x", mode == "lockstep")
        if record == "false":
            expected.pop("recorder_node")
            expected["plant_node"][1]["wait_for_subscribers"] = 2
        assert [n["name"] for n in launched] == list(expected)
        for n in launched:
            files, overrides = expected[n["name"]]
            *given_files, given = n["parameters"]
            assert given_files == files
            if n["name"] != "recorder_node":
                assert given.pop("timing_mode") == mode
            # avc run manages the plant's lifecycle; the launched plant configures and activates itself
            if n["name"] == "plant_node":
                assert (given.pop("autostart"), overrides.pop("autostart")) == (True, False)
                assert (given.pop("exit_on_fault"), overrides.pop("exit_on_fault")) == (False, True)
                assert given.pop("duration") == 7.5  # avc run: the duration is in the parameter file
            assert given == overrides, n["name"]
