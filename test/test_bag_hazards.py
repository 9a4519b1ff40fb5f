"""Issue 30, defects 3, 5, 9, 13 and 16: bags and the recorder.

A damaged chunk in the analysis path (3), a rogue publisher of another durability (5), a stalled
recorder (9), a bag split over several files (13), a FIFO for a bag, a huge bad value, a full disk (16).
Each test reproduces the defect as reported and checks the repaired behaviour against an expectation of
its own (the bytes written, the messages published).
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
import zlib

import pytest
from helpers import ROOT, env, exit_status, log_tail, params_file, processes, start_node
from test_bag_faults import H_NS, _chunks, _command, _run, _small_bag, _state

from avc_ros import bag
from avc_ros.analysis import analyze as analysis
from avc_ros.bag import records, summary


# -- 3: the analysis path checks each chunk's CRC -----------------------------------------------------------
def _parses(out: bytes) -> bool:
    try:
        records.chunk_messages(out, {})
    except records.Bad:
        return False
    return True


def _flip_keeping_the_chunk_readable(data: bytearray, chunk) -> None:
    """Flip 16 bytes inside ``chunk``'s records so that it still decompresses to its full size and parses as
    records: only its CRC can tell (for zstd the first such place from the middle on)."""
    start = chunk.chunk_start_offset + 9
    body = memoryview(data)[start : chunk.chunk_start_offset + chunk.chunk_length]
    _, _, size, crc, compression, at = records._chunk_header(body)
    for flip in range(at + (len(body) - at) // 2, len(body) - 16, 7):
        trial = bytearray(body)
        trial[flip : flip + 16] = bytes(b ^ 0xFF for b in trial[flip : flip + 16])
        try:
            out = records.decompress(compression, memoryview(trial)[at:], size)
        except records.Bad:
            continue
        if len(out) == size and zlib.crc32(out) != crc and _parses(out):
            data[start : start + len(trial)] = trial
            return
    raise AssertionError("no place to flip that keeps the chunk readable")


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_analyze_leaves_out_a_chunk_whose_crc_fails_and_says_so(tmp_path, capsys, compression):
    """A 16-byte flip in a chunk that still decompresses and parses: avc analyze used its garbage (or failed
    with a traceback in the steady window); now the chunk is left out and named, as avc bag info does."""
    f = _small_bag(tmp_path / "b", n=3000, compression=compression, commands=True)
    whole = bag.read_recording(tmp_path / "b")
    victim = _chunks(f)[len(_chunks(f)) // 2]
    data = bytearray(f.read_bytes())
    _flip_keeping_the_chunk_readable(data, victim)
    f.write_bytes(bytes(data))

    def inside(r):
        return victim.message_start_time <= r[0] <= victim.message_end_time

    kept = {t: [r for r in rows if not inside(r)] for t, rows in whole.messages.items()}
    lost = sum(len(rows) - len(kept[t]) for t, rows in whole.messages.items())
    assert lost > 50
    rec = summary.read(tmp_path / "b", topics=analysis.ANALYSIS_TOPICS)
    for topic in ("/avc/state", "/avc/force_command"):
        assert rec.messages[topic] == kept[topic], topic  # exactly the good chunks' messages, byte for byte
    assert [d.reason for d in rec.damage] == [f"chunk at byte {victim.chunk_start_offset}: chunk CRC mismatch "
                                              "(its bytes are damaged)"]  # fmt: skip
    code, out, err = _run(capsys, "analyze", tmp_path / "b", "--out", tmp_path / "a", "--no-figures")
    assert code == 0, err
    assert "chunk CRC mismatch" in err and f"lost {lost} messages" in err, err
    metrics = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert metrics["messages_lost"] == lost


# -- 13: a bag split over several files -------------------------------------------------------------------
def _split_bag(path, n: int = 3000, files: int = 2, metadata: bool = True) -> list:
    """States and commands as ``ros2 bag record --max-bag-size`` leaves them: ``path/NAME_0.mcap``, ... and a
    metadata.yaml that lists them; returns every (topic, log ns, bytes) written, the independent account."""
    import shutil

    import yaml

    written, names = [], []
    for i in range(files):
        part = path.parent / f"{path.name}-part{i}"
        with bag.BagWriter(part, "zstd", chunk_size=1 << 14) as w:
            state = w.add_topic("/avc/state", "sensor_msgs/msg/JointState")
            command = w.add_topic("/avc/force_command", "geometry_msgs/msg/WrenchStamped")
            for k in range(i * n // files, (i + 1) * n // files):
                log = 1_000_000_000 + k * H_NS
                w.write(state, log, _state(k))
                w.write(command, log + 100_000, _command(k))
                written += [("/avc/state", log, _state(k)), ("/avc/force_command", log + 100_000, _command(k))]
            if i == 0:
                w.add_parameters({"plant_node": {"m1": 10.0}})
        path.mkdir(exist_ok=True)
        names.append(f"{path.name}_{i}.mcap")
        shutil.move(part / f"{part.name}.mcap", path / names[-1])
        shutil.rmtree(part)
    if metadata:
        info = bag.metadata.bagfile_information(names[0], [], 1_000_000_000, n * H_NS, None)
        info["rosbag2_bagfile_information"]["relative_file_paths"] = names
        info["rosbag2_bagfile_information"]["files"] = [{"path": name} for name in names]
        (path / "metadata.yaml").write_text(yaml.safe_dump(info))
    return written


@pytest.mark.parametrize("metadata", [True, False])
def test_a_bag_split_over_two_files_is_read_whole(tmp_path, capsys, metadata):
    """Issue 30.13: only the first file was read, without a word (avc bag info, avc analyze, replay)."""
    written = _split_bag(tmp_path / "b", metadata=metadata)
    for rec in (bag.read_recording(tmp_path / "b"), summary.read(tmp_path / "b", topics=analysis.ANALYSIS_TOPICS)):
        for topic in ("/avc/state", "/avc/force_command"):
            expected = [(log, log, data) for t, log, data in written if t == topic]
            assert rec.messages[topic] == expected, topic
        assert not rec.damage and rec.parameters() == {"plant_node": {"m1": 10.0}}
        assert [f.name for f in rec.files] == ["b_0.mcap", "b_1.mcap"]
    code, out, err = _run(capsys, "bag", "info", tmp_path / "b")
    assert code == 0 and f"messages:  {len(written)}" in out and "b_1.mcap" in out, (out, err)
    code, out, err = _run(capsys, "analyze", tmp_path / "b", "--out", tmp_path / "a", "--no-figures")
    assert code == 0, err
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["duration"] == pytest.approx(2999 * H_NS * 1e-9)


def test_a_missing_file_of_a_split_bag_is_named(tmp_path, capsys):
    written = _split_bag(tmp_path / "b", files=3)
    (tmp_path / "b" / "b_1.mcap").unlink()
    code, out, err = _run(capsys, "bag", "info", tmp_path / "b")
    assert code == 0, err
    assert f"damaged:   b_1.mcap: listed in metadata.yaml but not in {tmp_path / 'b'}" in out, out
    assert f"messages:  {len(written) * 2 // 3}" in out, out
    code, out, err = _run(capsys, "analyze", tmp_path / "b", "--out", tmp_path / "a", "--no-figures")
    assert code == 0 and "b_1.mcap: listed in metadata.yaml" in err, err


# -- 16: a FIFO, a huge value, a full disk ----------------------------------------------------------------
@pytest.mark.parametrize("where", ["bag.mcap", "bag.mcap, no metadata.yaml", "metadata.yaml", "bare"])
def test_a_fifo_for_a_bag_file_is_refused_not_read(tmp_path, capsys, where):
    """A FIFO where a bag's file should be blocked avc bag info and avc analyze forever (nothing writes to it),
    or was called missing; now it is named for what it is."""
    import os

    if where == "bare":
        target = fifo = tmp_path / "x.mcap"
    else:
        _small_bag(tmp_path / "bag", n=50)
        target, fifo = tmp_path / "bag", tmp_path / "bag" / where.split(",")[0]
        fifo.unlink()
        if "no metadata.yaml" in where:
            (tmp_path / "bag" / "metadata.yaml").unlink()
    os.mkfifo(fifo)

    def hung(signum, frame):
        raise TimeoutError(f"blocked reading the FIFO {fifo}")

    previous = signal.signal(signal.SIGALRM, hung)  # a blocked open() of the FIFO fails the test, not hangs it
    try:
        for argv in (("bag", "info", target), ("analyze", target, "--out", tmp_path / "a", "--no-figures")):
            signal.alarm(20)
            code, out, err = _run(capsys, *argv)
            signal.alarm(0)
            assert code == 2, (argv, err)
            assert err == f"avc: error: {fifo}: a FIFO, not a bag file; a bag's .mcap files are regular files\n"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("key", ["m1", "driver"])
def test_a_10_mb_bad_value_is_not_echoed_whole(tmp_path, capsys, key):
    """Issue 30.16: the error line quoted the whole 10 MB value; now its start (file, key, value) and its end
    (what was expected) are kept and the middle is counted."""
    f = tmp_path / "big.yaml"
    f.write_text(f"plant_node:\n  ros__parameters:\n    {key}: {'x' * 10**7}\n")
    code, out, err = _run(capsys, "sim", "--params-file", f, "--out", tmp_path / "o")
    assert code == 2 and len(err.splitlines()) == 1, err[:300]
    assert len(err) < 1100, len(err)
    assert err.startswith(f"avc: error: {f}: plant_node.{key} = 'xxxx"), err[:300]
    assert "characters left out]" in err
    expected = "expected a number" if key == "m1" else "no such driver (registered: sim, udp)"
    assert expected in err[-300:], err[-300:]
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def _limited(limit: int, *argv) -> subprocess.CompletedProcess:
    """``argv`` (a command line) with every file it writes limited to ``limit`` bytes (RLIMIT_FSIZE): a write
    past it fails as on a full disk (EFBIG instead of ENOSPC), at the same place in the same call."""

    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails instead of the process dying
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))

    return subprocess.run(argv, preexec_fn=limited, capture_output=True, text=True, env=env(), cwd=ROOT, timeout=120)


def _complete(path) -> bool:
    """The file at ``path`` is whole: JSON that parses, a PNG with its end chunk, an archive numpy reads."""
    import numpy as np

    data = path.read_bytes()
    if path.suffix == ".json":
        return isinstance(json.loads(data), dict)
    if path.suffix == ".png":
        return data.startswith(b"\x89PNG") and data.endswith(b"IEND\xaeB`\x82")
    if path.suffix == ".npz":
        return len(np.load(path).files) > 0
    return len(data) > 0


@pytest.mark.parametrize(
    "case, limit, failing",
    [("sim", 0, "timeseries.npz"), ("analyze", 0, "metrics.json"), ("analyze", 20_000, ".png")],
)
@pytest.mark.slow
def test_a_full_disk_leaves_no_empty_or_partial_output_behind(tmp_path, case, limit, failing):
    """Issue 30.16: a full disk left 0-byte metrics.json, timeseries.npz and PNG files behind. Now the file that
    could not be written is removed; those written before it are whole; one line, exit 2."""
    out = tmp_path / "out"
    if case == "sim":
        argv = ["sim", "--duration", "0.3", "--quiet"]
    else:
        _small_bag(tmp_path / "b", n=2000, commands=True)
        argv = ["analyze", str(tmp_path / "b")]
    r = _limited(limit, sys.executable, "-m", "avc_ros", *argv, "--out", str(out))
    errors = [line for line in r.stderr.splitlines() if line.startswith("avc: error: ")]
    assert r.returncode == 2 and len(errors) == 1 and errors == r.stderr.splitlines()[-1:], r.stderr
    assert f"{out}/" in errors[0] and failing in errors[0] and "cannot write: File too large" in errors[0], errors
    left = sorted(out.iterdir())
    assert all(_complete(f) for f in left), [(f.name, f.stat().st_size) for f in left]
    if limit:  # metrics.json fits under the limit: written whole before a figure failed
        assert [f.name for f in left] == ["metrics.json"], left


@pytest.mark.slow
@pytest.mark.parametrize("limit", [0, 300_000])
def test_a_bag_on_a_full_disk_keeps_what_was_written_and_leaves_no_empty_file(tmp_path, limit):
    """The bag writer (the recorder's, avc bag recover's) on a full disk: with nothing of it written (limit 0)
    no 0-byte .mcap or empty directory is left; with some chunks written the file is kept and reads back
    as a recording cut short, every message in it one that was written. avc bag recover removes its copy."""
    script = (
        "import sys\n"
        "sys.path.insert(0, 'test')\n"
        "from test_bag_faults import _small_bag\n"
        "from avc_ros import bag\n"
        "try:\n"
        "    _small_bag(__import__('pathlib').Path(sys.argv[1]), n=20000)\n"
        "except bag.OutputError as e:\n"
        "    print(e)\n"
        "    sys.exit(2)\n"
    )
    r = _limited(limit, sys.executable, "-c", script, str(tmp_path / "b"))
    assert r.returncode == 2 and f"{tmp_path / 'b' / 'b.mcap'}: cannot write: File too large" in r.stdout, r
    if not limit:
        assert not (tmp_path / "b").exists(), list((tmp_path / "b").iterdir())
    else:
        rec = bag.read_recording(tmp_path / "b")
        expected = [_state(k) for k in range(len(rec.messages["/avc/state"]))]
        assert rec.truncated and 1000 < len(expected) < 20000
        assert [data for _, _, data in rec.messages["/avc/state"]] == expected
    _small_bag(tmp_path / "src", n=20000)
    r = _limited(limit, sys.executable, "-m", "avc_ros", "bag", "recover", str(tmp_path / "src"),
                 "--out", str(tmp_path / "copy"))  # fmt: skip
    assert r.returncode == 2 and r.stderr.startswith(f"avc: error: {tmp_path / 'copy' / 'copy.mcap'}: cannot write"), r
    assert not (tmp_path / "copy").exists()


# -- 5: a rogue publisher of another durability is recorded ---------------------------------------------------
def rogue_recording(tmp_path, rogue_qos: str) -> tuple[list, list, list]:
    """A recorder node; a graph-like command publisher (reliable, TRANSIENT_LOCAL) it has subscribed to; then a
    rogue publisher (``volatile``: ``create_publisher(..., 10)``; ``sensor_data``) on the same topic, both at
    100 Hz for 3 s. Returns (graph messages sent, rogue messages sent once the recorder had matched the
    rogue, messages recorded), each as CDR bytes."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.serialization import serialize_message

    from avc_ros import interfaces as ifc
    from avc_ros.nodes.messages import to_stamp, wrench
    from avc_ros.nodes.qos import publisher_qos

    out, params = tmp_path / "bag", params_file(tmp_path)
    graph_sent, rogue_sent = [], []
    with processes() as procs:
        recorder = start_node(procs, "recorder_node", params, "-p", f"output:={out}", "-p", "compression:=none",
                              log=tmp_path / "recorder.log")  # fmt: skip
        rclpy.init()
        node = rclpy.create_node("graph_and_rogue")
        try:
            graph = node.create_publisher(WrenchStamped, ifc.COMMAND_TOPIC, publisher_qos())
            end = time.monotonic() + 30
            while time.monotonic() < end and not graph.get_subscription_count():
                rclpy.spin_once(node, timeout_sec=0.05)
            assert graph.get_subscription_count(), log_tail(recorder.log)
            rogue = node.create_publisher(
                WrenchStamped, ifc.COMMAND_TOPIC, 10 if rogue_qos == "volatile" else qos_profile_sensor_data
            )
            for k in range(300):
                stamp = to_stamp(k * 0.01)
                graph_sent.append(serialize_message(wrench(stamp, 1.0 + 1e-3 * k, ifc.FORCE_FRAME)))
                graph.publish(graph_sent[-1])
                data = serialize_message(wrench(stamp, 50.0 + 1e-3 * k, ifc.FORCE_FRAME))
                if rogue.get_subscription_count() > 0:  # the recorder is the only subscriber
                    rogue_sent.append(data)
                rogue.publish(data)
                rclpy.spin_once(node, timeout_sec=0.01)
            graph.wait_for_all_acked()
            time.sleep(0.5)
        finally:
            node.destroy_node()
            rclpy.shutdown()
        recorder.send_signal(signal.SIGINT)
        assert exit_status(recorder, 20) == 0, log_tail(recorder.log)
    recorded = [data for _, _, data in bag.read_recording(out).messages[ifc.absolute(ifc.COMMAND_TOPIC)]]
    return graph_sent, rogue_sent, recorded


@pytest.mark.graph
@pytest.mark.parametrize("rogue_qos", ["volatile", "sensor_data"])
def test_a_rogue_publisher_that_appears_later_is_recorded_with_the_graphs(tmp_path, rogue_qos):
    """Issue 30.5: the recorder subscribed reliable and TRANSIENT_LOCAL to the graph's command publisher; a
    rogue that appeared later with ``create_publisher(WrenchStamped, ..., 10)`` (volatile) or the sensor-data
    profile matched nothing of it ("incompatible QoS"), so what drove the plant was not in the bag. Now every
    rogue message sent once the recorder has matched it is recorded, every graph message exactly once."""
    graph_sent, rogue_sent, recorded = rogue_recording(tmp_path, rogue_qos)
    assert sorted(d for d in recorded if d in set(graph_sent)) == sorted(graph_sent)  # each once, none lost
    assert len(rogue_sent) > 200, len(rogue_sent)  # the recorder adapts within a second
    assert set(rogue_sent) <= set(recorded), f"{len(set(rogue_sent) - set(recorded))} rogue messages missing"
    assert len(recorded) == len(set(recorded))  # no message twice (every one sent is distinct)


# -- 9: a recorder stalled past the loop's end ---------------------------------------------------------------
def recorder_stalled_past_the_end(tmp_path) -> tuple[int, dict, int, str]:
    """A 10 s lockstep avc run whose recorder is stopped (SIGSTOP) from 0.3 s after the loop connected until the
    loop's process (loop_container: plant, controller, identifier) has exited. Returns (the states missing
    from the bag: the state messages the identifier took, from its log, minus those recorded; the run's recording_gaps;
    its exit status; its stderr)."""
    import re

    from test_composed import _cleanup, _pid_of, _start_run, _wait_connected

    # 10 s (11314 states). The states recorded before the stop depend on how fast the lockstep loop runs (up to
    # ~9000 states/s), and the recorder gets up to 2000 more from the publishers' history when it resumes: at 5 s
    # a fast loop left only 1727-1988 missed (fresh clones of d9f78aa, 93beab5), under the 2000 this test is
    # about. At 10 s even 0.5 s of a 9000 states/s loop before the stop leaves more than 4800 missed.
    proc = _start_run(tmp_path, "--mode", "lockstep", "--duration", "10")
    with _cleanup(proc, tmp_path):
        _wait_connected(tmp_path, proc)
        recorder, loop = _pid_of(tmp_path, "recorder_node"), _pid_of(tmp_path, "container")
        time.sleep(0.3)
        os.kill(recorder, signal.SIGSTOP)
        try:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and os.path.exists(f"/proc/{loop}"):
                time.sleep(0.05)
            assert not os.path.exists(f"/proc/{loop}"), "the loop did not end while the recorder was stopped"
        finally:
            os.kill(recorder, signal.SIGCONT)
        _, stderr = proc.communicate(timeout=120)
    log = (tmp_path / "logs" / "loop_container.log").read_text()  # the identifier is hosted there too
    # every state message the identifier took: the samples, the lockstep retransmits of a sample whose command
    # was late (duplicate_states: a fresh clone's CI run under load had one, and the count without it was one
    # short of the recorder's) and those marked inactive
    counts = re.search(r"stopped at stage \w+: (.*)", log).group(1)
    taken = sum(
        int(re.search(rf"\b{key} (\d+)", counts).group(1)) for key in ("samples", "duplicate_states", "inactive_states")
    )
    rec = bag.read_recording(tmp_path / "bag")
    missed = taken - len(rec.messages["/avc/state"])
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    return missed, metrics.get("recording_gaps", {}), proc.returncode, stderr


@pytest.mark.graph
def test_a_recorder_stalled_past_the_loops_end_still_reports_every_lost_state(tmp_path):
    """Issue 30.9: the states the stalled recorder missed went beyond the plant's 2000-sample history, and the
    plant's final diagnostics, the sent counts the recorder's gap count rests on, died with its process: the
    lost states were not reported. Now avc run also takes each node's own final counts, and the gap is exactly
    the states the identifier received (in lockstep it takes every one) minus the states in the bag."""
    missed, gaps, status, stderr = recorder_stalled_past_the_end(tmp_path)
    assert missed > 2000, missed  # beyond the publishers' history: really lost
    assert gaps.get("/avc/state") == missed, (gaps, missed)
    assert status == 3 and "WARNING: the recording misses messages" in stderr, stderr
    assert f"/avc/state {missed}" in stderr, stderr
