"""``motioncal plan --mount fixed --camera-pose ...`` (issue 17: the planner plans
eye-to-hand motions, from the CLI and the HTTP plan request): the CLI's plan is the
eye-to-hand planner's, the service's (``POST /v1/plans`` with the body ``--server``
sends) is the same, and the options are checked together."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from planner import PlanRequest, plan
from service.app import create_app
from service.cli import main
from service.client import plan_request_body
from service.config import Settings
from sim_backend.fixed_cell import FIXED_START_POSE, nominal_fixed_camera
from solver.poses import matrix_to_pose, pose_to_matrix

TOKEN = "plan-fixed-token"
START = ",".join(f"{v:.12g}" for v in FIXED_START_POSE)
CAMERA = matrix_to_pose(nominal_fixed_camera())
VIEWS = 6


def _request() -> PlanRequest:
    """The request the CLI builds from the options (the pose through its text)."""
    camera = [float(v) for v in ",".join(f"{v:.12g}" for v in CAMERA).split(",")]
    return PlanRequest(
        start_pose=[float(v) for v in START.split(",")], n_views=VIEWS, mount="fixed",
        T_base_camera_nominal=pose_to_matrix(camera).tolist(),
    )  # fmt: skip


@pytest.fixture(scope="module")
def planned() -> dict:
    return json.loads(json.dumps(plan(_request()).to_document()))


def test_plan_mount_fixed_is_the_eye_to_hand_plan(planned, capsys) -> None:
    pose = ",".join(f"{v:.12g}" for v in CAMERA)
    argv = ["plan", "--mount", "fixed", "--camera-pose", pose, "--start", START]
    assert main([*argv, "--views", str(VIEWS), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["verdict"] == "ok" and len(doc["poses"]) == VIEWS
    assert np.allclose(doc["poses"], planned["poses"], rtol=0, atol=1e-12)
    assert (
        doc["poses"]
        != json.loads(  # not the plan of a camera on the hand
            json.dumps(plan(PlanRequest(start_pose=doc["poses"][0], n_views=VIEWS)).to_document())
        )["poses"]
    )


def test_the_service_plans_the_same_for_a_fixed_camera(planned, tmp_path) -> None:
    settings = Settings(data_dir=tmp_path, token=TOKEN, solve_timeout_s=120)
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        body = plan_request_body(_request())
        r = client.post("/v1/plans", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200, r.text
    assert np.allclose(r.json()["poses"], planned["poses"], rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--mount", "fixed"], "--camera-pose: required with --mount fixed"),
        (["--camera-pose", "0.45,-0.89,0.4,0,0,0"], "--camera-pose: only with --mount fixed"),
        (
            ["--mount", "fixed", "--camera-pose", "0.45,-0.89,0.4,0,0,0", "--camera-mount",
             "0,0,0.05,0,0,0"],
            "--camera-mount: a camera fixed in the cell",
        ),
        (["--mount", "fixed", "--camera-pose", "1,2,3"], "--camera-pose: expected 6"),
    ],
)  # fmt: skip
def test_mount_options_are_checked_together(extra, words, capsys) -> None:
    assert main(["plan", "--start", START, *extra]) == 2
    assert words in capsys.readouterr().err
