"""The pre-parse guard's cheap depth count (service/input_guard.py, issue 14):
``deepest_nesting`` agrees with ``nesting_depth`` on valid JSON, escapes and brackets
inside strings included, and a refusal still names the byte where the depth is reached."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest

from service.input_guard import (
    MAX_DEPTH,
    DocumentRefusedError,
    check_bytes,
    deepest_nesting,
    nesting_depth,
)
from sim_backend.synthetic import seed000_scene

STRINGS = ["", "[", "]]}", '"', "\\", '\\"[', "{[\\\\", "a\u00e9[", "\ud7ff{"]


def random_document(rng: random.Random, depth: int = 0) -> object:
    """A JSON value whose strings and keys are full of brackets, quotes and backslashes."""
    kind = rng.randrange(5 if depth < 8 else 2)
    if kind == 0:
        return rng.choice(STRINGS) + rng.choice(STRINGS)
    if kind == 1:
        return rng.choice([0, -1.5, 1e300, True, None])
    if kind in (2, 3):
        return [random_document(rng, depth + 1) for _ in range(rng.randrange(4))]
    return {rng.choice(STRINGS) + str(k): random_document(rng, depth + 1) for k in range(3)}


def test_the_cheap_count_is_the_exact_one_on_valid_json() -> None:
    rng = random.Random(14)
    for _ in range(2000):
        for ascii_only in (True, False):
            text = json.dumps(random_document(rng), ensure_ascii=ascii_only).encode()
            assert deepest_nesting(text) == nesting_depth(text)[0], text


def test_the_cheap_count_of_a_solve_body() -> None:
    doc, _ = seed000_scene(np.random.default_rng(0), noise_px=0.5)
    doc["meta"] = {"note": "[[[{{{", "deep": [[[[{"x": ['"]]]']}]]]]}
    body = json.dumps(doc).encode()
    assert deepest_nesting(body) == nesting_depth(body)[0] == 8


@pytest.mark.parametrize("prefix", [b"", b'["[[[", ', b'{"\\\\": '])
def test_a_deep_body_is_refused_naming_its_depth_and_byte(prefix: bytes) -> None:
    deep = prefix + b"[" * (MAX_DEPTH + 1) + b"]" * (MAX_DEPTH + 1)
    with pytest.raises(DocumentRefusedError) as refused:
        check_bytes(deep)
    depth, offset = nesting_depth(deep)
    assert refused.value.reason == (
        f"nested {depth} levels deep at byte {offset}; the limit is {MAX_DEPTH}"
    )
    within = prefix + b"[" * (MAX_DEPTH - 1) + b"]" * (MAX_DEPTH - 1)
    assert deepest_nesting(within) <= MAX_DEPTH
    check_bytes(within)  # accepted


def test_an_unterminated_string_counts_its_brackets_as_before() -> None:
    text = b'["a", "' + b"[" * 70
    assert deepest_nesting(text) == nesting_depth(text)[0] == 71
