"""The package's parts that need no server: the frame layout, camera paths, orbit and zoom."""
from __future__ import annotations

import json
import math
import struct

import pytest

from apbr_client import CameraPath, FrameFormatError, FrameHeader, decode_frame
from apbr_client.messages import PNG_SIGNATURE, orbit_camera, zoom_camera

HEADER = {"type": "frame", "frame": 3, "request_id": 7, "step": 1, "renderer": "ipbr", "ensembles": 4,
          "width": 2, "height": 1, "codec": "png", "render_ms": 1.5, "encode_ms": 0.25, "still": True,
          "image_bytes": 12, "script_command": None}


def frame_bytes(header=HEADER, image=PNG_SIGNATURE + b"data", length=None) -> bytes:
    text = json.dumps(header).encode()
    return struct.pack("<I", len(text) if length is None else length) + text + image


def test_a_frame_splits_into_its_header_and_image():
    header, image = decode_frame(frame_bytes())
    assert header == HEADER and image == PNG_SIGNATURE + b"data"
    parsed = FrameHeader.from_json(header)
    assert (parsed.frame, parsed.request_id, parsed.still, parsed.script_command) == (3, 7, True, None)


@pytest.mark.parametrize("message", [
    b"\x01\x00",                                           # shorter than the length
    frame_bytes(length=1),                                 # H below 2
    frame_bytes(length=10_000),                            # H beyond the message
    frame_bytes(image=PNG_SIGNATURE + b"dat"),             # image_bytes says 12
    frame_bytes(image=b"\xff\xd8\xff" + b"123456789"),     # a JPEG signature in a PNG frame
    frame_bytes(header=[1, 2]),                            # not an object
], ids=["short", "header-too-short", "header-beyond", "image-length", "signature", "not-object"])
def test_a_malformed_frame_is_rejected(message):
    with pytest.raises(FrameFormatError):
        decode_frame(message)


def test_a_header_without_a_field_is_rejected():
    with pytest.raises(FrameFormatError):
        FrameHeader.from_json({k: v for k, v in HEADER.items() if k != "still"})


CAM_A = {"eye": [10, 0, 0], "target": [0, 0, 0], "up": [0, 0, 1], "fov_y_deg": 30, "near": 1, "far": 100}
CAM_B = {"eye": [0, 10, 0], "target": [0, 0, 0], "up": [0, 0, 1], "fov_y_deg": 50, "near": 1, "far": 200}


def path(interpolation="linear", frames=3, keys=((0, 0, CAM_A), (1, 1, CAM_B))):
    return CameraPath.from_json({"frames": frames, "interpolation": interpolation,
                                 "keyframes": [{"time": t, "step": s, "camera": c} for t, s, c in keys]})


@pytest.mark.parametrize("interpolation", ["linear", "smooth"])
def test_a_path_starts_and_ends_at_its_keys(interpolation):
    p = path(interpolation)
    assert p.frame(0).camera["eye"] == pytest.approx(CAM_A["eye"])
    assert p.frame(2).camera["eye"] == pytest.approx(CAM_B["eye"])
    assert p.frame(2).camera["fov_y_deg"] == pytest.approx(50)


def test_a_linear_path_is_halfway_in_the_middle_and_rounds_the_step_half_away():
    middle = path("linear").frame(1)
    assert middle.camera["eye"] == pytest.approx([5, 5, 0])
    assert middle.camera["far"] == pytest.approx(150)
    assert middle.step == 1  # 0.5 rounds away from zero, as std::llround does
    up = middle.camera["up"]
    assert math.sqrt(sum(u * u for u in up)) == pytest.approx(1)


def test_a_single_keyframe_path_is_that_camera():
    p = path(frames=4, keys=((0, 2, CAM_A),))
    assert [f.step for f in p] == [2, 2, 2, 2] and p.frame(3).camera["eye"] == [10.0, 0.0, 0.0]


@pytest.mark.parametrize("bad, text", [
    ({"frames": 2, "keyframes": []}, "no keyframes"),
    ({"frames": 2, "keyframes": [{"time": 1, "camera": CAM_A}, {"time": 0, "camera": CAM_B}]}, "times must increase"),
    ({"frames": 2, "keyframes": [{"time": 0, "camera": CAM_A, "fov": 3}]}, "unknown key 'fov'"),
    ({"frames": 0, "keyframes": [{"time": 0, "camera": CAM_A}]}, "frames must be"),
    ({"frames": 1, "keyframes": [{"time": 0, "camera": {**CAM_A, "eye": [0, 0, 0]}}]}, "eye equals target"),
    ({"frames": 1, "keyframes": [{"time": 0, "camera": {**CAM_A, "up": [1, 0, 0]}}]}, "parallel"),
])
def test_a_bad_path_names_its_problem(bad, text):
    with pytest.raises(ValueError, match=text):
        CameraPath.from_json(bad)


def test_the_sample_camera_paths_of_the_config_read(tmp_path):
    from conftest import REPO_ROOT
    sample = json.loads((REPO_ROOT / "config/cameras/sample-orbit.json").read_text())
    p = CameraPath.from_json(sample)
    assert len(p) == sample["frames"] and p.frame(len(p) - 1).step == sample["keyframes"][-1]["step"]
    script = json.loads((REPO_ROOT / "config/scripts/sample-path.json").read_text())
    command = next(c for c in script["commands"] if c["type"] == "path")
    assert len(CameraPath.from_json(command)) == command["frames"]


def test_orbit_turns_right_handed_about_up_and_four_quarters_return():
    quarter = orbit_camera(CAM_A, 90)
    assert quarter["eye"] == pytest.approx([0, 10, 0], abs=1e-12)
    c = CAM_A
    for _ in range(4):
        c = orbit_camera(c, 90)
    assert c["eye"] == pytest.approx(CAM_A["eye"], abs=1e-12)


def test_zoom_divides_the_distance_and_keeps_near_in_front():
    closer = zoom_camera({**CAM_A, "near": 8}, 4)
    assert closer["eye"] == pytest.approx([2.5, 0, 0])
    assert closer["near"] == pytest.approx(1.25) and closer["far"] == CAM_A["far"]
    farther = zoom_camera(CAM_A, 0.5)
    assert farther["eye"] == pytest.approx([20, 0, 0]) and farther["far"] == pytest.approx(200)
    with pytest.raises(ValueError):
        zoom_camera(CAM_A, 0)
