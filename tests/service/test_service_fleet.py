"""Many services, one database: ``motioncal serve`` processes on a real PostgreSQL server.

Two services (two cells, each its own data directory and token) share one
database and one robot: raced for it, exactly one wins; killed with SIGKILL
mid-job, the job becomes ``interrupted`` when the service restarts, or when
the other service next asks for the robot, and never while its owner lives.
The fleet view lists every cell from any service, read-only for another
cell's token. On SQLite, a second service on a data directory is refused and
leaves the first one's job alone (issue 12, finding 4).
"""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from test_service_server import ROOT, SLOW_ROBOT, Server, wait_for

SLOWER_ROBOT = "sim?time_scale=4"
"""The simulated arm at a quarter of real time: its 6 views take over a minute, so
a job on it is still moving when a second service has started (and been refused), seconds
to a minute under load. On the real-time arm the job could be done by then, or be
tracking: a cancel then let it succeed (fixed; tests/service/api/test_calibration_cancel.py)."""
CONFIG = (
    f'[robots.slow]\nurl = "{SLOW_ROBOT}"\nmodel = "ur5e"\n\n'
    f'[robots.slower]\nurl = "{SLOWER_ROBOT}"\nmodel = "ur5e"\n\n'
    '[robots.sim]\nurl = "sim"\nmodel = "ur5e"\n\n[cameras.sim]\nurl = "sim"\n'
)
SLOW_JOB = {"robot": "slow", "plan": {"n_views": 6}}
SLOWER_JOB = {"robot": "slower", "plan": {"n_views": 6}}
RACE_ROUNDS = 3


class FleetServer(Server):
    """A service of cell ``cell`` on the database at ``database_url`` (SQLite if ``None``)."""

    def __init__(self, data_dir: Path, cell: str, database_url: str | None) -> None:
        super().__init__(data_dir, token=f"token-of-{cell}", config=CONFIG)
        self.token = f"token-of-{cell}"
        self.env["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
        self.env["MOTIONCAL_CELL"] = cell
        if database_url is not None:
            self.env["MOTIONCAL_DATABASE_URL"] = database_url

    def call(self, method: str, path: str, token: str | None = None, **kw) -> httpx.Response:
        headers = {"Authorization": f"Bearer {token or self.token}"}
        return httpx.request(method, self.url + path, headers=headers, timeout=30, **kw)

    def job(self, job_id: str) -> dict:
        return self.call("GET", f"/v1/calibrations/{job_id}").json()

    def wait_running(self, job_id: str) -> None:
        assert wait_for(lambda: (self.job(job_id).get("progress") or {}).get("index") is not None)


@pytest.fixture(scope="module")
def pair(tmp_path_factory, postgres_server):
    """Cells ``a`` and ``b``, one service each, on one database: started once for the
    module (a start imports the solvers: seconds each); a test that kills one restarts it."""
    url = postgres_server.create_database()
    root = tmp_path_factory.mktemp("fleet")
    started = [FleetServer(root / c, c, url).start() for c in ("cell-a", "cell-b")]
    yield started
    for s in started:
        s.stop(signal.SIGKILL)


def race(a: FleetServer, b: FleetServer, body: dict) -> list[tuple[FleetServer, httpx.Response]]:
    barrier = threading.Barrier(2)
    answers: list[tuple[FleetServer, httpx.Response]] = []

    def one(server: FleetServer) -> None:
        barrier.wait(timeout=10)
        answers.append((server, server.call("POST", "/v1/calibrations", json=body)))

    threads = [threading.Thread(target=one, args=(s,)) for s in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    return answers


def test_two_services_racing_for_one_robot_on_postgres_admit_exactly_one(pair) -> None:
    a, b = pair
    for _ in range(RACE_ROUNDS):
        answers = race(a, b, SLOW_JOB)
        codes = sorted(r.status_code for _, r in answers)
        assert codes == [202, 409], [r.text for _, r in answers]
        winner, won = next((s, r) for s, r in answers if r.status_code == 202)
        loser = next(r for _, r in answers if r.status_code == 409)
        job_id = won.json()["id"]
        assert f"busy with job {job_id}" in loser.json()["detail"]
        assert winner.call("POST", f"/v1/calibrations/{job_id}/cancel").status_code == 202
        assert wait_for(lambda w=winner, j=job_id: w.job(j)["state"] == "cancelled")


def test_a_service_killed_mid_job_leaves_it_interrupted_for_itself_or_another(pair) -> None:
    a, b = pair
    first = a.call("POST", "/v1/calibrations", json=SLOW_JOB).json()["id"]
    a.wait_running(first)
    assert b.call("POST", "/v1/calibrations", json=SLOW_JOB).status_code == 409  # a is alive
    a.stop(signal.SIGKILL)
    assert b.job(first)["state"] == "running"  # nobody has looked yet
    a.start()  # the dead service restarts: its recovery interrupts its job
    assert a.job(first)["state"] == "interrupted" and a.job(first)["error"]

    second = a.call("POST", "/v1/calibrations", json=SLOW_JOB).json()["id"]
    a.wait_running(second)
    a.stop(signal.SIGKILL)
    taken = b.call("POST", "/v1/calibrations", json=SLOW_JOB)  # the other service, at once
    assert taken.status_code == 202, taken.text
    assert b.job(second)["state"] == "interrupted"
    assert b.call("POST", f"/v1/calibrations/{taken.json()['id']}/cancel").status_code == 202
    assert wait_for(lambda: b.job(taken.json()["id"])["state"] == "cancelled")
    a.start()


def test_the_fleet_view_from_any_service_read_only_for_another_cells_token(pair) -> None:
    a, b = pair
    job_id = a.call("POST", "/v1/calibrations", json={"robot": "sim"}).json()["id"]
    assert wait_for(lambda: a.job(job_id)["state"] == "succeeded")

    view = b.call("GET", "/v1/cells", token=a.token)  # another cell's token may read
    assert view.status_code == 200, view.text
    cells = {c["name"]: c for c in view.json()["cells"]}
    assert set(cells) == {"cell-a", "cell-b"}
    assert cells["cell-b"]["this_service"] and not cells["cell-a"]["this_service"]
    last = cells["cell-a"]["last_calibration"]
    assert last["job_id"] == job_id and last["verdict"] == "ok" and last["age_s"] >= 0
    assert cells["cell-b"]["last_calibration"] is None
    assert {c["drift_check"] for c in cells.values()} == {"no check"}
    fx = next(p for p in cells["cell-a"]["parameters"] if p["name"] == "fx")
    assert fx["history"][-1]["job_id"] == job_id and fx["history"][-1]["value"] > 0

    assert b.call("POST", "/v1/calibrations", token=a.token, json=SLOW_JOB).status_code == 401
    assert b.call("GET", "/v1/calibrations", token=a.token).status_code == 401
    assert b.call("GET", "/v1/cells", token="nobody's").status_code == 401
    page = httpx.get(f"{b.url}/fleet", timeout=10)
    assert page.status_code == 200 and "/fleet/fleet.js" in page.text
    assert httpx.get(f"{b.url}/fleet/fleet.js", timeout=10).status_code == 200


def test_a_second_service_on_a_data_directory_is_refused_and_leaves_the_first_alone(
    tmp_path,
) -> None:
    a = FleetServer(tmp_path / "data", "cell-a", None).start()
    try:
        _second_service_refused(tmp_path, a)
    finally:
        a.stop(signal.SIGKILL)


def _second_service_refused(tmp_path: Path, a: FleetServer) -> None:
    assert stat.S_IMODE((tmp_path / "data").stat().st_mode) == 0o700
    assert stat.S_IMODE((tmp_path / "data" / "motioncal.db").stat().st_mode) == 0o600
    job_id = a.call("POST", "/v1/calibrations", json=SLOWER_JOB).json()["id"]
    a.wait_running(job_id)
    second = subprocess.run(
        [sys.executable, "-m", "service.cli", "serve", "--port", "1", "--data-dir",
         str(tmp_path / "data"), "--config", str(a.config)],
        env=a.env, cwd=ROOT, capture_output=True, timeout=60,
    )  # fmt: skip
    assert second.returncode == 2, second.stderr
    message = second.stderr.decode()
    assert "in use by another motioncal service (pid" in message, message
    assert f"pid {a.proc.pid}" in message
    time.sleep(0.5)
    assert a.job(job_id)["state"] == "running"  # not interrupted by the refused one
    assert a.call("POST", f"/v1/calibrations/{job_id}/cancel").status_code == 202
    assert wait_for(lambda: a.job(job_id)["state"] == "cancelled")
