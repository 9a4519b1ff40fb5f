"""The fast analysis path: the summary reader, the decimated figures, the figure process (issue 15, part 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

from avc_ros import bag
from avc_ros.analysis import analyze as analysis
from avc_ros.analysis import plotting
from avc_ros.bag import summary

SHIPPED = ROOT / "bags" / "section6"


def _same(a: bag.Recording, b: bag.Recording) -> None:
    for f in ("types", "definitions", "qos", "type_hashes", "metadata", "truncated", "error"):
        assert getattr(a, f) == getattr(b, f), f
    assert a.messages.keys() == b.messages.keys()
    for topic in a.messages:
        assert a.messages[topic] == b.messages[topic], topic


def test_the_summary_reader_reads_what_the_stream_reader_reads():
    fast = summary.read_finished(SHIPPED)
    assert fast is not None
    _same(fast, bag.read_recording(SHIPPED))


def test_the_summary_reader_reads_only_the_topics_asked_for():
    topics = {"/avc/state", "/diagnostics"}
    fast = summary.read_finished(SHIPPED, topics)
    assert set(fast.types) == topics
    _same(fast, bag.read_recording(SHIPPED, topics))


def _writer_bag(path: Path, n: int, compression: str = "zstd") -> None:
    w = bag.BagWriter(path, compression, chunk_size=1 << 12)
    state = w.add_topic("/avc/state", "sensor_msgs/msg/JointState")
    other = w.add_topic("/extra", "std_msgs/msg/Float64MultiArray")
    from avc_ros.core.state import CartState
    from avc_ros.nodes import messages

    for k in range(n):
        sec, nsec = messages.stamp_of_ns(k * 884_000)
        w.write(state, 1_000_000_000 + k * 884_000, messages.encode_state(sec, nsec, CartState(1e-3 * k, 0, 0, 0), 0))
        if k % 3 == 0:
            w.write(other, 1_000_000_001 + k * 884_000, bytes(range(k % 200)))
    w.close()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_the_summary_reader_handles_every_compression_the_writer_offers(tmp_path, compression):
    _writer_bag(tmp_path / "b", 2000, compression)
    fast = summary.read_finished(tmp_path / "b")
    assert fast is not None and len(fast.messages["/avc/state"]) == 2000
    _same(fast, bag.read_recording(tmp_path / "b"))


def test_a_file_cut_short_falls_back_to_the_stream_reader(tmp_path):
    _writer_bag(tmp_path / "b", 2000)
    data = (tmp_path / "b" / "b.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert summary.read_finished(cut) is None  # no summary: not this reader's job
    rec = summary.read(cut)
    assert rec.truncated and 0 < len(rec.messages["/avc/state"]) < 2000
    _same(rec, bag.read_recording(cut))


def test_a_damaged_chunk_falls_back_to_the_stream_reader(tmp_path):
    _writer_bag(tmp_path / "b", 2000, "none")
    f = tmp_path / "b" / "b.mcap"
    data = bytearray(f.read_bytes())
    at = data.find(b"primary_cart", len(data) // 3)
    # the message record's length (1 byte after its opcode; the CDR starts 31 bytes in, the name 28 bytes later)
    length = at - 28 - 31 + 1
    assert data[length - 1] == 0x05
    data[length : length + 8] = b"\xff" * 8  # points past the chunk's end
    f.write_bytes(bytes(data))
    assert summary.read_finished(tmp_path / "b") is None


# -- decimation ------------------------------------------------------------------------------------------------
def test_decimation_keeps_each_columns_first_last_minimum_and_maximum():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0, 20, 50_000))
    y = np.sin(3 * t) + rng.normal(0, 0.3, t.size)
    y[[100, 30_000]] = [9.0, -9.0]  # single-sample spikes must survive
    td, yd = plotting.decimate(t, y, 500)
    assert len(td) <= 4 * 500 and np.all(np.diff(td) >= 0)
    assert 9.0 in yd and -9.0 in yd
    cols = np.minimum(((t - t[0]) * (500 / (t[-1] - t[0]))).astype(int), 499)
    dcols = np.minimum(((td - t[0]) * (500 / (t[-1] - t[0]))).astype(int), 499)
    for c in (0, 17, 250, 499):
        full, kept = y[cols == c], yd[dcols == c]
        assert kept.min() == full.min() and kept.max() == full.max()
        assert kept[0] == full[0] and kept[-1] == full[-1]


def test_decimation_keeps_the_gaps_of_nan_and_leaves_short_series_alone():
    t = np.linspace(0, 1, 10_000)
    y = np.cos(t)
    y[4000:5000] = np.nan
    td, yd = plotting.decimate(t, y, 100)
    assert np.isnan(yd).sum() >= 1 and td[np.isnan(yd)][0] == t[4000]
    assert np.all(np.isfinite(yd[td < t[4000]])) and np.all(np.isfinite(yd[td > t[4999]]))
    short_t, short_y = plotting.decimate(t[:300], y[:300], 100)
    assert len(short_t) == 300


def _raster(t, y) -> np.ndarray:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 2))
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1)
    ax.set_axis_off()
    plotting._plot(ax, t, y, lw=1.0) if y is not None else None
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(-2, 2)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    plt.close(fig)
    return img


def test_a_decimated_line_draws_like_the_full_one():
    """The figure of the 20 s section 6 x1 as drawn (decimated) against the full series drawn as it is."""
    import matplotlib.pyplot as plt

    t = np.arange(22_625) * 0.000884
    y = np.sin(12 * t) * np.exp(-t / 8) + 0.3 * np.sin(200 * t)
    decimated = _raster(t, y)
    fig, ax = plt.subplots(figsize=(5, 2))
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1)
    ax.set_axis_off()
    ax.plot(t, y, lw=1.0)
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(-2, 2)
    fig.canvas.draw()
    full = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    plt.close(fig)
    differ = np.abs(decimated - full).max(axis=2) > 64
    assert differ.mean() < 0.02, f"{differ.mean():.2%} of the pixels differ"  # measured 0.82 %; a stride 13.9 %


# -- the figure process ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_analyze_draws_the_three_figures_in_the_other_process(tmp_path):
    metrics, written, _warnings = analysis.analyze(SHIPPED, tmp_path)
    assert written == ["metrics.json", "fig4.png", "identification_error.png", "latency.png"]
    for name in written[1:]:
        assert (tmp_path / name).stat().st_size > 10_000
    assert metrics["attenuation_db"] > 75


@pytest.mark.slow
def test_an_error_while_drawing_is_raised_by_analyze(tmp_path):
    (tmp_path / "fig4.png").mkdir()  # savefig cannot write a file where a directory is
    # raised in the child, translated to the one-line output error (exit 2), raised again here
    with pytest.raises(bag.OutputError, match="fig4.png: cannot write: Is a directory"):
        analysis.analyze(SHIPPED, tmp_path)


# -- the CDR reader (no rosbags on the analysis path) ----------------------------------------------------------
_NESTED = {
    "header": "std_msgs/msg/Header",
    "stamp": "builtin_interfaces/msg/Time",
    "wrench": "geometry_msgs/msg/Wrench",
    "force": "geometry_msgs/msg/Vector3",
    "torque": "geometry_msgs/msg/Vector3",
    "layout": "std_msgs/msg/MultiArrayLayout",
}


def _random_message(ts, msgtype: str, rng):
    """A message of ``msgtype`` with random values, strings and sequence lengths (rosbags classes)."""
    import dataclasses

    cls = ts.types[msgtype]
    values = {}
    for f in dataclasses.fields(cls):
        if f.name == "__msgtype__" or f.name.isupper():  # constants
            continue
        if f.name in ("position", "velocity", "effort", "data"):
            values[f.name] = rng.normal(size=int(rng.integers(0, 6)))
        elif f.name == "name" and msgtype == "sensor_msgs/msg/JointState":
            values[f.name] = [f"j{i}-é" for i in range(int(rng.integers(0, 4)))]
        elif f.name in ("frame_id", "label", "name", "message", "hardware_id", "key", "value"):
            values[f.name] = "x" * int(rng.integers(0, 9))
        elif f.name == "sec":
            values[f.name] = int(rng.integers(-(2**31), 2**31))
        elif f.name in ("nanosec", "size", "stride", "data_offset"):
            values[f.name] = int(rng.integers(0, 2**32))
        elif f.name == "level":
            values[f.name] = int(rng.integers(0, 4))
        elif f.name in ("x", "y", "z"):
            values[f.name] = float(rng.normal())
        elif f.name in ("dim", "status", "values"):
            item = {"dim": "std_msgs/msg/MultiArrayDimension", "status": "diagnostic_msgs/msg/DiagnosticStatus",
                    "values": "diagnostic_msgs/msg/KeyValue"}[f.name]  # fmt: skip
            values[f.name] = [_random_message(ts, item, rng) for _ in range(int(rng.integers(0, 3)))]
        else:
            values[f.name] = _random_message(ts, _NESTED[f.name], rng)
    return cls(**values)


def _same_fields(ours, theirs, path="") -> None:
    import dataclasses

    if dataclasses.is_dataclass(theirs):
        for f in dataclasses.fields(theirs):
            if f.name != "__msgtype__" and not f.name.isupper():
                _same_fields(getattr(ours, f.name), getattr(theirs, f.name), f"{path}.{f.name}")
    elif isinstance(theirs, (list, tuple, np.ndarray)):
        assert len(ours) == len(theirs), path
        for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):
            _same_fields(a, b, f"{path}[{i}]")
    else:
        assert type(ours) is type(theirs.item() if isinstance(theirs, np.generic) else theirs), path
        assert ours == theirs, path


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize(
    "msgtype",
    [
        "sensor_msgs/msg/JointState",
        "geometry_msgs/msg/WrenchStamped",
        "std_msgs/msg/Float64MultiArray",
        "diagnostic_msgs/msg/DiagnosticArray",
    ],  # fmt: skip
)
def test_the_cdr_reader_reads_what_rosbags_reads(msgtype, little_endian):
    import struct

    from avc_ros.bag import cdr

    ts = bag.typestore()
    rng = np.random.default_rng(7)
    for _ in range(200):
        data = bytes(ts.serialize_cdr(_random_message(ts, msgtype, rng), msgtype, little_endian=little_endian))
        offsets: dict[str, int] = {}
        ours = cdr.walk(msgtype, data, offsets)
        assert ours is not None
        theirs = ts.deserialize_cdr(data, msgtype)
        _same_fields(ours, theirs)
        order = "<" if little_endian else ">"
        for p, at in offsets.items():  # every float64, where it is
            assert struct.unpack_from(order + "d", data, at)[0] == bag.field_value(theirs, p), p


def _sentinel_offsets(ts, msgtype: str, data: bytes) -> dict[str, int]:
    """A second method for the float64 offsets: re-encode the message through rosbags with a distinct sentinel in
    each float64 field and find each sentinel's bytes."""
    import dataclasses
    import struct

    leaves: dict[str, float] = {}

    def substitute(obj, path: str):
        if isinstance(obj, float):
            leaves[path] = -(1.0 + len(leaves) * 2.0**-20) * 2.0**-1000
            return leaves[path]
        if isinstance(obj, np.ndarray) and obj.dtype == np.float64:
            return np.array([substitute(float(x), f"{path}[{i}]") for i, x in enumerate(obj)])
        if isinstance(obj, list):
            return [substitute(x, f"{path}[{i}]") for i, x in enumerate(obj)]
        if dataclasses.is_dataclass(obj):
            changes = {f.name: substitute(getattr(obj, f.name), f"{path}.{f.name}" if path else f.name)
                       for f in dataclasses.fields(obj)}  # fmt: skip
            return dataclasses.replace(obj, **changes)
        return obj

    proto = bytes(ts.serialize_cdr(substitute(ts.deserialize_cdr(data, msgtype), ""), msgtype))
    assert len(proto) == len(data)
    return {p: proto.find(struct.pack("<d", v)) for p, v in leaves.items()}


_NUMPY = {"float64": np.float64, "float32": np.float32, "uint8": np.uint8, "int8": np.int8, "uint16": np.uint16,
          "int16": np.int16, "uint32": np.uint32, "int32": np.int32, "uint64": np.uint64,
          "int64": np.int64}  # fmt: skip


def _random_any(ts, msgtype: str, rng):
    """A message of any type from rosbags' definitions with random values, strings and sequence lengths."""
    from rosbags.typesys.base import Nodetype

    def scalar(base):
        if base == "string":
            return "s" * int(rng.integers(0, 7))
        if base == "bool":
            return bool(rng.integers(0, 2))
        if base in ("float64", "float32"):
            return float(np.float32(rng.normal())) if base == "float32" else float(rng.normal())
        info = np.iinfo(_NUMPY.get(base, np.uint8))
        return int(rng.integers(max(info.min, -1000), min(info.max, 1000)))

    def value(node):
        kind, spec = node
        if kind == Nodetype.BASE:
            return scalar(spec[0])
        if kind == Nodetype.NAME:
            return _random_any(ts, spec, rng)
        (inner_kind, inner), n = spec
        n = n if kind == Nodetype.ARRAY else int(rng.integers(0, 4))
        if inner_kind == Nodetype.BASE and inner[0] in _NUMPY:
            return np.array([scalar(inner[0]) for _ in range(n)], dtype=_NUMPY[inner[0]])
        return [value((inner_kind, inner)) for _ in range(n)]

    fields = ts.fielddefs[msgtype][1]
    return ts.types[msgtype](**{name: value(node) for name, node in fields})


#: types outside cdr.TYPES whose floats are all float64 (the sentinel method cannot tell a float32): fixed arrays,
#: int8, uint8 and uint16 fields, nested messages
FOREIGN = ("sensor_msgs/msg/Imu", "geometry_msgs/msg/PoseWithCovarianceStamped", "sensor_msgs/msg/NavSatFix")


def test_the_layout_finds_the_float64_fields_a_rosbags_re_encoding_finds():
    """The one layout reader (bag.cdr.layout), on every topic of the shipped bag (the graph's types, no rosbags) and
    on random messages of types it reads from rosbags' definitions (fixed arrays, float32, bool, nested sequences),
    puts every float64 where a sentinel re-encoding through rosbags finds it."""
    import struct

    from avc_ros.bag import cdr

    ts = bag.typestore()
    rec = summary.read(SHIPPED)
    for topic, rows in rec.messages.items():
        data = rows[len(rows) // 2][2]
        lay = cdr.layout(rec.types[topic], data)
        assert lay is not None and lay.float64 == _sentinel_offsets(ts, rec.types[topic], data), topic
    rng = np.random.default_rng(11)
    for msgtype in FOREIGN:
        assert cdr.layout(msgtype, b"\x00\x01\x00\x00") is None  # not in TYPES: only with rosbags' definitions
        for _ in range(5):
            data = bytes(ts.serialize_cdr(_random_any(ts, msgtype, rng), msgtype))
            lay = cdr.layout(msgtype, data, cdr.rosbags_definitions)
            assert lay is not None and lay.float64 == _sentinel_offsets(ts, msgtype, data), msgtype
    codes = {"float32": "f", "float64": "d", "uint8": "B", "int8": "b", "uint16": "H", "int32": "i", "uint32": "I",
             "bool": "?"}  # fmt: skip
    for msgtype in (*FOREIGN, "sensor_msgs/msg/BatteryState"):  # every primitive where rosbags decodes it
        msg = _random_any(ts, msgtype, rng)
        data = bytes(ts.serialize_cdr(msg, msgtype))
        lay = cdr.layout(msgtype, data, cdr.rosbags_definitions)
        for p, (at, kind) in lay.leaves.items():
            assert struct.unpack_from("<" + codes[kind], data, at)[0] == bag.field_value(msg, p), (msgtype, p)


def test_fixed_columns_of_a_foreign_type_equal_rosbags_and_refuse_a_changed_structure():
    from avc_ros.bag import cdr
    from avc_ros.bag.columns import field_value, fixed_columns

    ts = bag.typestore()
    msgtype = "sensor_msgs/msg/Imu"
    rng = np.random.default_rng(5)
    msgs = [_random_any(ts, msgtype, rng) for _ in range(20)]
    for m in msgs:
        m.header.frame_id = "imu_link"
    datas = [bytes(ts.serialize_cdr(m, msgtype)) for m in msgs]
    paths = ["orientation.w", "orientation_covariance[8]", "angular_velocity.z", "linear_acceleration.x"]
    cols = fixed_columns(msgtype, datas, paths)
    assert cols is not None
    for p in paths:
        assert cols[p].tolist() == [field_value(m, p) for m in msgs], p
    lay = cdr.layout(msgtype, datas[0], cdr.rosbags_definitions)
    assert (12, 16) in [(a, min(b, 16)) for a, b in lay.fixed()]  # the frame_id's length is structure
    msgs[3].header.frame_id = "imu_lonk"  # same length, other characters: not one shape any more
    assert fixed_columns(msgtype, [bytes(ts.serialize_cdr(m, msgtype)) for m in msgs], paths) is None


def test_the_cdr_reader_refuses_what_is_not_such_a_message():
    from avc_ros.bag import cdr

    ts = bag.typestore()
    msgtype = "sensor_msgs/msg/JointState"
    data = bytes(ts.serialize_cdr(_random_message(ts, msgtype, np.random.default_rng(3)), msgtype))
    assert cdr.walk(msgtype, data) is not None
    assert cdr.walk("sensor_msgs/msg/Imu", data) is None  # a type it does not know: rosbags decides
    assert cdr.walk(msgtype, data[:-9]) is None  # cut short
    assert cdr.walk(msgtype, data + bytes(8)) is None  # more than padding after the last field
    assert cdr.walk(msgtype, b"\x00\x02" + data[2:]) is None  # not classic CDR
    huge = bytearray(data)  # the frame_id's length follows the stamp (4 + 8 bytes in)
    huge[12:16] = (2**31).to_bytes(4, "little")
    assert cdr.walk(msgtype, bytes(huge)) is None  # a count past the message's end
    no_nul = bytearray(data)
    no_nul[16 + int.from_bytes(data[12:16], "little") - 1] = ord("x")
    assert cdr.walk(msgtype, bytes(no_nul)) is None  # a string without its NUL


@pytest.mark.slow
def test_analyze_imports_neither_rosbags_nor_rclpy_nor_scipy(tmp_path):
    """rosbags' type store costs 0.2 s to build; the analysis reads the graph's types without it."""
    import subprocess
    import sys

    code = (
        "import sys; from avc_ros.app import cli; cli.main(['analyze', sys.argv[1], '--out', sys.argv[2]]); "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'rosbags', 'rclpy', 'scipy', 'matplotlib'}))"
    )
    r = subprocess.run([sys.executable, "-c", code, str(SHIPPED), str(tmp_path)], capture_output=True, text=True,
                       cwd=ROOT, check=True)  # fmt: skip
    assert r.stdout.splitlines()[-1] == "[]"


def _jobs(tmp_path):
    rec = summary.read(SHIPPED, topics=analysis.ANALYSIS_TOPICS)
    cfg, _ = analysis.config_of(rec)
    return analysis.figure_jobs(rec, analysis.load_series(rec), cfg, tmp_path, "section6")


@pytest.mark.slow
@pytest.mark.parametrize("fork", [True, False], ids=["forked", "spawned"])
def test_submitting_the_figures_does_not_wait_for_the_child_to_read_them(tmp_path, fork):
    """The jobs (2 MB) do not fit in the pipe; the child reads them only once matplotlib is imported. The
    parent goes on with the metrics meanwhile (it blocked in the write before)."""
    import signal
    import threading

    jobs = _jobs(tmp_path)
    drawer = analysis.FigureProcess(fork)
    try:
        drawer.proc.send_signal(signal.SIGSTOP)  # a child that reads nothing yet
        submit = threading.Thread(target=drawer.submit, args=(jobs,), daemon=True)
        submit.start()
        submit.join(timeout=20)
        returned = not submit.is_alive()
        drawer.proc.send_signal(signal.SIGCONT)
        assert returned, "submit waited for the child to read"
        drawer.wait()
    finally:
        if drawer.proc is not None:
            drawer.proc.send_signal(signal.SIGCONT)
        drawer.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig4.png", "identification_error.png", "latency.png"]


@pytest.mark.slow
@pytest.mark.parametrize("fork", [True, False], ids=["forked", "spawned"])
def test_a_figure_process_that_died_leaves_the_figures_to_the_parent(tmp_path, fork):
    jobs = _jobs(tmp_path)
    drawer = analysis.FigureProcess(fork)
    drawer.proc.kill()
    drawer.proc.wait()
    drawer.submit(jobs)
    drawer.wait()
    drawer.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig4.png", "identification_error.png", "latency.png"]


@pytest.mark.slow
def test_a_forked_figure_process_draws_what_a_new_interpreter_draws(tmp_path):
    """The fork (numpy imported, no interpreter to start) against ``python -m avc_ros.analysis.plot_worker``: the same
    pixels; and an error while drawing reaches the parent from either."""
    from matplotlib.image import imread

    from avc_ros.analysis import plot_worker

    for fork in (True, False):
        out = tmp_path / str(fork)
        out.mkdir()
        drawer = analysis.FigureProcess(fork)
        assert isinstance(drawer.proc, plot_worker.Forked) == fork
        drawer.submit(_jobs(out))
        drawer.wait()
        drawer.close()
        (out / "blocked.png").mkdir()
        drawer = analysis.FigureProcess(fork)
        drawer.submit([("figure4", (*_jobs(out)[0][1][:1], out / "blocked.png", 12.0, 2.0), {})])
        with pytest.raises(bag.OutputError, match="blocked.png: cannot write: Is a directory"):
            drawer.wait()
        drawer.close()
    for name in ("fig4.png", "identification_error.png", "latency.png"):
        forked, spawned = (imread(tmp_path / d / name) for d in ("True", "False"))
        assert np.array_equal(forked, spawned), name


def _pid_job(path):
    import os

    Path(path).write_text(str(os.getpid()))


def _fails(message):
    raise ValueError(message)


@pytest.mark.slow
def test_the_figure_process_shares_the_jobs_with_a_fork_of_itself(tmp_path, monkeypatch):
    """The first job where it is, the others in a fork that has matplotlib imported already; an error of the
    first job comes first; a fork that dies leaves its jobs to the figure process."""
    import os

    from avc_ros.analysis import plot_worker

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs two cores")
    # pytest may have loaded rclpy for another test (then no fork by default); these jobs touch no ROS
    monkeypatch.setattr(plot_worker, "can_fork", lambda: True)
    monkeypatch.setattr(plotting, "pid_job", _pid_job, raising=False)
    monkeypatch.setattr(plotting, "fails", _fails, raising=False)
    files = [tmp_path / f"{i}.txt" for i in range(3)]
    assert plot_worker.draw_shared([("pid_job", (f,), {}) for f in files]) is None
    pids = [int(f.read_text()) for f in files]
    assert pids[0] == os.getpid() and pids[1] == pids[2] != os.getpid()

    first = plot_worker.draw_shared([("fails", ("first",), {}), ("fails", ("second",), {})])
    assert isinstance(first, ValueError) and str(first) == "first"
    second = plot_worker.draw_shared([("pid_job", (files[0],), {}), ("fails", ("second",), {})])
    assert isinstance(second, ValueError) and str(second) == "second"

    here = os.getpid()
    monkeypatch.setattr(plotting, "dies_in_a_fork", lambda p: os._exit(3) if os.getpid() != here else _pid_job(p),
                        raising=False)  # fmt: skip
    assert plot_worker.draw_shared([("pid_job", (files[0],), {}), ("dies_in_a_fork", (files[1],), {})]) is None
    assert int(files[1].read_text()) == here


def test_a_process_with_another_thread_or_ros_does_not_fork():
    import sys
    import threading

    from avc_ros.analysis import plot_worker

    if "rclpy" in sys.modules:
        assert not plot_worker.can_fork()
        return
    assert plot_worker.can_fork() == sys.platform.startswith("linux")
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert not plot_worker.can_fork()
    finally:
        stop.set()
        other.join()


# -- log axes without mathtext ---------------------------------------------------------------------------------
def test_log_labels_are_matplotlibs_own_as_plain_text():
    from matplotlib.ticker import LogFormatterSciNotation

    plain, theirs = plotting._PlainLogFormatter(10.0), LogFormatterSciNotation(10.0)
    expected = {1e-16: "10⁻¹⁶", 1e-5: "10⁻⁵", 0.2: "2×10⁻¹", 1.0: "10⁰", 10.0: "10¹", 2e3: "2×10³", 1e12: "10¹²"}
    for x, label in expected.items():
        assert plain(x) == label, (x, theirs(x))
    # the same ticks get a label as with matplotlib's formatter, on both axes of a drawn log-log plot
    figs = []
    for plain_labels in (False, True):
        fig, ax = plotting._subplots(figsize=(7, 4))
        ax.hist(np.geomspace(0.03, 130, 500), bins=np.geomspace(0.03, 130, 50))
        ax.set_xscale("log")
        ax.set_yscale("log")
        if plain_labels:
            plotting._plain_log_labels(ax.xaxis)
            plotting._plain_log_labels(ax.yaxis)
        fig.canvas.draw()
        figs.append([
            [(t.get_loc(), bool(t.label1.get_text())) for t in axis.get_major_ticks() + axis.get_minor_ticks()]
            for axis in (ax.xaxis, ax.yaxis)
        ])  # fmt: skip
    assert figs[0] == figs[1]
    assert any(labelled for axis in figs[1] for _, labelled in axis)


def test_the_figures_are_drawn_without_the_mathtext_parser(tmp_path, monkeypatch):
    """mathtext's parser costs 0.1-0.2 s in a fresh process; the log axes' labels were its only use."""
    from matplotlib import mathtext

    calls = []
    parse = mathtext.MathTextParser.parse
    monkeypatch.setattr(
        mathtext.MathTextParser, "parse", lambda self, s, *a, **k: calls.append(s) or parse(self, s, *a, **k)
    )
    for name, args, kwargs in _jobs(tmp_path):
        getattr(plotting, name)(*args, **kwargs)
    assert calls == []


def test_the_table_rendered_while_drawing_is_the_printed_one(capsys):
    from avc_ros.app import cli

    metrics = {"omega_rel_err": {"0.1": 1.04e-10, "end": 7.4e-11}, "faults": [], "bag": "b", "x": None}
    cli.print_table("avc analyze: b", metrics)
    assert cli.render_table("avc analyze: b", metrics) == capsys.readouterr().out


def _recorded_latency_by_loop(rec) -> np.ndarray:
    """recorded_latency as it was written first: one pass over the messages."""
    state_type, command_type = rec.types[analysis.STATE], rec.types[analysis.COMMAND]
    seen: dict[int, int] = {}
    for log, _, data in analysis.loop_states(rec):
        seen.setdefault(bag.source_time_ns(state_type, data), log)
    seen.pop(None, None)
    out, done = [], set()
    for log, _, data in rec.messages[analysis.COMMAND]:
        stamp = bag.source_time_ns(command_type, data)
        if stamp in seen and stamp not in done:
            done.add(stamp)
            out.append((log - seen[stamp]) * 1e-9)
    return np.array(out)


def _stamped(stamp_ns: int, little: bool, rest: bytes = b"") -> bytes:
    import struct

    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return (
        (b"\x00\x01" if little else b"\x00\x00")
        + b"\x00\x00"
        + struct.pack("<iI" if little else ">iI", sec, nsec)
        + rest
    )


def test_the_recorded_latency_is_the_one_pass_result(tmp_path):
    """Retried and inactive states, repeated and unanswered commands, commands for no state, both byte orders,
    messages too short for a stamp, empty topics: the vectorized latency equals the loop's, float for float."""
    from avc_ros import interfaces as ifc

    rng = np.random.default_rng(5)
    rec = summary.read(SHIPPED, topics=analysis.ANALYSIS_TOPICS)
    assert np.array_equal(analysis.recorded_latency(rec), _recorded_latency_by_loop(rec))
    inactive = {little: ifc._INACTIVE_FRAME_CDR[little] for little in (True, False)}
    for n_state, n_command in ((300, 400), (1, 5), (0, 10), (10, 0), (0, 0)):
        fake = bag.Recording(tmp_path, tmp_path / "x.mcap")
        fake.types = {analysis.STATE: ifc.STATE_TYPE, analysis.COMMAND: ifc.WRENCH_TYPE}
        stamps = 1_700_000_000_000_000_000 + rng.integers(-5, 50, n_state) * 884_000  # repeats: lockstep retries
        log = np.sort(1_700_000_000_000_000_000 + rng.integers(0, 50 * 884_000, n_state))
        little = rng.random(n_state) < 0.8
        mark = rng.random(n_state) < 0.1  # not actuating
        fake.messages[analysis.STATE] = [
            (int(t), 0, _stamped(s, bool(le), inactive[bool(le)] if m else b"\x05\x00\x00\x00plant\x00"))
            for t, s, le, m in zip(log, stamps, little, mark, strict=True)
        ]
        cstamps = 1_700_000_000_000_000_000 + rng.integers(-5, 60, n_command) * 884_000  # some with no state
        clog = np.sort(1_700_000_000_000_000_000 + rng.integers(-(10**5), 60 * 884_000, n_command))
        fake.messages[analysis.COMMAND] = [
            (int(t), 0, _stamped(s, bool(rng.random() < 0.8))[: 12 if rng.random() < 0.95 else 8])
            for t, s in zip(clog, cstamps, strict=True)
        ]
        got, want = analysis.recorded_latency(fake), _recorded_latency_by_loop(fake)
        assert got.shape == want.shape and np.array_equal(got, want), (n_state, n_command)
        assert n_command < 100 or 0 < len(got) < n_command


def test_the_vectorized_reference_is_evaluate_float_for_float():
    from avc_ros.core.trajectory import BezierTrajectory

    traj = BezierTrajectory(0.01, 5.0, 10.0)
    t = np.concatenate([np.arange(22_625) * 0.000884, np.random.default_rng(2).uniform(-1, 12, 5000),
                        [5.0, 10.0, np.nextafter(5.0, 0), np.nextafter(10.0, 11)]])  # fmt: skip
    want = np.array([traj.evaluate(float(x))[0] for x in t])
    assert np.array_equal(traj.positions(t).view(np.int64), want.view(np.int64))


def test_the_plants_statistics_and_latency_read_without_rosbags_are_rosbags_values(tmp_path, monkeypatch):
    from avc_ros import interfaces as ifc

    ts = bag.typestore()
    rec = summary.read(SHIPPED, topics=analysis.ANALYSIS_TOPICS)
    msg = ts.types[ifc.ESTIMATE_TYPE]
    layout = ts.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    rng = np.random.default_rng(9)
    width = len(ifc.LATENCY_FIELDS)
    rec.types[analysis.LATENCY] = ifc.ESTIMATE_TYPE
    rec.messages[analysis.LATENCY] = [
        (
            k,
            k,
            bytes(ts.serialize_cdr(msg(layout=layout, data=rng.normal(size=width * (1 + k % 3))), ifc.ESTIMATE_TYPE)),
        )
        for k in range(50)
    ]
    ours = analysis.plant_statistics(rec), analysis.plant_latency(rec)
    assert ours[0] and len(ours[1]) == sum(1 + k % 3 for k in range(50))
    monkeypatch.setattr(analysis, "decoded", lambda rec, topic: rec.decode(topic))  # rosbags
    theirs = analysis.plant_statistics(rec), analysis.plant_latency(rec)
    assert ours[0] == theirs[0] and np.array_equal(ours[1], theirs[1])
