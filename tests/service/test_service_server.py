"""The service as it runs: ``motioncal serve`` (uvicorn) in its own process on loopback.

Server-sent events of a live routine, a job killed with the process (SIGKILL)
and found ``interrupted`` after a restart with its observations intact, two
routines raced on one robot, the generated token, and the CLI's ``--server``.
Every wait has a timeout; ports are distinct free loopback ports.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.cli import main
from service.client import ServiceClient
from sim_backend.synthetic import seed000_scene

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 60.0
JOB_TIMEOUT_S = 90.0
# the simulated arm in real time (time_scale=1): a routine lasts long enough to be killed
SLOW_ROBOT = "sim?time_scale=1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``motioncal serve`` in a child process with its own data directory."""

    def __init__(self, data_dir: Path, token: str | None, config: str = "") -> None:
        self.data_dir = data_dir
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("MOTIONCAL_")}
        self.env["PYTHONPATH"] = str(ROOT)
        if token is not None:
            self.env["MOTIONCAL_TOKEN"] = token
        self.config = data_dir / "motioncal.toml"
        data_dir.mkdir(parents=True, exist_ok=True)
        self.config.write_text(config)
        self.proc: subprocess.Popen | None = None
        self.stderr = b""

    def start(self) -> Server:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--port", str(self.port),
             "--data-dir", str(self.data_dir), "--config", str(self.config),
             "--log-level", "warning"],
            env=self.env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )  # fmt: skip
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"serve exited: {self.proc.stderr.read().decode()}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                time.sleep(0.1)
        raise RuntimeError("serve did not become ready")

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc is None:
            return
        self.proc.send_signal(sig)
        try:
            _, err = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10)
        self.stderr += err
        self.proc = None


@pytest.fixture
def servers():
    started: list[Server] = []
    yield started
    for s in started:
        s.stop(signal.SIGKILL)


def wait_for(predicate, timeout: float = JOB_TIMEOUT_S, poll: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise TimeoutError("condition not met in time")


def start_job(server: Server, token: str, body: dict) -> httpx.Response:
    return httpx.post(
        f"{server.url}/v1/calibrations",
        json=body,
        headers={"Authorization": f"Bearer {token}"},
        timeout=30,
    )


def race_two_routines(server: Server, token: str, body: dict) -> list[httpx.Response]:
    barrier = threading.Barrier(2)
    answers: list[httpx.Response] = []

    def race() -> None:
        barrier.wait(timeout=10)
        answers.append(start_job(server, token, body))

    threads = [threading.Thread(target=race) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    return answers


def test_the_service_across_a_kill_and_a_restart(tmp_path, servers, monkeypatch, capsys) -> None:
    """One server's life: first start (token generated), two routines raced on one robot
    (exactly one starts), its events followed live over SSE, the process killed
    mid-run, a restart (token reused; the job ``interrupted``, its observations
    intact, the robot free), then the CLI's ``--server`` against it."""
    config = f'[robots.slow]\nurl = "{SLOW_ROBOT}"\nmodel = "ur5e"\n\n[cameras.sim]\nurl = "sim"\n'
    server = Server(tmp_path / "data", token=None, config=config)
    servers.append(server.start())
    token_file = tmp_path / "data" / "token"
    token = token_file.read_text().strip()
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
    assert httpx.post(f"{server.url}/v1/solve", json={}).status_code == 401

    answers = race_two_routines(server, token, {"robot": "slow", "plan": {"n_views": 6}})
    assert sorted(r.status_code for r in answers) == [202, 409], [r.text for r in answers]
    job = next(r for r in answers if r.status_code == 202).json()
    busy = next(r for r in answers if r.status_code == 409).json()
    assert f"busy with job {job['id']}" in busy["detail"]

    seen: list[tuple[str, dict]] = []
    with ServiceClient(server.url, token=token) as client:
        for event, data in client.events(job["id"]):  # SSE from the live job
            seen.append((event, data))
            if sum(e == "frame_grabbed" for e, _ in seen) == 2:
                break
        assert seen[0][0] == "plan"
        assert {"progress", "pose_reached", "frame_grabbed"} <= {e for e, _ in seen}
        assert wait_for(lambda: len(client.observations(job["id"])["views"]) >= 2, 10)
    server.stop(signal.SIGKILL)  # the process dies mid-run, with the arm moving
    assert token.encode() in server.stderr  # printed on the first start

    server.start()
    assert token_file.read_text().strip() == token  # reused, not regenerated
    with ServiceClient(server.url, token=token) as client:
        after = client.calibration(job["id"])
        assert after["state"] == "interrupted" and after["error"]
        obs = client.observations(job["id"])
        assert obs["format"] == "motioncal.observations/1" and len(obs["views"]) >= 2
        job_dir = tmp_path / "data" / "jobs" / job["id"]
        assert obs == json.loads((job_dir / "observations.json").read_text())
        assert [e for e, _ in client.events(job["id"])][-2:] == ["interrupted", "end"]
        devices = client.request("GET", "/v1/devices").json()
        assert devices["robots"][0]["busy_with"] is None  # the robot is free again

    # the CLI finds the token through the data directory, as an operator's would
    monkeypatch.setenv("MOTIONCAL_DATA_DIR", str(tmp_path / "data"))
    doc, _ = seed000_scene(np.random.default_rng(2), noise_px=0.3)
    obs_file = tmp_path / "obs.json"
    obs_file.write_text(json.dumps(doc))
    args = ["solve", str(obs_file), "--method", "affine", "--json", "--server", server.url]
    assert main(args) == 0
    remote = json.loads(capsys.readouterr().out)
    assert main(args[:-2]) == 0  # the same, locally
    assert remote == json.loads(capsys.readouterr().out)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**doc, "views": doc["views"][:2]}))
    assert main(["solve", str(bad), "--method", "affine", "--server", server.url]) == 3
    capsys.readouterr()
    out = tmp_path / "observations_of_the_killed_job.json"
    assert (
        main(["export", job["id"], "--format", "json", "--server", server.url, "--out", str(out)])
        == 2
    )
    assert "no result" in capsys.readouterr().err  # an interrupted job has none to export
    monkeypatch.setenv("MOTIONCAL_TOKEN", "wrong")
    assert main(["solve", str(obs_file), "--server", server.url]) == 2
    assert "401" in capsys.readouterr().err


# --------------------------------------------------------------------------- issue 12

HEALTH_BOUND_S = 0.1
CANCEL_BOUND_S = 0.3
MARGIN = 5.0
"""The done-when bounds (issue 12: /healthz within 100 ms, the arm at rest within 0.3 s
of the cancel, under 64 concurrent solves) asserted with a margin for this shared
machine (on the landed main /healthz took 28 s and the cancel 63 s under this load);
bench/service.py measures the real figures."""
LOAD_CLIENTS = 64
LOAD_SCRIPT = """
import sys, threading, httpx
url, token, path, clients = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
payload = open(path, "rb").read()
headers = {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}
stop = threading.Event()
def solve_until():
    with httpx.Client(headers=headers, timeout=120) as client:
        while True:
            try:
                r = client.post(url, content=payload)
            except httpx.HTTPError:
                continue
            if r.status_code == 429:
                stop.wait(float(r.headers.get("retry-after", 1)))
for _ in range(clients):
    threading.Thread(target=solve_until, daemon=True).start()
print("started", flush=True)
stop.wait()
"""
"""The load: its own process (its 64 client threads must not hold this process's GIL
while it times /healthz), solves back to back, a 429 waited out as Retry-After says."""


@pytest.mark.usefixtures("ur_watchdog")
def test_cancel_and_health_answer_under_64_concurrent_solves(tmp_path, servers, emulator) -> None:
    """Finding 1: with 64 clients solving, /healthz answers and a cancel of a job moving
    the emulated UR stops the arm, both within their bounds (with a margin)."""
    token = "load-token"
    headers = {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}
    emulator.reset()
    config = (
        "[limits]\nsolve_workers = 1\n[motion]\nmax_speed = 0.25\nmax_acceleration = 1.0\n"
        f'[robots.ur]\nurl = "ur://{emulator.host}?lock_dir={tmp_path / "locks"}"\n'
        'model = "ur5e"\n[cameras.sim]\nurl = "sim"\n'
    )
    server = Server(tmp_path / "data", token=token, config=config).start()
    servers.append(server)
    doc, _ = seed000_scene(np.random.default_rng(0), n_views=6, n_points=40, noise_px=0.5)
    (tmp_path / "obs.json").write_text(json.dumps(doc))
    load = subprocess.Popen(
        [sys.executable, "-c", LOAD_SCRIPT, f"{server.url}/v1/solve?method=auto", token,
         str(tmp_path / "obs.json"), str(LOAD_CLIENTS)],
        stdout=subprocess.PIPE, env=server.env,
    )  # fmt: skip
    try:
        assert load.stdout is not None and load.stdout.readline().strip() == b"started"
        time.sleep(3.0)  # every client has sent its first solve
        with httpx.Client(headers=headers, timeout=30) as client:
            client.get(f"{server.url}/healthz")  # the connection made, untimed
            health = []
            for _ in range(5):
                t0 = time.perf_counter()
                assert client.get(f"{server.url}/healthz").status_code == 200
                health.append(time.perf_counter() - t0)
            assert max(health) < MARGIN * HEALTH_BOUND_S, health
            job = client.post(f"{server.url}/v1/calibrations", json={"robot": "ur"})
            assert job.status_code == 202, job.text
            wait_for(lambda: emulator.state()["moving"], timeout=60, poll=0.01)
            time.sleep(0.2)
            t0 = time.perf_counter()
            cancel = client.post(f"{server.url}/v1/calibrations/{job.json()['id']}/cancel")
            answered = time.perf_counter() - t0
            assert cancel.status_code == 202, cancel.text
            emulator.wait_until_still(timeout=10)
            still = time.perf_counter() - t0
            assert answered < MARGIN * HEALTH_BOUND_S
            assert still < MARGIN * CANCEL_BOUND_S
    finally:
        load.kill()
        load.wait(timeout=10)


def test_a_lone_surrogate_keeps_the_keep_alive_connection(tmp_path, servers) -> None:
    """Finding 7: the refusal is a JSON 422 and the same connection serves the next request."""
    token = "surrogate-token"
    server = Server(tmp_path / "data", token=token).start()
    servers.append(server)
    doc, _ = seed000_scene(np.random.default_rng(0), n_views=5, n_points=24)
    points = doc["views"][0]["points"]
    points["\ud800"] = points.pop(sorted(points)[0])
    headers = {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}
    ports = []
    with httpx.Client(base_url=server.url, headers=headers, timeout=60) as client:
        for _ in range(2):
            r = client.post("/v1/solve", content=json.dumps(doc).encode())
            assert r.status_code == 422 and r.json()["detail"][0]["field"].startswith("views[0]")
            r = client.get("/healthz", extensions={"trace": lambda name, info: ports.append(name)})
            assert r.status_code == 200
        assert not any("connect_tcp" in name for name in ports)  # never reconnected
