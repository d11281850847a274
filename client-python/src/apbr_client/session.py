"""The synchronous session: what a script or a notebook uses.

Every call runs on the :class:`~apbr_client.core.AsyncSession` of this session, in an asyncio loop
on a thread of the session's own, so the API blocks the caller only, and works the same where an
event loop already runs in the calling thread (Jupyter).
"""
from __future__ import annotations

import asyncio
import io
import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Awaitable, Callable, Dict, Iterator, List, Optional, Sequence, Tuple, TypeVar, Union

import numpy as np
from PIL import Image

from .camera_path import CameraPath
from .core import AsyncSession, ReceiveHook, SendHook
from .errors import FINAL_CODES, ServerError, SessionClosed
from .messages import CAMERA_KEYS, FrameHeader, full_camera, orbit_camera, zoom_camera

T = TypeVar("T")
PathLike = Union[str, Path]

#: Pause between tries while a restarting server is not listening yet.
RECONNECT_RETRY_SECONDS = 0.25
#: A wait for a frame this long without one asks the server whether it has more to send
#: (Session.frame); short against a frame's time on llvmpipe, long against a stats round trip.
QUIET_SECONDS = 0.5


@dataclass(frozen=True)
class Frame:
    """One received frame: ``image`` (H x W x 3, uint8, top row first), its ``header``, and the
    encoded bytes as they came (``data``, a JPEG or PNG file). Unpacks as ``image, header``."""

    image: np.ndarray
    header: FrameHeader
    data: bytes

    def __iter__(self) -> Iterator[Any]:
        return iter((self.image, self.header))


@dataclass(frozen=True)
class Histogram:
    """Voxel counts of one field at one step, in equal-width bins over ``range``."""

    field: str
    step: int
    bins: np.ndarray
    range: Tuple[float, float]

    @property
    def edges(self) -> np.ndarray:
        """The ``len(bins) + 1`` bin edges, as ``numpy.histogram`` returns them."""
        return np.linspace(self.range[0], self.range[1], len(self.bins) + 1)

    @classmethod
    def from_message(cls, message: Dict[str, Any]) -> "Histogram":
        return cls(message["field"], message["step"], np.asarray(message["bins"], dtype=np.int64),
                   (float(message["range"][0]), float(message["range"][1])))


def decode_image(data: bytes, header: FrameHeader) -> np.ndarray:
    """A frame's JPEG or PNG bytes as an H x W x 3 uint8 array."""
    with Image.open(io.BytesIO(data)) as image:
        pixels = np.array(image.convert("RGB"), dtype=np.uint8)
    if pixels.shape != (header.height, header.width, 3):
        raise ValueError(f"frame {header.frame}: image is {pixels.shape}, header says "
                         f"{header.height} x {header.width}")
    return pixels


class Session:
    """A session with apbr-server, as a context manager::

        with Session("ws://127.0.0.1:8080/ws") as s:
            s.open(s.dataset_names[0])
            s.orbit(30)
            image, header = s.still_frame()

    ``viewport`` is the hello's (width, height) in CSS pixels; frames are that size times
    ``device_pixel_ratio`` when the view is still (smaller while it moves: the render setting
    ``resolution_scale_moving``). ``timeout`` bounds every wait, in seconds.

    Calls that change the view (:meth:`camera`, :meth:`tf`, :meth:`step`, ...) wait until the
    server has checked the message (a ``ping`` behind it) and raise its :class:`ServerError`
    (``bad_value``, ``out_of_range``, ...); a call that changes nothing sends nothing. Errors the
    server finds later, while rendering (``budget_exceeded``), are raised by the next
    :meth:`frame`.

    With ``auto_reconnect``, a call that finds the connection lost (the server restarted)
    connects again within ``reconnect_timeout`` seconds and restores the session: ``hello``,
    ``open``, then the camera, transfer functions, time and render settings (protocol/README.md
    section 4). ``on_send`` and ``on_receive`` observe every message (see
    :class:`~apbr_client.core.AsyncSession`). One thread at a time may use a session.
    """

    def __init__(self, url: str = "ws://127.0.0.1:8080/ws", token: Optional[str] = None, *,
                 viewport: Tuple[int, int] = (512, 512), device_pixel_ratio: float = 1.0,
                 timeout: float = 60.0, auto_reconnect: bool = True, reconnect_timeout: float = 30.0,
                 client: str = "apbr-python", on_send: Optional[SendHook] = None,
                 on_receive: Optional[ReceiveHook] = None) -> None:
        self.url = url
        self.token = token
        self.timeout = float(timeout)
        self.auto_reconnect = auto_reconnect
        self.reconnect_timeout = float(reconnect_timeout)
        self._client = client
        self._on_send = on_send
        self._on_receive = on_receive
        self._viewport = (int(viewport[0]), int(viewport[1]))
        self._device_pixel_ratio = float(device_pixel_ratio)
        self._core: Optional[AsyncSession] = None
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._thread: Optional[threading.Thread] = None
        self._closed_by_user = False
        # What the session should show, kept to restore it on a new connection.
        self._dataset: Optional[str] = None
        self._camera: Optional[Dict[str, Any]] = None
        self._transfer_functions: Dict[str, Dict[str, Any]] = {}
        self._time: Dict[str, Any] = {}
        self._render: Dict[str, Any] = {}
        self._view_id = 0  # id of the newest view-changing message the server accepted
        #: The ``opened`` message of the last :meth:`open` (the session's whole state then).
        self.opened: Optional[Dict[str, Any]] = None
        #: The histograms that followed the last :meth:`open`, by field.
        self.histograms: Dict[str, Histogram] = {}
        #: The last frame :meth:`frame` returned.
        self.last_frame: Optional[Frame] = None
        self._newest: Optional[Tuple[Any, FrameHeader]] = None  # the newest frame received
        #: Connections made (1 after connect, +1 per reconnect).
        self.connections = 0

    # -- lifetime ---------------------------------------------------------------------------

    def __enter__(self) -> "Session":
        try:
            self.connect()
        except BaseException:
            self.close()  # no __exit__ follows a failed __enter__: stop the session's thread here
            raise
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def connect(self) -> None:
        """Connects and runs the handshake (``hello``; ``welcome`` and ``datasets``)."""
        if self._loop is None:
            self._loop = asyncio.new_event_loop()
            self._thread = threading.Thread(target=self._loop.run_forever, name="apbr-session", daemon=True)
            self._thread.start()
        self._closed_by_user = False
        core = AsyncSession(self.url, self.token, viewport=self._viewport,
                            device_pixel_ratio=self._device_pixel_ratio, client=self._client,
                            on_send=self._on_send, on_receive=self._on_receive)
        self._run(core.connect(self.timeout))
        self._core = core
        self._newest = None  # frame ids start again at 1 on a new connection
        self.connections += 1

    def close(self) -> None:
        """Closes the connection and stops the session's thread."""
        self._closed_by_user = True
        if self._loop is None:
            return
        if self._core is not None:
            try:
                self._run(self._core.close())
            except (OSError, SessionClosed):
                pass
        self._loop.call_soon_threadsafe(self._loop.stop)
        if self._thread is not None:
            self._thread.join()
        self._loop.close()
        self._loop = None
        self._thread = None

    def reconnect(self) -> None:
        """Connects again (retrying for ``reconnect_timeout`` seconds while the server is not
        there) and restores the dataset, camera, transfer functions, time and render settings."""
        if self._core is not None and self._core.is_open:
            try:
                self._run(self._core.close())
            except (OSError, SessionClosed):
                pass
        deadline = time.monotonic() + self.reconnect_timeout
        while True:
            try:
                self.connect()
                break
            except ServerError as e:
                if e.code in FINAL_CODES or time.monotonic() > deadline:
                    raise
            except (OSError, SessionClosed, TimeoutError):
                if time.monotonic() > deadline:
                    raise
            time.sleep(RECONNECT_RETRY_SECONDS)
        self._restore()

    def _restore(self) -> None:
        core = self._connected()
        if self._dataset is None:
            return
        camera, tfs, playback, render = self._camera, dict(self._transfer_functions), dict(self._time), dict(self._render)
        self._run(self._open_on(core, self._dataset))
        last = self._view_id
        if camera is not None:
            last = self._run(core.send_checked({"type": "camera", **camera}, self.timeout))
            self._camera = camera
        for message in tfs.values():
            last = self._run(core.send_checked(message, self.timeout))
        self._transfer_functions = tfs
        if playback:
            last = self._run(core.send_checked({"type": "time", **playback}, self.timeout))
            self._time = playback
        if render:
            last = self._run(core.send_checked({"type": "render", **render}, self.timeout))
        self._view_id = last

    # -- plumbing -----------------------------------------------------------------------------

    def _run(self, coroutine: Awaitable[T]) -> T:
        if self._loop is None:
            raise SessionClosed("the session is not connected (use it as a context manager, or call connect())")
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop).result()  # type: ignore[arg-type]

    def _may_reconnect(self, error: SessionClosed) -> bool:
        if not self.auto_reconnect or self._closed_by_user:
            return False
        return error.error is None or error.error.code not in FINAL_CODES

    def _connected(self) -> AsyncSession:
        if self._core is None:
            raise SessionClosed("the session is not connected (use it as a context manager, or call connect())")
        if self._core.closed is not None:
            if not self._may_reconnect(self._core.closed):
                raise self._core.closed
            self.reconnect()
        return self._core  # type: ignore[return-value]

    def _call(self, step: Callable[[AsyncSession], Awaitable[T]]) -> T:
        """Runs ``step`` on the connection; a connection lost on the way is reconnected (when
        allowed) and the step run once more."""
        try:
            return self._run(step(self._connected()))
        except SessionClosed as e:
            if not self._may_reconnect(e):
                raise
        self.reconnect()
        return self._run(step(self._connected()))

    def _send_view(self, message: Dict[str, Any]) -> int:
        """Sends a view-changing message, checked; the state to restore is updated by the
        caller before, so a reconnect on the way shows it already."""
        try:
            rid = self._run(self._connected().send_checked(message, self.timeout))
        except SessionClosed as e:
            if not self._may_reconnect(e):
                raise
            self.reconnect()  # the restore sends the new state
            return self._view_id
        self._view_id = rid
        return rid

    # -- the handshake's answers --------------------------------------------------------------

    @property
    def welcome(self) -> Dict[str, Any]:
        """The server's ``welcome`` (protocol version, session id, budget, limits)."""
        return self._connected().welcome or {}

    @property
    def datasets(self) -> List[Dict[str, Any]]:
        """The ``datasets`` list of the handshake: name, dims, spacing, bounds, fields, steps, ..."""
        return self._connected().datasets

    @property
    def dataset_names(self) -> List[str]:
        return [d["name"] for d in self.datasets]

    @property
    def camera_state(self) -> Optional[Dict[str, Any]]:
        """The camera the session shows (every key), or None before :meth:`open`."""
        return dict(self._camera) if self._camera is not None else None

    @property
    def time_state(self) -> Dict[str, Any]:
        """``{step, play, rate, loop}`` as the session last set them."""
        return dict(self._time)

    # -- requests -----------------------------------------------------------------------------

    async def _open_on(self, core: AsyncSession, name: str) -> Dict[str, Any]:
        rid, opened, histograms = await core.open(name, self.timeout)
        self._dataset = name
        self.opened = opened
        self.histograms = {m["field"]: Histogram.from_message(m) for m in histograms}
        self._camera = full_camera(opened["camera"])
        self._time = dict(opened["time"])
        self._transfer_functions = {}
        self._view_id = rid
        return opened

    def open(self, name: str) -> Dict[str, Any]:
        """Opens a dataset; returns the ``opened`` state (camera framing the volume, time, a TF
        per field, render settings). The histograms that follow are in :attr:`histograms`.
        Raises ServerError ``unknown_dataset`` or ``data_error``."""
        return self._call(lambda core: self._open_on(core, name))

    def camera(self, eye: Union[Sequence[float], Dict[str, Any], None] = None,
               target: Optional[Sequence[float]] = None, up: Optional[Sequence[float]] = None, *,
               projection: Optional[str] = None, fov_y_deg: Optional[float] = None,
               ortho_height: Optional[float] = None, near: Optional[float] = None,
               far: Optional[float] = None) -> Optional[int]:
        """Sets the camera. Keys not given keep the session's current camera; a dict as the
        first argument is a whole camera (``config/cameras/*.json`` form, the protocol's
        defaults for keys it omits). Returns the message's id (frames showing it carry it as
        ``request_id``), None when the camera is unchanged and nothing was sent."""
        if isinstance(eye, dict):
            unknown = set(eye) - set(CAMERA_KEYS)
            if unknown:
                raise ValueError(f"camera: unknown keys {sorted(unknown)} (known: {', '.join(CAMERA_KEYS)})")
            camera = full_camera(eye)
        else:
            camera = dict(self._camera) if self._camera is not None else {}
            for key, vector in (("eye", eye), ("target", target), ("up", up)):
                if vector is not None:
                    camera[key] = [float(v) for v in vector]
            scalars = dict(projection=projection, fov_y_deg=fov_y_deg, ortho_height=ortho_height, near=near, far=far)
            camera.update({k: v for k, v in scalars.items() if v is not None})
            if "eye" not in camera or "target" not in camera:
                raise ValueError("camera: eye and target are required before a dataset is open")
            camera = full_camera(camera)
        if camera == self._camera:
            return None
        previous, self._camera = self._camera, camera
        try:
            return self._send_view({"type": "camera", **camera})
        except ServerError:
            self._camera = previous
            raise

    def orbit(self, degrees: float) -> Optional[int]:
        """Turns the camera by ``degrees`` about its target, around its up axis."""
        return self.camera(orbit_camera(self._require_camera("orbit"), degrees))

    def zoom(self, factor: float) -> Optional[int]:
        """Moves the camera to 1/``factor`` of its distance from the target (``factor`` > 1
        comes closer; an orthographic view shrinks its height by the same factor)."""
        return self.camera(zoom_camera(self._require_camera("zoom"), factor))

    def _require_camera(self, what: str) -> Dict[str, Any]:
        if self._camera is None:
            raise ValueError(f"{what}: no camera yet: open a dataset first")
        return self._camera

    def tf(self, field: str, spec: Union[str, Dict[str, Any], None] = None, *,
           colour: Optional[Sequence[Sequence[float]]] = None,
           opacity: Optional[Sequence[Sequence[float]]] = None, domain: Optional[str] = None,
           dt_ref: Optional[float] = None) -> Optional[int]:
        """Sets one field's transfer function: a preset name (``tf("rbc", "rbc")``), a dict in the
        ``config/tf/*.json`` form, or points: ``colour`` as ``[value, r, g, b]`` and ``opacity``
        as ``[value, alpha]`` lists, with ``domain`` ``"data"`` (default) or ``"normalized"``
        and an optional ``dt_ref``."""
        message: Dict[str, Any] = {"type": "transfer_function", "field": field}
        if isinstance(spec, str):
            if any(v is not None for v in (colour, opacity, domain, dt_ref)):
                raise ValueError("tf: a preset takes no points, domain or dt_ref")
            message["preset"] = spec
        else:
            points = dict(spec or {})
            unknown = set(points) - {"colour", "opacity", "domain", "dt_ref"}
            if unknown:
                raise ValueError(f"tf: unknown keys {sorted(unknown)} (known: colour, opacity, domain, dt_ref)")
            for key, value in (("domain", domain), ("dt_ref", dt_ref), ("colour", colour), ("opacity", opacity)):
                if value is not None:
                    points[key] = value
            if "colour" not in points or "opacity" not in points:
                raise ValueError("tf: give a preset, or both colour and opacity points")
            for key in ("colour", "opacity"):
                points[key] = [[float(v) for v in point] for point in points[key]]
            message.update(points)
        if self._transfer_functions.get(field) == message:
            return None
        previous = self._transfer_functions.get(field)
        self._transfer_functions[field] = message
        try:
            return self._send_view(message)
        except ServerError:
            if previous is None:
                self._transfer_functions.pop(field, None)
            else:
                self._transfer_functions[field] = previous
            raise

    def _time_update(self, **update: Any) -> Optional[int]:
        update = {k: v for k, v in update.items() if v is not None}
        if all(self._time.get(k) == v for k, v in update.items()):
            return None
        previous = dict(self._time)
        self._time.update(update)
        try:
            return self._send_view({"type": "time", **update})
        except ServerError:
            self._time = previous
            raise

    def step(self, t: int) -> Optional[int]:
        """Shows time step ``t`` (0 .. steps - 1; beyond is ServerError ``out_of_range``)."""
        return self._time_update(step=int(t))

    def play(self, rate: Optional[float] = None, loop: Optional[bool] = None) -> Optional[int]:
        """Plays the steps as an animation at ``rate`` steps per second (unchanged if None)."""
        return self._time_update(play=True, rate=None if rate is None else float(rate), loop=loop)

    def pause(self) -> Optional[int]:
        """Stops playing; the step shown refines to the target quality."""
        return self._time_update(play=False)

    def render(self, **settings: Any) -> Optional[int]:
        """Changes render settings (protocol/README.md 5.7): ``mode``, ``lr``, ``ensembles``,
        ``estimator``, ``target_quality``, ``codec``, ``jpeg_quality_moving``,
        ``jpeg_quality_still``, ``resolution_scale_moving``. They survive :meth:`open`."""
        if not settings:
            raise ValueError("render: give at least one setting")
        if all(self._render.get(k) == v for k, v in settings.items()):
            return None
        previous = dict(self._render)
        self._render.update(settings)
        try:
            return self._send_view({"type": "render", **settings})
        except ServerError:
            self._render = previous
            raise

    def mode(self, mode: str) -> Optional[int]:
        """``"auto"`` (APBR: I-PBR when the visible bricks fit the budget, else O-PBR),
        ``"opbr"`` or ``"ipbr"``."""
        return self.render(mode=mode)

    def quality(self, ensembles: Optional[int] = None, psnr_db: Optional[float] = None,
                **settings: Any) -> Optional[int]:
        """The target quality at which refinement stops: ``ensembles`` accumulated, or an
        estimated ``psnr_db``; other render settings may come along (``estimator="expected"``)."""
        if (ensembles is None) == (psnr_db is None):
            raise ValueError("quality: give exactly one of ensembles and psnr_db")
        target: Dict[str, Any] = {"ensembles": int(ensembles)} if ensembles is not None else {"psnr_db": float(psnr_db or 0)}
        return self.render(target_quality=target, **settings)

    def resize(self, width: int, height: int, device_pixel_ratio: Optional[float] = None) -> Optional[int]:
        """Changes the viewport (CSS pixels) and optionally the device pixel ratio."""
        dpr = self._device_pixel_ratio if device_pixel_ratio is None else float(device_pixel_ratio)
        if (int(width), int(height)) == self._viewport and dpr == self._device_pixel_ratio:
            return None
        self._viewport, self._device_pixel_ratio = (int(width), int(height)), dpr
        self._options_changed()
        return self._send_view({"type": "resize", "viewport": {"width": int(width), "height": int(height)},
                                "device_pixel_ratio": dpr})

    def _options_changed(self) -> None:
        # The next connection's hello carries the viewport.
        if self._core is not None:
            self._core.viewport = self._viewport
            self._core.device_pixel_ratio = self._device_pixel_ratio

    def histogram(self, field: str, step: Optional[int] = None, bins: Optional[int] = None) -> Histogram:
        """The histogram of ``field`` at ``step`` (default: the current step) in ``bins`` bins
        (default 256)."""
        message: Dict[str, Any] = {"type": "histogram_request", "field": field}
        if step is not None:
            message["step"] = int(step)
        if bins is not None:
            message["bins"] = int(bins)
        replies = self._call(lambda core: core.request(message, "histogram", self.timeout))
        return Histogram.from_message(replies[-1])

    def stats(self) -> Dict[str, Any]:
        """The session's ``stats`` now (renderer, budget and memory, S_D, fps, cache counts, ...)."""
        return self._call(lambda core: core.request({"type": "stats_request"}, "stats", self.timeout))[-1]

    def ping(self) -> float:
        """A round trip to the server; returns its seconds."""
        start = time.monotonic()
        self._call(lambda core: core.request({"type": "ping"}, "pong", self.timeout))
        return time.monotonic() - start

    @property
    def frames_waiting(self) -> int:
        """Frames received and not taken yet (at most ``max_unacked_frames``: they are not
        acknowledged until taken)."""
        return self._core.frames_waiting() if self._core is not None else 0

    def pending_errors(self) -> List[ServerError]:
        """Errors received that no call has raised yet (raised, oldest first, by :meth:`frame`)."""
        return self._core.pending_errors() if self._core is not None else []

    # -- frames -------------------------------------------------------------------------------

    def _is_current(self, header: FrameHeader) -> bool:
        rid = header.request_id
        return self._view_id == 0 or (isinstance(rid, int) and not isinstance(rid, bool) and rid >= self._view_id)

    def frame(self, timeout: Optional[float] = None, *, current: bool = True) -> Frame:
        """The next frame, decoded, and acknowledged (protocol/README.md section 8: the server
        sends no more than ``max_unacked_frames`` ahead of the acks). With ``current``, frames
        that show an older view than the last change made through this session are skipped
        (and acknowledged). Raises an error the server sent meanwhile, TimeoutError after
        ``timeout`` seconds (default: the session's).

        A change can end where a frame already sent shows it (a camera moved and moved back
        while that frame rendered): the server then sends nothing more, and that frame carries
        an older message's id. So when no frame has come for ``QUIET_SECONDS``, the session asks
        for ``stats``: a server that is idle (``still``) and has sent nothing beyond the newest
        frame received has nothing more to show, and that newest frame is returned."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                raw = self._call(lambda core: core.next_frame(min(remaining, QUIET_SECONDS)))
            except TimeoutError:
                if remaining <= QUIET_SECONDS:
                    raise
                if current and self._newest is not None and self._server_is_done():
                    return self._deliver(self._newest)
                continue
            header = FrameHeader.from_json(raw.header)
            self._call(lambda core: core.ack(header.frame))
            self._newest = (raw, header)
            if current and not self._is_current(header):
                continue
            return self._deliver(self._newest)

    def _deliver(self, newest: Tuple[Any, FrameHeader]) -> Frame:
        raw, header = newest
        if self.last_frame is not None and self.last_frame.data is raw.image:
            return self.last_frame
        frame = Frame(decode_image(raw.image, header), header, raw.image)
        self.last_frame = frame
        return frame

    def _server_is_done(self) -> bool:
        stats = self.stats()
        newest = self._newest[1].frame if self._newest is not None else 0
        return bool(stats["still"]) and stats["frames_sent"] == newest and self._core.frames_waiting() == 0  # type: ignore[union-attr]

    def still_frame(self, timeout: Optional[float] = None) -> Frame:
        """The refined frame of the current view (header ``still: true``): the target quality
        is reached and the server renders nothing more until something changes. When the last
        frame returned is already that frame, it is returned again."""
        last = self.last_frame
        if (last is not None and last.header.still and self._is_current(last.header)
                and self._core is not None and self._core.closed is None and self._core.frames_waiting() == 0):
            return last
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            frame = self.frame(max(0.0, deadline - time.monotonic()))
            if frame.header.still:
                return frame

    def save(self, path: PathLike, frame: Optional[Frame] = None) -> Path:
        """Writes ``frame`` (default: the last one returned) to ``path``. A PNG frame to ``.png``
        and a JPEG frame to ``.jpg``/``.jpeg`` are written as received; other suffixes are
        encoded from the pixels by Pillow."""
        frame = frame or self.last_frame
        if frame is None:
            raise ValueError("save: no frame yet")
        path = Path(path)
        suffix = path.suffix.lower()
        if (frame.header.codec, suffix) in (("png", ".png"), ("jpeg", ".jpg"), ("jpeg", ".jpeg")):
            path.write_bytes(frame.data)
        else:
            Image.fromarray(frame.image).save(path)
        return path

    def render_path(self, keyframes: Union[CameraPath, Dict[str, Any], PathLike, Sequence[Dict[str, Any]]],
                    out_dir: PathLike, *, frames: Optional[int] = None, interpolation: str = "smooth",
                    still: bool = True, timeout: Optional[float] = None) -> List[Path]:
        """Renders a camera path into ``out_dir/frame_00000.png``, ... (the names ``apbr render
        --script`` writes). ``keyframes`` is a path in the JSON form of ``config/cameras/`` (or a
        ``path`` command of ``config/scripts/``), a file holding one, a :class:`CameraPath`, or a
        list of keyframes ``{"time", "step", "camera"}`` sampled into ``frames`` frames. Each
        frame is the refined one (``still``) or the first showing the camera."""
        path = self._camera_path(keyframes, frames, interpolation)
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for i, sample in enumerate(path):
            changed = self.step(sample.step) is not None
            changed = self.camera(sample.camera) is not None or changed
            if still:
                frame = self.still_frame(timeout)
            elif changed or self.last_frame is None or not self._is_current(self.last_frame.header):
                frame = self.frame(timeout)
            else:
                frame = self.last_frame
            written.append(self.save(out / f"frame_{i:05d}.png", frame))
        return written

    @staticmethod
    def _camera_path(keyframes: Any, frames: Optional[int], interpolation: str) -> CameraPath:
        if isinstance(keyframes, CameraPath):
            return keyframes
        if isinstance(keyframes, (str, Path)):
            keyframes = json.loads(Path(keyframes).read_text(encoding="utf-8"))
        if isinstance(keyframes, dict):
            if frames is not None:
                keyframes = {**keyframes, "frames": frames}
            return CameraPath.from_json(keyframes)
        return CameraPath.from_json({"frames": frames if frames is not None else len(keyframes),
                                     "interpolation": interpolation, "keyframes": list(keyframes)})
