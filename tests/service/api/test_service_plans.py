"""``POST /v1/plans`` and ``/v1/plans/check``: the planner's answers, over HTTP."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from planner import PlanRequest, check, plan
from service.app import create_app
from service.config import Settings
from sim_backend.synthetic import orbit_poses
from solver.poses import matrix_to_pose

TOKEN = "plans-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
START = [0.4, -0.1, 0.5, np.pi, 0.0, 0.0]


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("plans"), token=TOKEN, solve_timeout_s=120)
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        yield c


@pytest.fixture(scope="module")
def planned(client) -> dict:
    body = {"start_pose": START, "n_views": 4, "seed": 3}
    r = client.post("/v1/plans", json=body, headers=AUTH)
    assert r.status_code == 200, r.text
    return r.json()


def test_a_plan_over_http_is_the_planners_plan(planned) -> None:
    local = json.loads(
        json.dumps(plan(PlanRequest(start_pose=START, n_views=4, seed=3)).to_document())
    )
    remote = json.loads(json.dumps(planned))
    for doc in (local, remote):
        doc["predicted"].pop("planning_time_s")  # the one figure that is not deterministic
    assert remote == local
    assert planned["verdict"] == "ok" and len(planned["poses"]) == 4


def test_checking_the_planned_poses_passes(client, planned) -> None:
    r = client.post("/v1/plans/check", json={"poses": planned["poses"]}, headers=AUTH)
    assert r.status_code == 200 and r.json()["verdict"] == "ok"


def test_a_look_at_orbit_is_refused_with_the_planners_reason(client) -> None:
    centre = np.array([0.4, -0.1, 0.0])
    # camera axes = TCP axes (no nominal mount given), so these are the TCP poses too
    poses = [matrix_to_pose(T) for T in orbit_poses(centre, 5, distance=0.5)]
    r = client.post(
        "/v1/plans/check",
        json={"poses": poses, "options": {"scene_centre_base": centre.tolist()}},
        headers=AUTH,
    )
    assert r.status_code == 200
    local = check(poses, PlanRequest(start_pose=poses[0], scene_centre_base=centre.tolist()))
    assert r.json()["verdict"] == local.verdict != "ok"
    assert r.json()["reasons"] == local.reasons


@pytest.mark.parametrize(
    ("path", "body", "loc"),
    [
        ("", {"start_pose": [0.4, 0, 0.5, 3.1]}, ["body", "start_pose"]),
        ("", {"start_pose": START, "n_views": 2}, ["body", "n_views"]),
        ("", {"start_pose": START, "robot": "kuka"}, ["body", "robot"]),
        ("", {"start_pose": START, "frobnicate": 1}, ["body", "frobnicate"]),
        # passes the HTTP model, refused by the planner itself, which names the field
        (
            "",
            {
                "start_pose": START,
                "limits": {"workspace_min": [0, 0, 0], "workspace_max": [-1, 1, 1]},
            },
            ["body", "limits", "workspace_max"],
        ),
        ("", {"start_pose": START, "accuracy": "0.1"}, ["body", "accuracy"]),
        ("", {"start_pose": START, "accuracy": {"fx_pct": 0}}, ["body", "accuracy"]),
        ("/check", {"poses": []}, ["body", "poses"]),
        ("/check", {"poses": [[0, 0, 0, 0, 0]]}, ["body", "poses", 0]),
        (
            "/check",
            {"poses": [START], "options": {"T_camera_tcp_nominal": [[2, 0, 0, 0]] * 4}},
            ["body", "options"],
        ),
    ],
)
def test_malformed_plan_requests_are_a_422_naming_the_field(client, path, body, loc) -> None:
    r = client.post(f"/v1/plans{path}", json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][: len(loc)] == loc


def test_a_plan_over_its_timeout_is_a_504(tmp_path) -> None:
    settings = Settings(data_dir=tmp_path, token=TOKEN, solve_timeout_s=0.05)
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        r = c.post("/v1/plans", json={"start_pose": START, "n_views": 12}, headers=AUTH)
        assert r.status_code == 504 and "plan took longer" in r.json()["detail"]


@pytest.mark.parametrize("accuracy", ["0.1deg,1mm,0.2%", {"rotation_deg": 0.1, "fx_pct": 0.2}])
def test_a_plan_for_an_accuracy_over_http(client, accuracy) -> None:
    r = client.post("/v1/plans", json={"start_pose": START, "accuracy": accuracy}, headers=AUTH)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["verdict"] == "ok" and doc["predicted"]["accuracy"]["reached"]
    goal = doc["predicted"]["accuracy"]["goal"]
    assert all(doc["predicted"]["refinement_bound"][k] <= v for k, v in goal.items())
    assert doc["predicted"]["accuracy"]["views"] == len(doc["poses"])


def test_an_accuracy_out_of_reach_over_http_is_the_verdict(client) -> None:
    r = client.post("/v1/plans", json={"start_pose": START, "accuracy": "0.0002deg"}, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["verdict"] == "accuracy_unreachable"
    assert r.json()["reasons"][0].startswith("accuracy_unreachable: no plan within the workspace")
