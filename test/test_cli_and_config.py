"""The avc command line and parameter files, as a user runs them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from avc_ros.app import cli
from avc_ros.config import SCHEMA, WILDCARD, ConfigError, load_config, params_file_text

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "avc.yaml"


def avc(*args, cwd=None):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run(
        [sys.executable, "-m", "avc_ros", *args],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        env=env,
        timeout=300,
    )


def test_shipped_parameter_file_equals_the_schema_defaults():
    data = yaml.safe_load(CONFIG.read_text())
    cfg = load_config(CONFIG)
    for section, params in SCHEMA.items():
        for key, spec in params.items():
            assert cfg.values[section][key] == spec.default, f"{section}.{key}"
    # every section is a valid ROS 2 parameter-file section
    # the node sections match in any namespace (-r __ns:=/lab1), as ROS 2 matches /**/NODE
    assert set(data) == {WILDCARD, "/**/plant_node", "/**/identifier_node", "/**/controller_node", "msd"}
    for name in ("disturbance_amplitude", "disturbance_frequency", "disturbance_phase"):
        assert name in data["/**/plant_node"]["ros__parameters"]
    for name in ("sample_period", "force_limit", "timing_mode"):  # shared, so that the nodes cannot disagree
        assert name in data[WILDCARD]["ros__parameters"]
    for name in ("encoder_counts_per_meter", "position_noise_std", "velocity_from_positions"):
        assert name in data["/**/plant_node"]["ros__parameters"]


def test_parameter_file_keys_match_the_node_in_any_namespace(tmp_path):
    from avc_ros.config import params_file_text, section_of

    for key in ("plant_node", "/plant_node", "/**/plant_node", "/lab1/plant_node"):
        f = tmp_path / "p.yaml"
        f.write_text(f"{key}:\n  ros__parameters:\n    disturbance_amplitude: 3.0\n")
        assert load_config(f).values["plant_node"]["disturbance_amplitude"] == 3.0, key
    assert section_of("/lab1/**") == WILDCARD
    written = yaml.safe_load(params_file_text(load_config(CONFIG)))
    assert set(written) == {"/**/plant_node", "/**/identifier_node", "/**/controller_node"}


def test_node_section_overrides_the_wildcard(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("plant_node:\n  ros__parameters:\n    m1: 11.0\n/**:\n  ros__parameters:\n    m1: 12\n")
    cfg = load_config(f, ["controller_node.zeta=0.5"])
    assert cfg.values["plant_node"]["m1"] == 11.0
    assert cfg.values["identifier_node"]["m1"] == 12.0 and isinstance(cfg.values["identifier_node"]["m1"], float)
    assert cfg.values["controller_node"]["zeta"] == 0.5


@pytest.mark.parametrize(
    "body,needle",
    [
        ("plant_node:\n  ros__parameters:\n    m1: -1.0\n", "plant_node.m1 = -1.0: must be > 0"),
        ("plant_node:\n  ros__parameters:\n    k2p: 0.0\n", "plant_node.k2p = 0.0: must be > 0"),
        ("plant_node:\n  ros__parameters:\n    sample_period: -0.001\n", "sample_period = -0.001: must be > 0"),
        ("plant_node:\n  ros__parameters:\n    disturbance_amplitude: .nan\n", "must be finite"),
        ("plant_node:\n  ros__parameters:\n    disturbance_frequency: .inf\n", "must be finite"),
        ("plant_node:\n  ros__parameters:\n    masss: 1.0\n", "unknown parameter plant_node.masss"),
        ("plant_node:\n  ros__parameters:\n    m1: heavy\n", "plant_node.m1 = 'heavy': expected a number"),
        ("plant_node:\n  ros__parameters:\n    velocity_from_positions: 3\n", "expected true or false"),
        ("identifier_node:\n  ros__parameters:\n    quadrature: midpoint\n", "expected one of product"),
        ("bogus_node:\n  ros__parameters:\n    m1: 1.0\n", "unknown section 'bogus_node'"),
        ("plant_node:\n  m1: 1.0\n", "must contain exactly one mapping 'ros__parameters'"),
        ("plant_node: [\n", "not valid YAML"),
    ],
)
def test_bad_parameter_files_exit_2_naming_file_key_and_value(tmp_path, capsys, body, needle):
    f = tmp_path / "bad.yaml"
    f.write_text(body)
    with pytest.raises(ConfigError, match=None) as err:
        load_config(f)
    assert str(f) in str(err.value) and needle in str(err.value)
    status = cli.main(["sim", "--params-file", str(f), "--duration", "0.1", "--out", str(tmp_path / "o")])
    assert status == 2
    assert needle in capsys.readouterr().err


@pytest.mark.graph
def test_a_bad_parameter_file_ends_the_process_with_one_line_and_status_2(tmp_path):
    """The same path as above, as a user's shell sees it: one line on stderr, no traceback, status 2."""
    f = tmp_path / "bad.yaml"
    f.write_text("plant_node:\n  ros__parameters:\n    m1: -1.0\n")
    run = avc("sim", "--params-file", str(f), "--duration", "0.1", "--out", str(tmp_path / "o"))
    assert run.returncode == 2
    assert run.stderr.strip().splitlines() == [f"avc: error: {f}: plant_node.m1 = -1.0: must be > 0"]


def test_bad_overrides_and_missing_file_exit_2(tmp_path, capsys):
    for args, needle in (
        (["--set", "plant_node.m1"], "expected NODE.PARAM=VALUE"),
        (["--set", "plant_node.m1=0"], "must be > 0"),
        (["--params-file", str(tmp_path / "nope.yaml")], "cannot read parameter file"),
        (["--duration", "-3"], "--duration -3.0: must be a positive"),
    ):
        assert cli.main(["sim", *args, "--out", str(tmp_path / "o")]) == 2
        assert needle in capsys.readouterr().err


@pytest.mark.slow
def test_sim_writes_metrics_plots_and_series(tmp_path):
    out = tmp_path / "sim"
    run = avc("sim", "--params-file", str(CONFIG), "--duration", "13", "--out", str(out))
    assert run.returncode == 0, run.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "omega_true",
        "omega_est",
        "amplitude_true",
        "amplitude_est",
        "phase_true",
        "phase_est",
        "omega_rel_err",
        "amplitude_rel_err",
        "tracking_err_max_steady",
        "attenuation_db",
        "u_max_abs",
        "realtime_factor",
        "tracking_err_max_steady_true",
        "tracking_err_rms_steady_true",
        "attenuation_db_true",
    ):
        assert key in metrics
    # issue 11 added entries against the true value at each time; the earlier ones stay
    assert set(metrics["omega_rel_err"]) == {"0.02", "0.05", "0.1", "0.2", "0.3", "1.0", "2.0", "5.0", "end"}
    assert set(metrics["amplitude_rel_err"]) == {"0.2", "0.3", "0.5", "1.0", "end"}
    # section 6: fast identification, micrometre tracking, > 60 dB attenuation
    assert metrics["omega_rel_err"]["0.05"] < 1e-4 and metrics["omega_rel_err"]["0.1"] < 1e-6
    assert metrics["amplitude_rel_err"]["0.3"] < 1e-4
    assert metrics["tracking_err_max_steady"] < 2e-6
    assert metrics["attenuation_db"] > 60
    for png in ("fig4.png", "identification_error.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "attenuation_db" in run.stdout


@pytest.mark.slow
def test_identify_msd_section2(tmp_path):
    out = tmp_path / "msd"
    run = avc("identify-msd", "--set", "msd.m=3.0", "--set", "msd.k=400.0", "--out", str(out))
    assert run.returncode == 0, run.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["m_est"] == pytest.approx(3.0, rel=1e-6) and m["k_est"] == pytest.approx(400.0, rel=1e-6)
    assert m["c_est"] == pytest.approx(4.1241, rel=1e-6)
    for name in ("m", "c", "k"):
        assert set(m[f"{name}_rel_err"]) == {"0.1", "0.2", "0.3"}
    assert (out / "fig1.png").exists()


@pytest.mark.slow
def test_phase_and_the_controller_forms_through_the_cli(tmp_path):
    out = tmp_path / "phase"
    run = avc(
        "sim",
        "--set",
        "plant_node.disturbance_phase=1.0",
        "--set",
        "controller_node.form=flat",
        "--duration",
        "13",
        "--out",
        str(out),
    )
    assert run.returncode == 0, run.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert abs(m["phase_est"] - 1.0) < 1e-4
    assert m["attenuation_db"] > 60


def test_a_set_override_of_a_text_parameter_keeps_the_text_as_typed():
    """``--set loop_container.cpu_affinity=1`` (the README's example) is the core list "1", not the integer 1
    the YAML reading would make of it and the schema would refuse; numbers still parse as numbers, and a
    non-number for a number is still an error naming the override."""
    cfg = load_config(None, ["loop_container.cpu_affinity=1", "plant_node.disturbance_phase=0.5"])
    assert cfg.section("loop_container")["cpu_affinity"] == "1"
    assert cfg.section("plant_node")["disturbance_phase"] == 0.5
    assert "cpu_affinity: '1'" in params_file_text(cfg, ("loop_container",))  # quoted for the nodes
    with pytest.raises(ConfigError, match=r"--set plant_node.disturbance_phase=abc: .*expected a number"):
        load_config(None, ["plant_node.disturbance_phase=abc"])


def test_sim_without_figures_writes_the_metrics_and_no_figure(tmp_path, capsys):
    from avc_ros.app.cli import main

    assert main(["sim", "--duration", "0.2", "--quiet", "--no-figures", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "metrics.json").is_file() and (tmp_path / "timeseries.npz").is_file()
    assert not list(tmp_path.glob("*.png"))
    assert "omega_rel_err" in capsys.readouterr().out


def test_sim_refuses_a_driver_on_its_own_clock_in_one_line(tmp_path, capsys):
    """avc sim runs plant_node.driver offline (issue 25 item 3); udp runs on the target's clock, which no
    offline loop can advance: exit 2, one line naming the driver and what to run instead, nothing written."""
    from avc_ros.app.cli import main

    args = ["sim", "--duration", "0.1", "--quiet", "--no-figures"]
    assert main([*args, "--set", "plant_node.driver=udp", "--out", str(tmp_path / "udp")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "driver = 'udp' runs on its own clock" in err[0] and "avc run" in err[0]
    assert not (tmp_path / "udp" / "metrics.json").exists()


def test_the_chapters_scheme_is_one_file_away_and_reproduces_section_6():
    """The default is the robust path (issue 26); config/chapter.yaml selects the chapter's identifier and law and
    reproduces section 6 as before the switch (exact sensing, 20 s): omega 1e-10 at 50 ms, a steady x1 error of
    1.51 um and 78.9 dB; the default file gives the robust path's 0.0007 um on the same run."""
    from avc_ros.offline.scenarios import run_sim

    chapter = load_config(ROOT / "config" / "chapter.yaml")
    assert chapter.section("controller_node")["scheme"] == "chapter"
    assert chapter.section("identifier_node")["method"] == "algebraic"
    m, _, _ = run_sim(chapter, 20.0)
    assert m["omega_rel_err"]["0.05"] < 2e-10
    assert m["tracking_err_max_steady_true"] == pytest.approx(1.506e-6, rel=2e-3)
    assert m["attenuation_db_true"] == pytest.approx(78.86, abs=0.02)
    default = load_config(ROOT / "config" / "avc.yaml")
    assert (default.section("controller_node")["scheme"], default.section("identifier_node")["method"]) == (
        "robust",
        "algebraic_ekf",
    )
    assert load_config(None).section("controller_node")["scheme"] == "robust"
    r, _, _ = run_sim(default, 20.0)
    assert r["tracking_err_max_steady_true"] < 1e-8 and r["attenuation_db_true"] > 120.0
