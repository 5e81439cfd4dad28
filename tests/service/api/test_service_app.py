"""The HTTP API through httpx (TestClient): solve, errors, limits, timeouts, auth, stored jobs.

The routine-driven endpoints (planning, running calibrations on the simulated
cell) are in test_service_calibrations.py; a real uvicorn process (SSE,
restart after a kill) in test_service_server.py.
"""

from __future__ import annotations

import copy
import json
import os
import re
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.client import parse_sse
from service.config import Settings
from service.input_guard import field_loc
from sim_backend.synthetic import seed000_scene
from solver.documents.observations import parse_observations
from solver.documents.result import make_result
from solver.methods import solve

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
FAKE_ID = "0" * 32


@contextmanager
def service(data_dir: Path, **overrides: Any):
    settings = Settings(data_dir=data_dir, token=TOKEN, **overrides)
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        yield client


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with service(tmp_path_factory.mktemp("svc"), solve_workers=1, solve_timeout_s=60) as c:
        yield c


@pytest.fixture(scope="module")
def scene() -> dict:
    doc, _ = seed000_scene(np.random.default_rng(0), noise_px=0.5)
    return doc


def fill(path: str, job_id: str = FAKE_ID) -> str:
    """An OpenAPI path with its parameters filled: the job id, and 0 for any other."""
    return re.sub(r"\{(\w+)\}", lambda m: job_id if m[1] == "job_id" else "0", path)


def operations(client: TestClient) -> list[tuple[str, str, dict]]:
    doc = client.get("/openapi.json").json()
    return [(m, p, op) for p, item in doc["paths"].items() for m, op in item.items()]


# --------------------------------------------------------------------------- solve


def test_health_and_readiness_need_no_token(client) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["status"] == "ready"


def test_readiness_fails_when_the_store_does_not_answer(tmp_path) -> None:
    with service(tmp_path, solve_workers=0) as c:
        c.app.state.services.store.close()
        r = c.get("/readyz")
        assert r.status_code == 503 and r.json() == {
            "status": "not_ready",
            "checks": {"store": False, "data_dir": True},
        }
        assert c.get("/healthz").status_code == 200  # alive, not ready


@pytest.mark.parametrize("eq10", ["substituted", "paper"])
def test_solve_answers_what_the_solver_answers_locally(client, scene, eq10) -> None:
    r = client.post(
        "/v1/solve", params={"method": "affine", "eq10": eq10}, json=scene, headers=AUTH
    )
    assert r.status_code == 200
    local = solve(parse_observations(scene), "affine", eq10=eq10)
    assert r.json() == json.loads(json.dumps(local))
    assert r.json()["verdict"] == "ok" and r.json()["format"] == "motioncal.result/1"


@pytest.mark.parametrize("method", ["affine", "auto"])
def test_degenerate_data_is_a_200_with_the_verdict(client, scene, method) -> None:
    two_views = {**scene, "views": scene["views"][:2]}
    r = client.post("/v1/solve", params={"method": method}, json=two_views, headers=AUTH)
    assert r.status_code == 200
    body = r.json()
    assert body["verdict"] == "insufficient_views"
    assert body["intrinsics"] is None and body["hand_eye"] is None
    # auto dispatches as the registry does
    assert body == json.loads(json.dumps(solve(parse_observations(two_views), method)))


def _mutate(doc: dict, path: list, value: Any) -> dict:
    out = copy.deepcopy(doc)
    target = out
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return out


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        (["format"], "motioncal.observations/2", "format"),
        (["rig"], "trinocular", "rig"),
        (["image_size"], [1280], "image_size"),
        (["views"], [], "views"),
        (["views", 3, "tcp_pose"], [0.1, 0.2, 0.3], "views[3].tcp_pose"),
        (["views", 5, "tcp_pose"], [0, 0, 0, 0, 0, "x"], "views[5].tcp_pose"),
        (["views", 1, "points", "7"], [1.0], 'views[1].points["7"]'),
        (["views", 0, "points_right"], {"7": [1.0, 2.0]}, "views[0].points_right"),
        (["priors"], {"focal": 3}, "priors.focal"),
        # numbers no camera or robot produces (service/api/solve.py's limits)
        (["views", 2, "points", "9"], [1e9, 10.0], 'views[2].points["9"]'),
        (["views", 4, "tcp_pose"], [0.1, 0.2, 1e4, 0, 0, 0], "views[4].tcp_pose"),
        (["views", 4, "tcp_pose"], [0.1, 0.2, 0.3, 1e3, 0, 0], "views[4].tcp_pose"),
    ],
)
def test_malformed_observations_are_a_422_naming_the_field(client, scene, path, value, field):
    r = client.post("/v1/solve", json=_mutate(scene, path, value), headers=AUTH)
    assert r.status_code == 422
    (error,) = r.json()["detail"]
    assert error["field"] == field and error["loc"] == field_loc(field)
    assert error["loc"][0] == "body" and error["msg"]


def test_field_paths_become_fastapi_locations() -> None:
    assert field_loc('views[1].points["7"]') == ["body", "views", 1, "points", "7"]
    assert field_loc("priors.aspect_ratio") == ["body", "priors", "aspect_ratio"]
    assert field_loc("(document)") == ["body"]


@pytest.mark.parametrize("body", [b"{not json", b"[1, 2, 3]", b"", "é".encode("latin-1")])
def test_a_body_that_is_not_an_observation_document_is_a_422(client, body) -> None:
    r = client.post("/v1/solve", content=body, headers=AUTH)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body"]


@pytest.mark.parametrize(
    ("params", "loc"),
    [({"method": "magic"}, ["query", "method"]), ({"eq10": "x"}, ["query", "eq10"])],
)
def test_unknown_options_are_a_422(client, scene, params, loc) -> None:
    r = client.post("/v1/solve", params=params, json=scene, headers=AUTH)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == loc


def test_bodies_and_point_counts_over_the_limits_are_a_413(tmp_path, scene) -> None:
    size = len(json.dumps(scene))
    with service(tmp_path / "a", solve_workers=0, max_body_bytes=size // 2) as c:
        r = c.post("/v1/solve", json=scene, headers=AUTH)
        assert r.status_code == 413
    with service(tmp_path / "b", solve_workers=0, max_points=1000) as c:
        r = c.post("/v1/solve", json=scene, headers=AUTH)
        assert r.status_code == 413 and "1584 image points" in r.json()["detail"]
        assert (
            c.post(
                "/v1/solve", json=_mutate(scene, ["views"], scene["views"][:6]), headers=AUTH
            ).status_code
            == 200
        )


def test_a_solve_over_its_timeout_is_a_504_and_its_worker_is_replaced(tmp_path) -> None:
    big, _ = seed000_scene(np.random.default_rng(1), n_views=20, n_points=600)
    with service(tmp_path, solve_workers=1, solve_timeout_s=1e-4) as c:
        pool = c.app.state.services.solver
        pool.start()
        old = pool._all[0].process
        old.join(timeout=0.01)  # let it start importing: it still cannot answer in 0.1 ms
        r = c.post("/v1/solve?method=affine", json=big, headers=AUTH)
        assert r.status_code == 504 and "longer than" in r.json()["detail"]
        assert not old.is_alive() and old.exitcode is not None  # killed, not left running
        pool.timeout_s = 60.0
        r = c.post("/v1/solve?method=affine", json=big, headers=AUTH)
        assert r.status_code == 200 and r.json()["verdict"] == "ok"
        assert pool._all[0].process.pid != old.pid


# --------------------------------------------------------------------------- auth


def test_every_write_endpoint_refuses_a_missing_or_wrong_token(client) -> None:
    writes = [(m, p, op) for m, p, op in operations(client) if m != "get"]
    assert {("post", "/v1/solve"), ("post", "/v1/calibrations")} <= {(m, p) for m, p, _ in writes}
    wrong = [
        {},
        {"Authorization": "Bearer wrong"},
        {"Authorization": f"Bearer {TOKEN}x"},
        {"Authorization": f"Basic {TOKEN}"},
        {"Authorization": "Bearer "},
    ]
    for method, path, op in writes:
        assert op.get("security") == [{"token": []}], f"{method} {path} declares no token"
        for headers in wrong:
            r = client.request(method, fill(path), headers=headers, json={})
            assert r.status_code == 401, (method, path, headers, r.status_code)
            assert r.headers["www-authenticate"] == "Bearer"


def test_reads_need_the_token_unless_reads_are_opened(client, tmp_path) -> None:
    reads = [p for m, p, _ in operations(client) if m == "get" and p not in ("/healthz", "/readyz")]
    assert "/v1/devices" in reads and "/v1/calibrations/{job_id}/export" in reads
    for path in reads:
        assert client.get(fill(path)).status_code == 401, path
    with service(tmp_path, solve_workers=0, open_reads=True) as c:
        for path in reads:
            assert c.get(fill(path)).status_code != 401, path
        assert c.post("/v1/solve", json={}).status_code == 401  # writes stay closed


def test_the_api_is_documented(client) -> None:
    assert client.get("/docs").status_code == 200
    doc = client.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    assert "ObservationsDocument" in schemas and "ObservationView" in schemas
    body = doc["paths"]["/v1/solve"]["post"]["requestBody"]["content"]["application/json"]
    assert body["schema"]["$ref"] == "#/components/schemas/ObservationsDocument"


# --------------------------------------------------------------------------- stored jobs


def pinhole_result() -> dict:
    K = [[1500.0, 0.0, 640.0], [0.0, 1510.0, 480.0], [0.0, 0.0, 1.0]]
    return make_result(
        "refine",
        "ok",
        [],
        {},
        intrinsics={"model": "pinhole", "K": K, "dist": [0.1, -0.02, 0.0, 0.0, 0.0]},
        hand_eye={"R_camera_tcp": np.eye(3).tolist(), "t_camera_tcp": [0.0, 0.0, 0.05]},
    )


@pytest.fixture
def finished_job(client, scene) -> str:
    """A job as a routine leaves it: events, observations and a result in the store."""
    store = client.app.state.services.store
    job = store.create_job({"method": "refine"}, None, "sim", False)
    store.update_job(job.id, state="running", started_at=1.0)
    for i, kind in enumerate(["plan", "pose_reached", "frame_grabbed", "solved"]):
        store.append_event(job.id, {"type": kind, "index": i, "total": 4})
    store.put_observations(job.id, scene)
    store.put_result(job.id, pinhole_result())
    store.update_job(job.id, state="succeeded", verdict="ok", finished_at=2.0)
    return job.id


def test_a_stored_job_is_listed_shown_and_its_observations_served(client, finished_job, scene):
    listed = client.get("/v1/calibrations", params={"state": "succeeded"}, headers=AUTH).json()
    assert finished_job in [j["id"] for j in listed["jobs"]] and listed["total"] >= 1
    detail = client.get(f"/v1/calibrations/{finished_job}", headers=AUTH).json()
    assert detail["state"] == "succeeded" and detail["verdict"] == "ok"
    assert detail["result"]["intrinsics"]["K"][0][0] == 1500.0
    assert detail["request"] == {"method": "refine"}
    obs = client.get(f"/v1/calibrations/{finished_job}/observations", headers=AUTH)
    assert obs.status_code == 200 and obs.json() == scene


def test_the_events_of_a_finished_job_stream_then_end(client, finished_job) -> None:
    r = client.get(f"/v1/calibrations/{finished_job}/events", headers=AUTH)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
    events = list(parse_sse(iter(r.text.splitlines())))
    assert [e for e, _ in events] == ["plan", "pose_reached", "frame_grabbed", "solved", "end"]
    assert events[-1][1] == {"state": "succeeded"}
    resumed = client.get(f"/v1/calibrations/{finished_job}/events?after=2", headers=AUTH)
    assert [e for e, _ in parse_sse(iter(resumed.text.splitlines()))] == [
        "frame_grabbed",
        "solved",
        "end",
    ]
    last = client.get(
        f"/v1/calibrations/{finished_job}/events", headers={**AUTH, "Last-Event-ID": "3"}
    )
    assert [e for e, _ in parse_sse(iter(last.text.splitlines()))] == ["solved", "end"]


def test_a_stored_job_exports_in_every_format(client, finished_job) -> None:
    url = f"/v1/calibrations/{finished_job}/export"
    for fmt in ("json", "opencv", "camera_info", "urdf", "xacro", "depthai"):
        r = client.get(url, params={"format": fmt}, headers=AUTH)
        assert r.status_code == 200, (fmt, r.text)
        assert f"motioncal_{finished_job[:8]}" in r.headers["content-disposition"]
    yml = client.get(url, params={"format": "opencv"}, headers=AUTH).text
    fs = cv2.FileStorage(yml, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    assert (
        fs.getNode("image_width").real() == 1280 and fs.getNode("camera_matrix").mat()[1, 1] == 1510
    )
    for params, loc in (
        ({"format": "pdf"}, "format"),
        ({"format": "urdf", "parent": "a b"}, "parent"),
    ):
        r = client.get(url, params=params, headers=AUTH)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", loc]


def test_jobs_without_what_is_asked_are_a_409_and_unknown_jobs_a_404(client, scene) -> None:
    store = client.app.state.services.store
    job = store.create_job({}, None, None, False)
    store.update_job(job.id, state="failed", error="boom")
    r = client.get(f"/v1/calibrations/{job.id}/export?format=json", headers=AUTH)
    assert r.status_code == 409 and "no result" in r.json()["detail"]
    r = client.get(f"/v1/calibrations/{job.id}/observations", headers=AUTH)
    assert r.status_code == 404
    r = client.post(f"/v1/calibrations/{job.id}/cancel", headers=AUTH)
    assert r.status_code == 409 and "failed" in r.json()["detail"]
    affine = store.create_job({}, None, None, False)
    store.put_result(affine.id, solve(parse_observations(scene), "affine"))
    store.update_job(affine.id, state="succeeded")
    r = client.get(f"/v1/calibrations/{affine.id}/export?format=opencv", headers=AUTH)
    assert r.status_code == 409 and "no pinhole camera matrix" in r.json()["detail"]
    for method, path, _ in operations(client):
        if "{job_id}" in path:
            r = client.request(method, fill(path), params={"format": "json"}, headers=AUTH)
            assert r.status_code == 404, path
            r = client.request(method, fill(path, "not-an-id"), headers=AUTH)
            assert r.status_code == 422, path


def test_listing_is_paged_and_checked(client) -> None:
    r = client.get("/v1/calibrations", params={"limit": 1, "offset": 0}, headers=AUTH).json()
    assert r["limit"] == 1 and len(r["jobs"]) <= 1
    for params in ({"limit": 0}, {"offset": -1}, {"state": "exploded"}):
        assert client.get("/v1/calibrations", params=params, headers=AUTH).status_code == 422


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"robot": "no-such-arm"}, ["body", "robot"]),
        ({"camera": "no-such-cam"}, ["body", "camera"]),
        ({"speed": 5.0}, ["body", "speed"]),
        ({"acceleration": 50.0}, ["body", "acceleration"]),
        ({"plan": {"limits": {"max_speed": 1.0}}}, ["body", "plan", "limits"]),
        ({"robot": "../../etc/passwd"}, ["body", "robot"]),
        ({"robot_url": "ur://10.0.0.1"}, ["body", "robot_url"]),
        ({"poses": [[0, 0, 0, 0, 0, 0]] * 2}, ["body", "poses"]),
        ({"start_pose": [0, 0, 0, 0, 0, float("nan")]}, None),
    ],
)
def test_calibration_requests_are_checked_before_anything_moves(client, body, loc) -> None:
    r = client.post(
        "/v1/calibrations",
        content=json.dumps(body),
        headers={**AUTH, "Content-Type": "application/json"},
    )
    if loc is None:  # NaN: refused, and the refusal (which echoes it) is still JSON
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "start_pose", 5]
        return
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][: len(loc)] == loc
    assert client.app.state.services.store.list_jobs(state="running")[1] == 0


def test_no_endpoint_takes_a_path_or_a_url_from_the_client(client) -> None:
    """Device names only, validated by pattern; no parameter named like a path or command."""
    doc = client.get("/openapi.json").json()
    text = json.dumps(doc).lower()
    for word in ('"path"', '"file"', '"filename"', '"command"', '"url"', '"cmd"'):
        assert f'"name": {word}' not in text
    names = doc["components"]["schemas"]["CalibrationRequest"]["properties"]
    assert set(names) >= {"robot", "camera"} and "url" not in json.dumps(names["robot"])
    assert os.environ.get("MOTIONCAL_TOKEN") != TOKEN  # the tests configure their own
