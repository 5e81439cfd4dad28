"""The UVC driver on streams generated in the test, read through cv2.VideoCapture.

Hardware check (skipped unless asked for):
``MOTIONCAL_HARDWARE=uvc MOTIONCAL_UVC_URL=uvc://0 pytest tests/drivers/test_uvc.py``
"""

from __future__ import annotations

import os
import time

import cv2
import numpy as np
import pytest

from drivers.interfaces import Camera
from drivers.uvc import UvcCamera, UvcError, UvcSettings, open_uvc, parse_uvc_url
from service.registry import DeviceUrlError, open_camera

SIZE = (320, 240)


def _frame(i: int, size: tuple[int, int] = SIZE) -> np.ndarray:
    """Frame ``i``: left half grey level 20 i, right half 250 - 20 i, blue 100."""
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2, 1] = 20 * i
    img[:, w // 2 :, 1] = 250 - 20 * i
    img[:, :, 0] = 100
    return img


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "views.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, SIZE)
    assert writer.isOpened()
    for i in range(6):
        writer.write(_frame(i))
    writer.release()
    return path


def test_frames_come_in_order_with_their_content(video):
    cam = open_uvc(f"uvc://{video}")
    try:
        assert isinstance(cam, Camera)
        assert cam.stereo is False and cam.image_size == SIZE
        stamps = []
        for i in range(6):
            frame = cam.grab()
            assert frame.image.shape == (SIZE[1], SIZE[0], 3) and frame.image_right is None
            # MJPG is lossy: levels within a few grey values of what was written.
            assert abs(frame.image[:, : SIZE[0] // 2, 1].mean() - 20 * i) < 3
            assert abs(frame.image[:, :, 0].mean() - 100) < 3
            stamps.append(frame.timestamp)
        assert np.all(np.diff(stamps) >= 0) and abs(stamps[-1] - time.monotonic()) < 5
        with pytest.raises(UvcError, match="stream ended"):
            cam.grab()
    finally:
        cam.close()


def test_side_by_side_stereo_is_split(video):
    cam = open_uvc(f"uvc://{video}?layout=side_by_side")
    try:
        assert cam.stereo and cam.image_size == (SIZE[0] // 2, SIZE[1])
        cam.grab()
        frame = cam.grab()
        assert frame.image.shape == frame.image_right.shape == (SIZE[1], SIZE[0] // 2, 3)
        assert abs(frame.image[..., 1].mean() - 20) < 3
        assert abs(frame.image_right[..., 1].mean() - 230) < 3
    finally:
        cam.close()


def test_a_resolution_the_source_does_not_deliver_is_refused(video):
    with pytest.raises(UvcError, match="delivers 320x240, not the requested 1280x720"):
        open_uvc(f"uvc://{video}?width=1280&height=720")
    cam = open_uvc(f"uvc://{video}?width=320&height=240&fps=10")  # what it has: accepted
    cam.close()
    with pytest.raises(UvcError, match="runs at 10 fps, not the requested 30"):
        open_uvc(f"uvc://{video}?fps=30")


def test_explicit_exposure_or_focus_a_source_cannot_take_is_an_error(video):
    with pytest.raises(UvcError, match="refused manual exposure"):
        open_uvc(f"uvc://{video}?exposure=100")
    with pytest.raises(UvcError, match="refused focus"):
        open_uvc(f"uvc://{video}?focus=30")
    # The best-effort defaults are reported, not raised, on a source without controls.
    with UvcCamera(str(video)) as cam:
        assert cam.settings_report == {"autofocus_off": False, "exposure_locked": False}


def test_flushing_drops_queued_frames(video):
    cam = UvcCamera(str(video), UvcSettings(flush_frames=2))
    try:
        # Each grab drops two queued frames first: frames 2 and 5 of 0..5.
        assert abs(cam.grab().image[:, : SIZE[0] // 2, 1].mean() - 40) < 3
        assert abs(cam.grab().image[:, : SIZE[0] // 2, 1].mean() - 100) < 3
    finally:
        cam.close()


def test_an_image_sequence_stream(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), _frame(i, (64, 48)))
    cam = open_uvc(f"uvc://{tmp_path}/frame_%03d.png")
    try:
        assert cam.image_size == (64, 48)
        for i in range(3):
            assert np.array_equal(cam.grab().image, _frame(i, (64, 48)))  # lossless
    finally:
        cam.close()


def test_opened_through_the_registry(video):
    with open_camera(f"uvc://{video}?layout=side_by_side") as cam:
        assert isinstance(cam, UvcCamera) and cam.stereo
    with pytest.raises(DeviceUrlError, match=r"width='wide' is not an integer"):
        open_camera(f"uvc://{video}?width=wide&height=240")


def test_missing_cameras_and_bad_urls_are_named():
    t0 = time.monotonic()
    with pytest.raises(UvcError, match="cannot open UVC camera 7"):
        open_uvc("uvc://7")
    with pytest.raises(UvcError, match="cannot open UVC camera '/dev/video97'"):
        open_uvc("uvc:///dev/video97")
    assert time.monotonic() - t0 < 5
    assert parse_uvc_url("uvc://2?width=640&height=480&fourcc=MJPG") == (
        2,
        UvcSettings(width=640, height=480, fourcc="MJPG"),
    )
    with pytest.raises(ValueError, match="names no camera"):
        parse_uvc_url("uvc://")
    with pytest.raises(ValueError, match="both width and height"):
        parse_uvc_url("uvc://0?width=640")
    with pytest.raises(ValueError, match="unknown options"):
        parse_uvc_url("uvc://0?zoom=2")
    with pytest.raises(ValueError, match="layout"):
        parse_uvc_url("uvc://0?layout=top_bottom")


@pytest.mark.skipif(
    os.environ.get("MOTIONCAL_HARDWARE") != "uvc",
    reason="needs a UVC camera: MOTIONCAL_HARDWARE=uvc MOTIONCAL_UVC_URL=uvc://0 "
    "pytest tests/drivers/test_uvc.py",
)
def test_hardware_camera_grabs_at_the_requested_size():
    cam = open_uvc(os.environ.get("MOTIONCAL_UVC_URL", "uvc://0"))
    try:
        frame = cam.grab()
        assert frame.image.shape[1::-1] == (
            cam.image_size[0] * (2 if cam.stereo else 1),
            cam.image_size[1],
        )
        assert cam.settings_report["autofocus_off"] in (True, False)
    finally:
        cam.close()
