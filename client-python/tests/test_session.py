"""Every call of the Session against a real apbr-server (protocol/README.md sections 4-8)."""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from apbr_client import AsyncSession, Frame, FrameHeader, Session
from support import QUICK_QUALITY

VOXELS = 48 * 24 * 24


def test_hello_is_answered_with_welcome_and_the_dataset_list(connect):
    s = connect()
    assert s.welcome["protocol"] == 1
    assert s.welcome["limits"]["max_unacked_frames"] >= 1
    assert sorted(s.dataset_names) == ["blobs", "sample"]
    sample = next(d for d in s.datasets if d["name"] == "sample")
    assert sample["dims"] == [48, 24, 24]
    assert sample["steps"] == 2


def test_open_returns_the_session_state_and_a_histogram_per_field(connect):
    s = connect()
    opened = s.open("sample")
    assert opened["dataset"] == "sample"
    fields = [tf["field"] for tf in opened["transfer_functions"]]
    assert sorted(s.histograms) == sorted(fields) and len(fields) == 2
    for histogram in s.histograms.values():
        assert histogram.bins.sum() == VOXELS
        assert len(histogram.edges) == len(histogram.bins) + 1
    assert s.camera_state["target"] == opened["camera"]["target"]
    assert s.time_state == opened["time"]


def test_frame_is_an_rgb_array_with_its_header(connect):
    s = connect()
    s.open("sample")
    frame = s.frame()
    assert isinstance(frame, Frame) and isinstance(frame.header, FrameHeader)
    image, header = frame
    assert image.dtype == np.uint8 and image.shape == (header.height, header.width, 3)
    assert header.step == 0 and header.renderer in ("opbr", "ipbr") and header.ensembles >= 1
    assert header.codec == "jpeg" and header.script_command is None
    assert isinstance(header.request_id, int)  # the open's id: the frame shows its effect


def test_frames_are_acknowledged_as_they_are_taken(connect):
    # Section 8: the server sends at most max_unacked_frames ahead of the acks. Frames not taken
    # are not acknowledged, so the window fills and stays full; taking them opens it again.
    s = connect()
    window = s.welcome["limits"]["max_unacked_frames"]
    s.quality(ensembles=64)  # many refinement frames: more than the window
    s.open("sample")
    deadline = time.monotonic() + 30
    while s.frames_waiting < window and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # long enough for several more refinement frames, were they sent
    assert s.frames_waiting == window
    still = s.still_frame()
    assert still.header.ensembles == 64
    assert still.header.frame > window
    assert s.stats()["frames_sent"] == still.header.frame


def test_still_frame_is_the_refined_frame_at_the_target(connect):
    s = connect()
    s.quality(ensembles=4)
    s.open("sample")
    still = s.still_frame()
    assert still.header.still and still.header.ensembles == 4
    assert still.image.shape == (96, 96, 3)
    # Nothing changed: the same refined frame is the answer again, without waiting.
    assert s.still_frame(timeout=0.5) is still


def test_camera_keeps_the_keys_not_given_and_frames_carry_its_id(connect):
    s = connect()
    s.quality(**QUICK_QUALITY)
    s.open("sample")
    target = s.camera_state["target"]
    rid = s.camera(eye=[60.0, -30.0, 30.0], up=[0.0, 0.0, 1.0])
    assert s.camera_state["target"] == target and s.camera_state["eye"] == [60.0, -30.0, 30.0]
    assert s.frame().header.request_id == rid
    assert s.camera(eye=[60.0, -30.0, 30.0]) is None  # unchanged: nothing sent


def test_orbit_turns_the_eye_about_the_target_around_up(connect):
    s = connect()
    s.quality(**QUICK_QUALITY)
    s.open("sample")
    before = s.camera_state
    rid = s.orbit(90)
    after = s.camera_state
    a = np.subtract(before["eye"], before["target"])
    b = np.subtract(after["eye"], after["target"])
    up = np.asarray(before["up"]) / np.linalg.norm(before["up"])
    assert np.linalg.norm(b) == pytest.approx(np.linalg.norm(a))
    assert np.dot(b, up) == pytest.approx(np.dot(a, up))  # the height along up is kept
    pa, pb = a - np.dot(a, up) * up, b - np.dot(b, up) * up
    assert math.degrees(math.atan2(np.dot(np.cross(pa, pb), up), np.dot(pa, pb))) == pytest.approx(90)
    assert s.frame().header.request_id == rid


def test_zoom_moves_the_eye_towards_the_target(connect):
    s = connect()
    s.quality(**QUICK_QUALITY)
    s.open("sample")
    before = s.camera_state
    rid = s.zoom(2)
    after = s.camera_state
    distance = lambda c: np.linalg.norm(np.subtract(c["eye"], c["target"]))  # noqa: E731
    assert distance(after) == pytest.approx(distance(before) / 2)
    assert after["near"] < distance(after)
    assert s.frame().header.request_id == rid


def test_tf_with_points_and_with_a_preset_change_the_frame(connect):
    s = connect()
    s.render(mode="ipbr", estimator="expected", ensembles=1, target_quality={"ensembles": 1}, codec="png")
    s.open("blobs")
    # Nothing opaque: every pixel is the background, (0.08, 0.08, 0.1) * 255 rounded.
    s.tf("density", colour=[[0, 1, 1, 1], [255, 1, 1, 1]], opacity=[[0, 0], [255, 0]])
    clear = s.still_frame()
    assert (clear.image == np.array([20, 20, 26], dtype=np.uint8)).all()
    s.tf("density", "grey-ramp")
    ramp = s.still_frame()
    assert (ramp.image != clear.image).any(axis=2).mean() > 0.05


def test_step_shows_the_time_step(connect):
    s = connect()
    s.quality(**QUICK_QUALITY)
    s.open("sample")
    s.step(1)
    frame = s.still_frame()
    assert frame.header.step == 1
    assert s.time_state["step"] == 1


@pytest.mark.parametrize("mode,renderer", [("auto", "ipbr"), ("opbr", "opbr")])
def test_play_animates_the_steps_and_pause_refines(connect, mode, renderer):
    s = connect()
    s.quality(**QUICK_QUALITY)
    s.open("sample")
    if mode != "auto":
        s.mode(mode)
    assert s.still_frame().header.renderer == renderer  # the paused view's, before playing
    s.play(rate=20)
    steps, renderers = set(), set()
    for _ in range(40):
        header = s.frame().header
        steps.add(header.step)
        renderers.add(header.renderer)
        if steps == {0, 1}:
            break
    assert steps == {0, 1}
    # Section 5.5: playing frames take the APBR choice: the sample's bricks fit the budget, so
    # I-PBR in mode auto; forced O-PBR plays animations of per-step particle sets.
    assert renderers == {renderer}
    s.pause()
    assert s.still_frame().header.still
    assert s.time_state["play"] is False


def test_mode_chooses_the_renderer(connect):
    s = connect()
    s.quality(**QUICK_QUALITY)
    s.open("sample")
    s.mode("opbr")
    assert s.still_frame().header.renderer == "opbr"
    s.mode("ipbr")
    assert s.still_frame().header.renderer == "ipbr"
    assert s.stats()["mode"] == "ipbr"


def test_quality_sets_the_target_the_session_reports(connect):
    # The target is part of the render settings that `opened` reports (section 6.3). (Whether
    # refinement stops at a PSNR target is the server's business; at the time of writing it
    # does not on these datasets, so no frame is awaited here.)
    s = connect()
    s.quality(psnr_db=30)
    assert s.open("sample")["render"]["target_quality"] == {"psnr_db": 30}
    s.quality(ensembles=8, estimator="expected")
    assert s.open("sample")["render"]["target_quality"] == {"ensembles": 8}
    assert s.opened["render"]["estimator"] == "expected"
    with pytest.raises(ValueError):
        s.quality()


def test_histogram_of_a_field_at_a_step(connect):
    s = connect()
    s.open("sample")
    histogram = s.histogram("rbc", step=1, bins=16)
    assert histogram.field == "rbc" and histogram.step == 1
    assert len(histogram.bins) == 16 and histogram.bins.sum() == VOXELS
    assert histogram.range[0] <= histogram.range[1]


def test_stats_and_ping_answer(connect):
    s = connect()
    s.open("sample")
    s.frame()
    stats = s.stats()
    assert stats["type"] == "stats" and stats["budget_bytes"] > 0 and stats["frames_sent"] >= 1
    assert s.ping() >= 0.0


def test_save_writes_the_frame(connect, tmp_path):
    from PIL import Image
    s = connect()
    s.quality(**QUICK_QUALITY)
    s.open("sample")
    jpeg = s.still_frame()
    assert s.save(tmp_path / "still.jpg").read_bytes() == jpeg.data
    assert (np.array(Image.open(s.save(tmp_path / "still.png"))) == jpeg.image).all()
    s.render(codec="png")
    s.orbit(10)
    png = s.still_frame()
    assert s.save(tmp_path / "png.png").read_bytes() == png.data


def test_async_session_is_usable_from_asyncio(server, schema):
    async def run():
        core = AsyncSession(server.url, viewport=(64, 64), on_send=schema.on_send)
        await core.connect(30)
        replies = await core.request({"type": "ping"}, "pong", 30)
        await core.close()
        return replies[-1]

    assert asyncio.run(run())["type"] == "pong"


def test_session_works_inside_a_running_event_loop(server, schema):
    # A notebook cell runs with an event loop already running in its thread: the session's own
    # loop runs on its own thread, so its blocking calls work there too.
    async def cell():
        with Session(server.url, viewport=(64, 64), on_send=schema.on_send) as s:
            s.open("sample")
            return s.frame()

    assert asyncio.run(cell()).image.ndim == 3
