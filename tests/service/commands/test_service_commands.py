"""The service's CLI: ``motioncal export`` (files, local jobs, a server) and the ``--server``
option of ``plan`` and ``calibrate``, against uvicorn serving the app on loopback."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import uvicorn
import yaml

from service.app import create_app
from service.cli import main
from service.commands.serve import _is_loopback
from service.config import Settings
from service.store import SqliteStore
from sim_backend.synthetic import seed000_scene
from solver.affine import solve_affine
from solver.documents.observations import parse_observations
from solver.documents.result import make_result

TOKEN = "commands-token"
START = "0.4,-0.1,0.5,3.141592653589793,0,0"


def pinhole_result() -> dict:
    K = [[1400.0, 0.0, 630.0], [0.0, 1405.0, 470.0], [0.0, 0.0, 1.0]]
    return make_result(
        "refine",
        "ok",
        [],
        {},
        intrinsics={"model": "pinhole", "K": K, "dist": [0.05, -0.01, 0.0, 0.0, 0.0]},
        hand_eye={"R_camera_tcp": np.eye(3).tolist(), "t_camera_tcp": [0.01, 0.0, 0.04]},
    )


@pytest.fixture(scope="module")
def scene() -> dict:
    doc, _ = seed000_scene(np.random.default_rng(4), noise_px=0.3)
    return doc


@pytest.fixture(scope="module")
def served(tmp_path_factory, scene):
    """uvicorn serving the app in a thread; a finished job with a pinhole result stored."""
    data = tmp_path_factory.mktemp("served")
    settings = Settings(data_dir=data, token=TOKEN, solve_workers=0)
    app = create_app(settings)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    store = app.state.services.store
    job = store.create_job({}, None, None, False)
    store.put_observations(job.id, scene)
    store.put_result(job.id, pinhole_result())
    store.update_job(job.id, state="succeeded", verdict="ok")
    yield f"http://127.0.0.1:{port}", job.id
    server.should_exit = True
    thread.join(timeout=20)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def token_env(monkeypatch):
    monkeypatch.setenv("MOTIONCAL_TOKEN", TOKEN)


# --------------------------------------------------------------------------- export


def test_export_a_result_file_with_the_image_size_from_observations(tmp_path, scene, capsys):
    result_file = tmp_path / "result.json"
    result_file.write_text(json.dumps(pinhole_result()))
    obs_file = tmp_path / "obs.json"
    obs_file.write_text(json.dumps(scene))
    out = tmp_path / "camera.yml"
    args = ["export", str(result_file), "--format", "opencv", "--observations", str(obs_file)]
    assert main([*args, "--out", str(out)]) == 0
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert fs.getNode("image_width").real() == scene["image_size"][0]
    assert fs.getNode("camera_matrix").mat()[0, 0] == 1400.0
    assert (
        main(["export", str(result_file), "--format", "camera_info", "--image-size", "640x480"])
        == 0
    )
    info = yaml.safe_load(capsys.readouterr().out)
    assert (info["image_width"], info["image_height"]) == (640, 480)


def test_export_a_job_from_the_local_data_directory(tmp_path, scene, capsys) -> None:
    store = SqliteStore(tmp_path / "motioncal.db")
    job = store.create_job({}, None, None, False)
    store.put_observations(job.id, scene)
    store.put_result(job.id, solve_affine(parse_observations(scene)))
    store.close()
    assert main(["export", job.id, "--format", "xacro", "--data-dir", str(tmp_path)]) == 0
    assert "motioncal_hand_eye" in capsys.readouterr().out
    assert main(["export", job.id, "--format", "urdf", "--data-dir", str(tmp_path)]) == 2
    assert "estimates no translation" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["no-such-thing", "--format", "json"], "no such file, and not a job id"),
        (["0" * 32, "--format", "json", "--data-dir", "{tmp}"], "no job store"),
        (["{result}", "--format", "opencv", "--image-size", "big"], "--image-size"),
        (["{result}", "--format", "opencv"], "needs the image size"),
    ],
)
def test_export_refusals_are_readable(tmp_path, capsys, args, message) -> None:
    result_file = tmp_path / "result.json"
    result_file.write_text(json.dumps(pinhole_result()))
    filled = [a.format(tmp=tmp_path, result=result_file) for a in args]
    assert main(["export", *filled]) == 2
    assert message in capsys.readouterr().err


def test_export_from_a_server(served, tmp_path, token_env, capsys) -> None:
    url, job_id = served
    out = tmp_path / "depthai.json"
    assert main(["export", job_id, "--format", "depthai", "--server", url, "--out", str(out)]) == 0
    assert json.loads(out.read_text())["cameraData"][0][1]["intrinsicMatrix"][0][0] == 1400.0
    assert main(["export", "f" * 32, "--format", "json", "--server", url]) == 2
    assert "404" in capsys.readouterr().err


# --------------------------------------------------------------------------- plan, calibrate


def test_plan_over_a_server_prints_what_the_local_planner_prints(served, token_env, capsys):
    url, _ = served
    args = ["plan", "--start", START, "--views", "4", "--json"]
    assert main([*args, "--server", url]) == 0
    remote = json.loads(capsys.readouterr().out)
    assert main(args) == 0
    local = json.loads(capsys.readouterr().out)
    for doc in (remote, local):
        doc["predicted"].pop("planning_time_s")
    assert remote == local


def test_plan_check_over_a_server(served, tmp_path, token_env, scene, capsys) -> None:
    url, _ = served
    obs_file = tmp_path / "obs.json"
    obs_file.write_text(json.dumps(scene))
    code_remote = main(["plan", "--check", str(obs_file), "--json", "--server", url])
    remote = json.loads(capsys.readouterr().out)
    code_local = main(["plan", "--check", str(obs_file), "--json"])
    local = json.loads(capsys.readouterr().out)
    assert code_remote == code_local and remote["verdict"] == local["verdict"]
    assert remote["reasons"] == local["reasons"]


def test_calibrate_over_a_server(served, token_env, capsys) -> None:
    url, _ = served
    assert main(["calibrate", "--server", url, "--dry-run", "--views", "4"]) == 0
    out = capsys.readouterr().out
    assert ": dry_run" in out
    assert main(["calibrate", "--server", url, "--robot", "absent"]) == 2
    assert "no configured robot 'absent'" in capsys.readouterr().err


def test_serve_knows_a_loopback_address() -> None:
    assert _is_loopback("127.0.0.1") and _is_loopback("localhost") and _is_loopback("::1")
    assert not _is_loopback("0.0.0.0") and not _is_loopback("192.168.1.10")


def test_serve_refuses_a_bad_configuration(tmp_path, capsys) -> None:
    config = tmp_path / "c.toml"
    config.write_text("[server]\nport = 'eighty'\n")
    assert main(["serve", "--config", str(config), "--data-dir", str(tmp_path)]) == 2
    assert "[server].port" in capsys.readouterr().err
    assert not (Path(tmp_path) / "token").exists()
