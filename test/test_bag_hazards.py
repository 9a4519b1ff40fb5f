"""Issue 30, defects 3, 5, 9, 13 and 16: bags and the recorder.

A damaged chunk in the analysis path (3), a rogue publisher of another durability (5), a stalled
recorder (9), a bag split over several files (13), a FIFO for a bag, a huge bad value, a full disk (16).
Each test reproduces the defect as reported and checks the repaired behaviour against an expectation of
its own (the bytes written, the messages published).
"""

from __future__ import annotations

import json
import zlib

import pytest
from test_bag_faults import _chunks, _run, _small_bag

from avc_ros import analysis, bag, bagscan
from avc_ros.bag import records


# -- 3: the analysis path checks each chunk's CRC -----------------------------------------------------------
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
        if len(out) == size and zlib.crc32(out) != crc and bagscan._messages(out, {}):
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
    rec = bagscan.read(tmp_path / "b", topics=analysis.ANALYSIS_TOPICS)
    for topic in ("/avc/state", "/avc/force_command"):
        assert rec.messages[topic] == kept[topic], topic  # exactly the good chunks' messages, byte for byte
    assert [d.reason for d in rec.damage] == [f"chunk at byte {victim.chunk_start_offset}: chunk CRC mismatch "
                                              "(its bytes are damaged)"]  # fmt: skip
    code, out, err = _run(capsys, "analyze", tmp_path / "b", "--out", tmp_path / "a", "--no-figures")
    assert code == 0, err
    assert "chunk CRC mismatch" in err and f"lost {lost} messages" in err, err
    metrics = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert metrics["messages_lost"] == lost
