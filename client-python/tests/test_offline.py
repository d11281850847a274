"""Frames against `apbr render` of the same request: PNG frames exactly, JPEG frames as the offline
render encoded the server's way, camera paths frame by frame."""
from __future__ import annotations

import io
import json
import os
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from apbr_client import CameraPath
from support import CAMERA, EXACT_RENDER, mean_squared_difference, offline_png, offline_render, offline_script

SIZE = (96, 80)  # not square: a swapped width and height would show


def exact_session(connect, codec):
    s = connect(viewport=SIZE)
    s.render(codec=codec, **EXACT_RENDER)
    s.open("blobs")
    return s


def test_png_still_frame_equals_the_offline_render(connect, data_root, apbr_binary, tmp_path):
    s = exact_session(connect, "png")
    s.tf("density", "grey-ramp")
    s.camera(CAMERA)
    frame = s.still_frame()
    assert (frame.header.codec, frame.header.renderer, frame.header.ensembles) == ("png", "ipbr", 1)
    offline = offline_render(apbr_binary, data_root / "blobs.zarr", CAMERA, SIZE, tmp_path, tfs=["grey-ramp"])
    assert frame.image.shape == offline.shape == (SIZE[1], SIZE[0], 3)
    assert np.array_equal(frame.image, offline), f"{(frame.image != offline).sum()} channel values differ"


def test_png_frame_of_another_step_equals_the_offline_render(connect, data_root, apbr_binary, tmp_path):
    s = exact_session(connect, "png")
    s.camera(CAMERA)
    s.step(1)
    frame = s.still_frame()
    assert frame.header.step == 1
    offline = offline_render(apbr_binary, data_root / "blobs.zarr", CAMERA, SIZE, tmp_path, step=1)
    assert np.array_equal(frame.image, offline), f"{(frame.image != offline).sum()} channel values differ"


def test_jpeg_still_frame_is_the_offline_render_encoded_as_the_server_encodes(connect, data_root, apbr_binary,
                                                                             tmp_path):
    s = connect(viewport=SIZE)
    # One quality for moving and still frames: with a target of one ensemble the first frame is
    # already the still one, and the server encodes it at the moving quality.
    s.render(codec="jpeg", jpeg_quality_moving=90, jpeg_quality_still=90, **EXACT_RENDER)
    s.open("blobs")
    s.camera(CAMERA)
    frame = s.still_frame()
    assert frame.header.codec == "jpeg"
    offline = offline_render(apbr_binary, data_root / "blobs.zarr", CAMERA, SIZE, tmp_path)
    # The frame differs from the offline render by JPEG's noise alone: the offline image encoded
    # with the server's encoder settings (libjpeg-turbo, its fast integer DCT, 4:2:0 chroma,
    # server/src/frame_encoding.cpp) is the frame's very file.
    jpeg = encode_like_the_server(offline, 90, tmp_path)
    assert frame.data == jpeg
    reference = np.array(Image.open(io.BytesIO(jpeg)).convert("RGB"))
    assert np.array_equal(frame.image, reference)
    assert mean_squared_difference(frame.image, offline) > 0.0  # JPEG's noise is there


def encode_like_the_server(image: np.ndarray, quality: int, work) -> bytes:
    """``image`` through libjpeg-turbo's cjpeg with the server's settings: a JPEG file."""
    ppm = work / "offline.ppm"
    Image.fromarray(image).save(ppm)
    return subprocess.run([cjpeg(), "-quality", str(quality), "-dct", "fast", "-sample", "2x2", str(ppm)],
                          check=True, capture_output=True).stdout


def cjpeg() -> str:
    path = shutil.which("cjpeg")
    if path is None:
        message = "cjpeg (Debian: libjpeg-turbo-progs) is not installed"
        if os.environ.get("APBR_REQUIRE_ALL") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return path


PATH = {"frames": 3, "interpolation": "smooth", "keyframes": [
    {"time": 0, "step": 0, "camera": {"eye": [60, -40, 40], "target": [24, 12, 12], "up": [0, 0, 1],
                                      "fov_y_deg": 40, "near": 1, "far": 500}},
    {"time": 1, "step": 1, "camera": {"eye": [90, 12, 50], "target": [24, 12, 12], "up": [0, 0, 1],
                                      "fov_y_deg": 35, "near": 1, "far": 500}},
    {"time": 3, "step": 1, "camera": {"eye": [24, 70, 40], "target": [20, 12, 12], "up": [0, 0, 1],
                                      "fov_y_deg": 45, "near": 1, "far": 500}}]}


def test_camera_path_samples_the_cameras_apbr_render_script_renders(data_root, apbr_binary, tmp_path):
    # apbr render --script writes 8-bit PNGs; the same writer given each camera the package
    # samples must write the same pixels, which it does only if the cameras are the same.
    path_file = tmp_path / "path.json"
    path_file.write_text(json.dumps(PATH))
    scripted = offline_script(apbr_binary, data_root / "blobs.zarr", path_file, SIZE, tmp_path / "script")
    path = CameraPath.from_json(PATH)
    assert len(scripted) == len(path) == 3
    for i, sample in enumerate(path):
        single = offline_png(apbr_binary, data_root / "blobs.zarr", sample.camera, SIZE, tmp_path / f"camera{i}.png",
                             step=sample.step)
        assert np.array_equal(single, scripted[i]), f"frame {i}: {(single != scripted[i]).sum()} values differ"


def test_render_path_frames_equal_offline_renders_of_its_cameras(connect, data_root, apbr_binary, tmp_path):
    s = exact_session(connect, "png")
    path_file = tmp_path / "path.json"
    path_file.write_text(json.dumps({"type": "path", **PATH}))  # the form of a config/scripts command
    written = s.render_path(path_file, tmp_path / "frames")
    assert [p.name for p in written] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    for sample, file in zip(CameraPath.from_json(PATH), written):
        offline = offline_render(apbr_binary, data_root / "blobs.zarr", sample.camera, SIZE, tmp_path, step=sample.step)
        image = np.array(Image.open(file).convert("RGB"))
        assert np.array_equal(image, offline), f"{file.name}: {(image != offline).sum()} values differ"
