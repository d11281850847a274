"""A Python client for apbr-server: script sessions and get frames as numpy arrays.

    from apbr_client import Session
    with Session("ws://127.0.0.1:8080/ws") as s:
        s.open(s.dataset_names[0])
        s.orbit(45)
        image, header = s.still_frame()     # image: H x W x 3 uint8

It speaks the documented protocol only (protocol/README.md, version 1). :class:`Session` is the
synchronous API; :class:`~apbr_client.core.AsyncSession` the asyncio core under it.
"""
from .camera_path import CameraPath, Keyframe, PathFrame
from .core import AsyncSession, RawFrame
from .errors import ERROR_CODES, ServerError, SessionClosed
from .messages import PROTOCOL_VERSION, FrameFormatError, FrameHeader, decode_frame
from .session import Frame, Histogram, Session, decode_image

__version__ = "0.1.0"

__all__ = [
    "AsyncSession", "CameraPath", "ERROR_CODES", "Frame", "FrameFormatError", "FrameHeader", "Histogram",
    "Keyframe", "PROTOCOL_VERSION", "PathFrame", "RawFrame", "ServerError", "Session", "SessionClosed",
    "decode_frame", "decode_image", "__version__",
]
