"""The OAK driver's pipeline and calibration code paths, without a device.

Frames are fed by host nodes through depthai's real Sync node and queues in a
host-only pipeline (``dai.Pipeline(False)``); calibrations are
``dai.CalibrationHandler`` objects built in code and loaded from JSON; a
device search with nothing plugged in must fail fast and clearly.

Hardware check (skipped unless asked for):
``MOTIONCAL_HARDWARE=oak [MOTIONCAL_OAK_URL=oak://MXID] pytest tests/drivers/test_oak.py``
"""

from __future__ import annotations

import datetime
import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import depthai as dai
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.interfaces import Camera
from drivers.oak import (
    CM_PER_M,
    OakCamera,
    OakError,
    OakSettings,
    calibration_document,
    calibration_from_handler,
    flash_user_calibration,
    frame_intrinsics,
    link_synced,
    open_device,
    open_oak,
    parse_oak_url,
    read_factory_calibration,
    save_current_calibration,
)
from service.registry import DeviceUrlError, open_camera
from sim_backend.stereo_rig import SimOakEeprom

S = dai.CameraBoardSocket
REPO = Path(__file__).resolve().parents[2]

K_RGB = [[1500.0, 0.0, 960.0], [0.0, 1502.0, 540.0], [0.0, 0.0, 1.0]]  # at 1920 x 1080
K_LEFT = [[800.0, 0.0, 641.5], [0.0, 801.0, 399.5], [0.0, 0.0, 1.0]]  # at 1280 x 800
K_RIGHT = [[805.0, 0.0, 638.0], [0.0, 806.0, 402.0], [0.0, 0.0, 1.0]]
DIST = [-0.1, 0.05, 0.001, -0.002, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
R_RIGHT_LEFT = Rotation.from_rotvec([0.002, -0.004, 0.001]).as_matrix()
T_RIGHT_LEFT_CM = [-7.5, 0.1, 0.05]  # depthai's left -> right translation, centimetres
T_RGB_RIGHT_CM = [3.75, 0.0, -0.2]
LENS = 135


def factory_handler() -> dai.CalibrationHandler:
    """An OAK-D-like EEPROM: three cameras, left -> right -> RGB extrinsics (cm)."""
    h = dai.CalibrationHandler()
    h.setBoardInfo("DM9098", "R3M2E3")
    h.setProductName("OAK-D-TEST")
    for socket, K, size in (
        (S.CAM_A, K_RGB, (1920, 1080)),
        (S.CAM_B, K_LEFT, (1280, 800)),
        (S.CAM_C, K_RIGHT, (1280, 800)),
    ):
        h.setCameraIntrinsics(socket, K, *size)
        h.setDistortionCoefficients(socket, DIST)
        h.setCameraType(socket, dai.CameraModel.Perspective)
    h.setCameraExtrinsics(
        S.CAM_B, S.CAM_C, R_RIGHT_LEFT.tolist(), T_RIGHT_LEFT_CM, [-7.5, 0.0, 0.0]
    )
    h.setCameraExtrinsics(S.CAM_C, S.CAM_A, np.eye(3).tolist(), T_RGB_RIGHT_CM, [3.75, 0.0, 0.0])
    h.setStereoLeft(S.CAM_B, np.eye(3).tolist())
    h.setStereoRight(S.CAM_C, np.eye(3).tolist())
    h.setLensPosition(S.CAM_A, LENS)
    return h


SIZES = {"rgb": (1280, 720), "left": (640, 400), "right": (640, 400)}


def _check_calibration(cal, t_right_left_cm=T_RIGHT_LEFT_CM):
    # Same aspect ratio: every entry scales (depthai's c * s convention).
    assert np.allclose(cal.streams["left"].K, np.array(K_LEFT) * [[0.5], [0.5], [1.0]])
    assert np.allclose(cal.streams["rgb"].K, np.array(K_RGB) * [[2 / 3], [2 / 3], [1.0]])
    assert cal.streams["right"].image_size == (640, 400)
    assert np.allclose(cal.streams["left"].dist, DIST, atol=1e-7)  # stored as float32
    assert cal.streams["left"].model == "Perspective"
    # Extrinsics in metres: T_right_left maps left-camera coordinates to right-camera ones.
    assert np.allclose(cal.T_right_left[:3, :3], R_RIGHT_LEFT, atol=1e-6)
    assert np.allclose(cal.T_right_left[:3, 3], np.array(t_right_left_cm) / CM_PER_M, atol=1e-7)
    T_rgb_right = np.eye(4)
    T_rgb_right[:3, 3] = np.array(T_RGB_RIGHT_CM) / CM_PER_M
    assert np.allclose(cal.T_rgb_left, T_rgb_right @ cal.T_right_left, atol=1e-7)
    assert cal.rgb_lens_position == LENS
    assert cal.product == "OAK-D-TEST"


def test_factory_calibration_from_a_handler_built_in_code():
    handler = factory_handler()
    cal = calibration_from_handler(handler, SIZES)
    _check_calibration(cal)
    # depthai's own metre output agrees with the driver's centimetre conversion.
    T_m = np.array(handler.getCameraExtrinsics(S.CAM_B, S.CAM_C, False, dai.LengthUnit.METER))
    assert np.allclose(T_m, cal.T_right_left, atol=1e-7)
    # depthai takes a 16:9 calibration as the centre of a taller (4:3) sensor: a 4:3
    # output has the pixel scale of the same width and sees rows outside it. Whether
    # the device's sensor crop agrees is checked on the frames (test below).
    tall = calibration_from_handler(handler, {"rgb": (1280, 960)}).streams["rgb"].K
    s = 1280 / 1920
    expected = [[1500 * s, 0, 960 * s], [0, 1502 * s, 540 * s + (960 - 1080 * s) / 2], [0, 0, 1]]
    assert np.allclose(tall, expected)
    doc = json.loads(json.dumps(cal.to_document()))
    assert doc["streams"]["left"]["K"][0][0] == pytest.approx(400.0)


def test_factory_calibration_loaded_from_json(tmp_path):
    path = tmp_path / "eeprom.json"
    assert factory_handler().eepromToJsonFile(path)
    _check_calibration(calibration_from_handler(dai.CalibrationHandler(path), SIZES))
    # Edit the JSON the way a device stores it (translation in cm) and read it back.
    data = json.loads(path.read_text())
    for socket, cam in data["cameraData"]:
        if socket == int(S.CAM_B):
            cam["extrinsics"]["translation"]["x"] = -10.0
    edited = calibration_from_handler(dai.CalibrationHandler.fromJson(data), SIZES)
    assert edited.T_right_left[0, 3] == pytest.approx(-0.10)
    _check_calibration(edited, [-10.0, 0.1, 0.05])


def test_missing_calibration_data_is_named():
    h = dai.CalibrationHandler()
    h.setCameraIntrinsics(S.CAM_B, K_LEFT, 1280, 800)
    h.setCameraIntrinsics(S.CAM_C, K_RIGHT, 1280, 800)
    with pytest.raises(OakError, match="no data for the rgb camera"):
        calibration_from_handler(h, SIZES)
    with pytest.raises(OakError, match="no left-to-right extrinsics"):
        calibration_from_handler(h, {"left": (640, 400), "right": (640, 400)})


# --------------------------------------------------------------------------- host pipeline


class HostSensor(dai.node.ThreadedHostNode):
    """Plays one OAK camera on the host. Frame ``k`` is exposed at ``k / fps`` on the
    host clock (every sensor on the same grid, as the OAK's mono pair is), stamped
    with that time plus ``offset_s``, and has the grey level ``k % 200``; frames
    with ``k % drop_every == 0`` are not sent, none after ``stop_after`` frames.
    A transformation carrying ``K`` is attached when given; CameraControl
    messages arriving on ``control`` are recorded."""

    def __init__(self, size, colour, fps, offset_s=0.0, K=None, stop_after=None, drop_every=None):
        super().__init__()
        self.output = self.createOutput()
        self.control = self.createInput(blocking=False, queueSize=8)
        self.size, self.colour, self.period = size, colour, 1.0 / fps
        self.offset_s, self.K = offset_s, K
        self.stop_after, self.drop_every = stop_after, drop_every
        self.controls: list[dict] = []

    def _record_controls(self) -> None:
        cmd = dai.CameraControl.Command
        while (msg := self.control.tryGet()) is not None:
            self.controls.append(
                {
                    "ae_lock": msg.getCommand(cmd.AE_LOCK),
                    "af_mode": msg.getCommand(cmd.AF_MODE),
                    "lens": msg.getLensPosition() if msg.getCommand(cmd.MOVE_LENS) else None,
                    "exposure_us": msg.getExposureTime().total_seconds() * 1e6,
                    "iso": msg.getSensitivity(),
                }
            )

    def run(self):
        w, h = self.size
        sent = 0
        while self.isRunning():
            self._record_controls()
            k = int(dai.Clock.now().total_seconds() / self.period) + 1
            time.sleep(max(k * self.period - dai.Clock.now().total_seconds(), 0.0))
            if self.stop_after is not None and sent >= self.stop_after:
                continue
            if self.drop_every is not None and k % self.drop_every == 0:
                continue
            frame = dai.ImgFrame()
            if self.colour:
                frame.setCvFrame(np.full((h, w, 3), k % 200, np.uint8), dai.ImgFrame.Type.BGR888i)
            else:
                frame.setCvFrame(np.full((h, w), k % 200, np.uint8), dai.ImgFrame.Type.GRAY8)
            frame.setTimestamp(datetime.timedelta(seconds=k * self.period + self.offset_s))
            frame.setSequenceNum(k)
            if self.K is not None:
                frame.setTransformation(dai.ImgTransformation(w, h, self.K))
            self.output.send(frame)
            sent += 1


FPS = 30.0


def host_camera(
    settings: OakSettings,
    calibration=None,
    right_stop_after=None,
    rgb_K=None,
    left_K=None,
    right_drop_every=None,
):
    """An :class:`OakCamera` on a host-only pipeline fed by three host sensors."""
    pipeline = dai.Pipeline(False)
    sensors = {
        "rgb": pipeline.create(HostSensor, settings.rgb_size, True, FPS, 0.004, rgb_K),
        "left": pipeline.create(HostSensor, settings.mono_size, False, FPS, 0.0, left_K),
        "right": pipeline.create(
            HostSensor,
            settings.mono_size,
            False,
            FPS,
            0.0,
            None,
            right_stop_after,
            right_drop_every,
        ),
    }
    queue = link_synced(
        pipeline,
        {n: s.output for n, s in sensors.items()},
        settings.sync_threshold_s,
        run_on_host=True,
    )
    controls = {n: s.control.createInputQueue() for n, s in sensors.items()}
    camera = OakCamera(
        pipeline, queue, tuple(sensors), settings, calibration, controls, LENS, label="host OAK"
    )
    return camera, sensors


@pytest.fixture
def cleanup():
    """Close cameras and drop depthai objects before the interpreter exits."""
    cameras = []
    yield cameras
    for cam in cameras:
        cam.close()
    cameras.clear()
    gc.collect()


SMALL = {"rgb_size": (96, 54), "mono_size": (64, 40), "fps": FPS, "ae_settle_s": 0.1}


def test_synchronised_fresh_stereo_sets_through_the_sync_node(cleanup):
    settings = OakSettings(mode="stereo", grab_timeout_s=2.0, **SMALL)
    # The right sensor misses every third frame: the Sync node must never pair a
    # left frame with the right one of the next period (33 ms > the 17 ms threshold).
    cam, _ = host_camera(settings, right_drop_every=3)
    cleanup.append(cam)
    assert isinstance(cam, Camera)
    assert cam.stereo and cam.image_size == (64, 40)
    last = -1.0
    for _ in range(6):
        asked = dai.Clock.now().total_seconds()
        frames = cam.grab_set()
        # Every stream, one instant: the same frame counter, timestamps within the threshold.
        levels = {n: int(img.flat[0]) for n, img in frames.images.items()}
        assert len(set(levels.values())) == 1, levels
        stamps = frames.timestamps.values()
        assert max(stamps) - min(stamps) <= settings.sync_threshold_s
        assert min(stamps) >= asked  # exposed after the grab was asked for
        assert frames.images["rgb"].shape == (54, 96, 3) and frames.images["left"].shape == (40, 64)
        assert frames.sequence > last
        last = frames.sequence
    frame = cam.grab()
    assert frame.image.shape == frame.image_right.shape == (40, 64)
    assert int(frame.image.flat[0]) == int(frame.image_right.flat[0])


def recorded_controls(sensor, timeout_s: float = 5.0) -> list[dict]:
    """The controls a host sensor has received; its thread reads them once per frame,
    so one sent just before a grab may be recorded a frame period later."""
    deadline = time.monotonic() + timeout_s
    while not sensor.controls and time.monotonic() < deadline:
        time.sleep(0.01)
    return sensor.controls


def test_focus_and_exposure_are_locked_when_the_routine_starts(cleanup):
    cam, sensors = host_camera(OakSettings(**SMALL))
    cleanup.append(cam)
    cam.grab()
    rgb, left = recorded_controls(sensors["rgb"]), recorded_controls(sensors["left"])
    assert len(rgb) == 1 and len(left) == 1
    assert rgb[0]["ae_lock"] and rgb[0]["af_mode"] and rgb[0]["lens"] == LENS
    assert left[0]["ae_lock"] and left[0]["lens"] is None  # fixed-focus mono sensors
    manual = OakSettings(exposure_us=8000, iso=800, **SMALL)
    cam2, sensors2 = host_camera(manual)
    cleanup.append(cam2)
    cam2.grab()
    ctrl = recorded_controls(sensors2["right"])[0]
    assert ctrl["exposure_us"] == pytest.approx(8000) and ctrl["iso"] == 800
    assert not ctrl["ae_lock"]


def test_rgb_mode_and_frame_intrinsics_override(cleanup):
    cal = calibration_from_handler(
        factory_handler(), {"rgb": (96, 54), "left": (64, 40), "right": (64, 40)}
    )
    K_cropped = cal.streams["rgb"].K.copy()
    K_cropped[1, 2] += 3.0  # the sensor crop is 3 px off what the calibration assumed
    cam, _ = host_camera(
        OakSettings(mode="rgb", **SMALL),
        cal,
        rgb_K=K_cropped.tolist(),
        left_K=cal.streams["left"].K.tolist(),
    )
    cleanup.append(cam)
    frame = cam.grab()
    assert not cam.stereo and cam.image_size == (96, 54)
    assert frame.image.shape == (54, 96, 3) and frame.image_right is None
    assert np.allclose(cam.factory_calibration.streams["rgb"].K, K_cropped)
    assert np.allclose(cam.factory_calibration.streams["left"].K, cal.streams["left"].K)
    assert len(cam.calibration_notes) == 1 and cam.calibration_notes[0].startswith("rgb:")
    meta = json.loads(json.dumps(cam.metadata()))
    assert meta["lens_position"] == LENS and meta["factory_calibration"]["product"] == "OAK-D-TEST"


def test_a_stalled_stream_fails_the_grab_clearly(cleanup):
    cam, _ = host_camera(OakSettings(grab_timeout_s=0.4, **SMALL), right_stop_after=3)
    cleanup.append(cam)
    t0 = time.monotonic()
    with pytest.raises(OakError, match=r"no synchronised frame set from host OAK within 0.4 s"):
        cam.grab()
    assert time.monotonic() - t0 < 1.5
    cam.close()
    cam.close()  # idempotent
    with pytest.raises(OakError, match="closed"):
        cam.grab()


def test_a_mode_without_its_streams_is_refused():
    pipeline = dai.Pipeline(False)
    rgb = pipeline.create(HostSensor, (32, 18), True, FPS)
    queue = link_synced(pipeline, {"rgb": rgb.output}, 0.01, run_on_host=True)
    with pytest.raises(OakError, match="no left, right stream for mode 'stereo'"):
        OakCamera(pipeline, queue, ("rgb",), OakSettings(), None)
    del queue, rgb, pipeline
    gc.collect()


def test_frame_intrinsics_of_a_frame_without_transformation_is_none():
    frame = dai.ImgFrame()
    frame.setCvFrame(np.zeros((4, 6), np.uint8), dai.ImgFrame.Type.GRAY8)
    assert frame_intrinsics(frame) is None
    frame.setTransformation(dai.ImgTransformation(6, 4, K_LEFT))
    assert np.allclose(frame_intrinsics(frame), K_LEFT)


# --------------------------------------------------------------------------- devices


def test_urls():
    assert parse_oak_url("oak://") == (None, OakSettings())
    device, s = parse_oak_url("oak://18443010D1C2F41200?mode=rgb&rgb=1280x720&fps=5&focus=120")
    assert device == "18443010D1C2F41200"
    assert (s.mode, s.rgb_size, s.fps, s.focus) == ("rgb", (1280, 720), 5.0, 120)
    assert parse_oak_url("oak://192.168.1.44")[0] == "192.168.1.44"
    with pytest.raises(ValueError, match="mode"):
        parse_oak_url("oak://?mode=depth")
    with pytest.raises(ValueError, match="unknown options"):
        parse_oak_url("oak://?zoom=2")
    # Through the registry, a bad URL is refused before any device search.
    with pytest.raises(DeviceUrlError, match=r"rgb='big' is not a size WxH"):
        open_camera("oak://?rgb=big")
    with pytest.raises(ValueError, match=r"0\.\.255"):
        parse_oak_url("oak://?focus=300")


_NO_DEVICE_SCRIPT = """
import sys, time
from drivers.oak import OakError, open_oak
t0 = time.monotonic()
try:
    open_oak(sys.argv[1]).close()
    print("0|DEVICE FOUND")
except OakError as exc:
    print(f"{time.monotonic() - t0:.2f}|{exc}")
"""


def _start_without_device(url: str, env_timeout: str | None) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "DEPTHAI_SEARCH_TIMEOUT"}
    if env_timeout is not None:
        env["DEPTHAI_SEARCH_TIMEOUT"] = env_timeout
    return subprocess.Popen(
        [sys.executable, "-c", _NO_DEVICE_SCRIPT, url],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _result(proc: subprocess.Popen) -> tuple[float, str]:
    stdout, stderr = proc.communicate(timeout=60)
    elapsed, _, message = stdout.strip().rpartition("\n")[-1].partition("|")
    assert message, stdout + stderr
    if message == "DEVICE FOUND":
        pytest.skip("an OAK device is connected: the no-device path cannot be tested")
    return float(elapsed), message


def test_no_device_fails_fast_with_a_clear_message():
    # Two fresh processes (depthai reads DEPTHAI_SEARCH_TIMEOUT once per process), at once.
    default = _start_without_device("oak://", None)
    by_id = _start_without_device("oak://1844301011F4C51200", "300")
    # The driver's own search timeout (2 s) instead of depthai's 10 s.
    elapsed, message = _result(default)
    assert "cannot find any OAK device" in message and "2000 ms" in message
    assert elapsed < 8.0  # depthai alone: 11 s
    # A user's shorter DEPTHAI_SEARCH_TIMEOUT is respected; the MXID is named.
    elapsed, message = _result(by_id)
    assert "cannot find OAK device '1844301011F4C51200'" in message and "300 ms" in message
    assert elapsed < 4.0


# --------------------------------------------------------------------------- writing


def test_the_current_calibration_is_saved_before_anything_is_written(tmp_path):
    device = SimOakEeprom(factory_handler())
    saved = save_current_calibration(device, tmp_path / "job" / "before.json")
    assert device.calls == ["readCalibration"]  # read, nothing written
    again = dai.CalibrationHandler(str(tmp_path / "job" / "before.json"))
    assert calibration_document(again) == calibration_document(saved)
    assert calibration_document(saved) == calibration_document(factory_handler())


def test_a_calibration_is_flashed_to_the_user_area_and_read_back():
    device = SimOakEeprom(factory_handler())
    new = factory_handler()
    new.setCameraIntrinsics(S.CAM_B, [[812.0, 0, 640.0], [0, 813.0, 400.0], [0, 0, 1]], 1280, 800)
    written = flash_user_calibration(device, new)
    assert "flashFactoryCalibration" not in device.calls
    assert calibration_document(written) == calibration_document(new)
    assert device.readCalibration().getCameraIntrinsics(S.CAM_B)[0][0] == 812.0
    factory = read_factory_calibration(device)
    assert calibration_document(factory) == calibration_document(factory_handler())


class ForgetfulEeprom(SimOakEeprom):
    """A device whose user area does not keep what was flashed."""

    def flashCalibration(self, calibration):
        self.calls.append("flashCalibration")


def test_a_write_the_device_does_not_keep_is_an_error():
    device = ForgetfulEeprom(factory_handler())
    new = factory_handler()
    new.setLensPosition(S.CAM_A, 100)
    with pytest.raises(OakError, match="read back differs"):
        flash_user_calibration(device, new)


@pytest.mark.skipif(
    os.environ.get("MOTIONCAL_HARDWARE") != "oak",
    reason="needs an OAK camera: MOTIONCAL_HARDWARE=oak [MOTIONCAL_OAK_URL=oak://MXID] "
    "pytest tests/drivers/test_oak.py",
)
def test_hardware_factory_calibration_reads_without_writing(tmp_path):
    """Reads only: the write path is tested on SimOakEeprom, never on a user's device."""
    device_id, _ = parse_oak_url(os.environ.get("MOTIONCAL_OAK_URL", "oak://"))
    device = open_device(device_id)
    try:
        current = save_current_calibration(device, tmp_path / "before.json")
        factory = read_factory_calibration(device)
        assert factory.getBaselineDistance(S.CAM_C, S.CAM_B, False) > 3.0  # cm
        saved = dai.CalibrationHandler(str(tmp_path / "before.json"))
        assert calibration_document(saved) == calibration_document(current)
    finally:
        device.close()


@pytest.mark.skipif(
    os.environ.get("MOTIONCAL_HARDWARE") != "oak",
    reason="needs an OAK camera: MOTIONCAL_HARDWARE=oak [MOTIONCAL_OAK_URL=oak://MXID] "
    "pytest tests/drivers/test_oak.py",
)
def test_hardware_synchronised_stereo_with_factory_calibration():
    cam = open_oak(os.environ.get("MOTIONCAL_OAK_URL", "oak://"))
    try:
        frame = cam.grab()
        assert frame.image.shape[::-1] == cam.image_size and frame.image_right is not None
        cal = cam.factory_calibration
        assert 0.03 < abs(cal.T_right_left[0, 3]) < 0.2  # a stereo baseline in metres
        assert cal.streams["left"].image_size == cam.image_size
    finally:
        cam.close()
