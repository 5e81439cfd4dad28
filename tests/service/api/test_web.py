"""service.api.web: the presentation of a job's result and plan, the API docs served with
no CDN, and deleting a job from the history (issue 16)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from fastapi.testclient import TestClient

from planner import plan as make_plan
from service.app import create_app
from service.config import Settings
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.documents.plan_request import PlanRequest
from solver.methods import solve

TOKEN = "t" * 20
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture()
def client(tmp_path):
    with TestClient(
        create_app(Settings(data_dir=tmp_path, token=TOKEN)), base_url="http://localhost"
    ) as c:
        yield c


def _affine_result(seed: int) -> dict:
    doc, _ = seed000_scene(np.random.default_rng(seed))
    return json.loads(json.dumps(solve(parse_observations(doc), "affine")))


def _job_with_result(client, result, observations=None, plan=None):
    store = client.app.state.services.store
    job = store.create_job({"method": "refine", "plan": {"n_views": 8}}, "sim", "sim", False)
    store.put_result(job.id, result)
    if observations is not None:
        store.put_observations(job.id, observations)
    store.update_job(job.id, state="succeeded", verdict=result["verdict"], plan=plan)
    return job.id


def test_the_presentation_of_a_job_is_the_cli_and_report_one(client) -> None:
    doc, _ = seed000_scene(
        np.random.default_rng(0), camera=seed000_pinhole_camera(), noise_px=0.3, n_views=8
    )
    result = json.loads(json.dumps(solve(parse_observations(doc), "refine")))
    job = _job_with_result(client, result, doc)
    assert client.get(f"/v1/calibrations/{job}/presentation").status_code == 401
    body = client.get(f"/v1/calibrations/{job}/presentation", headers=AUTH).json()
    shown = body["result"]
    assert shown["verdict"] == "ok" and body["plan"] is None
    keys = [s["key"] for s in shown["sections"]]
    assert keys[:3] == ["camera", "camera_tcp", "tcp_camera"] and keys[-1] == "fit"
    rows = {(s["key"], r["name"]): r for s in shown["sections"] for r in s["rows"]}
    t = result["hand_eye"]["t_camera_tcp"]
    assert rows[("camera_tcp", "z")]["value"] == pytest.approx(1000 * t[2])
    assert rows[("camera_tcp", "z")]["unit"] == "mm" and rows[("camera_tcp", "z")]["sigma"] > 0
    assert rows[("tcp_camera", "yaw")]["unit"] == "deg"
    assert rows[("camera", "fx")]["sigma"] == result["intrinsics"]["uncertainty"]["fx"]


def test_the_plan_is_presented_in_operator_terms(client, tmp_path) -> None:
    request = PlanRequest(start_pose=(0.4, -0.1, 0.5, -3.1416, 0.0, 0.0), n_views=6)
    plan_doc = json.loads(json.dumps(make_plan(request).to_document()))
    result = _affine_result(1)
    job = _job_with_result(client, result, plan=plan_doc)
    body = client.get(f"/v1/calibrations/{job}/presentation", headers=AUTH).json()
    rows = {r["name"]: r for r in body["plan"]["sections"][0]["rows"]}
    assert rows["motion time"]["unit"] == "s" and rows["motion time"]["value"] > 0
    assert rows["predicted hand-eye rotation error (median)"]["unit"] == "deg"
    assert rows["closest to the arm's reach"]["unit"] == "mm"
    assert 0 < rows["closest to the arm's reach"]["value"] < 1000
    assert rows["closest to a joint limit"]["unit"] == "deg"


def test_the_api_docs_load_nothing_from_the_internet(client) -> None:
    """Before: /docs was blank without internet (its scripts came from a CDN)."""
    page = client.get("/docs")
    assert page.status_code == 200
    urls = re.findall(r"""(?:src|href)=["']([^"']+)["']""", page.text)
    assert urls and all(u.startswith("/") for u in urls), urls
    for url in urls:
        assert client.get(url).status_code == 200, url
    assert client.get("/redoc").status_code == 404  # redoc loads from a CDN: not offered


def test_a_finished_job_can_be_deleted_from_the_history(client) -> None:
    result = _affine_result(2)
    job = _job_with_result(client, result)
    listed = client.get("/v1/calibrations", headers=AUTH).json()["jobs"]
    assert listed[0]["method"] == "refine" and listed[0]["views"] == 8
    assert client.delete(f"/v1/calibrations/{job}").status_code == 401
    assert client.delete(f"/v1/calibrations/{job}", headers=AUTH).status_code == 204
    assert client.get(f"/v1/calibrations/{job}", headers=AUTH).status_code == 404
    assert client.delete(f"/v1/calibrations/{job}", headers=AUTH).status_code == 404
    store = client.app.state.services.store
    running = store.create_job({}, "sim", "sim", False)
    store.update_job(running.id, state="running")
    assert client.delete(f"/v1/calibrations/{running.id}", headers=AUTH).status_code == 409
