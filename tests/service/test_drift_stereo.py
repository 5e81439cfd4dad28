"""motioncal drift on the simulated stereo cell: the right camera's own drift reported.

One stereo calibration (``sim:stereo``), one re-check run of 4 views; the drift checked
against the stored calibration as it is and against one whose ``T_right_left`` is off
(the right camera moved on the rig since), on the same views."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from service.cli import main
from service.commands.drift import table
from service.verify import gather_and_track, read_result
from solver.drift import drift_estimate
from solver.verification import calibrated_model

SHIFT_SIGMAS = 3.0


def test_a_stereo_rigs_right_camera_drift_is_reported_and_a_moved_one_found(
    tmp_path: Path,
) -> None:
    job_dir = tmp_path / "stereo"
    rig = ["--robot", "sim?seed=4", "--camera", "sim:stereo?seed=4", "--views", "6"]
    assert main(["calibrate", *rig, "--job-dir", str(job_dir)]) == 0
    result = read_result(job_dir)
    assert result["verdict"] == "ok" and "right" in result["intrinsics"]
    _, run_dir, views = gather_and_track(job_dir, "drift", 4)
    assert len(views) >= 3 and all(v[2] for v in views)  # the new poses among the 4
    still = drift_estimate(calibrated_model(result), views)
    assert still["verdict"] == "no_drift", still["tests"]
    assert still["cameras"] == ["left", "right"]
    by_name = {p["name"]: p for p in still["parameters"]}
    right_terms = result["intrinsics"]["right"]["estimated"]
    for term in right_terms:
        assert by_name[f"right.{term}"]["sigma"] > 0
    assert by_name["right.fx"]["stored"] == result["intrinsics"]["right"]["fx"]
    text = table({**still, "directory": str(run_dir), "state": "succeeded"})
    assert "right.fx" in text and "right_left.tx" in text and "T_right_left moved" in text
    assert "right_left_translation" in text

    # the stored T_right_left off by 3 of the re-check's 1-sigma along each axis of its
    # translation's uncertainty ellipsoid: the rig's right camera is where the stored one
    # is not, as if it had moved since
    C = np.array(still["right_left_change"]["covariance_translation_mm2"]) * 1e-6
    variances, axes = np.linalg.eigh(C)
    shift = axes @ (SHIFT_SIGMAS * np.sqrt(variances) * [1, -1, 1])
    stored = copy.deepcopy(result)
    rl = stored["hand_eye"]["right_left"]
    rl["t_right_left"] = (np.asarray(rl["t_right_left"]) - shift).tolist()
    moved = drift_estimate(calibrated_model(stored), views)
    assert moved["verdict"] == "drift"
    assert moved["tests"]["right_left_translation"]["significant"], moved["tests"]
    change = {p["name"]: p for p in moved["parameters"]}
    for axis, t in enumerate("xyz"):
        p = change[f"right_left.t{t}"]
        assert abs(p["change"] - shift[axis]) < 3 * p["sigma"]
