"""Sample review on the simulated cell (issue 17, item 4): each view's residual RMS,
tracked points over its frame and robot pose, from the CLI and the HTTP API; views and
tracks excluded and solved again into a new result kept beside the old one, from both.
Views numbered from 1 on every surface."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.cli import main
from service.config import Settings

TOKEN = "review-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
N_VIEWS = 5
JOB_TIMEOUT_S = 180.0


def finished(client: TestClient, job_id: str) -> dict:
    assert client.app.state.services.jobs.wait(job_id, JOB_TIMEOUT_S)
    return client.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A service on the simulated cell with a finished calibration of N_VIEWS views."""
    settings = Settings(data_dir=tmp_path_factory.mktemp("review"), token=TOKEN)
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        r = client.post("/v1/calibrations", json={"plan": {"n_views": N_VIEWS}}, headers=AUTH)
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        job = finished(client, job_id)
        assert job["state"] == "succeeded", job["error"]
        yield client, job, settings.jobs_dir / job_id


def test_views_give_each_view_its_rms_points_and_pose(served) -> None:
    client, job, _ = served
    body = client.get(f"/v1/calibrations/{job['id']}/views", headers=AUTH).json()
    views = body["views"]
    assert [v["view"] for v in views] == list(range(1, N_VIEWS + 1))
    per_view = job["result"]["diagnostics"]["per_view_rms_px"]
    assert [v["rms_px"] for v in views] == per_view
    assert all(0 < v["rms_px"] < 1.0 for v in views)  # the tracker's sub-pixel points
    obs = client.get(f"/v1/calibrations/{job['id']}/observations", headers=AUTH).json()
    assert [v["points"] for v in views] == [len(v["points"]) for v in obs["views"]]
    assert [v["tcp_pose"] for v in views] == [v["tcp_pose"] for v in obs["views"]]
    assert views[0]["frame"] == "frames/view_000.png"
    assert body["resolved"] == []


def test_overlay_draws_the_tracked_points_over_the_frame(served) -> None:
    client, job, job_dir = served
    r = client.get(f"/v1/calibrations/{job['id']}/views/2/overlay.png", headers=AUTH)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    overlay = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    frame = cv2.imread(str(job_dir / "frames" / "view_001.png"), cv2.IMREAD_GRAYSCALE)
    assert overlay.shape[:2] == frame.shape
    obs = client.get(f"/v1/calibrations/{job['id']}/observations", headers=AUTH).json()
    u, v = (round(c) for c in next(iter(obs["views"][1]["points"].values())))
    ring = overlay[v - 5 : v + 6, u - 5 : u + 6].astype(int)
    assert (ring[..., 1] - ring[..., 2] > 80).any()  # green drawn around a tracked point
    small = client.get(f"/v1/calibrations/{job['id']}/views/2/overlay.png?width=160", headers=AUTH)
    thumb = cv2.imdecode(np.frombuffer(small.content, np.uint8), cv2.IMREAD_COLOR)
    assert thumb.shape[1] == 160
    missing = client.get(f"/v1/calibrations/{job['id']}/views/0/overlay.png", headers=AUTH)
    assert missing.status_code == 404 and "views are 1 to" in missing.json()["detail"]


def test_resolve_excludes_views_and_tracks_and_keeps_the_old_result(served) -> None:
    client, job, job_dir = served
    before = (job_dir / "result.json").read_bytes()
    obs = client.get(f"/v1/calibrations/{job['id']}/observations", headers=AUTH).json()
    track = next(iter(obs["views"][0]["points"]))
    body = {"exclude_views": [2], "exclude_tracks": [track]}
    r = client.post(f"/v1/calibrations/{job['id']}/resolve", json=body, headers=AUTH)
    assert r.status_code == 201, r.text
    resolved = r.json()
    assert resolved["name"] == "001" and resolved["exclude_views"] == [2]
    result = resolved["result"]
    assert result["diagnostics"]["views"] == N_VIEWS - 1
    assert result["verdict"] == "ok"
    assert (job_dir / "result.json").read_bytes() == before  # never overwritten
    again = client.post(f"/v1/calibrations/{job['id']}/resolve", json={}, headers=AUTH).json()
    assert again["name"] == "002"
    listed = client.get(f"/v1/calibrations/{job['id']}/views", headers=AUTH).json()["resolved"]
    assert [(k["name"], k["exclude_views"]) for k in listed] == [("001", [2]), ("002", [])]
    kept = client.get(f"/v1/calibrations/{job['id']}/resolved/001", headers=AUTH).json()
    assert kept["exclude_tracks"] == [track] and kept["result"]["verdict"] == "ok"
    for bad, words in (({"exclude_views": [N_VIEWS + 1]}, "no view"),
                       ({"exclude_tracks": ["no-such"]}, "no track")):  # fmt: skip
        refused = client.post(f"/v1/calibrations/{job['id']}/resolve", json=bad, headers=AUTH)
        assert refused.status_code == 422 and words in refused.text


def test_review_and_solve_with_exclusions_on_the_command_line(served, capsys) -> None:
    _, job, job_dir = served
    assert main(["review", str(job_dir)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:4] == ["view", "points", "RMS", "px"]
    rows = [line.split() for line in out[1 : N_VIEWS + 1]]
    assert [int(r[0]) for r in rows] == list(range(1, N_VIEWS + 1))
    rms = job["result"]["diagnostics"]["per_view_rms_px"]
    assert [float(r[2]) for r in rows] == pytest.approx(rms, abs=6e-4)

    assert main(["review", str(job_dir), "--json"]) == 0
    assert [r["view"] for r in json.loads(capsys.readouterr().out)] == [1, 2, 3, 4, 5]

    obs_file = str(job_dir / "observations.json")
    assert main(["solve", obs_file, "--exclude-views", "2,4", "--json", "--progress", "lines"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["diagnostics"]["views"] == N_VIEWS - 2
    assert "motioncal: solving: start" in captured.err
    assert main(["solve", obs_file, "--exclude-views", "9"]) == 2
    assert "no view 9: the views are numbered 1 to 5" in capsys.readouterr().err
    assert main(["review", str(Path(job_dir) / "nowhere")]) == 2


def test_redo_a_view_grabs_it_again_and_keeps_the_old_frame(served) -> None:
    client, job, job_dir = served
    old_frame = (job_dir / "frames" / "view_002.png").read_bytes()
    result_before = (job_dir / "result.json").read_bytes()
    r = client.post(f"/v1/calibrations/{job['id']}/views/3/redo", headers=AUTH)
    assert r.status_code == 202, r.text
    redo_id = r.json()["id"]
    redo = finished(client, redo_id)
    assert redo["state"] == "succeeded", redo["error"]
    assert redo["request"] == {"redo_of": job["id"], "view": 3, "robot": "sim"}
    stream = client.get(f"/v1/calibrations/{redo_id}/events", headers=AUTH).text
    assert "event: pose_reached" in stream and "event: tracked" in stream
    assert (job_dir / "frames" / "view_002.before-redo-1.png").read_bytes() == old_frame
    assert (job_dir / "frames" / "view_002.png").read_bytes() != old_frame  # a new grab
    obs = client.get(f"/v1/calibrations/{job['id']}/observations", headers=AUTH).json()
    assert obs["meta"]["redone"][0]["view"] == 3
    assert all(v["points"] for v in obs["views"])  # every view tracked again
    plan = json.loads((job_dir / "plan.json").read_text())
    assert obs["views"][2]["tcp_pose"] == pytest.approx(plan["poses"][2], abs=1e-3)
    assert (job_dir / "result.json").read_bytes() == result_before
    missing = client.post(f"/v1/calibrations/{job['id']}/views/{N_VIEWS + 1}/redo", headers=AUTH)
    assert missing.status_code == 404
