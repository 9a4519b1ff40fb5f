"""Issue 30, the command line's bounds: sweeps of too many cases and diverged cases (30.7), a --scheduler that is
not Dask (30.10), durations that cannot run or be stamped (30.11) and --set values nested too deeply (30.15).
Each is one line and a non-zero status, never a traceback, a hang or a table of NaN."""

import http.server
import json
import threading
import time

import pytest
from helpers import avc

from avc_ros.app import cli
from avc_ros.config import ConfigError, load_config
from avc_ros.offline import scenarios, sweep


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


# -- 30.7: sweeps ----------------------------------------------------------------------------------------------
def test_a_sweep_of_a_trillion_cases_is_refused_before_any_is_built(tmp_path, capsys):
    spec = tmp_path / "huge.yaml"
    values = ", ".join(str(10.0 + i / 10) for i in range(1000))
    spec.write_text(
        "sets:\n  big:\n    grid:\n" + "".join(f"      plant_node.{k}: [{values}]\n" for k in ("m1", "k1", "c1", "k2"))
    )
    start = time.monotonic()
    assert cli.main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = _one_line(capsys)
    assert time.monotonic() - start < 30  # counted, not built (main: MemoryError after about 49 s)
    assert "sets.big: 1,000,000,000,000 cases (1 x a grid of 1000 x 1000 x 1000 x 1000)" in err, err
    assert "more than the 10,000 one sweep runs (--max-cases)" in err
    # the bound is the whole sweep's, includes too; --max-cases moves it
    (tmp_path / "two.yaml").write_text("sets:\n  a:\n    grid:\n      plant_node.m1: [10.0, 10.5]\n")
    (tmp_path / "top.yaml").write_text(
        "include: [two.yaml]\nsets:\n  b:\n    grid:\n      plant_node.k1: [1000.0, 1001.0]\n"
    )
    assert len([c for s in sweep.load_spec(tmp_path / "top.yaml", max_cases=4) for c in s.cases]) == 4
    with pytest.raises(sweep.SweepError, match="sets.b: 2 cases .*, 4 in all: more than the 3 one sweep runs"):
        sweep.load_spec(tmp_path / "top.yaml", max_cases=3)
    with pytest.raises(sweep.SweepError, match="sets.a: 2 cases .*, 2 in all: more than the 1 "):
        sweep.load_spec(tmp_path / "top.yaml", max_cases=1)


def test_a_diverged_case_is_a_failed_case_with_its_reason_never_a_row(tmp_path, capsys):
    spec = tmp_path / "diverge.yaml"
    spec.write_text(
        "duration: 0.5\nsets:\n  s:\n    cases:\n      - name: healthy\n      - name: light\n"
        "        set: {plant_node.m1: 1.0e-12}\n      - name: stiff\n        set: {plant_node.k1: 1.0e12}\n"
    )
    assert cli.main(["sweep", str(spec), "--workers", "1", "--quiet", "--out", str(tmp_path / "o")]) == 1
    captured = capsys.readouterr()
    assert "1 of 3 cases" in captured.out and "s: 3 cases, 2 failed (not in the table)" in captured.out
    for name in ("light", "stiff"):
        assert f"s / {name} failed: SimulationDiverged: the closed-loop run diverged: x1 is not finite" in captured.err
    doc = json.loads((tmp_path / "o" / "sweep.json").read_text())
    summary = doc["sets"]["s"]["summary"]
    assert summary["failed"] == ["light", "stiff"]
    rows = {k: v for k, v in summary.items() if k != "failed"}
    assert rows and all(r["cases"] == 1 and r["worst_case"] in ("healthy", None) for r in rows.values())
    cases = {c["name"]: c for c in doc["sets"]["s"]["cases"]}
    assert "metrics" not in cases["light"] and "omega h = " in cases["light"]["error"]


def test_avc_sim_of_a_diverging_plant_fails_with_one_line_and_writes_no_metrics(tmp_path, capsys):
    out = tmp_path / "o"
    assert cli.main(["sim", "--duration", "0.2", "--set", "plant_node.m1=1e-12", "--out", str(out)]) == 1
    err = _one_line(capsys)
    assert "avc sim: failed: the closed-loop run diverged: x1 is not finite from t = " in err
    assert not (out / "metrics.json").exists()
    with pytest.raises(scenarios.SimulationDiverged):  # the library: no metrics from numbers that are not finite
        scenarios.run_sim(load_config(None, ["plant_node.k1=1e12"]), 0.2)


# -- 30.10: a scheduler that is not Dask ------------------------------------------------------------------------
def test_a_scheduler_address_that_is_an_http_server_fails_in_time(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    spec = tmp_path / "one.yaml"
    spec.write_text("duration: 0.2\nsets:\n  one: {}\n")

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):  # the server's log is not avc's stderr
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    monkeypatch.setattr(sweep, "SCHEDULER_TIMEOUT", 2.0, raising=False)
    try:
        address = f"tcp://127.0.0.1:{server.server_address[1]}"
        result = {}
        runner = threading.Thread(
            target=lambda: result.update(
                status=cli.main(["sweep", str(spec), "--scheduler", address, "--out", str(tmp_path / "o")])
            ),  # fmt: skip
            daemon=True,
        )
        start = time.monotonic()
        runner.start()
        runner.join(60)  # main: no end in 100 s
        assert not runner.is_alive(), "avc sweep --scheduler HTTP-SERVER still waits after 60 s"
        assert time.monotonic() - start < 30
    finally:
        server.shutdown()
        server.server_close()
    assert result["status"] == 2
    err = _one_line(capsys)
    assert f"--scheduler {address}: cannot connect to the Dask scheduler: no Dask answer within 2 s" in err


# -- 30.11: durations --------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("command", ["sim", "run", "sweep"])
def test_a_duration_past_the_stamps_range_is_refused(tmp_path, command):
    spec = tmp_path / "one.yaml"
    spec.write_text("sets:\n  one: {}\n")
    args = [command, *([str(spec)] if command == "sweep" else []), "--duration", "3e9", "--out", str(tmp_path / "o")]
    r = avc(*args, timeout=60)  # main: runs on (avc sim grew to 24 GB before it was killed)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--duration 3000000000.0: beyond the 2147483647 s a message stamp holds (int32 seconds)" in r.stderr
    assert not (tmp_path / "o" / "bag").exists()
    with pytest.raises(ConfigError, match="plant_node.duration = 3000000000.0: must be <= 2.14748e.09"):
        load_config(None, ["plant_node.duration=3000000000.0"])


@pytest.mark.slow
def test_an_offline_run_that_cannot_fit_the_memory_is_refused_at_once(tmp_path, monkeypatch):
    r = avc("sim", "--duration", "1e8", "--out", str(tmp_path / "o"), timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    samples = 1e8 / 0.000884 + 1
    need = f"{samples:.3g} samples of 0.000884 s need about {samples * scenarios.BYTES_PER_SAMPLE / 1e9:.3g} GB"
    assert f"--duration 100000000.0: an offline run keeps every sample in memory: {need}" in r.stderr
    # the bound is the memory available: what fits runs
    monkeypatch.setattr(scenarios, "available_memory", lambda: 10 * scenarios.BYTES_PER_SAMPLE * 1131)
    assert scenarios.check_duration(9.0, "--duration", 0.000884) == 9.0
    with pytest.raises(ConfigError, match="--duration 11.0: an offline run keeps every sample in memory"):
        scenarios.check_duration(11.0, "--duration", 0.000884)
    spec = tmp_path / "long.yaml"
    spec.write_text("duration: 11.0\nsets:\n  long: {}\n")
    with pytest.raises(ConfigError, match=r"sets.long.cases\[0\] \(long\): duration 11.0: an offline run keeps"):
        sweep.load_spec(spec)


# -- 30.15: deep --set values --------------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["sim", "sweep"])
def test_a_set_value_nested_3000_deep_is_one_line(tmp_path, capsys, command):
    spec = tmp_path / "one.yaml"
    spec.write_text("sets:\n  one: {}\n")
    deep = "[" * 3000 + "]" * 3000
    args = [command, *([str(spec)] if command == "sweep" else []), "--set", f"plant_node.m1={deep}"]
    assert cli.main([*args, "--out", str(tmp_path / "o")]) == 2
    err = _one_line(capsys)
    # libyaml (the parser, as in ROS 2) refuses nesting past its limit, so the value stays text: named, shortened
    assert err.startswith("avc: error: --set plant_node.m1=[[[[") and err.endswith("]]]]': expected a number\n"), err
    assert len(err) < 1100 and "characters left out]" in err, err
