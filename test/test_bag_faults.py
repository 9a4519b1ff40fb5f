"""Issue 13, items 14-17 and 19: hostile and damaged files, outlier stamps, full disks.

Each test reproduces one defect as it was reported (a traceback, a silent loss,
an allocation that scales with a stamp's value, exit 1 instead of 2) and checks
the repaired behaviour: one line naming the file and what is wrong with exit
status 2 for a user's file, everything readable kept and the loss reported for
a damaged one. Everything runs in-process on small bags written in tmp_path.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from avc_ros import bag
from avc_ros.analysis import analyze as analysis
from avc_ros.app.cli import main

H_NS = 884_000  # the sample period of the graph, ns


def _state(k: int, stamp_ns: int | None = None) -> bytes:
    ts = bag.typestore()
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    stamp = k * H_NS if stamp_ns is None else stamp_ns
    msg = JointState(
        Header(Time(stamp // 10**9, stamp % 10**9), ""),
        ["primary_cart", "absorber_cart"],
        np.array([1e-3 * np.sin(k * 1e-2), -1e-3 * k]),
        np.array([0.5, -0.5]),
        np.array([0.0, float(k)]),
    )
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def _command(k: int) -> bytes:
    ts = bag.typestore()
    W, Header, Time = (ts.types[n] for n in ("geometry_msgs/msg/WrenchStamped", "std_msgs/msg/Header",
                                            "builtin_interfaces/msg/Time"))  # fmt: skip
    V, Wrench = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Wrench"]
    stamp = k * H_NS
    msg = W(Header(Time(stamp // 10**9, stamp % 10**9), "primary_cart"), Wrench(V(0.1, 0, 0), V(0, 0, 0)))
    return bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))


def _small_bag(path: Path, n: int = 3000, compression: str = "zstd", stamps: dict | None = None, commands=False):
    """States (and commands) in 16 KiB chunks; ``stamps`` replaces the stamps of some states (index -> ns)."""
    stamps = stamps or {}
    with bag.BagWriter(path, compression, chunk_size=1 << 14) as w:
        state = w.add_topic("/avc/state", "sensor_msgs/msg/JointState")
        command = w.add_topic("/avc/force_command", "geometry_msgs/msg/WrenchStamped") if commands else None
        for k in range(n):
            log = 1_000_000_000 + k * H_NS
            w.write(state, log, _state(k, stamps.get(k)))
            if command is not None:
                w.write(command, log + 100_000, _command(k))
        w.add_parameters({"plant_node": {"m1": 10.0}})
    return path / f"{path.name}.mcap"


def _chunks(mcap_file: Path) -> list:
    """The file's chunk indexes (offset, length, log-time range), in file order, from the mcap library."""
    from mcap.reader import make_reader

    with open(mcap_file, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


# -- 14: a bad metadata.yaml ---------------------------------------------------------------------
METADATA_CASES = {
    "binary": (bytes(range(256)) * 8, "not UTF-8 text"),
    "not yaml": (b"rosbag2_bagfile_information: [unclosed\n", "not valid YAML"),
    "a list": (b"- 1\n- 2\n", "expected a mapping with the key rosbag2_bagfile_information"),
    "scalar information": (b"rosbag2_bagfile_information: 5\n", "rosbag2_bagfile_information = 5"),
    "integer file name": (
        b"rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths: [5]\n",
        "relative_file_paths[0] = 5",
    ),
    "paths not a list": (
        b"rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths: x.mcap\n",
        "relative_file_paths = 'x.mcap'",
    ),
    "integer in files": (
        b"rosbag2_bagfile_information:\n  storage_identifier: mcap\n  files: [5]\n",
        "files[0] = 5",
    ),
    "deeply nested": (b"rosbag2_bagfile_information: " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
    "storage": (
        b"rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n  relative_file_paths: [b.db3]\n",
        "only mcap bags are supported",
    ),
}


@pytest.mark.parametrize("case", list(METADATA_CASES))
def test_a_bad_metadata_yaml_is_named_with_its_key_and_value(tmp_path, capsys, case):
    text, expected = METADATA_CASES[case]
    _small_bag(tmp_path / "b", n=50)
    (tmp_path / "b" / "metadata.yaml").write_bytes(text)
    for argv in (("bag", "info", tmp_path / "b"), ("bag", "recover", tmp_path / "b", "--out", tmp_path / "r")):
        code, out, err = _run(capsys, *argv)
        assert code == 2, (case, out, err)
        assert err.startswith(f"avc: error: {tmp_path / 'b' / 'metadata.yaml'}: ") and expected in err, (case, err)
        assert len(err.splitlines()) == 1, err


# -- 15: a damaged chunk in the middle --------------------------------------------------------------
def _lost_and_kept(whole: bag.Recording, chunk) -> tuple[list, list]:
    rows = whole.messages["/avc/state"]
    inside = [r for r in rows if chunk.message_start_time <= r[0] <= chunk.message_end_time]
    return inside, [r for r in rows if not chunk.message_start_time <= r[0] <= chunk.message_end_time]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_recover_skips_a_chunk_with_flipped_bytes_and_keeps_what_is_before_and_after(tmp_path, capsys, compression):
    f = _small_bag(tmp_path / "b", compression=compression)
    whole = bag.read_recording(tmp_path / "b")
    chunks = _chunks(f)
    middle = chunks[len(chunks) // 2]
    data = bytearray(f.read_bytes())
    at = middle.chunk_start_offset + middle.chunk_length // 2
    data[at : at + 16] = bytes(b ^ 0xFF for b in data[at : at + 16])
    f.write_bytes(bytes(data))
    lost, kept = _lost_and_kept(whole, middle)
    assert 100 < len(lost) < 300 and kept[0][0] < middle.message_start_time < kept[-1][0]
    code, out, err = _run(capsys, "bag", "recover", tmp_path / "b", "--out", tmp_path / "r")
    assert code == 0, err
    assert f"lost {len(lost)} messages (/avc/state {len(lost)})" in out and "nothing to recover" not in out, out
    got = bag.read_recording(tmp_path / "r")
    assert got.messages["/avc/state"] == kept  # everything before and after the bad chunk, byte for byte
    assert got.parameters() == {"plant_node": {"m1": 10.0}}  # written after the damage: kept too
    # the recovered bag says what its source lost
    recovery = json.loads(got.metadata["avc_recovery"]["damage"])
    assert recovery[0]["lost"] == {"/avc/state": len(lost)}


@pytest.mark.parametrize(
    "field, offset",
    [("record length", 1), ("data length", None), ("uncompressed size", 9 + 16)],
)
def test_a_chunk_with_a_huge_length_is_reported_not_allocated(tmp_path, capsys, field, offset):
    """``bag info`` and ``bag recover`` on a chunk whose length fields say 2**40 bytes: no MemoryError.

    A wrong uncompressed size alone loses nothing: the data decompresses (to no
    more than the real size) and its CRC vouches for it; the flaw is reported.
    """
    f = _small_bag(tmp_path / "b")
    whole = bag.read_recording(tmp_path / "b")
    chunks = _chunks(f)
    middle = chunks[len(chunks) // 2]
    data = bytearray(f.read_bytes())
    start = middle.chunk_start_offset
    if offset is None:  # after start, end, size, crc and the compression name
        (clen,) = struct.unpack_from("<I", data, start + 9 + 28)
        offset = 9 + 32 + clen
    struct.pack_into("<Q", data, start + offset, 1 << 40)
    f.write_bytes(bytes(data))
    lost, kept = _lost_and_kept(whole, middle)
    if field == "uncompressed size":
        lost, kept = [], whole.messages["/avc/state"]
    code, out, err = _run(capsys, "bag", "info", tmp_path / "b")
    assert code == 0, err
    assert f"messages:  {len(kept)}" in out and "damaged:" in out and f"at byte {start}" in out, out
    assert (f"lost {len(lost)} messages" if lost else "(CRC verified); its messages are kept") in out, out
    code, out, err = _run(capsys, "bag", "recover", tmp_path / "b", "--out", tmp_path / "r")
    assert code == 0, err
    assert bag.read_recording(tmp_path / "r").messages["/avc/state"] == kept


# -- 16: a chunk with an unknown compression ---------------------------------------------------------
def test_a_chunk_with_an_unknown_compression_is_reported_with_its_messages(tmp_path, capsys):
    f = _small_bag(tmp_path / "b")
    whole = bag.read_recording(tmp_path / "b")
    middle = _chunks(f)[5]
    data = bytearray(f.read_bytes())
    name_at = middle.chunk_start_offset + 9 + 32
    assert data[name_at : name_at + 4] == b"zstd"
    data[name_at : name_at + 4] = b"zzzz"
    f.write_bytes(bytes(data))
    lost, kept = _lost_and_kept(whole, middle)
    code, out, err = _run(capsys, "bag", "recover", tmp_path / "b", "--out", tmp_path / "r")
    assert code == 0, err
    assert "is complete" not in out and "unknown compression 'zzzz'" in out, out
    assert f"lost {len(lost)} messages (/avc/state {len(lost)})" in out, out
    assert bag.read_recording(tmp_path / "r").messages["/avc/state"] == kept
    rec = bag.read_recording(tmp_path / "b")
    assert rec.messages_lost == len(lost) and not rec.truncated


def test_a_shortfall_against_the_statistics_is_reported(tmp_path):
    """Messages missing without a trace in the data section are still caught by the file's statistics."""
    f = _small_bag(tmp_path / "b")
    middle = _chunks(f)[3]
    data = bytearray(f.read_bytes())
    # the chunk becomes a private record (opcode 0x80), which every reader skips by the MCAP specification
    struct.pack_into("<B", data, middle.chunk_start_offset, 0x80)
    f.write_bytes(bytes(data))
    rec = bag.read_recording(tmp_path / "b")
    assert any("statistics count 3000 messages" in d.reason for d in rec.damage), [d.reason for d in rec.damage]
    assert rec.messages_lost == 3000 - len(rec.messages["/avc/state"])


# -- 17: an outlier stamp ------------------------------------------------------------------------------
def _guard_companion(monkeypatch):
    """Fail at once if the analysis asks for an uncontrolled companion longer than 60 s (it allocates per sample)."""
    real = analysis.simulate_closed_loop
    asked = []

    def guarded(plant, sensor, identifier, controller, trajectory, h, duration, *a, **k):
        asked.append(duration)
        assert duration < 60.0, f"the companion simulation would run {duration:.3g} s"
        return real(plant, sensor, identifier, controller, trajectory, h, duration, *a, **k)

    monkeypatch.setattr(analysis, "simulate_closed_loop", guarded)
    return asked


def test_one_outlier_stamp_is_refused_and_reported(tmp_path, capsys, monkeypatch):
    n = 2000
    _small_bag(tmp_path / "b", n=n, commands=True, stamps={1000: 10**9 * 10**9})  # one state at +1e9 s
    asked = _guard_companion(monkeypatch)
    code, out, err = _run(capsys, "analyze", tmp_path / "b", "--out", tmp_path / "a", "--no-figures")
    assert code == 0, err
    metrics = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert metrics["stamp_outliers"] == 1
    assert metrics["duration"] == pytest.approx((n - 1) * H_NS * 1e-9)
    assert "1 state" in err and "1000000000" in err, err
    assert asked and max(asked) < 2.0
    series = analysis.load_series(bag.read_recording(tmp_path / "b"))
    assert len(series["t"]) == n - 1 and series.outliers.tolist() == [10**18]


def test_allocation_does_not_scale_with_a_burst_of_far_stamps(tmp_path, capsys, monkeypatch):
    """Twenty states stamped +1e9 s in a row are not isolated outliers; the analysis still works per sample."""
    n = 2000
    far = {k: 10**18 + k * H_NS for k in range(1000, 1020)}
    _small_bag(tmp_path / "b", n=n, commands=True, stamps=far)
    asked = _guard_companion(monkeypatch)
    code, out, err = _run(capsys, "analyze", tmp_path / "b", "--out", tmp_path / "a", "--no-figures")
    assert code == 0, err
    assert asked and max(asked) <= (n - 1) * H_NS * 1e-9 + 1e-9


# -- 19: a full disk -------------------------------------------------------------------------------------
def test_a_full_disk_under_metrics_json_ends_with_exit_2(tmp_path, capsys):
    _small_bag(tmp_path / "b", n=500, commands=True)
    out = tmp_path / "a"
    out.mkdir()
    (out / "metrics.json").symlink_to("/dev/full")
    code, _, err = _run(capsys, "analyze", tmp_path / "b", "--out", out, "--no-figures")
    assert code == 2 and f"{out / 'metrics.json'}: cannot write: No space left on device" in err, err
    assert len(err.splitlines()) == 1


@pytest.mark.slow
def test_a_full_disk_under_a_figure_ends_with_exit_2(tmp_path, capsys):
    _small_bag(tmp_path / "b", n=500, commands=True)
    out = tmp_path / "a"
    out.mkdir()
    (out / "latency.png").symlink_to("/dev/full")
    code, _, err = _run(capsys, "analyze", tmp_path / "b", "--out", out)
    assert code == 2 and f"{out / 'latency.png'}: cannot write: No space left on device" in err, err


def test_a_full_disk_under_the_recovered_bag_ends_with_exit_2(tmp_path, capsys, monkeypatch):
    from avc_ros.bag import writer

    _small_bag(tmp_path / "b", n=3000)

    def full(path, mode="r", *a, **k):  # the recovered file lands on a full disk
        return open("/dev/full", mode, *a, **k) if str(path).endswith(".mcap") and "w" in mode else open(path, mode)

    monkeypatch.setattr(writer, "open", full, raising=False)
    code, _, err = _run(capsys, "bag", "recover", tmp_path / "b", "--out", tmp_path / "r")
    assert code == 2 and f"{tmp_path / 'r' / 'r.mcap'}: cannot write: No space left on device" in err, err


def test_the_writer_finishes_the_bag_when_the_block_raises(tmp_path):
    with pytest.raises(RuntimeError), bag.BagWriter(tmp_path / "b") as w:
        topic = w.add_topic("/avc/state", "sensor_msgs/msg/JointState")
        w.write(topic, 1, _state(0))
        raise RuntimeError("the recorder fails")
    rec = bag.read_recording(tmp_path / "b")
    assert not rec.truncated and (tmp_path / "b" / "metadata.yaml").is_file() and len(rec.messages["/avc/state"]) == 1
