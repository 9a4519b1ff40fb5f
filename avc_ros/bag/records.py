"""A bounded, damage-tolerant walk over the records of an MCAP file.

The mcap library's stream reader trusts every length it reads: a corrupted
record length or chunk size makes it allocate that much (MemoryError), a
corrupted chunk ends the walk with a ZstdError, and a chunk with a compression
it does not know is read as if it were uncompressed, so that its messages
vanish without a word. This walk reads the file once into memory and checks
every length against the bytes that are really there before using it; the
decompressed size of a chunk is bounded by its declared size (itself bounded by
:data:`MAX_CHUNK_SIZE`) and produced piecewise, so no allocation follows an
unchecked number. Each chunk is checked against its CRC. A damaged chunk or
record is skipped and reported as a :class:`Damage` (with the messages it held,
from the message indexes that follow it, where the file has them), and the walk
resumes at the next record it can verify. A file that ends inside a record (a
recorder killed) is *truncated*: everything before the cut is kept.
"""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
#: No chunk is decompressed to more than this, whatever its header says (the project writes 256 KiB, mcap 1 MiB).
MAX_CHUNK_SIZE = 1 << 30
_PIECE = 1 << 20  # decompress in pieces of this size

HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX = 1, 2, 3, 4, 5, 6, 7
CHUNK_INDEX, ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX = 8, 9, 10, 11, 12, 13
SUMMARY_OFFSET, DATA_END = 14, 15

_RECORD = struct.Struct("<BQ")
#: bytes before a record's body: its opcode and length
RECORD_HEADER_SIZE = _RECORD.size
_MESSAGE = struct.Struct("<HIQQ")
_CHUNK = struct.Struct("<QQQII")  # start, end, uncompressed size, uncompressed crc, compression length
_U16_U32 = struct.Struct("<HI")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
# opcodes a resynchronisation may land on: records whose layout can be verified from their own bytes
_RESYNC = re.compile(b"[\x06\x07\x0c\x0f]")


class Bad(Exception):
    """A record whose bytes are inconsistent (the message says how)."""


@dataclass
class Damage:
    """A part of the file that could not be read, and what it held where that is known."""

    offset: int  # byte offset in the file
    length: int  # bytes skipped
    reason: str
    start_ns: int | None = None  # log-time range of a lost chunk, from its header
    end_ns: int | None = None
    lost: dict[int, int] = field(default_factory=dict)  # channel id -> messages lost (from the message indexes)
    kept: bool = False  # a flaw that lost nothing (the chunk's CRC vouches for its content)

    @property
    def messages_lost(self) -> int:
        return sum(self.lost.values())


@dataclass
class Scan:
    """What a walk found: records by kind, messages by channel id in file order, and the damage."""

    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)  # id -> (name, encoding, data)
    channels: dict[int, tuple[str, str, int, dict]] = field(default_factory=dict)  # id -> topic, enc, schema, meta
    rows: dict[int, list] = field(default_factory=dict)  # channel id -> [(log ns, publish ns, data)]
    metadata: list[tuple[str, dict]] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    statistics: tuple[int, dict[int, int]] | None = None  # message count, per channel id (the summary's)
    truncated: bool = False
    error: str = ""


def _mcap_record(cls, body):
    """Parse ``body`` with the mcap library's record class; its reads are bounded by ``body``'s length."""
    from mcap.data_stream import ReadDataStream

    try:
        return cls.read(ReadDataStream(BytesIO(bytes(body))))
    except Exception as e:  # EndOfFile, struct.error, UnicodeDecodeError: all mean damage
        raise Bad(f"unreadable {cls.__name__} record ({type(e).__name__}: {e})") from None


def decompress(compression: str, data, size: int) -> bytes:
    """What a chunk's ``data`` decompresses to, but never more than ``min(size, MAX_CHUNK_SIZE) + 1`` bytes.

    The output is produced in pieces, so memory follows the bytes really
    produced, not the declared ``size``; the caller compares the length.
    """
    limit = min(size, MAX_CHUNK_SIZE) + 1
    if compression == "":
        return bytes(data[:limit])
    parts, got = [], 0
    if compression == "zstd":
        import zstandard

        try:
            with zstandard.ZstdDecompressor().stream_reader(bytes(data), read_across_frames=True) as r:
                while got < limit:
                    piece = r.read(min(_PIECE, limit - got))
                    if not piece:
                        break
                    parts.append(piece)
                    got += len(piece)
        except zstandard.ZstdError as e:
            raise Bad(f"zstd data is corrupt ({e})") from None
    elif compression == "lz4":
        import lz4.frame

        d = lz4.frame.LZ4FrameDecompressor()
        pending = bytes(data)
        try:
            while got < limit:
                piece = d.decompress(pending, max_length=min(_PIECE, limit - got))
                pending = b""
                parts.append(piece)
                got += len(piece)
                if d.eof or not piece:
                    break
        except (RuntimeError, ValueError) as e:
            raise Bad(f"lz4 data is corrupt ({e})") from None
    else:
        raise Bad(f"unknown compression {compression!r}")
    return b"".join(parts)


def _chunk_header(body) -> tuple[int, int, int, int, str, int]:
    """start, end, uncompressed size, crc, compression, offset of the data in ``body``; Bad if inconsistent."""
    if len(body) < _CHUNK.size + 8:
        raise Bad("chunk record too short for its header")
    start, end, size, crc, clen = _CHUNK.unpack_from(body, 0)
    at = _CHUNK.size + clen
    if at + 8 > len(body):
        raise Bad(f"chunk compression name of {clen} bytes runs past the record")
    try:
        compression = bytes(body[_CHUNK.size : at]).decode("ascii")
    except UnicodeDecodeError:
        raise Bad("chunk compression name is not text") from None
    (dlen,) = _U64.unpack_from(body, at)
    if at + 8 + dlen != len(body):
        raise Bad(f"chunk data of {dlen} bytes does not fill its record of {len(body)}")
    return start, end, size, crc, compression, at + 8


def chunk_records(body) -> tuple[bytes, str]:
    """The records of the chunk record ``body`` (after its opcode and length), decompressed and checked: its
    length against the header's uncompressed size and its bytes against the header's CRC (where it has one).

    Returns (records, note): the note is not empty when the header's size is wrong but the CRC vouches for
    the content. Raises :class:`Bad` for a chunk whose content cannot be trusted. Every reader of chunks
    (the walk here, the summary reader of ``avc analyze``) goes through this check.
    """
    _start, _end, size, crc, compression, at = _chunk_header(body)
    out = decompress(compression, body[at:], size)
    note = ""
    if len(out) != size:
        if not crc or zlib.crc32(out) != crc:
            more = "more than " if len(out) > size else ""
            raise Bad(f"chunk decompresses to {more}{len(out)} bytes, not the {size} its header says")
        note = f"chunk header says {size} bytes uncompressed; it holds {len(out)} (CRC verified)"
    elif crc and zlib.crc32(out) != crc:
        raise Bad("chunk CRC mismatch (its bytes are damaged)")
    return out, note


def chunk_messages(out: bytes, wanted: dict[int, list] | None = None, definitions: list | None = None) -> list:
    """The messages in a chunk's decompressed records ``out``: every record's length checked against the bytes
    there, :class:`Bad` for one that does not fit. The one walk over a chunk's records, for the stream walk
    and the summary reader (:mod:`.summary`).

    With ``wanted`` ({channel id: list}), each wanted channel's (log ns, publish ns, bytes) are appended to its
    list and the others skipped (returns []); without it, returns (channel id, log ns, publish ns, bytes) of
    every message. ``definitions`` (a list): (opcode, body) of each schema and channel record is appended."""
    unpack_record, unpack_head, head = _RECORD.unpack_from, _MESSAGE.unpack_from, _MESSAGE.size
    rows: list = []
    append = rows.append
    get = wanted.get if wanted is not None else None
    p, m = 0, len(out)
    while p < m:
        if m - p < _RECORD.size:
            raise Bad("chunk ends inside a record header")
        op, ln = unpack_record(out, p)
        b = p + _RECORD.size
        e = b + ln
        if e > m:
            raise Bad(f"a record of {ln} bytes runs past the end of its chunk")
        if op == MESSAGE:
            if ln < head:
                raise Bad("message record too short")
            cid, _seq, log, pub = unpack_head(out, b)
            if get is None:
                append((cid, log, pub, out[b + head : e]))
            else:
                kept = get(cid)
                if kept is not None:
                    kept.append((log, pub, out[b + head : e]))
        elif definitions is not None and (op == SCHEMA or op == CHANNEL):
            definitions.append((op, out[b:e]))
        p = e
    return rows


class _Walker:
    def __init__(self, buf: bytes):
        self.buf = buf
        self.view = memoryview(buf)
        self.scan = Scan()
        self.last_damage: Damage | None = None  # message indexes right after a damaged chunk count its losses

    # -- chunk contents -------------------------------------------------------------------------
    def chunk(self, body) -> str:
        """Keep the records of a chunk that checks out; returns a note when its header is wrong but its CRC holds."""
        out, note = chunk_records(body)
        definitions: list = []
        rows = chunk_messages(out, definitions=definitions)
        schemas, channels = {}, {}
        for op, record in definitions:
            if op == SCHEMA:
                schemas.update(self.schema(record))
            else:
                channels.update(self.channel(record))
        # the chunk is good as a whole: only now is anything of it kept
        self.scan.schemas.update(schemas)
        self.scan.channels.update(channels)
        for cid, log, pub, data in rows:
            self.scan.rows.setdefault(cid, []).append((log, pub, data))
        return note

    @staticmethod
    def schema(body) -> dict:
        from mcap.records import Schema

        s = _mcap_record(Schema, body)
        return {s.id: (s.name, s.encoding, s.data)}

    @staticmethod
    def channel(body) -> dict:
        from mcap.records import Channel

        c = _mcap_record(Channel, body)
        return {c.id: (c.topic, c.message_encoding, c.schema_id, dict(c.metadata))}

    # -- top level ------------------------------------------------------------------------------
    def record(self, op: int, body, pos: int) -> None:
        s = self.scan
        if op == CHUNK:
            note = self.chunk(body)
            if note:
                s.damage.append(Damage(pos, len(body) + _RECORD.size, f"chunk at byte {pos}: {note}", kept=True))
        elif op == MESSAGE_INDEX:
            if len(body) < _U16_U32.size:
                raise Bad("message index too short")
            cid, n = _U16_U32.unpack_from(body, 0)
            if _U16_U32.size + n != len(body) or n % 16:
                raise Bad("message index entries do not fill the record")
            if self.last_damage is not None:
                self.last_damage.lost[cid] = self.last_damage.lost.get(cid, 0) + n // 16
        elif op == MESSAGE:
            if len(body) < _MESSAGE.size:
                raise Bad("message record too short")
            cid, _seq, log, pub = _MESSAGE.unpack_from(body, 0)
            s.rows.setdefault(cid, []).append((log, pub, bytes(body[_MESSAGE.size :])))
        elif op == SCHEMA:
            s.schemas.update(self.schema(body))
        elif op == CHANNEL:
            s.channels.update(self.channel(body))
        elif op == METADATA:
            from mcap.records import Metadata

            m = _mcap_record(Metadata, body)
            s.metadata.append((m.name, dict(m.metadata)))
        elif op == STATISTICS:
            from mcap.records import Statistics

            st = _mcap_record(Statistics, body)
            s.statistics = (st.message_count, dict(st.channel_message_counts))

    def verifiable_at(self, q: int) -> bool:
        """Whether a record that checks out from its own bytes starts at ``q`` (where a walk may resume)."""
        buf, n = self.buf, len(self.buf)
        if q + _RECORD.size > n:
            return False
        op, ln = _RECORD.unpack_from(buf, q)
        b, e = q + _RECORD.size, q + _RECORD.size + ln
        if e > n:
            return False
        body = self.view[b:e]
        try:
            if op == DATA_END:
                return ln == 4
            if op == MESSAGE_INDEX:
                if ln < _U16_U32.size:
                    return False
                _, k = _U16_U32.unpack_from(body, 0)
                return k > 0 and k % 16 == 0 and k + _U16_U32.size == ln
            if op == METADATA:
                if ln < 8:
                    return False
                (k,) = _U32.unpack_from(body, 0)
                if 4 + k + 4 > ln:
                    return False
                (j,) = _U32.unpack_from(body, 4 + k)
                return 8 + k + j == ln
            if op == CHUNK:
                chunk_records(body)
                return True
        except Bad:
            return False
        return False

    def resync(self, start: int) -> int | None:
        """The first offset at or after ``start`` where a verifiable record begins, or None."""
        q = start
        while True:
            m = _RESYNC.search(self.buf, q)
            if m is None:
                return None
            if self.verifiable_at(m.start()):
                return m.start()
            q = m.start() + 1

    def damaged(self, pos: int, until: int, reason: str, op: int, body) -> None:
        d = Damage(pos, until - pos, reason)
        if op == CHUNK and body is not None and len(body) >= 16:
            start, end = struct.unpack_from("<QQ", body, 0)
            if start <= end:
                d.start_ns, d.end_ns = start, end
        self.scan.damage.append(d)
        self.last_damage = d

    def walk(self) -> Scan:
        buf, n, s = self.buf, len(self.buf), self.scan
        pos = len(MAGIC)
        while True:
            if n - pos < _RECORD.size:
                s.truncated = True
                s.error = f"the file ends {'inside a record header' if n > pos else 'without a footer'} at byte {n}"
                break
            op, ln = _RECORD.unpack_from(buf, pos)
            b = pos + _RECORD.size
            e = b + ln
            if e > n or op == 0 or 0x10 <= op < 0x80:
                q = self.resync(pos + 1)
                what = f"a record (opcode {op:#04x}) of {ln} bytes at byte {pos}"
                if q is None:
                    s.truncated = True
                    s.error = f"{what} runs past the end of the file ({n} bytes): the file is cut short"
                    break
                reason = f"{what} {'runs past the end of the file' if e > n else 'has an unknown opcode'}"
                self.damaged(pos, q, reason, op, self.view[b : min(e, n)])
                pos = q
                continue
            body = self.view[b:e]
            try:
                self.record(op, body, pos)
            except Bad as err:
                # trust the length only if a verifiable record follows (or the file ends there); else search on
                q = e if e == n or self.verifiable_at(e) else self.resync(pos + 1)
                self.damaged(pos, n if q is None else q, f"{_NAMES.get(op, op)} at byte {pos}: {err}", op, body)
                if q is None:
                    s.truncated = True
                    s.error = f"nothing readable after the damage at byte {pos}"
                    break
                pos = q
                continue
            if op != MESSAGE_INDEX:
                self.last_damage = None
            if op == FOOTER:
                if bytes(buf[e : e + len(MAGIC)]) != MAGIC:
                    s.truncated = True
                    s.error = "the file ends after its footer without the closing magic"
                break
            pos = e
        return s


_NAMES = {CHUNK: "chunk", SCHEMA: "schema", CHANNEL: "channel", MESSAGE: "message", METADATA: "metadata",
          MESSAGE_INDEX: "message index", STATISTICS: "statistics"}  # fmt: skip


def scan_file(path: Path) -> Scan:
    """Walk the MCAP file ``path``; raises ValueError when it does not begin with the MCAP magic."""
    buf = Path(path).read_bytes()
    if buf[: len(MAGIC)] != MAGIC:
        raise ValueError("not an MCAP file")
    return _Walker(buf).walk()
