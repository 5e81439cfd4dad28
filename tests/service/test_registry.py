"""Device URLs: the simulated arm and cameras, options, refusals naming the problem."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.interfaces import Arm, Camera
from planner.limits import MotionLimits
from service.registry import ARM_SCHEMES, CAMERA_SCHEMES, DeviceUrlError, open_arm, open_camera
from sim_backend.arm import SimArm
from sim_backend.camera import SimCamera


def test_sim_arm_urls() -> None:
    arm = open_arm("sim")
    assert isinstance(arm, SimArm) and isinstance(arm, Arm) and arm.model.name == "ur5e"
    assert open_arm("sim:UR10e").model.name == "ur10e"
    limits = MotionLimits(max_speed=0.05)
    tuned = open_arm("sim:ur3e?time_scale=0.5&pose_noise_m=0.001&seed=2", limits)
    assert isinstance(tuned, SimArm)
    assert tuned.model.name == "ur3e" and tuned.time_scale == 0.5 and tuned.limits is limits
    assert tuned.pose_noise.position_m == 0.001 and tuned.pose_noise.rotation_rad == 0.0
    assert tuned.actual_tcp_pose() != tuned.true_tcp_pose()


def test_sim_camera_urls() -> None:
    arm = open_arm("sim")
    mono = open_camera("sim", arm)
    assert isinstance(mono, SimCamera) and isinstance(mono, Camera) and not mono.stereo
    assert mono.arm is arm and mono.image_size == (1280, 800)
    stereo = open_camera("sim:stereo?noise=0&seed=3", arm)
    assert stereo.stereo and stereo.noise_grey == 0.0
    plain = open_camera("sim:mono?distortion=0", arm)
    assert isinstance(plain, SimCamera)
    assert not np.any(plain.ground_truth.dist) and np.any(mono.ground_truth.dist)


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("robot://x", "no arm driver for 'robot'"),
        ("sim:ur9", "unknown robot model 'ur9'"),
        ("sim?speed=2", "unknown options ['speed']"),
        ("sim?time_scale=fast", "time_scale='fast' is not a number"),
    ],
)
def test_bad_arm_urls_name_the_problem(url: str, words: str) -> None:
    with pytest.raises(DeviceUrlError) as info:
        open_arm(url)
    assert words in str(info.value) and url in str(info.value)


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("webcam://0", "no camera driver for 'webcam'"),
        ("sim:fisheye", "'sim', 'sim:mono' or 'sim:stereo'"),
        ("sim?gain=3", "unknown options ['gain']"),
    ],
)
def test_bad_camera_urls_name_the_problem(url: str, words: str) -> None:
    with pytest.raises(DeviceUrlError) as info:
        open_camera(url, open_arm("sim"))
    assert words in str(info.value)


def test_a_simulated_camera_needs_an_arm() -> None:
    with pytest.raises(DeviceUrlError, match="renders from an arm"):
        open_camera("sim")


def test_the_schemes_are_listed() -> None:
    assert "sim" in ARM_SCHEMES and "sim" in CAMERA_SCHEMES
    with pytest.raises(DeviceUrlError) as info:
        open_arm("nothing://")
    for scheme in ARM_SCHEMES:
        assert repr(scheme) in str(info.value)


def test_drivers_know_nothing_of_the_simulator_or_the_service() -> None:
    """drivers/ sits below sim_backend/ and service/: no import of either, at any level."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "drivers"
    offenders = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [
                f"{path.name}: {n}" for n in names if n.split(".")[0] in ("sim_backend", "service")
            ]
    assert offenders == []
