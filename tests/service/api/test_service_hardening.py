"""Issue 12, the HTTP half: each finding reproduced against the app (TestClient) and the CLI.

Findings 1 (load) and 7's keep-alive need a real server: test_service_server.py.
The solve queue's bound (finding 10) is exercised on the pool itself and through
the route; the pre-parse guard on the bytes the CLI reads too.
"""

from __future__ import annotations

import json
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from planner.limits import MAX_SPEED, MIN_SPEED
from service import registry
from service.app import create_app
from service.cli import main
from service.client import ServiceClient, ServiceError
from service.config import Device, Settings
from service.input_guard import MAX_DEPTH, field_loc, load_document
from service.solve_pool import SolvePool, SolverBusyError
from sim_backend.stereo_rig import seed001_scene
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene

TOKEN = "hardening-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JSON = {"Content-Type": "application/json"}
DEEP = b"[" * 1200 + b"]" * 1200  # 2.4 KB, 1,200 deep: the file
LONE_SURROGATE = "\ud800"


@contextmanager
def service(data_dir: Path, **overrides: Any):
    settings = Settings(data_dir=data_dir, token=TOKEN, **{"solve_workers": 0, **overrides})
    app = create_app(settings)
    with TestClient(app, base_url="http://localhost", raise_server_exceptions=False) as client:
        yield client


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with service(tmp_path_factory.mktemp("hard")) as c:
        yield c


@pytest.fixture(scope="module")
def scene() -> dict:
    doc, _ = seed000_scene(
        np.random.default_rng(0), camera=seed000_pinhole_camera(), n_views=5, n_points=24
    )
    return doc


def _refusal(r: Any) -> dict:
    assert 400 <= r.status_code < 500, (r.status_code, r.text)
    (item,) = r.json()["detail"]
    return item


# --------------------------------------------------------------------------- finding 7


@pytest.mark.parametrize("path", ["/v1/solve", "/v1/plans", "/v1/plans/check", "/v1/calibrations"])
def test_a_deeply_nested_body_is_a_422_before_parsing(client, path) -> None:
    item = _refusal(client.post(path, content=DEEP, headers={**AUTH, **JSON}))
    assert item["loc"] == ["body"] and f"the limit is {MAX_DEPTH}" in item["msg"]


def test_a_lone_surrogate_track_id_is_refused_naming_the_field(client, scene) -> None:
    doc = json.loads(json.dumps(scene))
    points = doc["views"][1]["points"]
    points[LONE_SURROGATE] = points.pop(sorted(points)[0])
    r = client.post("/v1/solve", content=json.dumps(doc).encode(), headers={**AUTH, **JSON})
    item = _refusal(r)
    assert item["field"] == 'views[1].points["\\ud800"]'
    assert item["loc"] == ["body", "views", 1, "points", "\\ud800"]
    assert client.get("/healthz").status_code == 200


def test_a_400_digit_image_size_is_refused_naming_the_field(client, scene) -> None:
    doc = {**scene, "image_size": [int("9" * 400), 480]}
    item = _refusal(client.post("/v1/solve", content=json.dumps(doc), headers={**AUTH, **JSON}))
    assert item["field"] == "image_size[0]" and "400 digits" in item["msg"]


def test_odd_values_in_a_small_body_are_refused_before_the_route(client) -> None:
    body = json.dumps({"robot": LONE_SURROGATE, "dry_run": True}).encode()
    item = _refusal(client.post("/v1/calibrations", content=body, headers={**AUTH, **JSON}))
    assert item["field"] == "robot"
    body = b'{"start_pose": [0.4, 0.1, 0.3, 3.1, 0, 0], "seed": 1' + b"0" * 30 + b"}"
    assert (
        _refusal(client.post("/v1/plans", content=body, headers={**AUTH, **JSON}))["field"]
        == "seed"
    )


def test_a_last_event_id_that_is_not_an_event_id_is_a_422(client) -> None:
    job = client.post("/v1/calibrations", json={"dry_run": True}, headers=AUTH).json()["id"]
    url = f"/v1/calibrations/{job}/events"
    for bad in ("99999999999999999999", "-1", "1e3", "\u0661"):
        r = client.get(url, headers={**AUTH, "Last-Event-ID": bad.encode()})
        assert _refusal(r)["loc"] == ["header", "last-event-id"]
    r = client.get(url, headers={**AUTH, "Last-Event-ID": "1"})
    assert r.status_code == 200 and "event: end" in r.text


def test_the_guard_names_the_field_of_any_odd_value() -> None:
    assert field_loc('views[0].points["\\ud800"]') == ["body", "views", 0, "points", "\\ud800"]
    assert load_document(b'{"a": [1, 9007199254740992]}') == {"a": [1, 2**53]}
    for data, field in (
        (b'{"a": [1, 9007199254740993]}', "a[1]"),
        (b'{"a": {"b c": "\\udc00"}}', 'a["b c"]'),
        (b"[" * (MAX_DEPTH + 1) + b"]" * (MAX_DEPTH + 1), "(document)"),
        (b'{"a": "\xff"}', "(document)"),
    ):
        with pytest.raises(ValueError) as exc:
            load_document(data)
        assert exc.value.field == field  # type: ignore[attr-defined]
    assert load_document(b"[" * MAX_DEPTH + b"]" * MAX_DEPTH) is not None
    assert load_document(b'["[[[[[[", "\\\\ud800"]') == ["[[[[[[", "\\ud800"]  # in strings


@pytest.mark.parametrize("command", ["solve", "report", "export", "plan"])
def test_the_cli_refuses_a_deep_file_with_exit_2(tmp_path, command, capsys) -> None:
    path = tmp_path / "deep.json"
    path.write_bytes(DEEP)
    argv = {
        "solve": ["solve", str(path)],
        "report": ["report", str(path), "--out", str(tmp_path / "out")],
        "export": ["export", str(path), "--format", "json"],
        "plan": ["plan", "--check", str(path)],
    }[command]
    assert main(argv) == 2
    assert "nested 1200 levels deep" in capsys.readouterr().err


def test_the_cli_refuses_a_huge_integer_with_exit_2(tmp_path, scene, capsys) -> None:
    path = tmp_path / "obs.json"
    path.write_text(json.dumps({**scene, "image_size": [int("9" * 400), 480]}))
    assert main(["solve", str(path)]) == 2
    assert "image_size[0]" in capsys.readouterr().err


# --------------------------------------------------------------------------- finding 8


@pytest.mark.parametrize(
    "body, field",
    [
        ({"speed": 1e-300, "dry_run": True}, "speed"),
        ({"acceleration": 1e-300, "dry_run": True}, "acceleration"),
        ({"speed": 50.0, "dry_run": True}, "speed"),
        ({"acceleration": 1000.0, "dry_run": True}, "acceleration"),
    ],
)
def test_speed_and_acceleration_have_a_floor_and_a_ceiling(client, body, field) -> None:
    r = client.post("/v1/calibrations", json=body, headers=AUTH)
    assert r.status_code == 422 and [e["loc"] for e in r.json()["detail"]] == [["body", field]]


def test_speeds_within_the_bounds_are_accepted(tmp_path) -> None:
    assert MIN_SPEED < 0.05 < MAX_SPEED
    with service(tmp_path) as c:
        r = c.post("/v1/calibrations", json={"speed": 0.05, "dry_run": True}, headers=AUTH)
        assert r.status_code == 202, r.text


# --------------------------------------------------------------------------- finding 9


def test_every_write_checks_the_token_before_the_body(client) -> None:
    operations = client.get("/openapi.json").json()["paths"]
    posts = [p for p, item in operations.items() if "post" in item]
    assert len(posts) >= 4
    for path in posts:
        filled = path.replace("{job_id}", "0" * 32)
        for body in (b"{bad", DEEP, b"x" * 1_000_000):
            r = client.post(filled, content=body, headers=JSON)
            assert r.status_code == 401 and "token" in r.json()["detail"], (path, r.text)


# --------------------------------------------------------------------------- finding 12


def test_only_the_allowed_hosts_are_answered(tmp_path) -> None:
    with service(tmp_path / "a", open_reads=True) as c:
        assert c.get("/healthz", headers={"Host": "localhost:8321"}).status_code == 200
        assert c.get("/healthz", headers={"Host": "[::1]:8321"}).status_code == 200
        assert c.get("/healthz", headers={"Host": "127.0.0.1"}).status_code == 200
        rebound = c.get("/v1/calibrations", headers={"Host": "attacker.example:8321"})
        assert rebound.status_code == 400 and "allowed_hosts" in rebound.json()["detail"]
    with service(tmp_path / "b", allowed_hosts="cell.lab,10.0.0.5") as c:
        assert c.get("/healthz", headers={"Host": "cell.lab:8321"}).status_code == 200
        assert c.get("/healthz", headers={"Host": "10.0.0.5"}).status_code == 200
        assert c.get("/healthz", headers={"Host": "localhost"}).status_code == 400


def test_no_answer_may_be_framed(client) -> None:
    for r in (client.get("/"), client.get("/healthz"), client.post("/v1/solve", content=b"")):
        assert r.headers["x-frame-options"] == "DENY"
        assert "frame-ancestors 'none'" in r.headers["content-security-policy"]


@pytest.mark.parametrize(
    "url, allowed",
    [
        ("http://127.0.0.1:8321", True),
        ("http://localhost:8321", True),
        ("http://[::1]:8321", True),
        ("https://cell.lab:8321", True),
        ("http://cell.lab:8321", False),
        ("http://10.0.0.5:8321", False),
    ],
)
def test_the_client_keeps_the_token_off_plain_http_to_other_hosts(url, allowed) -> None:
    if allowed:
        ServiceClient(url, token="t").close()
    else:
        with pytest.raises(ServiceError, match="--insecure-token"):
            ServiceClient(url, token="t")
        ServiceClient(url, token="t", insecure_token=True).close()


def test_the_cli_refuses_to_send_the_token_in_the_clear(tmp_path, scene, capsys) -> None:
    path = tmp_path / "obs.json"
    path.write_text(json.dumps(scene))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MOTIONCAL_TOKEN", "t")
        assert main(["solve", str(path), "--server", "http://192.0.2.1:8321"]) == 2
    assert "in the clear" in capsys.readouterr().err


# --------------------------------------------------------------------------- finding 5


class SpyArm:
    """An arm whose opening is counted (a probe would open it)."""

    opened = 0

    def __init__(self) -> None:
        SpyArm.opened += 1

    def close(self) -> None:
        pass


def test_listing_devices_opens_nothing_and_a_probe_needs_the_token(tmp_path) -> None:
    SpyArm.opened = 0
    robots = (Device("spy", "spy://cell", "ur5e"),)
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(registry.ARM_SCHEMES, "spy", lambda url, limits: SpyArm())
        with service(tmp_path, robots=robots, open_reads=True) as c:
            for _ in range(3):
                listed = c.get("/v1/devices")
                assert listed.status_code == 200
                (robot,) = listed.json()["robots"]
                assert robot["name"] == "spy" and robot["answers"] is None
            assert SpyArm.opened == 0
            assert c.get("/v1/devices?probe=true").status_code == 401
            assert SpyArm.opened == 0
            probed = c.get("/v1/devices?probe=true", headers=AUTH).json()
            assert probed["robots"][0]["answers"] is True and SpyArm.opened == 1


def test_an_open_device_is_reported_from_its_connection(tmp_path) -> None:
    arm = registry.open_arm("sim")
    try:
        assert registry.connected("sim") is arm
    finally:
        arm.close()
    assert registry.connected("sim") is None


def test_a_device_dropped_without_close_is_not_reported_connected() -> None:
    """The registry holds its devices weakly, close wrapper included (a cycle through the
    wrapper kept a dropped arm reported until the cyclic collector ran, and a later test
    of this worker process saw that arm instead of its own)."""
    arm = registry.open_arm("sim:ur5e?seed=7")
    assert registry.connected("sim:ur5e?seed=7") is arm
    del arm
    assert registry.connected("sim:ur5e?seed=7") is None


# --------------------------------------------------------------------------- finding 10


def _blocking(release: threading.Event) -> str:
    release.wait(30)
    return "done"


def test_the_solve_queue_is_bounded_and_refuses_at_once() -> None:
    release = threading.Event()
    pool = SolvePool(0, 30.0, {"block": _blocking}, queue_limit=2)
    try:
        futures = [pool.submit("block", release) for _ in range(3)]  # 1 running, 2 queued
        with pytest.raises(SolverBusyError) as busy:
            pool.submit("block", release)
        assert busy.value.retry_after_s >= 1.0
        release.set()
        assert [f.result(timeout=30) for f in futures] == ["done"] * 3
        assert pool.submit("block", release).result(timeout=30) == "done"
    finally:
        release.set()
        pool.close()


def test_a_full_queue_is_a_429_with_retry_after(tmp_path, scene) -> None:
    release = threading.Event()
    with service(tmp_path) as c:
        solver = c.app.state.services.solver
        solver.tasks["block"] = _blocking
        held = [solver.submit("block", release) for _ in range(solver.capacity)]
        try:
            r = c.post("/v1/solve", json=scene, headers=AUTH)
            assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
            assert c.get("/healthz").status_code == 200
        finally:
            release.set()
        for f in held:
            f.result(timeout=30)
        assert c.post("/v1/solve", json=scene, headers=AUTH).status_code == 200


# --------------------------------------------------------------------------- formula and F


@pytest.fixture(scope="module")
def stereo_scene() -> dict:
    doc, _ = seed001_scene(np.random.default_rng(10), "general", noise_px=0.5)
    return doc


def test_the_http_solve_takes_formula_and_F_like_the_cli(client, stereo_scene) -> None:
    url = "/v1/solve?method=stereo"
    r = client.post(f"{url}&formula=eq22", json=stereo_scene, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["diagnostics"]["formula_requested"] == "eq22"
    bad = client.post(f"{url}&F=[[1,2],[3,4]]", json=stereo_scene, headers=AUTH)
    assert _refusal(bad)["loc"] == ["query", "F"]
    singular = json.dumps([[0, 0, 0], [0, 0, 0], [0, 0, 1e-3]])
    refused = client.post(f"{url}&F={singular}", json=stereo_scene, headers=AUTH)
    assert _refusal(refused)["loc"] == ["query", "F"] and "rank" in refused.text
    assert client.post(f"{url}&formula=eq99", json=stereo_scene, headers=AUTH).status_code == 422
