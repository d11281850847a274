"""The wire format of protocol/README.md: binary frame layout (section 7), frame headers, and the
camera maths the client does itself (orbit and zoom about the current target)."""
from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, fields
from typing import Any, Dict, Optional, Sequence, Tuple

from .errors import RequestId

PROTOCOL_VERSION = 1

#: Section 7: the header length H is 2 .. 65536 bytes.
MIN_HEADER_BYTES = 2
MAX_HEADER_BYTES = 65536

JPEG_SIGNATURE = b"\xff\xd8\xff"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

#: A camera message is a whole camera; these are the protocol's defaults for omitted keys (5.4).
CAMERA_DEFAULTS: Dict[str, Any] = {
    "up": [0.0, 1.0, 0.0], "projection": "perspective", "fov_y_deg": 30.0, "ortho_height": 1.0,
    "near": 0.01, "far": 1000.0,
}
CAMERA_KEYS = ("eye", "target", "up", "projection", "fov_y_deg", "ortho_height", "near", "far")


class FrameFormatError(ValueError):
    """A binary message that is not a frame as section 7 lays it out (a defect of the server)."""


@dataclass(frozen=True)
class FrameHeader:
    """The JSON header of a binary frame (protocol/README.md section 7)."""

    frame: int
    request_id: RequestId
    step: int
    renderer: str
    ensembles: int
    width: int
    height: int
    codec: str
    render_ms: float
    encode_ms: float
    still: bool
    image_bytes: int
    script_command: Optional[int]

    @classmethod
    def from_json(cls, header: Dict[str, Any]) -> "FrameHeader":
        names = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in header]
        if header.get("type") != "frame" or missing:
            raise FrameFormatError(f"frame header: not a frame header (missing {missing})")
        return cls(**{n: header[n] for n in names})


def decode_frame(message: bytes) -> Tuple[Dict[str, Any], bytes]:
    """Splits a binary message into its header (a dict) and image bytes, with the checks of
    section 7. Raises :class:`FrameFormatError`."""
    if len(message) < 4:
        raise FrameFormatError(f"frame: {len(message)} bytes is shorter than the 4-byte length")
    (length,) = struct.unpack_from("<I", message, 0)
    if not MIN_HEADER_BYTES <= length <= MAX_HEADER_BYTES or 4 + length > len(message):
        raise FrameFormatError(f"frame: header length {length} is out of range for {len(message)} bytes")
    try:
        header = json.loads(message[4:4 + length].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise FrameFormatError(f"frame: header is not JSON: {e}") from None
    if not isinstance(header, dict):
        raise FrameFormatError("frame: header is not a JSON object")
    image = bytes(message[4 + length:])
    if header.get("image_bytes") != len(image):
        raise FrameFormatError(f"frame: image_bytes {header.get('image_bytes')} but {len(image)} bytes follow")
    signature = {"jpeg": JPEG_SIGNATURE, "png": PNG_SIGNATURE}.get(str(header.get("codec")))
    if signature is None or not image.startswith(signature):
        raise FrameFormatError(f"frame: the image does not start with the {header.get('codec')} signature")
    return header, image


def full_camera(camera: Dict[str, Any]) -> Dict[str, Any]:
    """Every key of a camera (5.4), the protocol's defaults filling the omitted ones."""
    out = {k: v for k, v in CAMERA_DEFAULTS.items()}
    out.update({k: camera[k] for k in CAMERA_KEYS if k in camera})
    for key in ("eye", "target", "up"):
        out[key] = [float(v) for v in out[key]]
    return out


def _sub(a: Sequence[float], b: Sequence[float]) -> list:
    return [x - y for x, y in zip(a, b)]


def _norm(a: Sequence[float]) -> float:
    return math.sqrt(sum(x * x for x in a))


def orbit_camera(camera: Dict[str, Any], degrees: float) -> Dict[str, Any]:
    """The camera turned by ``degrees`` about its target, around its up axis (right-handed), as
    ``apbr-client``'s ``orbit`` command turns it."""
    c = full_camera(camera)
    length = _norm(c["up"])
    if length == 0.0:
        raise ValueError("orbit: the camera's up vector is zero")
    k = [x / length for x in c["up"]]
    v = _sub(c["eye"], c["target"])
    angle = math.radians(degrees)
    cos, sin = math.cos(angle), math.sin(angle)
    # Rodrigues' rotation formula.
    cross = [k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0]]
    dot = sum(a * b for a, b in zip(k, v))
    turned = [v[i] * cos + cross[i] * sin + k[i] * dot * (1.0 - cos) for i in range(3)]
    c["eye"] = [t + d for t, d in zip(c["target"], turned)]
    return c


def zoom_camera(camera: Dict[str, Any], factor: float) -> Dict[str, Any]:
    """The camera moved along its view direction to 1/``factor`` of its distance to the target
    (``factor`` > 1 comes closer); an orthographic view's height shrinks by the same factor.
    The near plane stays in front of the target and the far plane behind the volume, as in
    ``apbr-client``'s ``zoom`` command."""
    if not (factor > 0.0 and math.isfinite(factor)):
        raise ValueError(f"zoom: factor {factor} must be a positive finite number")
    c = full_camera(camera)
    scale = 1.0 / factor
    offset = _sub(c["eye"], c["target"])
    c["eye"] = [t + d * scale for t, d in zip(c["target"], offset)]
    c["far"] = c["far"] * max(1.0, scale)
    c["near"] = min(c["near"], 0.5 * _norm(offset) * scale)
    c["ortho_height"] = c["ortho_height"] * scale
    return c
