"""The robot_cal_tools 10x10 dot-grid set (tests/data): the target method and the
target-free refinement on real images and real robot poses.

The set is imperfect (issue 4): its poses and images disagree by up to a degree
and a few centimetres, lens distortion is not negligible, and OpenCV's five
hand-eye methods spread by 0.3 degrees and 14 mm on it. What it supports:
``target``'s K within 1 % of the authors' ``camera_intr_calibrated.yaml``, and
``target`` and ``refine`` (grid dots as unknown scene points) agreeing within
1 degree, 50 mm and 4 % on the focal length.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_backend.rct_dataset import load_rct_dataset
from solver.documents.observations import parse_observations
from solver.refine import solve_refine
from solver.target import solve_target

DATA = Path(__file__).resolve().parents[2] / "data" / "robot_cal_tools_10x10"


@pytest.fixture(scope="module")
def recorded():
    assert DATA.is_dir(), f"the recorded data set is missing: {DATA}"
    return load_rct_dataset(DATA)


@pytest.fixture(scope="module")
def results(recorded):
    obs = parse_observations(recorded.observations)
    return solve_target(obs), solve_refine(obs)


def test_target_method_matches_the_authors_intrinsics(recorded, results) -> None:
    target, _ = results
    assert target["verdict"] == "ok", target["diagnostics"]
    ref = recorded.intrinsics_reference
    intr = target["intrinsics"]
    for key in ("fx", "fy", "cx", "cy"):
        assert abs(intr[key] / ref[key] - 1) < 0.01, (key, intr[key], ref[key])
    # distortion is estimated (raw detections), and the fit is at the detector's noise
    assert target["diagnostics"]["distortion_selection"]["model"] != "none"
    assert target["diagnostics"]["reprojection_rms_px"] < 0.3
    # OpenCV's own stage one agrees with the authors too
    K_cc = np.array(target["baseline"]["calibrate_camera"]["K"])
    assert abs(K_cc[0, 0] / ref["fx"] - 1) < 0.01


def test_robot_pose_inconsistency_is_modelled_and_reported(results) -> None:
    for res in results:
        pose = res["diagnostics"]["robot_pose"]
        assert pose["modelled"]
        assert len(pose["per_view_deg"]) == len(res["diagnostics"]["tcp_poses"]) == 15
        assert 0.01 < pose["correction_rms_deg"] < 2.0 and 0.1 < pose["correction_rms_mm"] < 50
    measured = results[0]["diagnostics"]["robot_pose_measured"]
    assert measured["sigma_deg"] > 0.1  # the set's poses are off by tenths of a degree


def test_target_free_refinement_agrees_with_the_target_method(results) -> None:
    target, refine = results
    assert refine["verdict"] == "ok", refine["diagnostics"]
    # the grid is planar: seed 000 refuses it and the general initialisation starts
    init = refine["diagnostics"]["initialisation"]
    assert init["affine"]["verdict"] == "planar_scene" and init["method"] == "initialise"
    R_t = np.array(target["hand_eye"]["R_camera_tcp"])
    R_r = np.array(refine["hand_eye"]["R_camera_tcp"])
    rot = np.degrees(Rotation.from_matrix(R_t @ R_r.T).magnitude())
    t_t = np.array(target["hand_eye"]["t_camera_tcp"])
    t_r = np.array(refine["hand_eye"]["t_camera_tcp"])
    assert rot < 1.0
    assert np.linalg.norm(t_t - t_r) < 0.050
    assert abs(refine["intrinsics"]["fx"] / target["intrinsics"]["fx"] - 1) < 0.04
    assert refine["diagnostics"]["distortion_selection"]["model"] != "none"
    assert refine["diagnostics"]["reprojection_rms_px"] < 0.3
