"""``avc sweep``: the scenario library, the spec format, the process pool and a Dask cluster giving the same
tables, each case equal to ``avc sim`` of the same overrides, and bad specs as one line with status 2."""

import json
import sys
from pathlib import Path

import pytest

from avc_ros.app import cli
from avc_ros.config import load_config
from avc_ros.offline import sweep
from avc_ros.offline.scenarios import run_sim

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ROOT / "config" / "scenarios"

# short runs: the reference settles at 0.5 s, so the steady window [2.5, 3] s exists in 3 s
SMALL = """
duration: 3.0
set:
  controller_node.reference_start: 0.2
  controller_node.reference_end: 0.5
sets:
  model:
    description: m1 as the model and 5 % heavier
    grid:
      plant_node.m1: [10.0, 10.5]
  encoders:
    set:
      plant_node.encoder_counts_per_meter: 226630.0
      plant_node.velocity_from_positions: true
"""


def _small(tmp_path) -> Path:
    f = tmp_path / "small.yaml"
    f.write_text(SMALL)
    return f


def _deterministic(doc: dict) -> dict:
    """A sweep report without what depends on the wall clock."""
    out = {}
    for name, body in doc["sets"].items():
        cases = []
        for c in body["cases"]:
            m = {k: v for k, v in c["metrics"].items() if k != "realtime_factor"}
            cases.append({"name": c["name"], "overrides": c["overrides"], "metrics": m})
        out[name] = {"summary": body["summary"], "cases": cases}
    return out


# -- the library -------------------------------------------------------------------------------------------
def test_the_library_holds_the_issues_sets():
    sets = {s.name: s for s in sweep.load_spec(LIBRARY / "all.yaml")}
    sizes = {name: len(s.cases) for name, s in sets.items()}
    assert sizes == {
        "nominal": 1,
        "single_parameter": 14,
        "corners": 64,
        "frequency_step": 2,
        "amplitude_step": 1,
        "chirp": 1,
        "ecp_encoders": 36,
        "ecp_encoders_model_error_step": 1,
        "two_harmonics": 1,
        "zero_disturbance": 1,
    }
    # the model the identifier and controller use stays Table 1; only the plant moves
    for case in sets["corners"].cases:
        plant, ctrl = case.config.section("plant_node"), case.config.section("controller_node")
        assert ctrl["m1"] == 10.0 and ctrl["k1"] == 1000.0
        assert plant["c1"] == plant["c2"] == 2.0
        assert all(abs(plant[k] / v - 1.0) == pytest.approx(0.1) for k, v in (("m1", 10.0), ("k2p", 50.0)))
    corners = {tuple(c.config.section("plant_node")[k] for k in ("m1", "m2", "k1", "k2", "k1p", "k2p")) for c in
               sets["corners"].cases}  # fmt: skip
    assert len(corners) == 64
    enc = sets["ecp_encoders"].cases
    assert {c.config.section("plant_node")["disturbance_frequency"] for c in enc} == {8.0, 12.0, 16.0}
    assert len({c.config.section("plant_node")["disturbance_phase"] for c in enc}) == 12
    assert all(c.config.section("plant_node")["velocity_from_positions"] for c in enc)
    step = sets["frequency_step"].cases[0].config.section("plant_node")
    assert (step["disturbance_profile"], step["disturbance_frequency_final"]) == ("step", 15.0)
    assert sets["frequency_step"].cases[0].duration == 22.0


def test_a_case_is_avc_sim_of_its_command_line(tmp_path):
    """The sweep's Config of a case equals the one ``avc sim --params-file BASE --set ...`` builds."""
    case = next(s for s in sweep.load_spec(LIBRARY / "ecp_encoders.yaml") if s.name == "ecp_encoders").cases[5]
    argv = case.command().split()
    assert argv[:2] == ["avc", "sim"]
    args = cli.build_parser().parse_args(argv[1:])
    assert args.duration == case.duration
    assert load_config(args.params_file, args.set).values == case.config.values


# -- running ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_small_sweep_gives_the_same_table_on_a_process_pool_and_a_dask_cluster(tmp_path, capsys):
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    spec = _small(tmp_path)
    assert cli.main(["sweep", str(spec), "--workers", "2", "--quiet", "--out", str(tmp_path / "pool")]) == 0
    pool_out = capsys.readouterr().out
    # in-process workers (inproc:// transport, no sockets), no dashboard
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        args = [
            "sweep",
            str(spec),
            "--scheduler",
            cluster.scheduler_address,
            "--quiet",
            "--out",
            str(tmp_path / "dask"),
        ]
        assert cli.main(args) == 0
    dask_out = capsys.readouterr().out
    pool_doc = json.loads((tmp_path / "pool" / "sweep.json").read_text())
    dask_doc = json.loads((tmp_path / "dask" / "sweep.json").read_text())
    assert pool_doc["executor"].startswith("process pool") and dask_doc["executor"].startswith("dask")
    assert _deterministic(pool_doc) == _deterministic(dask_doc)
    tables = [o.split("\n", 1)[1].rsplit("\n", 2)[0] for o in (pool_out, dask_out)]  # less header and wall time
    assert tables[0] == tables[1] and "steady tracking max, true x1 (m)" in tables[0]

    # each case's numbers are avc sim's for the same overrides
    for body in pool_doc["sets"].values():
        for c in body["cases"]:
            sets = [f"{k}={v}" for k, v in c["overrides"].items()]
            expect, _, _ = run_sim(load_config(None, sets), c["duration"])
            got = c["metrics"]
            assert got["tracking_err_max_steady_true"] == expect["tracking_err_max_steady_true"], c["name"]
            assert got["attenuation_db_true"] == expect["attenuation_db_true"], c["name"]
            assert got["omega_rel_err"] == expect["omega_rel_err"], c["name"]
    model = pool_doc["sets"]["model"]
    assert [c["name"] for c in model["cases"]] == ["m1=10.0", "m1=10.5"]
    worst = model["summary"]["tracking_err_max_steady_true"]
    assert worst["worst"] == max(c["metrics"]["tracking_err_max_steady_true"] for c in model["cases"])


def test_summary_worst_median_and_never():
    results = [
        {"name": "a", "metrics": {"attenuation_db_true": 60.0, "reconverge_time_50um": 0.5, "u_max_abs": 1.0}},
        {"name": "b", "metrics": {"attenuation_db_true": 40.0, "reconverge_time_50um": None, "u_max_abs": 3.0}},
        {"name": "c", "metrics": {"attenuation_db_true": None, "reconverge_time_50um": 0.9, "u_max_abs": 2.0}},
        {"name": "d", "error": "ValueError: boom"},
    ]
    s = sweep.summarize(results)
    assert s["attenuation_db_true"] == {
        "worst": 40.0,
        "median": 50.0,
        "worst_case": "b",
        "cases": 3,
        "none": 1,
    }  # lowest attenuation is the worst; a None (window not reached) is counted, not scored
    assert s["u_max_abs"]["worst"] == 3.0 and s["u_max_abs"]["median"] == 2.0
    assert s["reconverge_time_50um"]["worst"] is None and s["reconverge_time_50um"]["worst_case"] == "b"
    assert s["reconverge_time_50um"]["median"] == pytest.approx(0.7)
    assert "reconverge_time_10um" not in s and s["failed"] == ["d"]


# -- bad input ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "body,needle",
    [
        ("sets:\n  a:\n    set: {plant_node.m1: -1.0}\n", "sets.a.cases[0] (a): plant_node.m1 = -1.0: must be > 0"),
        ("sets:\n  a:\n    set: {plant_node.masss: 1.0}\n", "unknown parameter plant_node.masss"),
        (
            "sets:\n  a:\n    grid: {plant_node.m1: 10.0}\n",
            "sets.a.grid.plant_node.m1 = 10.0: expected a non-empty list",
        ),
        (
            "sets:\n  a:\n    grid: {plant_node.disturbance_profile: [constant, ramp]}\n",
            "plant_node.disturbance_profile = 'ramp': expected one of constant",
        ),
        ("sets:\n  a:\n    set: {m1: 10.0}\n", "sets.a.set.m1: expected NODE.PARAM"),
        ("sets:\n  a:\n    duration: -1\n", "sets.a.duration = -1: expected a positive number"),
        ("sets:\n  a:\n    cases: [{name: x, sett: {}}]\n", "sets.a.cases[0]: unknown key 'sett'"),
        ("set5:\n  a: {}\n", "unknown key 'set5'"),
        ("sets: []\n", "sets = []: expected a mapping"),
        ("sets: [\n", "not valid YAML"),
        ("base: nope.yaml\nsets:\n  a: {}\n", "nope.yaml: cannot read parameter file"),
        ("include: [small.yaml]\nsets:\n  a: {}\n", "includes itself"),
    ],
)
def test_a_bad_spec_is_one_line_naming_file_key_and_value_and_status_2(tmp_path, capsys, body, needle):
    f = tmp_path / "small.yaml"
    f.write_text(body)
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    assert "nope.yaml" in err or str(f) in err


def test_bad_options_and_a_missing_dask_are_one_line_and_status_2(tmp_path, capsys, monkeypatch):
    spec = _small(tmp_path)
    for args, needle in (
        ([str(tmp_path / "none.yaml")], "cannot read the sweep spec"),
        ([str(spec), "--workers", "0"], "--workers 0: must be at least 1"),
        ([str(spec), "--duration", "-2"], "--duration -2.0: must be a positive"),
        ([str(spec), "--set", "plant_node.m1=0"], "--set plant_node.m1=0: plant_node.m1 = 0: must be > 0"),
    ):
        assert cli.main(["sweep", *args, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if the extra were not installed
    assert cli.main(["sweep", str(spec), "--scheduler", "tcp://127.0.0.1:8786", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'avc_ros[dask]'" in err
