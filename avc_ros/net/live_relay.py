"""The live view's front door: both Foxglove WebSocket subprotocols, and what each client was sent.

The ``foxglove-sdk`` server (0.30) accepts only the subprotocol ``foxglove.sdk.v1``
(and ``foxglove.sdk.v1.1``); it answers a client that offers only the established
``foxglove.websocket.v1`` (Lichtblick, Foxglove's ``ws-protocol`` tools, older
Foxglove Studio) with ``HTTP 400``. The two protocols are the same on the wire
(Foxglove's own statement, and what Lichtblick and Flora did to support both:
they added the new name), so :class:`SubprotocolRelay` serves the public port and
relays each connection, byte for byte, to the SDK server on a private loopback
port. Only the handshake is touched:

- a client that offers ``foxglove.sdk.v1*`` is passed on as it is;
- a client that offers ``foxglove.websocket.v1`` only gets the request's offer
  rewritten to ``foxglove.sdk.v1`` and the answer's choice rewritten back, so it
  sees the subprotocol it asked for (the ``Sec-WebSocket-Accept`` proof depends on
  the key only, not on the subprotocol);
- ``Sec-WebSocket-Extensions`` is removed from the request, so frames are never
  compressed (the SDK does not negotiate compression anyway) and the relay can
  read their headers.

The relay reads the server's frame headers (never the payloads) and counts, per
connection, the Message Data frames (binary, opcode 1) it wrote to the client:
:meth:`SubprotocolRelay.delivered` is what the clients were actually sent. It
writes to a client no faster than the client reads (it waits for the socket to
drain), so a slow client still fills the SDK's own per-client queue, which drops
and reports as before.
"""

from __future__ import annotations

import asyncio
import re
import threading
from dataclasses import dataclass

LEGACY = "foxglove.websocket.v1"
SDK = "foxglove.sdk.v1"
_REFUSAL_LIMIT = 64 * 1024  # bytes of the SDK server's refusal (its HTTP error body) passed on to the client
_CHUNK = 256 * 1024  # bytes read at once; also the longest HTTP head accepted


@dataclass
class Connection:
    """One client as the relay sees it."""

    peer: str
    subprotocol: str = ""  # the one the client got ("" until the handshake is answered)
    messages: int = 0  # Message Data frames written to the client
    open: bool = True


def _header_values(head: str, name: str) -> list[str]:
    pattern = re.compile(rf"^{name}:([^\r\n]*)", re.IGNORECASE | re.MULTILINE)
    return [v.strip() for m in pattern.finditer(head) for v in m.group(1).split(",") if v.strip()]


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """(the request head to send to the SDK server, whether the client offered only the legacy protocol)."""
    text = head.decode("latin-1")
    offers = _header_values(text, "sec-websocket-protocol")
    legacy = LEGACY in offers and not any(o.startswith(SDK) for o in offers)
    lines = [ln for ln in text.split("\r\n") if not ln.lower().startswith("sec-websocket-extensions:")]
    if legacy:
        lines = [f"Sec-WebSocket-Protocol: {SDK}" if ln.lower().startswith("sec-websocket-protocol:") else ln
                 for ln in lines]  # fmt: skip
    return "\r\n".join(lines).encode("latin-1"), legacy


def rewrite_response(head: bytes, legacy: bool) -> tuple[bytes, str]:
    """(the response head to send to the client, the subprotocol it is given)."""
    text = head.decode("latin-1")
    chosen = (_header_values(text, "sec-websocket-protocol") or [""])[0]
    if legacy and chosen == SDK:
        text = re.sub(r"(?im)^(sec-websocket-protocol:)[^\r\n]*", rf"\1 {LEGACY}", text, count=1)
        chosen = LEGACY
    return text.encode("latin-1"), chosen


class FrameCounter:
    """Counts the Message Data frames (binary frame, first payload byte 1) in a server-to-client byte stream."""

    def __init__(self):
        self.messages = 0
        self._buf = b""
        self._skip = 0  # payload bytes of the current frame still to pass

    def feed(self, data: bytes) -> None:
        if self._skip >= len(data):
            self._skip -= len(data)
            return
        buf = self._buf + data[self._skip :]
        self._skip = 0
        i, n = 0, len(buf)
        while True:
            if n - i < 2:
                break
            b0, b1 = buf[i], buf[i + 1]
            length, hdr = b1 & 0x7F, 2
            if length == 126:
                if n - i < 4:
                    break
                length, hdr = int.from_bytes(buf[i + 2 : i + 4], "big"), 4
            elif length == 127:
                if n - i < 10:
                    break
                length, hdr = int.from_bytes(buf[i + 2 : i + 10], "big"), 10
            if b1 & 0x80:  # masked (never from a server): 4 key bytes
                hdr += 4
            if n - i < hdr + (1 if length else 0):
                break
            if b0 & 0x0F == 2 and length and buf[i + hdr] == 1:
                self.messages += 1
            end = i + hdr + length
            if end > n:
                self._skip = end - n
                i = n
                break
            i = end
        self._buf = buf[i:]


class SubprotocolRelay:
    """Serves ``host:port`` and relays every connection to the SDK server at ``127.0.0.1:upstream_port``."""

    def __init__(self, host: str, port: int, upstream_port: int):
        self.upstream_port = upstream_port
        self.connections: list[Connection] = []
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._tasks: set[asyncio.Task] = set()
        self._thread = threading.Thread(target=self._run, args=(host, port), name="live-relay", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise self._error

    def _run(self, host: str, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._server = self._loop.run_until_complete(asyncio.start_server(self._serve, host, port, limit=_CHUNK))
        except BaseException as e:  # noqa: BLE001 -- handed to the constructor's caller
            self._error = e
            self._ready.set()
            return
        self.port = self._server.sockets[0].getsockname()[1]
        self._ready.set()
        self._loop.run_forever()

    def delivered(self) -> int:
        """Message Data frames written to all clients so far (open and closed connections)."""
        return sum(c.messages for c in self.connections)

    def clients(self) -> list[Connection]:
        """The connections whose handshake succeeded, open or closed, in the order they connected."""
        return [c for c in self.connections if c.subprotocol]

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        self._tasks.add(task)
        peer = writer.get_extra_info("peername")
        conn = Connection(f"{peer[0]}:{peer[1]}" if peer else "?")
        up_writer = None
        try:
            head = await reader.readuntil(b"\r\n\r\n")
            request, legacy = rewrite_request(head)
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port, limit=_CHUNK)
            up_writer.write(request)
            await up_writer.drain()
            answer, chosen = rewrite_response(await up_reader.readuntil(b"\r\n\r\n"), legacy)
            writer.write(answer)
            await writer.drain()
            if not answer.startswith(b"HTTP/1.1 101"):
                writer.write(await up_reader.read(_REFUSAL_LIMIT))  # the SDK's refusal, as it gave it
                return
            conn.subprotocol = chosen
            self.connections.append(conn)
            counter = FrameCounter()

            async def downstream():
                while data := await up_reader.read(_CHUNK):
                    counter.feed(data)
                    writer.write(data)
                    await writer.drain()
                    conn.messages = counter.messages

            async def upstream():
                while data := await reader.read(_CHUNK):
                    up_writer.write(data)
                    await up_writer.drain()

            pending = {asyncio.ensure_future(downstream()), asyncio.ensure_future(upstream())}
            done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
            for t in pending:
                t.cancel()
            for t in done:
                t.exception()  # a reset connection ends the relay of it: retrieved, not reported as unhandled
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, asyncio.CancelledError):
            pass
        finally:
            conn.open = False
            for w in (writer, up_writer):
                if w is not None:
                    w.close()
            self._tasks.discard(task)

    def close(self) -> None:
        """Stop listening, close every connection and end the relay's thread."""

        async def stop():
            self._server.close()
            for t in list(self._tasks):
                t.cancel()
            await asyncio.sleep(0)

        if self._thread.is_alive():
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(5)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5)
