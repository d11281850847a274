"""Keyframed camera paths in the JSON form of ``config/cameras/*.json`` and of the ``path``
command of ``config/scripts/*.json``, sampled exactly as the renderer samples them
(``renderer/src/core/camera_path.cpp``), so that a path rendered through a session shows the
frames ``apbr render --script`` writes: the same floating-point operations in the same order."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Dict, List, Sequence, Tuple

from .messages import full_camera

MAX_FRAMES = 100000  # the renderer's bound on a path's frames

Vec3 = Tuple[float, float, float]


@dataclass(frozen=True)
class Keyframe:
    time: float
    step: int
    camera: Dict[str, Any]  # every key of a protocol camera (messages.full_camera)


@dataclass(frozen=True)
class PathFrame:
    camera: Dict[str, Any]
    step: int


def _v(a: Sequence[float]) -> Vec3:
    return (a[0], a[1], a[2])


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(a: Vec3, s: float) -> Vec3:
    return (a[0] * s, a[1] * s, a[2] * s)


def _div(a: Vec3, s: float) -> Vec3:
    return (a[0] / s, a[1] / s, a[2] / s)


def _dot(a: Vec3, b: Vec3) -> float:
    # GLM: (x*x' + y*y') + z*z'
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]


def _normalize(a: Vec3) -> Vec3:
    return _scale(a, 1.0 / math.sqrt(_dot(a, a)))  # GLM: v * inversesqrt(dot(v, v))


def _mix(a: Vec3, b: Vec3, w: float) -> Vec3:
    return _add(_scale(a, 1.0 - w), _scale(b, w))  # GLM: x * (1 - a) + y * a


def _catmull_rom(p0: Vec3, p1: Vec3, p2: Vec3, p3: Vec3, t0: float, t1: float, t2: float, t3: float,
                 t: float) -> Vec3:
    m1 = _scale(_div(_sub(p2, p0), max(t2 - t0, 1e-12)), t2 - t1)
    m2 = _scale(_div(_sub(p3, p1), max(t3 - t1, 1e-12)), t2 - t1)
    s = (t - t1) / (t2 - t1)
    s2 = s * s
    s3 = s2 * s
    a = _scale(p1, 2 * s3 - 3 * s2 + 1)
    b = _scale(m1, s3 - 2 * s2 + s)
    c = _scale(p2, -2 * s3 + 3 * s2)
    d = _scale(m2, s3 - s2)
    return _add(_add(_add(a, b), c), d)


def _round_half_away(x: float) -> int:
    return int(math.floor(x + 0.5)) if x >= 0 else -int(math.floor(-x + 0.5))


def _check_camera(camera: Dict[str, Any], where: str) -> None:
    eye, target, up = camera["eye"], camera["target"], camera["up"]
    view = _sub(_v(target), _v(eye))
    if _dot(view, view) == 0.0:
        raise ValueError(f"{where}: camera eye equals target")
    cross = (view[1] * up[2] - view[2] * up[1], view[2] * up[0] - view[0] * up[2],
             view[0] * up[1] - view[1] * up[0])
    if _dot(_v(up), _v(up)) == 0.0 or _dot(cross, cross) == 0.0:
        raise ValueError(f"{where}: camera up is zero or parallel to the view direction")
    if not camera["far"] > camera["near"]:
        raise ValueError(f"{where}: camera far must be beyond near")


class CameraPath:
    """Keyframes (camera and time step at increasing times) sampled into ``frames`` frames,
    uniformly in time with both ends included; ``interpolation`` is ``"smooth"`` (Catmull-Rom
    through the keys' eyes and targets) or ``"linear"``."""

    def __init__(self, keyframes: Sequence[Keyframe], frames: int = 1, interpolation: str = "smooth") -> None:
        if not keyframes:
            raise ValueError("camera path has no keyframes")
        if not (isinstance(frames, int) and 1 <= frames <= MAX_FRAMES):
            raise ValueError(f"camera path frames must be 1..{MAX_FRAMES}")
        if interpolation not in ("smooth", "linear"):
            raise ValueError('camera path: interpolation must be "smooth" or "linear"')
        for i, key in enumerate(keyframes):
            if not math.isfinite(key.time):
                raise ValueError(f"keyframe {i}: time is not finite")
            if i > 0 and not key.time > keyframes[i - 1].time:
                raise ValueError(f"keyframe {i}: times must increase")
            if key.step < 0:
                raise ValueError(f"keyframe {i}: step must be >= 0")
            _check_camera(key.camera, f"keyframe {i}")
        self.keyframes: List[Keyframe] = list(keyframes)
        self.frames = frames
        self.interpolation = interpolation

    @classmethod
    def from_json(cls, path: Dict[str, Any]) -> "CameraPath":
        """Reads ``{"frames", "interpolation", "keyframes": [{"time", "step", "camera"}]}``, with
        an optional ``"type": "path"`` (a client script's command). Unknown keys are errors."""
        if not isinstance(path, dict):
            raise ValueError("camera path must be a JSON object")
        for key in path:
            if key not in ("frames", "interpolation", "keyframes", "type"):
                raise ValueError(f"camera path: unknown key '{key}' (known: frames, interpolation, keyframes)")
        if path.get("type", "path") != "path":
            raise ValueError(f"camera path: type must be \"path\", not {path['type']!r}")
        keys = path.get("keyframes")
        if not isinstance(keys, list):
            raise ValueError("camera path: keyframes must be an array")
        keyframes = []
        for i, k in enumerate(keys):
            if not isinstance(k, dict):
                raise ValueError(f"keyframe {i} must be an object")
            for key in k:
                if key not in ("time", "step", "camera"):
                    raise ValueError(f"keyframe {i}: unknown key '{key}' (known: time, step, camera)")
            if not isinstance(k.get("time"), (int, float)) or isinstance(k.get("time"), bool):
                raise ValueError(f"keyframe {i}: time must be a number")
            step = k.get("step", 0)
            if not isinstance(step, int) or isinstance(step, bool):
                raise ValueError(f"keyframe {i}: step must be an integer")
            if not isinstance(k.get("camera"), dict):
                raise ValueError(f"keyframe {i}: camera is missing")
            keyframes.append(Keyframe(float(k["time"]), step, full_camera(k["camera"])))
        frames = path.get("frames", 1)
        if not isinstance(frames, int) or isinstance(frames, bool):
            raise ValueError("camera path: frames must be an integer")
        return cls(keyframes, frames, path.get("interpolation", "smooth"))

    def frame(self, index: int) -> PathFrame:
        """Frame ``index`` (0 .. frames - 1): eye and target interpolated, up interpolated and made
        perpendicular to the view direction, fov, ortho height, near and far linearly, the step
        the nearest integer to the keys' steps interpolated linearly."""
        if not 0 <= index < self.frames:
            raise IndexError(f"camera path frame {index} is outside 0..{self.frames - 1}")
        keys = self.keyframes
        if len(keys) == 1:
            return PathFrame(dict(keys[0].camera), keys[0].step)
        front, back = keys[0].time, keys[-1].time
        t = front if self.frames == 1 else front + (back - front) * float(index) / float(self.frames - 1)
        i = 0
        while i + 2 < len(keys) and t > keys[i + 1].time:
            i += 1
        a, b = keys[i], keys[i + 1]
        w = min(max((t - a.time) / (b.time - a.time), 0.0), 1.0)
        ca, cb = a.camera, b.camera

        def lerp(x: float, y: float) -> float:
            return x + (y - x) * w

        if self.interpolation == "smooth":
            k0 = keys[i - 1 if i > 0 else i]
            k3 = keys[min(i + 2, len(keys) - 1)]
            # At the ends, mirror the neighbour's time so that the spline stays defined.
            t0 = k0.time if i > 0 else a.time - (b.time - a.time)
            t3 = k3.time if i + 2 < len(keys) else b.time + (b.time - a.time)
            eye = _catmull_rom(_v(k0.camera["eye"]), _v(ca["eye"]), _v(cb["eye"]), _v(k3.camera["eye"]),
                               t0, a.time, b.time, t3, t)
            target = _catmull_rom(_v(k0.camera["target"]), _v(ca["target"]), _v(cb["target"]),
                                  _v(k3.camera["target"]), t0, a.time, b.time, t3, t)
        else:
            eye = _mix(_v(ca["eye"]), _v(cb["eye"]), w)
            target = _mix(_v(ca["target"]), _v(cb["target"]), w)
        forward = _normalize(_sub(target, eye))
        up = _mix(_v(ca["up"]), _v(cb["up"]), w)
        up = _sub(up, _scale(forward, _dot(up, forward)))
        up = _normalize(up) if math.sqrt(_dot(up, up)) > 1e-9 else _v(ca["up"])
        camera = dict(ca)
        camera.update(eye=list(eye), target=list(target), up=list(up),
                      fov_y_deg=lerp(ca["fov_y_deg"], cb["fov_y_deg"]),
                      ortho_height=lerp(ca["ortho_height"], cb["ortho_height"]),
                      near=lerp(ca["near"], cb["near"]), far=lerp(ca["far"], cb["far"]))
        return PathFrame(camera, _round_half_away(lerp(float(a.step), float(b.step))))

    def __iter__(self):
        return (self.frame(i) for i in range(self.frames))

    def __len__(self) -> int:
        return self.frames
