"""``POST /v1/solve``'s one-pass parse (service/api/solve.py, issue 14): pydantic's JSON
parser straight from the bytes, the guarded path (service.input_guard) wherever it
could differ: a refusal, or an integer literal beyond 2**53 the fast path would take."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.api.solve import may_hold_huge_integer, parse_body, solve_document
from service.input_guard import DocumentRefusedError, load_document
from sim_backend.synthetic import seed000_scene
from solver.documents.observations import ObservationError, parse_observations

SCENE, _ = seed000_scene(np.random.default_rng(0), noise_px=0.5)
BODY = json.dumps(SCENE).encode()


@pytest.mark.parametrize(
    "text",
    [
        b"1234567890123456",
        b"-1234567890123456",
        b"[1,9007199254740993]",
        b'{"a": 99999999999999999999}',
        b'{"a":\n\t-12345678901234567890}',
        b'{"a": [0.5, 1234567890123456]}',
    ],
)
def test_every_integer_of_16_digits_or_more_is_flagged(text: bytes) -> None:
    assert may_hold_huge_integer(text)


@pytest.mark.parametrize(
    "text",
    [
        BODY,  # floats with 17-digit fractions
        b"[0.12345678901234567890]",
        b"[1e-12345678901234567]",
        b"[1.5E+12345678901234567]",
        b'{"a": 123456789012345}',  # 15 digits: within 2**53
        b'{"a": "x1234567890123456"}',
    ],
)
def test_fractions_exponents_and_short_integers_are_not(text: bytes) -> None:
    assert not may_hold_huge_integer(text)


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
