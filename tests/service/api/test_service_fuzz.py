"""A bounded fuzz run of the OpenAPI document: no request, valid or not, is answered 500.

Hypothesis draws, for every operation in ``/openapi.json``, path and query
parameters and bodies from the operation's own JSON schemas (so a new endpoint
is fuzzed without touching this file), mixed with arbitrary JSON and junk
strings, and sends them authenticated (to get past the 401s); the solve
endpoint also gets valid observation documents with odd edits (extreme but
plausible numbers, dropped points and views) so that the solvers themselves
run on the fuzzed data. Every answer
must be a documented kind of refusal or success: never a 5xx other than the
503 (a part not installed) and 504 (a solve or plan over its timeout) that the
service documents.
"""

from __future__ import annotations

import json
from typing import Any
from urllib.parse import quote

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.app import create_app
from service.config import Settings
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.methods import solve

TOKEN = "fuzz-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
EXAMPLES_PER_OPERATION = 20
ALLOWED_5XX = {503, 504}

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**40), 2**40)
    | st.floats(allow_nan=False)
    | st.text(max_size=12),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


def from_schema(schema: dict[str, Any], defs: dict[str, Any], depth: int = 0) -> st.SearchStrategy:
    """A strategy for values of a (pydantic-generated) JSON schema, with some junk mixed in."""
    if "$ref" in schema:
        return from_schema(defs[schema["$ref"].rsplit("/", 1)[-1]], defs, depth)
    if depth > 6:
        return st.none()
    for key in ("anyOf", "oneOf"):
        if key in schema:
            return st.one_of([from_schema(s, defs, depth + 1) for s in schema[key]])
    if "allOf" in schema:
        return from_schema(schema["allOf"][0], defs, depth)
    if "const" in schema:
        return st.just(schema["const"])
    if "enum" in schema:
        return st.sampled_from(schema["enum"])
    kind = schema.get("type")
    if kind == "object" or "properties" in schema:
        props = schema.get("properties", {})
        required = set(schema.get("required", []))
        fields = {k: from_schema(v, defs, depth + 1) for k, v in props.items()}
        extra = schema.get("additionalProperties")
        extras = (
            st.dictionaries(st.text(max_size=4), from_schema(extra, defs, depth + 1), max_size=3)
            if isinstance(extra, dict)
            else st.just({})
        )
        return st.fixed_dictionaries(
            {k: v for k, v in fields.items() if k in required},
            optional={k: v for k, v in fields.items() if k not in required},
        ).flatmap(lambda d: extras.map(lambda e: {**e, **d}))
    if kind == "array":
        if "prefixItems" in schema:
            return st.tuples(*[from_schema(s, defs, depth + 1) for s in schema["prefixItems"]]).map(
                list
            )
        items = from_schema(schema.get("items", {}), defs, depth + 1)
        lo = schema.get("minItems", 0)
        return st.lists(items, min_size=lo, max_size=max(lo, min(schema.get("maxItems", 8), 8)))
    if kind == "string":
        if "pattern" in schema:
            return st.from_regex(schema["pattern"], fullmatch=True)
        if schema.get("format") == "date-time":
            return st.just("2026-01-01T00:00:00Z")
        return st.text(max_size=16)
    if kind == "integer":
        lo = schema.get("minimum", schema.get("exclusiveMinimum", -1000) + 1)
        hi = schema.get("maximum", schema.get("exclusiveMaximum", 10**6) - 1)
        return st.integers(lo, min(hi, lo + 10**6))
    if kind == "number":
        return st.floats(
            min_value=schema.get("minimum", schema.get("exclusiveMinimum")),
            max_value=schema.get("maximum", schema.get("exclusiveMaximum")),
            exclude_min="exclusiveMinimum" in schema,
            exclude_max="exclusiveMaximum" in schema,
            allow_nan=False,
            allow_infinity=False,
        )
    if kind == "boolean":
        return st.booleans()
    if kind == "null":
        return st.none()
    return json_values


def maybe_junk(strategy: st.SearchStrategy) -> st.SearchStrategy:
    return st.one_of(strategy, strategy, strategy, json_values)


BASE_SCENE, _ = seed000_scene(
    np.random.default_rng(0), camera=seed000_pinhole_camera(), n_views=5, n_points=24, noise_px=0.3
)
odd_pose_value = st.floats(-3.0, 3.0) | st.sampled_from([0.0, -0.0, 1e-300])
odd_pixel = st.floats(-1280.0, 2560.0) | st.sampled_from([0.0, 640.0])
any_float = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def mutated_scene(draw: st.DrawFn) -> dict[str, Any]:
    """A valid observation document, then a few edits that keep it parseable but make
    the data odd: moved poses and points, dropped or duplicated views, any number."""
    doc = json.loads(json.dumps(BASE_SCENE))
    views = doc["views"]
    for _ in range(draw(st.integers(0, 4))):
        edit = draw(
            st.sampled_from(["pose", "point", "drop_point", "dup_view", "drop_view", "extreme"])
        )
        view = views[draw(st.integers(0, len(views) - 1))]
        track = draw(st.sampled_from(sorted(view["points"]))) if view["points"] else None
        if edit == "pose":
            view["tcp_pose"][draw(st.integers(0, 5))] = draw(odd_pose_value)
        elif edit == "point" and track is not None:
            view["points"][track][draw(st.integers(0, 1))] = draw(odd_pixel)
        elif edit == "extreme" and track is not None:  # refused by the plausibility limits
            view["points"][track][draw(st.integers(0, 1))] = draw(any_float)
        elif edit == "drop_point" and track is not None:
            del view["points"][track]
        elif edit == "dup_view":
            views.append(json.loads(json.dumps(view)))
        elif edit == "drop_view" and len(views) > 1:
            views.remove(view)
        elif edit == "collapse":
            view["points"] = {k: [640.0, 480.0] for k in view["points"]}
    return doc


@pytest.fixture(scope="module")
def app_client(tmp_path_factory):
    settings_ = Settings(
        data_dir=tmp_path_factory.mktemp("fuzz"),
        token=TOKEN,
        solve_timeout_s=2.0,
        device_probe_timeout_s=2.0,
        max_body_bytes=200_000,
    )
    with TestClient(
        create_app(settings_), base_url="http://localhost", raise_server_exceptions=False
    ) as client:
        yield client, [finished_job(client)]


def finished_job(client: TestClient) -> str:
    """A succeeded job in the service's store (the fuzzed DELETE may remove earlier ones)."""
    store = client.app.state.services.store
    job = store.create_job({}, None, None, False)
    store.put_observations(job.id, BASE_SCENE)
    store.put_result(job.id, solve(parse_observations(BASE_SCENE), "affine"))
    store.update_job(job.id, state="succeeded")
    return job.id


def _operations() -> list[tuple[str, str]]:
    settings_ = Settings(token=TOKEN)
    doc = create_app(settings_).openapi()
    return [(m, p) for p, item in doc["paths"].items() for m in item]


@pytest.mark.parametrize(("method", "path"), _operations())
def test_no_request_is_answered_500(app_client, method, path) -> None:
    client, job_ids = app_client
    doc = client.app.openapi()
    op = doc["paths"][path][method]
    defs = doc.get("components", {}).get("schemas", {})
    params = op.get("parameters", [])
    query = {
        p["name"]: maybe_junk(from_schema(p["schema"], defs)) for p in params if p["in"] == "query"
    }
    path_params = {
        p["name"]: maybe_junk(from_schema(p["schema"], defs)).map(
            lambda v: v if isinstance(v, str) else json.dumps(v)
        )
        for p in params
        if p["in"] == "path" and p["name"] != "job_id"
    }
    job_id = (
        st.sampled_from(job_ids)
        | st.from_regex(r"[0-9a-f]{32}", fullmatch=True)
        | st.text(alphabet="abcxyz0-_.", min_size=1, max_size=40)
    )
    body_schema = (
        op.get("requestBody", {}).get("content", {}).get("application/json", {}).get("schema")
    )
    body = maybe_junk(from_schema(body_schema, defs)) if body_schema else st.none()
    if path == "/v1/solve":
        body = body | mutated_scene() | mutated_scene()
    examples = EXAMPLES_PER_OPERATION
    if path.startswith("/v1/plans"):
        examples //= 3  # each plan costs ~0.3 s of CPU
    elif not params and not body_schema:
        examples = 3  # nothing to vary but the path; /v1/devices opens devices each time

    @settings(
        max_examples=examples,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
        derandomize=True,
        database=None,
    )
    @given(
        job=job_id,
        others=st.fixed_dictionaries(path_params),
        query=st.fixed_dictionaries({}, optional=query),
        body=body,
    )
    def run(job: str, others: dict[str, str], query: dict[str, Any], body: Any) -> None:
        url = path.replace("{job_id}", job)
        for name, value in others.items():
            url = url.replace(f"{{{name}}}", quote(value, safe="") or "x")
        params = {k: v if isinstance(v, str) else json.dumps(v) for k, v in query.items()}
        kwargs: dict[str, Any] = {"params": params, "headers": AUTH}
        if body_schema:
            kwargs["content"] = json.dumps(body)
            kwargs["headers"] = {**AUTH, "Content-Type": "application/json"}
        r = client.request(method.upper(), url, **kwargs)
        assert r.status_code < 500 or r.status_code in ALLOWED_5XX, (
            f"{method.upper()} {url} {params} {kwargs.get('content', '')[:300]} -> "
            f"{r.status_code} {r.text[:500]}"
        )

    run()


SOLVER_EXAMPLES = 12
FIXED_RUN: dict[str, Any] = {
    "deadline": None,
    "suppress_health_check": [HealthCheck.too_slow],
    "derandomize": True,
    "database": None,
}
"""The same examples every run, however long each takes."""


def test_the_solvers_behind_the_service_never_answer_500_on_odd_data(app_client) -> None:
    """Valid requests only (no junk in the query), so that every one reaches the solver.

    The affine method: the refinement (``auto``) takes seconds on such data, more
    than a test can afford many of; it is fuzzed through the schema-driven run above."""
    client, _ = app_client

    @settings(max_examples=SOLVER_EXAMPLES, **FIXED_RUN)
    @given(doc=mutated_scene(), method=st.just("affine"))
    def run(doc: dict[str, Any], method: str) -> None:
        r = client.post("/v1/solve", params={"method": method}, json=doc, headers=AUTH)
        assert r.status_code in (200, 422, 504), (
            f"{method} {json.dumps(doc)[:300]} -> {r.text[:500]}"
        )
        if r.status_code == 200:
            assert r.json()["verdict"]

    run()


# --------------------------------------------------------------------------- hostile inputs
# Issue 12, finding 7: what Python's json parser and the code after it choke on, put
# anywhere in a body (a RecursionError, a lone surrogate no encoder takes, an integer
# that overflows float()): always a 4xx naming where it is, never a 5xx.

HOSTILE_EXAMPLES = 25
PLACEHOLDER = "__hostile__"
HOSTILE_BODIES = {
    "/v1/solve": BASE_SCENE,
    "/v1/plans": {"start_pose": [0.4, -0.1, 0.35, 3.1, 0.02, -0.05], "n_views": 6},
    "/v1/plans/check": {"poses": [[0.4, -0.1, 0.35, 3.1, 0.02, -0.05]] * 3, "options": {}},
    "/v1/calibrations": {"dry_run": True, "plan": {"n_views": 6}},
}
hostile = st.one_of(
    st.tuples(st.just("deep"), st.integers(65, 1500)),
    st.tuples(st.just("huge"), st.integers(17, 500)),
    st.tuples(st.just("surrogate"), st.sampled_from(["\ud800", "\udfff", "a\udc00b"])),
    st.tuples(st.just("surrogate_key"), st.sampled_from(["\ud800", "x\udbff"])),
)


def _printable(text: str) -> str:
    return text.encode("utf-8", "backslashreplace").decode()


@st.composite
def hostile_body(draw: st.DrawFn, base: Any) -> tuple[bytes, list[Any]]:
    """``base`` with one hostile value put at a drawn place; its bytes and the ``loc`` a
    refusal must name (``["body"]`` for a nesting too deep)."""
    doc = json.loads(json.dumps(base))
    node, loc = doc, ["body"]
    for _ in range(draw(st.integers(0, 4))):
        children = (
            [(k, v) for k, v in node.items() if isinstance(v, dict | list) and v]
            if isinstance(node, dict)
            else [(i, v) for i, v in enumerate(node) if isinstance(v, dict | list) and v]
        )
        if not children:
            break
        key, node = draw(st.sampled_from(children))
        loc.append(key)
    kind, arg = draw(hostile)
    if isinstance(node, dict):
        slot = draw(st.sampled_from([*sorted(node), "extra"]))
    else:
        slot = draw(st.integers(0, len(node) - 1))
    if kind == "surrogate_key" and isinstance(node, dict):
        node[arg] = 1
        loc.append(_printable(arg))
    else:
        node[slot] = arg if kind.startswith("surrogate") else PLACEHOLDER
        loc.append(slot)
    text = json.dumps(doc).encode()
    if kind == "deep":
        text = text.replace(f'"{PLACEHOLDER}"'.encode(), b"[" * arg + b"]" * arg)
        loc = ["body"]
    elif kind == "huge":
        text = text.replace(f'"{PLACEHOLDER}"'.encode(), b"9" * arg)
    return text, loc


@pytest.mark.parametrize("path", sorted(HOSTILE_BODIES))
def test_hostile_bodies_are_a_4xx_naming_where(app_client, path) -> None:
    client, _ = app_client

    @settings(max_examples=HOSTILE_EXAMPLES, **FIXED_RUN)
    @given(case=hostile_body(HOSTILE_BODIES[path]))
    def run(case: tuple[bytes, list[Any]]) -> None:
        body, loc = case
        headers = {**AUTH, "Content-Type": "application/json"}
        r = client.post(path, content=body, headers=headers)
        assert r.status_code == 422, f"{path} {body[:300]!r} -> {r.status_code} {r.text[:500]}"
        assert [e["loc"] for e in r.json()["detail"]] == [loc], r.text[:500]

    run()


def test_any_last_event_id_is_answered_without_a_5xx(app_client) -> None:
    client, _ = app_client
    job_id = finished_job(client)

    @settings(max_examples=40, **FIXED_RUN)
    @given(
        value=st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=255), max_size=30)
        | st.integers(-(10**30), 10**30).map(str)
    )
    def run(value: str) -> None:
        r = client.get(
            f"/v1/calibrations/{job_id}/events",
            headers={**AUTH, "Last-Event-ID": value.encode("latin-1")},
        )
        assert r.status_code in (200, 422), (value, r.status_code, r.text[:300])

    run()
