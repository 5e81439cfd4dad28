"""``calibrate --server`` as ``calibrate`` shows progress (issue 16: "a plain-line
progress mode when the output is not a terminal"; it drew a ``\\r`` line), the
refinement's stage in it (issue 14: "the service's event stream and the CLI show where
a long solve is"), and the client side of resume, track and redo: ``calibrate --server
URL --resume ID``, ``track --server URL ID`` and ``redo --server URL ID --view K``,
against uvicorn serving the app on loopback with the simulated cell."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import uvicorn

from service.app import create_app
from service.cli import main
from service.client import ServiceClient
from service.config import Device, Settings
from service.solve_progress import SolveProgress
from sim_backend.synthetic import seed000_scene
from solver.documents.observations import parse_observations
from solver.refine import ProgressEvent, solve_refine

TOKEN = "remote-routine-token"
JOB_TIMEOUT_S = 180.0
ROBOTS = (Device("sim", "sim", "ur5e"), Device("slow", "sim?time_scale=1", "ur5e"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """uvicorn serving the app (the simulated cell) in a thread: its URL and the app."""
    settings = Settings(data_dir=tmp_path_factory.mktemp("remote"), token=TOKEN, robots=ROBOTS)
    app = create_app(settings)
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=free_port(), log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    port = server.servers[0].sockets[0].getsockname()[1]
    yield f"http://127.0.0.1:{port}", app
    server.should_exit = True
    thread.join(timeout=20)


@pytest.fixture
def token_env(monkeypatch):
    monkeypatch.setenv("MOTIONCAL_TOKEN", TOKEN)


def test_calibrate_over_a_server_into_a_pipe_prints_plain_lines(served) -> None:
    url, _ = served
    env = {**os.environ, "MOTIONCAL_TOKEN": TOKEN}
    run = subprocess.run(
        [sys.executable, "-m", "service.cli", "calibrate", "--server", url, "--views", "4"],
        capture_output=True, text=True, env=env, timeout=JOB_TIMEOUT_S,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert "\r" not in run.stderr and "\r" not in run.stdout
    lines = run.stderr.splitlines()
    assert "motioncal: view 1/4: pose reached" in lines
    assert "motioncal: view 4/4: frame saved" in lines
    solving = [line for line in lines if line.startswith("motioncal: solving: ")]
    assert any("start" in line for line in solving), lines
    assert any("uncertainty" in line for line in solving), lines
    assert any(line.startswith("motioncal: solved: ") for line in lines)
    assert "succeeded" in run.stdout


def test_the_job_stream_carries_the_refinement_stages_rate_limited(served) -> None:
    _, app = served
    store = app.state.services.store
    jobs, _ = store.list_jobs(limit=50, state="succeeded")
    assert jobs, "the calibration above left a job"
    events = [e.event for e in store.list_events(jobs[0].id)]
    reports = [e for e in events if e["type"] == "solve_progress"]
    stages = [e["refine_stage"] for e in reports]
    assert stages[0] == "start" and stages[-1] == "uncertainty"
    assert "selection" in stages
    assert all(e["stage"] == "solving" for e in reports)
    assert len(reports) < 40  # a few per stage, not one per iteration


def test_solve_progress_passes_stage_changes_and_a_few_iterations() -> None:
    doc, _ = seed000_scene(np.random.default_rng(3), noise_px=0.5)
    obs = parse_observations(doc)
    seen: list[dict] = []
    progress = SolveProgress(seen.append)
    solve_refine(obs, progress=progress)  # its verdict is the refinement tests' concern
    assert progress.dropped > progress.passed  # the iterations were thinned out
    assert seen[0]["refine_stage"] == "start"
    assert "uncertainty" in {e["refine_stage"] for e in seen}

    now = [0.0]
    thinned: list[dict] = []
    fake = SolveProgress(thinned.append, interval_s=0.5, clock=lambda: now[0])
    for i in range(1000):  # 1000 iterations, one per millisecond, of one stage
        now[0] = i * 0.001
        fake(ProgressEvent("selection", i, 1.0))
    fake(ProgressEvent("uncertainty"))
    assert [e.get("iteration") for e in thinned] == [0, 500, None]


def test_resume_and_track_a_cancelled_job_over_a_server(served, token_env, capsys) -> None:
    url, app = served
    with ServiceClient(url) as client:
        job = client.start_calibration({"robot": "slow", "plan": {"n_views": 4}})
        next(e for e, _ in client.events(job["id"]) if e in ("frame_grabbed", "end"))
        client.cancel(job["id"])
        app.state.services.jobs.wait(job["id"], JOB_TIMEOUT_S)
        assert client.calibration(job["id"])["state"] == "cancelled"

    assert main(["track", job["id"], "--server", url]) == 0
    out = capsys.readouterr().out
    assert "tracks" in out and f"job {job['id']}'s observations" in out

    assert main(["calibrate", "--server", url, "--resume", job["id"]]) == 0
    captured = capsys.readouterr()
    assert f"resumed  job {job['id']}" in captured.out and "succeeded" in captured.out
    assert "\r" not in captured.err
    assert "motioncal: view 4/4: frame saved" in captured.err
    assert "motioncal: view 1/4: pose reached" not in captured.err  # view 1 was kept

    assert main(["track", "0" * 32, "--server", url]) == 2
    assert "404" in capsys.readouterr().err


def test_review_a_job_over_a_server(served, token_env, capsys) -> None:
    url, app = served
    jobs, _ = app.state.services.store.list_jobs(limit=50, state="succeeded")
    job = jobs[-1]  # the calibration of the first test
    assert main(["review", job.id, "--server", url, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    rms = app.state.services.store.get_result(job.id)["diagnostics"]["per_view_rms_px"]
    assert [r["view"] for r in rows] == [1, 2, 3, 4] and [r["rms_px"] for r in rows] == rms
    assert main(["review", job.id, "--server", url]) == 0
    assert "RMS px" in capsys.readouterr().out


def test_redo_a_view_of_a_job_over_a_server(served, token_env, capsys) -> None:
    url, app = served
    jobs, _ = app.state.services.store.list_jobs(limit=50, state="succeeded")
    job = jobs[-1]  # the calibration of the first test
    frames = app.state.services.jobs.job_dir(job.id) / "frames"
    old = (frames / "view_001.png").read_bytes()
    assert main(["redo", job.id, "--view", "2", "--server", url]) == 0
    captured = capsys.readouterr()
    assert "view 2 gathered again" in captured.out
    assert "motioncal: view 2: pose reached" in captured.err
    assert (frames / "view_001.before-redo-1.png").read_bytes() == old
    obs = app.state.services.store.get_observations(job.id)
    assert obs["meta"]["redone"][0]["view"] == 2
    assert main(["redo", job.id, "--view", "9", "--server", url]) == 2
    assert "no view 9" in capsys.readouterr().err


def test_ctrl_c_once_the_job_has_finished_is_a_plain_interrupt(served, token_env) -> None:
    """A Ctrl-C that lands after the job finished (or while it finishes): the service
    answers the cancel with a 409, which is no error of the operator's: the interrupt
    stops the command, as it would have without a job."""
    from service.client import remote_calibrate

    url, _ = served

    def interrupt_at_the_end(event: str, data: dict) -> None:
        if event == "end":  # the job has ended: its cancel is refused
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        remote_calibrate(url, {"plan": {"n_views": 3}}, interrupt_at_the_end)
    with ServiceClient(url) as client:
        jobs = client.request("GET", "/v1/calibrations").json()["jobs"]
    newest = max(jobs, key=lambda j: j["created_at"])
    assert newest["state"] == "succeeded"
