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


def avc_run_nodes(tmp_path, params: str, bag: str, lockstep: bool, layout: str = "processes") -> dict[str, tuple]:
    """What `avc run` starts: process -> (parameter files, {node: overrides}), from its command lines."""
    from avc_ros.app.graph import node_commands, run_specs

    out = {}
    for name, cmd in node_commands(run_specs(params, bag, lockstep, layout), tmp_path).items():
        module = "container" if name == "loop_container" else name
        assert cmd[1:3] == ["-m", f"avc_ros.nodes.{module}"]
        files = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--params-file"]
        sections = yaml.safe_load(open(files[-1])) if len(files) > 1 else {}
        out[name] = (files[:1], {k.removeprefix("/**/"): v["ros__parameters"] for k, v in sections.items()})
    return out


def _plant_differences(given: dict, overrides: dict) -> None:
    """avc run manages the plant's lifecycle; the launched plant configures and activates itself; avc run has
    the duration in the parameter file it writes."""
    assert (given.pop("autostart"), overrides.pop("autostart")) == (True, False)
    assert (given.pop("exit_on_fault"), overrides.pop("exit_on_fault")) == (False, True)
    assert given.pop("duration") == 7.5


def test_launch_file_starts_what_avc_run_starts(monkeypatch, tmp_path):
    for mode, record in (("lockstep", "true"), ("realtime", "true"), ("lockstep", "false")):
        launched = launched_nodes(
            monkeypatch, mode=mode, duration="7.5", record=record, bag="bags/x", layout="processes"
        )
        assert all(n["name"] == n["executable"] for n in launched)  # name=: overrides go to the node, not /**
        params = "/opt/share/avc_ros/config/avc.yaml"
        expected = avc_run_nodes(tmp_path, params, "bags/x", mode == "lockstep")
        if record == "false":
            expected.pop("recorder_node")
            expected["plant_node"][1]["plant_node"]["wait_for_subscribers"] = 2
            expected["plant_node"][1]["plant_node"]["wait_for_nodes"] = "identifier_node,controller_node"
        assert [n["name"] for n in launched] == list(expected)
        for n in launched:
            files, overrides = expected[n["name"]]
            overrides = overrides.get(n["name"], {})
            *given_files, given = n["parameters"]
            assert given_files == files
            if n["name"] != "recorder_node":
                assert given.pop("timing_mode") == mode
            if n["name"] == "plant_node":
                _plant_differences(given, overrides)
            if n["name"] == "recorder_node":  # avc run stops it after every other node: a short drain
                assert "drain_quiet" not in given and overrides.pop("drain_quiet") == 0.05
            assert given == overrides, n["name"]


def test_launch_file_composes_the_loop_as_avc_run_does(monkeypatch, tmp_path):
    """The default layout of both is composed: one loop_container, whose hosted nodes (the identifier too, in
    lockstep) get the overrides avc run gives them, from a /**/NODE file."""
    for mode in ("lockstep", "realtime"):
        launched = launched_nodes(monkeypatch, mode=mode, duration="7.5", record="true", bag="bags/x")
        params = "/opt/share/avc_ros/config/avc.yaml"
        expected = avc_run_nodes(tmp_path, params, "bags/x", mode == "lockstep", layout="composed")
        assert [n["name"] for n in launched] == list(expected)
        (loop,) = [n for n in launched if n["name"] == "loop_container"]
        hosted = ["plant_node", "controller_node"] + (["identifier_node"] if mode == "lockstep" else [])
        files, overrides = expected["loop_container"]
        given_files, given_file = loop["parameters"][:-1], loop["parameters"][-1]
        assert given_files == files
        given = {k.removeprefix("/**/"): v["ros__parameters"] for k, v in yaml.safe_load(open(given_file)).items()}
        assert sorted(given) == sorted(["loop_container", *hosted]) and set(overrides) <= set(given)
        assert given["loop_container"] == overrides["loop_container"] == {"nodes": ",".join(hosted)}
        for node in hosted:
            assert given[node].pop("timing_mode") == mode
            if node == "plant_node":
                _plant_differences(given[node], overrides[node])
            assert given[node] == overrides.get(node, {}), node
