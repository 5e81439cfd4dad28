"""The observation loader: valid documents parse, every malformed one is refused
with the field (and the view) named."""

from __future__ import annotations

import copy
import json

import pytest

from solver.documents.observations import (
    ObservationError,
    ObservationsDocument,
    complete_tracks,
    observations_to_document,
    parse_observations,
    parse_observations_json,
)

VALID = {
    "format": "motioncal.observations/1",
    "rig": "mono",
    "image_size": [1280, 960],
    "views": [
        {"tcp_pose": [0.40, -0.10, 0.35, 3.10, 0.02, -0.05], "points": {"17": [612.4, 480.1]}},
        {"tcp_pose": [0.41, -0.12, 0.36, 3.00, 0.10, -0.05], "points": {"17": [600.0, 470.0]}},
    ],
    "meta": {"robot": "UR5e"},
}


def broken(path: list, value: object) -> dict:
    doc = copy.deepcopy(VALID)
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


def test_valid_document_parses_and_round_trips() -> None:
    obs = parse_observations(VALID)
    assert obs.rig == "mono" and obs.image_size == (1280, 960) and len(obs.views) == 2
    assert obs.views[0].points["17"] == (612.4, 480.1)
    again = parse_observations(json.loads(json.dumps(observations_to_document(obs))))
    assert again == obs


@pytest.mark.parametrize(
    ("path", "value", "field", "words"),
    [
        (["format"], "motioncal.observations/2", "format", "expected"),
        (["rig"], "trinocular", "rig", "mono"),
        (["image_size"], [1280], "image_size", "width"),
        (["views"], {}, "views", "list"),
        (["views"], [], "views", "at least one"),
        (
            ["views", 1, "tcp_pose"],
            [0, 0, 0, 0, 0],
            "views[1].tcp_pose",
            "expected 6 finite numbers, got 5",
        ),
        (["views", 1, "tcp_pose"], [0, 0, 0, 0, 0, float("nan")], "views[1].tcp_pose", "nan"),
        (["views", 0, "tcp_pose"], KeyError, "views[0].tcp_pose", "required"),
        (["views", 1, "tcp_pose"], [0, 0, 0, 0, 0, "x"], "views[1].tcp_pose", "'x'"),
        (["views", 1, "points"], [], "views[1].points", "object"),
        (["views", 1, "points"], KeyError, "views[1].points", "missing"),
        (["views", 1, "points", "17"], [1.0], 'views[1].points["17"]', "expected 2 finite numbers"),
        (["views", 1, "points", "17"], [1.0, float("inf")], 'views[1].points["17"]', "inf"),
        (["views", 0, "points_right"], {"17": [1, 2]}, "views[0].points_right", "stereo"),
        (["priors"], {"aspect_ratio": -1}, "priors.aspect_ratio", "positive"),
        (["priors"], {"focal": 3}, "priors.focal", "unknown"),
        (["target"], {"points": {"1": [0, 0]}}, 'target.points["1"]', "3 finite numbers"),
        (["meta"], [], "meta", "object"),
    ],
)
def test_malformed_documents_name_the_field(path, value, field, words) -> None:
    with pytest.raises(ObservationError) as info:
        parse_observations(broken(path, value))
    assert info.value.field == field
    assert str(info.value).startswith(field + ":")
    assert words in str(info.value)


def test_malformed_json_is_refused_as_an_observation_error() -> None:
    with pytest.raises(ObservationError, match="not valid JSON"):
        parse_observations_json("{not json")
    with pytest.raises(ObservationError, match="JSON object"):
        parse_observations_json("[1, 2]")


def test_stereo_right_points_need_a_left_match() -> None:
    doc = broken(["rig"], "stereo")
    doc["views"][0]["points_right"] = {"99": [1.0, 2.0]}
    with pytest.raises(ObservationError) as info:
        parse_observations(doc)
    assert info.value.field == "views[0].points_right"


def test_stereo_views_may_omit_the_pose() -> None:
    doc = broken(["rig"], "stereo")
    del doc["views"][0]["tcp_pose"]
    doc["views"][0]["points_right"] = {"17": [600.0, 480.0]}
    obs = parse_observations(doc)
    assert obs.views[0].tcp_pose is None
    assert obs.views[0].points_right == {"17": (600.0, 480.0)}


@pytest.mark.parametrize(
    ("path", "value", "field", "words"),
    [
        (["views", 1, "tcp_pose"], [0.1, 0.2, 1e4, 0, 0, 0], "views[1].tcp_pose", "100 m"),
        (["views", 1, "tcp_pose"], [0.1, 0.2, 0.3, 1e3, 0, 0], "views[1].tcp_pose", "100 rad"),
        (["views", 0, "points", "17"], [1e9, 10.0], 'views[0].points["17"]', "1280x960"),
    ],
)
def test_numbers_no_robot_or_camera_produces_are_refused_by_the_loader(
    path, value, field, words
) -> None:
    """The plausibility limits are the format's: the CLI and the routine parse here too."""
    for parse in (parse_observations, lambda d: parse_observations_json(json.dumps(d))):
        with pytest.raises(ObservationError) as info:
            parse(broken(path, value))
        assert info.value.field == field and words in str(info.value)


def test_the_schema_is_the_one_fastapi_documents() -> None:
    schema = ObservationsDocument.model_json_schema()
    assert schema["required"] == ["format", "rig", "image_size", "views"]
    assert schema["$defs"]["ObservationView"]["properties"]["tcp_pose"]["anyOf"][0]["minItems"] == 6


def test_complete_tracks_keeps_only_tracks_in_every_view() -> None:
    doc = copy.deepcopy(VALID)
    doc["views"][0]["points"]["18"] = [1.0, 2.0]
    obs = parse_observations(doc)
    ids, uv = complete_tracks(obs.views)
    assert ids == ["17"] and uv.shape == (2, 1, 2)
    assert obs.track_ids == ["17", "18"]


def test_complete_tracks_of_a_parsed_document_are_those_of_its_points() -> None:
    """The parse keeps each view's points as an array (``View.uv``) for complete_tracks
    (issue 14); a view made from another, or by hand, has none and reads its points."""
    import dataclasses

    import numpy as np

    from sim_backend.synthetic import seed000_scene
    from solver.documents.observations import View

    doc, _ = seed000_scene(np.random.default_rng(1), noise_px=0.5)
    for parse in (parse_observations, lambda d: parse_observations_json(json.dumps(d))):
        obs = parse(doc)
        assert all(v.uv is not None and not v.uv.flags.writeable for v in obs.views)
        by_hand = [View(v.tcp_pose, dict(v.points)) for v in obs.views]
        ids, uv = complete_tracks(obs.views)
        ids_hand, uv_hand = complete_tracks(by_hand)
        assert ids == ids_hand and np.array_equal(uv, uv_hand)
        shifted = {k: (u + 1.0, v) for k, (u, v) in obs.views[0].points.items()}
        moved = dataclasses.replace(obs.views[0], points=shifted)
        assert moved.uv is None
        _, uv_moved = complete_tracks((moved, *obs.views[1:]))
        assert np.array_equal(uv_moved[0, :, 0], uv[0, :, 0] + 1.0)
