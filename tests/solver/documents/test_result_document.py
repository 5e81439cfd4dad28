"""solver.documents.result: the one definition of ``motioncal.result/1``: every method's
document follows the schema and decodes to the same cameras, the builder refuses what
the schema does not describe, and the HTTP API describes results with this schema."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.config import Settings
from sim_backend import synthetic
from sim_backend.stereo_rig import seed001_scene
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import ObservationError, parse_observations
from solver.documents.reasons import POSE_UNITS, WHAT_TO_DO
from solver.documents.result import (
    RESULT_SCHEMA,
    VERDICTS,
    ResultError,
    check_result,
    decode_result,
    make_result,
    to_jsonable,
)
from solver.methods import solve


@pytest.fixture(scope="module")
def results() -> dict[str, dict]:
    mono, _ = seed000_scene(np.random.default_rng(0), camera=seed000_pinhole_camera(), n_views=8)
    stereo, _ = seed001_scene(np.random.default_rng(12), "general", noise_px=0.2)
    out = {
        "affine": solve(parse_observations(mono), "affine"),
        "refine": solve(parse_observations(mono), "refine"),
        "stereo": solve(parse_observations(stereo), "stereo"),
        "refine-stereo": solve(parse_observations(stereo), "refine"),
    }
    verdicts = {k: r["verdict"] for k, r in out.items()}
    assert set(verdicts.values()) == {"ok"}, verdicts
    return {k: json.loads(json.dumps(r)) for k, r in out.items()}  # as a file holds them


def test_every_shape_of_intrinsics_decodes_to_its_cameras(results) -> None:
    affine = decode_result(results["affine"])
    assert affine.cameras == {} and affine.model == "affine" and affine.affine is not None
    assert affine.hand_eye is not None and affine.hand_eye.t is None
    mono = decode_result(results["refine"])
    assert list(mono.cameras) == ["left"] and not mono.stereo
    intr = results["refine"]["intrinsics"]
    np.testing.assert_array_equal(mono.cameras["left"].K, intr["K"])
    assert mono.cameras["left"].sigma["fx"] == intr["uncertainty"]["fx"]
    assert mono.cameras["left"].image_size == tuple(intr["image_size"])
    for name in ("stereo", "refine-stereo"):
        est = decode_result(results[name])
        assert list(est.cameras) == ["left", "right"] and est.stereo, name
    closed, refined = (results[n]["intrinsics"] for n in ("stereo", "refine-stereo"))
    cams = decode_result(results["stereo"]).cameras
    np.testing.assert_array_equal(cams["right"].K, closed["right"]["K"])
    assert (
        cams["right"].dist is None and cams["right"].motions_used == closed["right"]["motions_used"]
    )
    est = decode_result(results["refine-stereo"])
    np.testing.assert_array_equal(est.cameras["left"].K, refined["K"])
    np.testing.assert_array_equal(est.cameras["right"].K, refined["right"]["K"])
    assert est.right_left is not None
    t = results["refine-stereo"]["hand_eye"]["right_left"]["t_right_left"]
    np.testing.assert_array_equal(est.right_left.t, t)


def test_a_refusal_decodes_to_no_estimate(results) -> None:
    refused = make_result("refine", "degenerate_motion", [], {"views": 3})
    est = decode_result(refused)
    assert est.cameras == {} and est.hand_eye is None and est.verdict == "degenerate_motion"


def test_the_builder_refuses_what_the_schema_does_not_describe() -> None:
    with pytest.raises(ResultError, match=r"^intrinsics\."):
        make_result("refine", "ok", [], {}, intrinsics={"model": "pinhole", "fx": 1.0})
    with pytest.raises(ValueError, match="unknown verdict"):
        make_result("refine", "fine", [], {})
    # a verdict other than ok carries no estimate, whatever the method passed
    doc = make_result("affine", "planar_scene", [], {}, intrinsics={"model": "nonsense"})
    assert doc["intrinsics"] is None


def test_malformed_documents_name_the_field(results) -> None:
    with pytest.raises(ResultError, match=r"format: expected 'motioncal\.result/1'"):
        check_result({"format": "motioncal.observations/1"})
    bad = json.loads(json.dumps(results["refine"]))
    bad["hand_eye"]["R_camera_tcp"] = [[2.0, 0, 0], [0, 1, 0], [0, 0, 1]]
    with pytest.raises(ResultError, match=r"hand_eye\.R_camera_tcp: not a rotation matrix"):
        decode_result(bad)
    bad["hand_eye"]["R_camera_tcp"] = [[1.0, 0, 0], [0, 1, 0]]
    with pytest.raises(ResultError, match=r"^hand_eye\.R_camera_tcp"):
        decode_result(bad)


def test_the_builder_keeps_the_json_plain() -> None:
    doc = make_result(
        "affine",
        "ok",
        [],
        {"x": np.float64(math.nan), "n": np.int64(3)},
        hand_eye={"R_camera_tcp": np.eye(3)},
    )
    assert doc["diagnostics"] == {"x": None, "n": 3}
    assert doc["hand_eye"] == {"R_camera_tcp": np.eye(3).tolist()}
    assert to_jsonable((np.bool_(True), np.inf)) == [True, None]
    json.dumps(doc, allow_nan=False)


def test_plain_values_are_kept_and_non_finite_ones_become_null() -> None:
    """The fast paths of to_jsonable (lists and dicts of plain values as they are, a finite
    float array by one tolist) give what the element-by-element conversion gives."""
    ids = ["3", "17", "4"]
    assert to_jsonable(ids) == ids and to_jsonable([1, True, None, "a", 2.5]) == [
        1,
        True,
        None,
        "a",
        2.5,
    ]
    assert to_jsonable([1.0, math.inf, None]) == [1.0, None, None]
    assert to_jsonable({"a": 1.5, "b": math.nan, "c": "x", 4: np.float32(2.0)}) == {
        "a": 1.5,
        "b": None,
        "c": "x",
        "4": 2.0,
    }
    values = np.array([[1.0, 2.0], [math.nan, -math.inf]])
    assert to_jsonable(values) == [[1.0, 2.0], [None, None]]
    finite = np.random.default_rng(0).normal(size=(4, 2))
    assert to_jsonable(finite) == [[float(v) for v in row] for row in finite]
    assert all(type(v) is float for row in to_jsonable(finite) for v in row)


def test_the_api_describes_results_with_this_schema(tmp_path) -> None:
    api = create_app(Settings(data_dir=tmp_path, token="t" * 20)).openapi()
    ok = api["paths"]["/v1/solve"]["post"]["responses"]["200"]["content"]["application/json"]
    assert ok["schema"] == {"$ref": "#/components/schemas/ResultDocument"}
    mine = RESULT_SCHEMA.json_schema(ref_template="#/components/schemas/{model}")
    served = api["components"]["schemas"]
    assert served["ResultDocument"]["properties"] == mine["properties"]
    for name, schema in mine["$defs"].items():
        assert served[name] == schema, name
    verdicts = served["ResultDocument"]["properties"]["verdict"]["enum"]
    assert "ok" in verdicts and "scale_unobservable" in verdicts


def test_the_api_serves_a_stored_result_unchanged(results, tmp_path) -> None:
    """The job detail validates its result against the schema and serves it as stored."""
    token = "t" * 20
    with TestClient(
        create_app(Settings(data_dir=tmp_path, token=token)), base_url="http://localhost"
    ) as client:
        store = client.app.state.services.store
        for result in results.values():
            job = store.create_job({}, None, None, False)
            store.put_result(job.id, result)
            store.update_job(job.id, state="succeeded")
            detail = client.get(
                f"/v1/calibrations/{job.id}", headers={"Authorization": f"Bearer {token}"}
            )
            assert detail.status_code == 200, detail.text
            assert detail.json()["result"] == result


# --------------------------------------------------------------------------- reasons (issue 16)


def test_every_refusal_carries_reasons_an_operator_can_act_on() -> None:
    """Before: a failed solve printed only its verdict (``degenerate_motion``)."""
    for verdict in VERDICTS:
        doc = make_result("refine", verdict, [], {})
        if verdict == "ok":
            assert doc["reasons"] == []
            continue
        assert len(doc["reasons"]) >= 2, verdict
        assert WHAT_TO_DO[verdict] in doc["reasons"], verdict
        assert all(isinstance(r, str) and r for r in doc["reasons"])


def test_a_single_axis_plan_is_refused_with_its_axis_spread_and_the_pose_units() -> None:
    rng = np.random.default_rng(10)
    points = rng.uniform(-0.1, 0.1, (40, 3)) + np.array([0.5, 0.0, 0.0])
    start = np.eye(4)
    start[:3, 3] = [0.0, 0.0, 0.05]
    axis, centre = rng.normal(size=3), points.mean(axis=0)
    T = synthetic.single_axis_poses(start, axis, centre, np.linspace(-25, 25, 8))
    camera, hand_eye = synthetic.seed000_affine_camera(rng), synthetic.random_hand_eye(rng)
    doc, _ = synthetic.simulate(rng, points, T, hand_eye, camera, 0.5)
    result = solve(parse_observations(doc), "affine")
    assert result["verdict"] == "degenerate_motion"
    spread = result["diagnostics"]["motions"]["max_axis_angle_deg"]
    assert f"the motions' rotation axes spread over only {spread:.1f} deg" in result["reasons"]
    assert WHAT_TO_DO["degenerate_motion"] in result["reasons"]
    assert POSE_UNITS in result["reasons"]  # no unit mistake seen: the reminder


def test_poses_in_millimetres_or_degrees_get_the_hint() -> None:
    """Before: poses in mm or degrees were refused (or solved) with no hint."""
    poses = [[400.0, -100.0, 350.0, 0.1, 0.2, 0.3], [420.0, -90.0, 360.0, 0.2, 0.1, 0.3]]
    mm = make_result("affine", "degenerate_motion", [], {}, tcp_poses=poses)
    assert any("millimetres" in r for r in mm["reasons"]) and POSE_UNITS not in mm["reasons"]
    degrees = [[0.4, -0.1, 0.35, 10.0, 20.0, 30.0], [0.4, -0.1, 0.36, 12.0, 20.0, 30.0]]
    deg = make_result("refine", "not_converged", [], {"tcp_poses": degrees})
    assert any("degrees" in r for r in deg["reasons"])
    # the observation loader's refusal of a pose a thousand times too far says so too
    mono, _ = seed000_scene(np.random.default_rng(0), camera=seed000_pinhole_camera(), n_views=4)
    pose = mono["views"][0]["tcp_pose"]
    mono["views"][0]["tcp_pose"] = [1000 * v for v in pose[:3]] + list(pose[3:])
    assert max(abs(v) for v in mono["views"][0]["tcp_pose"][:3]) > 100
    with pytest.raises(ObservationError, match="millimetres"):
        parse_observations(mono)
