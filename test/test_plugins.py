"""Third-party drivers, estimators and control laws: registered through entry points, with parameters of their own."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from helpers import ROOT, env

from avc_ros.app import cli
from avc_ros.config import ConfigError, load_config

PLUGIN = '''
from avc_ros.core.control import ControlLaw
from avc_ros.core.estimator import Estimator, EstimatorStatus, HarmonicEstimate
from avc_ros.core.params import Param
from avc_ros.drivers.sim import SimDriver


class ToyDriver(SimDriver):
    """The simulated plant whose actuator is off by a factor: what it applies is toy_force_scale times the force."""

    name = "toy"
    PARAMS = {**SimDriver.PARAMS, "toy_force_scale": Param(1.0, "actuator gain error of the toy plant", "positive")}

    def on_configure(self, params):
        super().on_configure(params)
        self.scale = params["toy_force_scale"]

    def on_write(self, force):
        super().on_write(self.scale * force)


class ToyEstimator(Estimator):
    """Claims a fixed frequency from the first sample on."""

    name = "toy"
    PARAMS = {"toy_omega": Param(12.0, "the frequency it reports (rad/s)", "positive")}

    def __init__(self, model, sample_period, params):
        super().__init__(model, sample_period, params)
        self.omega = params["toy_omega"]

    def update(self, t, state, applied=None):
        pass

    def status(self):
        return EstimatorStatus(self.omega, 1.0, 0.0, True, "locked", HarmonicEstimate(self.omega, 1.0, 0.0, 0.0), 0)


class BadStageEstimator(ToyEstimator):
    """Reports a stage the estimate message has no number for."""

    name = "bad_stage"

    def status(self):
        return EstimatorStatus(self.omega, 1.0, 0.0, True, "converged", None, 0)


class ToyLaw(ControlLaw):
    """u = -toy_gain x1, clipped to the force limit; for a weaker actuator it re-declares the controller's
    force_limit with a default of its own (10 N)."""

    name = "toy"
    PARAMS = {
        "toy_gain": Param(100.0, "position feedback gain (N/m)", "positive"),
        "force_limit": Param(10.0, "the toy actuator's bound (N)", "positive"),
    }

    @classmethod
    def from_params(cls, params, context):
        law = cls()
        law.gain, law.force_limit = params["toy_gain"], context.force_limit
        return law

    def force(self, t, state, reference, status, applied):
        return max(-self.force_limit, min(self.force_limit, -self.gain * state.x1))
'''


def _install(tmp_path, monkeypatch, package: str, source: str, entry_points: str):
    """``package`` (its ``__init__.py`` is ``source``), installed the way pip installs one (a dist-info with
    ``entry_points``) into a directory put on sys.path; returns that directory."""
    site = tmp_path / "site"
    (site / package).mkdir(parents=True)
    (site / package / "__init__.py").write_text(source)
    info = site / f"{package}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {package}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(entry_points)
    monkeypatch.syspath_prepend(str(site))
    return site


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """A third-party package, installed the way pip installs one (a dist-info with entry points) on sys.path."""
    return _install(
        tmp_path,
        monkeypatch,
        "toy_avc",
        PLUGIN,
        "[avc_ros.drivers]\ntoy = toy_avc:ToyDriver\n\n[avc_ros.estimators]\ntoy = toy_avc:ToyEstimator\n"
        "bad_stage = toy_avc:BadStageEstimator\n\n[avc_ros.control_laws]\ntoy = toy_avc:ToyLaw\n",
    )


def _yaml(tmp_path, text: str):
    f = tmp_path / "lab.yaml"
    f.write_text(textwrap.dedent(text))
    return f


def test_a_third_party_driver_is_configured_from_yaml_and_set(plugins, tmp_path, capsys):
    lab = _yaml(tmp_path, "plant_node:\n  ros__parameters:\n    driver: toy\n    toy_force_scale: 2.5\n")
    assert load_config(lab).section("plant_node")["toy_force_scale"] == 2.5
    cfg = load_config(lab, ["plant_node.toy_force_scale=1.0"])
    assert cfg.section("plant_node")["toy_force_scale"] == 1.0
    # the key order in a file does not matter: the driver is selected first
    flipped = _yaml(tmp_path, "plant_node:\n  ros__parameters:\n    toy_force_scale: 3.0\n    driver: toy\n")
    assert load_config(flipped).section("plant_node")["toy_force_scale"] == 3.0
    with pytest.raises(ConfigError, match=r"plant_node.toy_force_scale = -1.0: must be > 0"):
        load_config(lab, ["plant_node.toy_force_scale=-1.0"])
    with pytest.raises(ConfigError, match="unknown parameter plant_node.toy_gain"):
        load_config(lab, ["plant_node.toy_gain=1.0"])
    # the parameter reaches the driver: a 1.0 gain passes every check, a 2.5 gain breaks the force limit
    args = ["conformance", "--driver", "toy", "--params-file", str(lab), "--out", str(tmp_path / "c")]
    assert cli.main([*args, "--set", "plant_node.toy_force_scale=1.0"]) == 0
    assert "8 of 8 checks passed" in capsys.readouterr().out
    assert cli.main(args) == 1
    capsys.readouterr()
    import json

    report = json.loads((tmp_path / "c" / "conformance.json").read_text())
    failed = {c["name"] for c in report["checks"] if not c["passed"]}
    assert "force limit enforced" in failed and "sample times monotonic, at the declared rate" not in failed


@pytest.mark.graph
def test_the_plant_node_declares_and_checks_the_driver_parameters(plugins, tmp_path):
    from avc_ros.config import params_file_text

    cfg = load_config(None, ["plant_node.driver=toy", "plant_node.toy_force_scale=2.0"])
    params = tmp_path / "params.yaml"
    params.write_text(params_file_text(cfg).replace("toy_force_scale: 2.0", "toy_force_scale: -2.0"))
    e = env()
    e["PYTHONPATH"] = f"{plugins}:{e.get('PYTHONPATH', '')}"
    r = subprocess.run(
        [sys.executable, "-m", "avc_ros.nodes.plant_node", "--ros-args", "--params-file", str(params)],
        capture_output=True, text=True, env=e, cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert "plant_node.toy_force_scale = -2.0: must be > 0" in r.stderr


def test_a_third_party_estimator_is_selected_by_method(plugins):
    from avc_ros.offline.scenarios import run_sim

    cfg = load_config(None, ["identifier_node.method=toy", "identifier_node.toy_omega=11.0"])
    assert cfg.section("identifier_node")["toy_omega"] == 11.0
    assert "form" not in cfg.section("identifier_node")  # the algebraic identifier's keys are not toy's
    metrics, result, _ = run_sim(cfg, 0.05)
    assert set(result.series["omega_e"]) == {11.0}
    assert metrics["identifier_stage"] == "locked"
    with pytest.raises(ConfigError, match="no such estimator"):
        load_config(None, ["identifier_node.method=nope"])


def test_the_core_defaults_are_the_schema_defaults():
    """One source: the algebraic identifier's keyword defaults are its parameter table's."""
    import inspect

    from avc_ros.config import section_schema
    from avc_ros.core.harmonic import PARAMS, HarmonicIdentifier

    names = {"rule": "quadrature", "degree": "interpolation_degree"}
    schema = section_schema("identifier_node")
    for arg in inspect.signature(HarmonicIdentifier).parameters.values():
        if arg.default is not inspect.Parameter.empty:
            key = names.get(arg.name, arg.name)
            assert arg.default == PARAMS[key].default == schema[key].default, key


@pytest.mark.graph
def test_an_estimator_whose_status_cannot_be_published_is_refused_at_start_in_one_line(plugins, tmp_path):
    """A stage outside STAGES: the identifier node refuses the method before any sample (exit 2, one line), where
    it raised on every sample before."""
    from avc_ros.config import params_file_text

    params = tmp_path / "params.yaml"
    params.write_text(params_file_text(load_config(None, ["identifier_node.method=bad_stage"])))
    e = env()
    e["PYTHONPATH"] = f"{plugins}:{e.get('PYTHONPATH', '')}"
    r = subprocess.run(
        [sys.executable, "-m", "avc_ros.nodes.identifier_node", "--ros-args", "--params-file", str(params)],
        capture_output=True, text=True, env=e, cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert "method = 'bad_stage': its status is not publishable: stage 'converged' is not one of" in r.stderr
    assert "Traceback" not in r.stderr


def test_avc_conformance_judges_a_third_party_estimator(plugins, tmp_path, capsys):
    """The toy estimator claims F0 = 1 N at any time: publishable, but not the section 6 disturbance (2 N)."""
    assert cli.main(["conformance", "--estimator", "toy", "--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "F0 1 N (5.0e-01 off)" in out
    assert "every status publishable" in out


def test_a_third_party_control_law_is_selected_by_scheme_and_drives_the_plant(plugins):
    """A law in a package of its own (no avc_ros file touched): the section takes its parameters, its re-declared
    force_limit default wins over the schema's, and every command of an offline run is its formula."""
    import numpy as np

    from avc_ros.offline.scenarios import run_sim

    cfg = load_config(None, ["controller_node.scheme=toy", "controller_node.toy_gain=2000.0"])
    ctrl = cfg.section("controller_node")
    assert ctrl["toy_gain"] == 2000.0 and ctrl["force_limit"] == 10.0
    assert "velocity" not in ctrl  # the robust law's keys are not toy's
    _, result, _ = run_sim(cfg, 3.0)
    x1, u = result.series["x1"], result.series["u"]
    np.testing.assert_array_equal(u, np.clip(-2000.0 * x1, -10.0, 10.0))
    assert np.max(np.abs(u)) == 10.0  # the clip was reached: the limit is the law's 10 N, not the schema's 50 N
    with pytest.raises(ConfigError, match="no such control law"):
        load_config(None, ["controller_node.scheme=nope"])
    with pytest.raises(ConfigError, match="control law 'toy' is neither delay-compensated nor delay-tolerant"):
        load_config(None, ["controller_node.scheme=toy", "/**.actuation_delay=1"])


@pytest.mark.graph
def test_a_re_declared_key_resolves_alike_offline_and_in_a_node(plugins):
    """One merge rule: the toy law's force_limit (default 10 N) wins over the schema's 50 N in load_config and in
    a node's declared parameters; an integer override of the double is taken as a double in both."""
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from avc_ros.nodes.parameters import declare_section

    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    try:
        for overrides, expected in (({}, 10.0), ({"force_limit": 7}, 7.0)):
            sets = ["controller_node.scheme=toy", *(f"controller_node.{k}={v}" for k, v in overrides.items())]
            offline = load_config(None, sets).section("controller_node")
            given = [Parameter("scheme", value="toy"), *(Parameter(k, value=v) for k, v in overrides.items())]
            node = Node("controller_node", parameter_overrides=given, context=context)
            try:
                live = declare_section(node, "controller_node")
                assert live["force_limit"] == offline["force_limit"] == expected
                value = node.get_parameter("force_limit").value
                assert value == expected and isinstance(value, float)
                assert node.describe_parameter("force_limit").description.startswith("the toy actuator's bound")
                assert node.describe_parameter("force_limit").read_only
                assert live["toy_gain"] == offline["toy_gain"] == 100.0
            finally:
                node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_an_estimator_receives_only_its_own_parameters_with_their_defaults(monkeypatch):
    """As a control law (LawContext) and a ros2_control hardware plug-in: the node's section holds the model, the
    graph's keys and the other methods' keys, but the estimator is given its PARAMS only, a missing one at its
    default, with the model and the sample period as its context."""
    from avc_ros.core import estimator
    from avc_ros.core.params import Param
    from avc_ros.core.plant import TwoDofParameters

    seen = []

    class Recording(estimator.Estimator):
        name = "recording"
        PARAMS = {"gain": Param(1.0, "a gain", "positive"), "window": Param(0.3, "s", "positive")}

        def __init__(self, model, sample_period, params):
            seen.append((model, sample_period, dict(params)))

    monkeypatch.setattr(estimator, "estimator_class", lambda name: Recording)
    section = {"method": "recording", "m1": 12.0, "niceness": 5, "gain": 2.5, "anf_bandwidth": 3.0}
    estimator.load("recording", TwoDofParameters(m1=12.0), 0.001, section)
    assert seen == [(TwoDofParameters(m1=12.0), 0.001, {"gain": 2.5, "window": 0.3})]


def test_a_driver_receives_only_its_own_parameters_and_the_plant_nodes_context():
    """The plant node's section holds the schema, the model and the simulated bench's keys; the driver's hook is
    given its PARAMS alone (a missing one at its default), and the sample period, the model and the limits as its
    context, as ros2_control hands a hardware component its own <param> map."""
    from avc_ros.core.params import Param
    from avc_ros.core.plant import TwoDofParameters
    from avc_ros.drivers.base import Driver, DriverContext

    seen = []

    class Recording(Driver):
        name = "recording"
        synchronous = True
        PARAMS = {"recording_gain": Param(1.0, "a gain", "positive"), "recording_port": Param(5, "a port")}

        def on_configure(self, params):
            seen.append(dict(params))
            self.sample_period = self.context.sample_period

    section = load_config(None, ["plant_node.x1_limit=0.02", "plant_node.force_limit=20.0"]).section("plant_node")
    section.update(m1=12.0, recording_gain=2.5)
    d = Recording()
    d.configure(section)
    assert seen == [{"recording_gain": 2.5, "recording_port": 5}]
    assert d.context == DriverContext(0.000884, TwoDofParameters(m1=12.0), 0, 20.0, (0.02, 0.1))
    assert d.sample_period == 0.000884


def test_a_udp_runs_simulated_bench_is_held_written_with_the_run_and_is_its_truth(tmp_path):
    """Over udp the plant node's driver declares no disturbance: the file's simulated bench is held out of the
    section, written to the run's parameter file (the recording keeps it), and is what ``avc ecp-target`` given the
    file simulates and what the analysis scores against (Config.simulated_plant)."""
    from avc_ros.config import params_file_text

    f = _yaml(
        tmp_path,
        """\
        plant_node:
          ros__parameters:
            driver: udp
            encoder_counts_per_meter: 226630.0
            disturbance_frequency: 9.5
            disturbance_amplitude: 1.2
        """,
    )
    cfg = load_config(f)
    plant = cfg.section("plant_node")
    assert "disturbance_frequency" not in plant and plant["encoder_counts_per_meter"] == 226630.0
    bench = cfg.simulated_plant()
    assert (bench["disturbance_frequency"], bench["disturbance_amplitude"], bench["disturbance_phase"]) == (9.5, 1.2, 0)
    assert bench["encoder_counts_per_meter"] == 226630.0 and bench["udp_target_port"] == plant["udp_target_port"]
    written = tmp_path / "run.yaml"
    written.write_text(params_file_text(cfg))
    assert load_config(written).simulated_plant() == bench
    # the sim selected afterwards takes the held values up
    assert load_config(f, ["plant_node.driver=sim"]).section("plant_node")["disturbance_frequency"] == 9.5
    with pytest.raises(ConfigError, match="plant_node.disturbance_frequency = -1.0: must be >= 0"):
        load_config(f, ["plant_node.disturbance_frequency=-1.0"])  # held, but checked by its declaration


def test_a_plug_in_that_gives_another_ones_key_a_new_meaning_is_refused_naming_both(tmp_path, monkeypatch):
    """The plug-ins of a node share its parameter namespace: a key two of them declare must mean the same (type,
    default, rule). An installed estimator that re-declares the built-in algebraic's omega_min with another default
    is refused when selected, naming both and a name of its own; one that shares the peers' peer_signal as they
    declare it is not; the built-ins go on working."""
    from avc_ros import config

    _install(
        tmp_path,
        monkeypatch,
        "clash_avc",
        textwrap.dedent(
            """\
            from avc_ros.core.control import ControlLaw
            from avc_ros.core.estimator import Estimator
            from avc_ros.core.params import Param
            from avc_ros.core.peers.base import COMMON_PARAMS


            class Clash(Estimator):
                name = "clash"
                PARAMS = {"omega_min": Param(0.5, "smallest omega (rad/s)", "positive")}


            class Family(Estimator):
                name = "family"
                PARAMS = {"peer_signal": COMMON_PARAMS["peer_signal"], "family_gain": Param(1.0, "a gain")}


            class ABad(Estimator):  # refused (omega_min): its shared_key must not count against b_good's
                name = "a_bad"
                PARAMS = {"omega_min": Param(0.5, "rad/s", "positive"), "shared_key": Param(1.0, "a key")}


            class BGood(Estimator):
                name = "b_good"
                PARAMS = {"shared_key": Param(2.0, "a key")}


            class Sloppy(Estimator):  # not a Param: left to its own refusal, never the others' failure
                name = "sloppy"
                PARAMS = {"omega_min": 0.5}


            class LawA(ControlLaw):  # two weaker actuators: re-declaring the node's own key is not a collision
                name = "law_a"
                PARAMS = {"force_limit": Param(10.0, "N", "positive")}


            class LawB(ControlLaw):
                name = "law_b"
                PARAMS = {"force_limit": Param(20.0, "N", "positive")}
            """
        ),
        "[avc_ros.estimators]\nclash = clash_avc:Clash\nfamily = clash_avc:Family\na_bad = clash_avc:ABad\n"
        "b_good = clash_avc:BGood\nsloppy = clash_avc:Sloppy\n\n[avc_ros.control_laws]\nlaw_a = clash_avc:LawA\n"
        "law_b = clash_avc:LawB\n",
    )
    assert set(config.key_collisions("identifier_node")) == {"clash", "a_bad"}
    assert config.key_collisions("controller_node") == {}
    assert load_config(None, ["identifier_node.method=b_good"]).section("identifier_node")["shared_key"] == 2.0
    assert load_config(None, ["controller_node.scheme=law_b"]).section("controller_node")["force_limit"] == 20.0
    # a plug-in that is not selected is not written with the run's file (it must load where it is not installed)
    held = load_config(None, ["identifier_node.method=family", "identifier_node.family_gain=3.0",
                              "identifier_node.method=algebraic_ekf"])  # fmt: skip
    assert held.held["identifier_node"]["family_gain"] == 3.0
    assert "family_gain" not in config.params_file_text(held) and "peer_signal" not in config.params_file_text(held)
    with pytest.raises(ConfigError) as e:
        load_config(None, ["identifier_node.method=clash"])
    assert "method = 'clash': its parameter omega_min (default 0.5, > 0) is 'algebraic''s with another meaning" in str(
        e.value
    )
    assert "e.g. clash_omega_min" in str(e.value)
    assert load_config(None, ["identifier_node.method=family"]).section("identifier_node")["family_gain"] == 1.0
    assert load_config(None).section("identifier_node")["method"] == "algebraic_ekf"
