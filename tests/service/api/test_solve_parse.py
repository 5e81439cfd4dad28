"""``POST /v1/solve``'s one-pass parse (service/api/solve.py, issue 14): pydantic's JSON
parser straight from the bytes, the guarded path (service.input_guard) wherever it
could differ: a refusal, or an integer literal beyond 2**53 the fast path would take."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.api.solve import parse_body, solve_document
from service.input_guard import DocumentRefusedError, load_document
from sim_backend.synthetic import seed000_scene
from solver.documents.observations import ObservationError, parse_observations

SCENE, _ = seed000_scene(np.random.default_rng(0), noise_px=0.5)
BODY = json.dumps(SCENE).encode()


def _with(path: str, literal: str) -> bytes:
    """BODY with the JSON text ``literal`` put at ``path`` (a few places of the format)."""
    doc = json.loads(BODY)
    marker = "__LITERAL__"
    if path == "image_size":
        doc["image_size"][0] = marker
    elif path == "priors":
        doc["priors"] = {"aspect_ratio": marker}
    elif path == "target":
        doc["target"] = {"points": {"0": [0.0, marker, 0.0]}}
    elif path == "meta":
        doc["meta"] = {"a": [0.5, {"b": marker}]}
    elif path == "points":
        doc["views"][2]["points"]["7"] = [marker, 3.0]
    elif path == "points_right":
        doc["rig"] = "stereo"
        doc["views"][1]["points_right"] = {"7": [3.0, marker]}
    elif path == "tcp_pose":
        doc["views"][4]["tcp_pose"][4] = marker
    return json.dumps(doc).encode().replace(f'"{marker}"'.encode(), literal.encode())


PLACES = ("image_size", "priors", "target", "meta", "points", "points_right", "tcp_pose")


@pytest.mark.parametrize("place", PLACES)
@pytest.mark.parametrize(
    "literal", ["1234567890123456", "-1234567890123456", "9007199254740993", "9" * 30]
)
def test_every_integer_of_16_digits_or_more_takes_the_guarded_path(
    place: str, literal: str
) -> None:
    body = _with(place, literal)
    assert parse_body(body) is None
    if abs(int(literal)) <= 2**53:
        return  # within I-JSON's range: the guarded path takes it or refuses it as any value
    with pytest.raises(DocumentRefusedError) as route:  # named by its field, as always
        solve_document(body, "affine", "substituted", 10**6)
    assert place in route.value.field and "digits" in route.value.reason


@pytest.mark.parametrize(
    "literal",
    ["0.12345678901234567890", "1e-12345678901234567", "123456789012345", '"x1234567890123456"'],
)
def test_fractions_exponents_short_integers_and_strings_take_the_one_pass(literal: str) -> None:
    body = _with("meta", literal)
    fast = parse_body(body)
    assert fast is not None and fast == parse_observations(load_document(body))


def test_the_one_pass_parse_gives_the_guarded_parse() -> None:
    fast, guarded = parse_body(BODY), parse_observations(load_document(BODY))
    assert fast is not None and fast == guarded


def test_a_huge_integer_takes_the_guarded_path_and_its_refusal() -> None:
    body = json.dumps({**SCENE, "image_size": [int("9" * 30), 960]}).encode()
    assert parse_body(body) is None
    with pytest.raises(DocumentRefusedError) as refused:
        solve_document(body, "affine", "substituted", 10**6)
    assert refused.value.field == "image_size[0]" and "30 digits" in refused.value.reason


def test_a_malformed_document_is_refused_as_the_guarded_path_refuses_it() -> None:
    doc = json.loads(BODY)
    doc["views"][0]["points"]["0"] = [1.0]
    body = json.dumps(doc).encode()
    assert parse_body(body) is None
    with pytest.raises(ObservationError) as route:
        solve_document(body, "affine", "substituted", 10**6)
    with pytest.raises(ObservationError) as guarded:
        parse_observations(load_document(body))
    assert str(route.value) == str(guarded.value)
