"""The asyncio core: one WebSocket session with apbr-server (protocol/README.md).

:class:`AsyncSession` owns the connection and a reader task. The reader sorts what arrives: binary
frames into a queue (bounded by the server's flow control, section 8), replies into the inbox of
the request they answer (by ``request_id``), errors nobody waits for into a list that the next
wait raises from, and periodic ``stats`` into :attr:`AsyncSession.last_stats`. The synchronous
:class:`apbr_client.Session` drives it from a thread of its own.
"""
from __future__ import annotations

import asyncio
import collections
import json
from dataclasses import dataclass
from typing import Any, Callable, Deque, Dict, List, Optional, Tuple
from urllib.parse import urlsplit

import websockets
import websockets.exceptions

from .errors import RequestId, ServerError, SessionClosed
from .messages import PROTOCOL_VERSION, FrameFormatError, decode_frame

#: Frames waiting to be taken. The server keeps at most welcome.limits.max_unacked_frames (<= 64)
#: unacknowledged, so a correct server never fills this; past it the oldest is dropped (and
#: acknowledged with the next ack, which is cumulative).
MAX_QUEUED_FRAMES = 64
#: Errors that no request waits for (render-time errors, a rate limit), kept until raised.
MAX_PENDING_ERRORS = 256
#: The largest server message read: section 11, "server messages are read with fixed bounds: at
#: most 64 MiB".
MAX_SERVER_MESSAGE_BYTES = 64 << 20

_WEBSOCKETS_MAJOR = int(websockets.__version__.split(".")[0])

SendHook = Callable[[str], None]
ReceiveHook = Callable[[str, Dict[str, Any]], None]


@dataclass(frozen=True)
class RawFrame:
    """A binary frame as received: its header (a dict, as on the wire) and the encoded image."""

    header: Dict[str, Any]
    image: bytes


def _fails_open(message: Dict[str, Any]) -> bool:
    """Whether an error carrying the open's id, after ``opened``, fails the open: every error
    but a refusal of the open's first frame (``budget_exceeded``), which belongs to the frames."""
    return message["type"] == "error" and message.get("code") != "budget_exceeded"


def _encode(message: Dict[str, Any]) -> str:
    # The protocol's JSON: no NaN or infinity (allow_nan=False raises ValueError on them).
    return json.dumps(message, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


class AsyncSession:
    """One session, for asyncio code. ``await connect()`` sends ``hello`` and waits for
    ``welcome`` and ``datasets``; then :meth:`send`, :meth:`request` and :meth:`next_frame`.

    ``on_send`` is called with the text of every message sent; ``on_receive`` with
    ``("server_message" | "frame_header", message)`` for everything received (for logging or
    validation: an exception in ``on_receive`` is swallowed, one in ``on_send`` stops the send).
    """

    def __init__(self, url: str, token: Optional[str] = None, *, viewport: Tuple[int, int] = (512, 512),
                 device_pixel_ratio: float = 1.0, client: str = "apbr-python",
                 on_send: Optional[SendHook] = None, on_receive: Optional[ReceiveHook] = None) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("ws", "wss"):
            raise ValueError(f"url {url!r}: expected ws://HOST:PORT/ws or wss://...")
        self.url = url
        self.token = token
        self.viewport = (int(viewport[0]), int(viewport[1]))
        self.device_pixel_ratio = float(device_pixel_ratio)
        self.client = client
        self.on_send = on_send
        self.on_receive = on_receive
        self.welcome: Optional[Dict[str, Any]] = None
        self.datasets: List[Dict[str, Any]] = []
        self.last_stats: Optional[Dict[str, Any]] = None
        self.closed: Optional[SessionClosed] = None  # set once the connection is gone
        self._ws: Any = None
        self._reader: Optional[asyncio.Task] = None
        self._next_id = 1
        self._inbox: Dict[RequestId, List[Dict[str, Any]]] = {}
        self._errors: Deque[ServerError] = collections.deque(maxlen=MAX_PENDING_ERRORS)
        self._frames: Deque[RawFrame] = collections.deque()
        self._changed: Optional[asyncio.Condition] = None

    # -- connection ---------------------------------------------------------------------------

    async def connect(self, timeout: float = 30.0) -> None:
        """Opens the WebSocket and runs the handshake (section 4). Raises :class:`ServerError`
        when the server refuses (``unauthorized``, ``server_full``, ``version_mismatch``, ...),
        :class:`SessionClosed` or ``OSError`` when it cannot be reached."""
        self._changed = asyncio.Condition()
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        # websockets 14 made its new client the default, which names the option differently.
        header_option = "additional_headers" if _WEBSOCKETS_MAJOR >= 14 else "extra_headers"
        self._ws = await asyncio.wait_for(
            websockets.connect(self.url, max_size=MAX_SERVER_MESSAGE_BYTES,  # type: ignore[attr-defined]
                               ping_interval=None, compression=None, open_timeout=timeout,
                               **{header_option: headers}),
            timeout)
        self.closed = None
        self._reader = asyncio.get_running_loop().create_task(self._read())
        hello_id = self.new_id()
        self._inbox[hello_id] = []
        try:
            await self.send({"type": "hello", "id": hello_id, "protocol": PROTOCOL_VERSION,
                             "viewport": {"width": self.viewport[0], "height": self.viewport[1]},
                             "device_pixel_ratio": self.device_pixel_ratio, "client": self.client})
            replies = await self._wait_replies(hello_id, "datasets", timeout)
        except SessionClosed:
            # A refusal (unauthorized, server_full) comes as one error and a close, possibly
            # before the hello is out: the error says why.
            await asyncio.gather(self._reader, return_exceptions=True)
            raise self._closed_error() from None
        finally:
            self._inbox.pop(hello_id, None)
        self.welcome = next(m for m in replies if m["type"] == "welcome")
        self.datasets = list(replies[-1]["list"])

    async def close(self) -> None:
        """Closes the connection (a normal WebSocket close) and ends the reader."""
        if self._ws is not None:
            await self._ws.close()
        if self._reader is not None:
            await asyncio.gather(self._reader, return_exceptions=True)
        self._mark_closed(SessionClosed("the session was closed"))

    @property
    def is_open(self) -> bool:
        return self._ws is not None and self.closed is None

    # -- sending ------------------------------------------------------------------------------

    def new_id(self) -> int:
        """A fresh request id (1, 2, ...; the server only echoes them)."""
        rid = self._next_id
        self._next_id += 1
        return rid

    async def send(self, message: Dict[str, Any]) -> None:
        """Sends one client message as given (section 5)."""
        if self.closed is not None:
            raise self.closed
        text = _encode(message)
        if self.on_send is not None:
            self.on_send(text)
        try:
            await self._ws.send(text)
        except websockets.exceptions.ConnectionClosed as e:
            reason = SessionClosed(f"connection closed: {e}")
            self._mark_closed(reason)
            raise reason from None

    async def request(self, message: Dict[str, Any], answer: str, timeout: float) -> List[Dict[str, Any]]:
        """Sends ``message`` with a new id and returns every reply carrying that id up to and
        including the first of type ``answer``. An ``error`` with the id raises it."""
        rid = self.new_id()
        self._inbox[rid] = []
        try:
            await self.send({**message, "id": rid})
            return await self._wait_replies(rid, answer, timeout)
        finally:
            self._inbox.pop(rid, None)

    async def send_checked(self, message: Dict[str, Any], timeout: float) -> int:
        """Sends ``message`` with a new id, then a ``ping``; the server handles a session's
        messages in order, so an error the message earns from the parser or the session's
        checks comes before the ``pong`` and is raised here. Returns the message's id (frames
        showing its effect carry it as ``request_id``)."""
        rid = self.new_id()
        self._inbox[rid] = []
        try:
            await self.send({**message, "id": rid})
            await self.request({"type": "ping"}, "pong", timeout)
            for reply in self._inbox[rid]:
                if reply["type"] == "error":
                    raise ServerError.from_message(reply)
            return rid
        finally:
            self._inbox.pop(rid, None)

    async def open(self, name: str, timeout: float) -> Tuple[int, Dict[str, Any], List[Dict[str, Any]]]:
        """Sends ``open`` and waits for ``opened`` and the histogram of every field that follows
        it (section 4, step 3). Returns the request id (the first frames carry it), ``opened``
        and the histogram messages."""
        rid = self.new_id()
        inbox = self._inbox[rid] = []
        try:
            await self.send({"type": "open", "id": rid, "dataset": name})
            opened = (await self._wait_replies(rid, "opened", timeout))[-1]
            fields = len(opened["transfer_functions"])

            def answered() -> bool:
                histograms = sum(m["type"] == "histogram" for m in inbox)
                return self.closed is not None or histograms >= fields or any(_fails_open(m) for m in inbox)

            await self._wait(answered, timeout, f"the {fields} histograms after opening {name!r}")
            for message in inbox:
                if _fails_open(message):
                    raise ServerError.from_message(message)
                if message["type"] == "error":
                    # The open's first frame refused (section 5.7): the open itself succeeded,
                    # and the next frame() raises it, as for any later view.
                    self._errors.append(ServerError.from_message(message))
            histograms = [m for m in inbox if m["type"] == "histogram"]
            if len(histograms) < fields:
                raise self._closed_error()
            return rid, opened, histograms
        finally:
            self._inbox.pop(rid, None)

    async def ack(self, frame: int) -> None:
        """Acknowledges every frame up to ``frame`` (section 8)."""
        await self.send({"type": "ack", "frame": frame})

    # -- receiving ----------------------------------------------------------------------------

    def take_error(self) -> Optional[ServerError]:
        """The oldest error no request waited for, or None."""
        return self._errors.popleft() if self._errors else None

    def pending_errors(self) -> List[ServerError]:
        return list(self._errors)

    async def next_frame(self, timeout: float, raise_errors: bool = True) -> RawFrame:
        """The oldest frame not taken yet, waiting up to ``timeout`` seconds. With
        ``raise_errors``, an unclaimed server error (say ``budget_exceeded`` for the view just
        sent) is raised instead, oldest first."""
        def ready() -> bool:
            return bool(self._frames) or (raise_errors and bool(self._errors)) or self.closed is not None

        await self._wait(ready, timeout, "frame")
        if raise_errors and self._errors:
            raise self._errors.popleft()
        if self._frames:
            return self._frames.popleft()
        raise self._closed_error()

    def frames_waiting(self) -> int:
        return len(self._frames)

    async def _wait(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        assert self._changed is not None
        async with self._changed:
            try:
                await asyncio.wait_for(self._changed.wait_for(predicate), timeout)
            except asyncio.TimeoutError:
                raise TimeoutError(f"no {what} from {self.url} within {timeout:g} s") from None

    async def _wait_replies(self, rid: int, answer: str, timeout: float) -> List[Dict[str, Any]]:
        inbox = self._inbox[rid]

        def done() -> bool:
            return self.closed is not None or any(m["type"] in (answer, "error") for m in inbox)

        await self._wait(done, timeout, f"{answer!r} answering request {rid}")
        for i, reply in enumerate(inbox):
            if reply["type"] == "error":
                raise ServerError.from_message(reply)
            if reply["type"] == answer:
                return inbox[:i + 1]
        raise self._closed_error()

    def _closed_error(self) -> Exception:
        """The fatal server error that closed the session, else the SessionClosed."""
        assert self.closed is not None
        return self.closed.error if self.closed.error is not None else self.closed

    def _observe(self, kind: str, message: Dict[str, Any]) -> None:
        if self.on_receive is not None:
            try:
                self.on_receive(kind, message)
            except Exception:  # noqa: BLE001 - a logging hook must not end the session
                pass

    async def _read(self) -> None:
        reason: Optional[SessionClosed] = None
        try:
            async for data in self._ws:
                await self._dispatch(data)
        except websockets.exceptions.ConnectionClosed as e:
            reason = SessionClosed(f"connection closed: {e}")
        except (FrameFormatError, ValueError) as e:
            # A message that breaks the protocol: nothing after it can be trusted.
            reason = SessionClosed(f"the server broke the protocol: {e}")
            await self._ws.close(code=1002, reason="protocol error")
        finally:
            fatal = next((e for e in self._errors if e.fatal), None)
            if reason is None:
                reason = SessionClosed("connection closed by the server")
            if fatal is not None:
                # The server's reason wins over a failed send that noticed the close first.
                self.closed = SessionClosed(f"closed by the server: {fatal}", fatal)
            self._mark_closed(reason)
            async with self._changed:  # type: ignore[union-attr]
                self._changed.notify_all()  # type: ignore[union-attr]

    async def _dispatch(self, data: Any) -> None:
        if isinstance(data, bytes):
            header, image = decode_frame(data)
            self._observe("frame_header", header)
            if len(self._frames) >= MAX_QUEUED_FRAMES:
                self._frames.popleft()
            self._frames.append(RawFrame(header, image))
        else:
            message = json.loads(data)
            if not isinstance(message, dict) or not isinstance(message.get("type"), str):
                raise ValueError(f"server message is not a typed JSON object: {data[:200]!r}")
            self._observe("server_message", message)
            rid = message.get("request_id")
            kind = message["type"]
            if kind == "stats":
                self.last_stats = message
            if rid is not None and rid in self._inbox:
                self._inbox[rid].append(message)
            elif kind == "error":
                self._errors.append(ServerError.from_message(message))
        async with self._changed:  # type: ignore[union-attr]
            self._changed.notify_all()  # type: ignore[union-attr]

    def _mark_closed(self, reason: SessionClosed) -> None:
        if self.closed is None:
            self.closed = reason
