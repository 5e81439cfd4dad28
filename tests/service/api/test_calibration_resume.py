"""``POST /v1/calibrations/{id}/resume`` and ``/track`` on the simulated cell (issue 16:
"an interrupted job can be resumed from the view where it stopped", "the HTTP
equivalent" of ``motioncal track JOBDIR``).

A job interrupted by a stop of the service (real-time motion, stopped after its first
frame) is resumed by the next service: a new job goes on from the first view not
gathered and solves all of them; the interrupted job is left as it was. A resume while
another job holds the robot is a 409 naming that job. Tracking the interrupted job's
frames writes a new ``observations.json`` with points, reported on the job's events.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.client import parse_sse
from service.config import Device, Settings

TOKEN = "resume-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JOB_TIMEOUT_S = 180.0
N_VIEWS = 5
REAL_TIME = Device("arm", "sim?time_scale=1", "ur5e")  # slow enough to stop mid-job
FAST = Device("arm", "sim", "ur5e")  # the same arm's name, simulated without waiting


@contextmanager
def service(data_dir: Path, robot: Device):
    settings = Settings(data_dir=data_dir, token=TOKEN, robots=(robot,))
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        yield client


def wait_for(client: TestClient, job_id: str, kind: str) -> None:
    """Follow the job's event stream until an event of ``kind``."""
    with client.stream("GET", f"/v1/calibrations/{job_id}/events", headers=AUTH) as stream:
        for line in stream.iter_lines():
            if line == f"event: {kind}":
                return
    raise AssertionError(f"the job ended without a {kind} event")


def finished(client: TestClient, job_id: str) -> dict:
    assert client.app.state.services.jobs.wait(job_id, JOB_TIMEOUT_S)
    return client.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()


def tracked_views(obs: dict) -> int:
    return sum(1 for v in obs["views"] if v.get("points"))


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory) -> tuple[Path, str]:
    """A data directory with a job the service's stop interrupted after its first view."""
    data_dir = tmp_path_factory.mktemp("resume")
    with service(data_dir, REAL_TIME) as c:
        r = c.post("/v1/calibrations", json={"robot": "arm", "plan": {"n_views": N_VIEWS}},
                   headers=AUTH)  # fmt: skip
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        wait_for(c, job_id, "frame_grabbed")
    return data_dir, job_id


def test_a_resume_while_another_job_holds_the_robot_is_refused_naming_it(interrupted) -> None:
    data_dir, job_id = interrupted
    with service(data_dir, REAL_TIME) as c:
        holder = c.post("/v1/calibrations", json={"robot": "arm", "plan": {"n_views": N_VIEWS}},
                        headers=AUTH).json()  # fmt: skip
        r = c.post(f"/v1/calibrations/{job_id}/resume", headers=AUTH)
        assert r.status_code == 409, r.text
        assert holder["id"] in r.json()["detail"]
        c.post(f"/v1/calibrations/{holder['id']}/cancel", headers=AUTH)
        finished(c, holder["id"])


def test_the_next_service_resumes_an_interrupted_job_from_where_it_stopped(interrupted) -> None:
    data_dir, job_id = interrupted
    with service(data_dir, FAST) as c:
        old = c.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()
        assert old["state"] == "interrupted"
        kept = c.get(f"/v1/calibrations/{job_id}/observations", headers=AUTH).json()
        gathered = len(kept["views"])
        assert 1 <= gathered < N_VIEWS

        r = c.post(f"/v1/calibrations/{job_id}/resume", headers=AUTH)
        assert r.status_code == 202, r.text
        new_id = r.json()["id"]
        assert new_id != job_id and r.headers["location"] == f"/v1/calibrations/{new_id}"
        done = finished(c, new_id)
        assert done["state"] == "succeeded", done["error"]
        assert done["request"]["resume_of"] == job_id
        assert done["result"]["verdict"] == "ok"
        stream = c.get(f"/v1/calibrations/{new_id}/events", headers=AUTH).text
        moved = [d["index"] for e, d in parse_sse(iter(stream.splitlines())) if e == "pose_reached"]
        assert moved == list(range(gathered, N_VIEWS))  # from the first view not gathered
        obs = c.get(f"/v1/calibrations/{new_id}/observations", headers=AUTH).json()
        assert len(obs["views"]) == N_VIEWS and tracked_views(obs) == N_VIEWS
        assert obs["views"][:gathered] == [
            {**v, "points": obs["views"][i]["points"]} for i, v in enumerate(kept["views"])
        ]  # the views gathered before kept their poses

        again = c.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()
        assert again["state"] == "interrupted"  # the old job is left as it was
        assert c.post(f"/v1/calibrations/{new_id}/resume", headers=AUTH).status_code == 409


def test_tracking_an_interrupted_job_again_writes_its_observations(interrupted) -> None:
    data_dir, job_id = interrupted
    with service(data_dir, FAST) as c:
        r = c.post(f"/v1/calibrations/{job_id}/track", headers=AUTH)
        assert r.status_code == 202, r.text
        after = r.json()["events_after"]
        stream = c.get(f"/v1/calibrations/{job_id}/events?after={after}", headers=AUTH).text
        got = list(parse_sse(iter(stream.splitlines())))
        kinds = [e for e, _ in got]
        assert kinds[0] == "track_started" and kinds[-1] == "end", kinds
        assert "tracked" in kinds, got
        tracked = next(d for e, d in got if e == "tracked")
        assert tracked["tracks"] > 0 and tracked["summary"]
        obs = c.get(f"/v1/calibrations/{job_id}/observations", headers=AUTH).json()
        assert tracked_views(obs) == len(obs["views"]) >= 1
        missing = c.post("/v1/calibrations/" + "0" * 32 + "/track", headers=AUTH)
        assert missing.status_code == 404
