"""The fast analysis path: the summary reader, the decimated figures, the figure process (issue 15, part 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

from avc_ros import analysis, bag, bagscan, plotting

SHIPPED = ROOT / "bags" / "section6"


def _same(a: bag.Recording, b: bag.Recording) -> None:
    for f in ("types", "definitions", "qos", "type_hashes", "metadata", "truncated", "error"):
        assert getattr(a, f) == getattr(b, f), f
    assert a.messages.keys() == b.messages.keys()
    for topic in a.messages:
        assert a.messages[topic] == b.messages[topic], topic


def test_the_summary_reader_reads_what_the_stream_reader_reads():
    fast = bagscan.read_finished(SHIPPED)
    assert fast is not None
    _same(fast, bag.read_recording(SHIPPED))


def test_the_summary_reader_reads_only_the_topics_asked_for():
    topics = {"/avc/state", "/diagnostics"}
    fast = bagscan.read_finished(SHIPPED, topics)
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
    fast = bagscan.read_finished(tmp_path / "b")
    assert fast is not None and len(fast.messages["/avc/state"]) == 2000
    _same(fast, bag.read_recording(tmp_path / "b"))


def test_a_file_cut_short_falls_back_to_the_stream_reader(tmp_path):
    _writer_bag(tmp_path / "b", 2000)
    data = (tmp_path / "b" / "b.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert bagscan.read_finished(cut) is None  # no summary: not this reader's job
    rec = bagscan.read(cut)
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
    assert bagscan.read_finished(tmp_path / "b") is None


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
def test_analyze_draws_the_three_figures_in_the_other_process(tmp_path):
    metrics, written, _warnings = analysis.analyze(SHIPPED, tmp_path)
    assert written == ["metrics.json", "fig4.png", "identification_error.png", "latency.png"]
    for name in written[1:]:
        assert (tmp_path / name).stat().st_size > 10_000
    assert metrics["attenuation_db"] > 75


def test_an_error_while_drawing_is_raised_by_analyze(tmp_path):
    (tmp_path / "fig4.png").mkdir()  # savefig cannot write a file where a directory is
    # raised in the child, translated to the one-line output error (exit 2), raised again here
    with pytest.raises(bag.OutputError, match="fig4.png: cannot write: Is a directory"):
        analysis.analyze(SHIPPED, tmp_path)
