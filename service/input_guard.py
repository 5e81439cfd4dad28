"""The one guard every JSON document passes before it is parsed: the HTTP API's request
bodies (:mod:`service.api.middleware`) and the files the CLI reads
(:func:`service.commands.common.read_json_file`).

Python's ``json`` parser recurses once per nesting level (a ``RecursionError``
near 1,000 levels: a 2.4 KB file is enough), keeps lone surrogates (``"\\ud800"``
becomes a ``str`` that no UTF-8 encoder takes, so the answer that echoes it
fails) and makes integers of any length (a 400-digit ``image_size`` overflows
the first ``float()``). So:

- before parsing, on the bytes: the size, UTF-8, and the nesting depth (strings
  blanked out, brackets counted: no recursion, linear in the size);
- while parsing (:func:`load_document`), integers over I-JSON's interoperable range
  (RFC 7493, section 2.2: ``|n| <= 2**53``) kept as a marker instead of converted;
  after it, where the parser met such an integer or the bytes hold a surrogate
  escape, every string checked to be Unicode text and the first offender named
  by its field path (``views[3].points["\\ud800"]``: the path itself escaped so
  that it can be printed).

A refusal is a :class:`DocumentRefusedError` (a ``ValueError`` with ``field`` and
``reason``, as ``ObservationError`` has), which the API answers with a 4xx and the
CLI with exit status 2.
"""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np

MAX_DEPTH = 64
"""Deepest nesting accepted. The deepest document motioncal reads nests 6 levels
(``views[i].points_right[id][x]``, a plan's ``limits.workspace_min[0]``); 64 leaves
room for any future field and stays far below where ``json`` recurses out (~1,000)."""
MAX_SAFE_INTEGER = 2**53
"""RFC 7493 (I-JSON), 2.2: integers beyond +-2**53 do not survive a round trip through
a double; no count, size or index of a document comes near it."""
DOCUMENT = "(document)"
"""The field path of the document as a whole."""

_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_SURROGATE_ESCAPE = re.compile(rb"\\u[dD][89a-fA-F][0-9a-fA-F]{2}")
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_PATH_TOKEN = re.compile(r'\[(\d+)\]|\["([^"]*)"\]|([^.\[\]]+)')
SAFE_DIGITS = len(str(MAX_SAFE_INTEGER)) - 1  # an integer of at most these digits is within it


class HugeInteger(str):
    """An integer literal beyond :data:`MAX_SAFE_INTEGER`, kept as its text by the parser
    (so neither ``int()``'s digit limit nor a later ``float()`` meets it)."""


def _parse_int(text: str) -> int | HugeInteger:
    digits = len(text.lstrip("-"))
    if digits <= SAFE_DIGITS or (digits == SAFE_DIGITS + 1 and abs(int(text)) <= MAX_SAFE_INTEGER):
        return int(text)
    return HugeInteger(text)


class DocumentRefusedError(ValueError):
    """A document refused before (or just after) parsing; ``field`` is its path."""

    def __init__(self, field_path: str, reason: str) -> None:
        super().__init__(f"{field_path}: {reason}")
        self.field = field_path
        self.reason = reason


def printable(text: str) -> str:
    """``text`` with lone surrogates escaped (``\\ud800``), so that it can be encoded."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def field_loc(field_path: str) -> list[str | int]:
    """``views[3].points["17"]`` -> ``["body", "views", 3, "points", "17"]`` (a 422's
    ``loc``); the document as a whole is ``["body"]``."""
    if field_path.startswith("("):  # "(document)": the body as a whole
        return ["body"]
    loc: list[str | int] = ["body"]
    for index, key, name in _PATH_TOKEN.findall(field_path):
        loc.append(int(index) if index else key or name)
    return loc


def _key_path(parent: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{parent}[{key}]"
    if _IDENTIFIER.fullmatch(key):
        return f"{parent}.{key}" if parent else key
    return f'{parent}["{printable(key)}"]'


def _is_text(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def check_values(value: Any, path: str = "") -> None:
    """Every string (key or value) of a parsed document valid Unicode, every integer
    within :data:`MAX_SAFE_INTEGER`; :class:`DocumentRefusedError` names the first that
    is not. The depth is bounded (:func:`check_bytes`), so the recursion is too."""
    where = path or DOCUMENT
    if isinstance(value, HugeInteger):
        digits = len(value.lstrip("-"))
        raise DocumentRefusedError(where, f"an integer of {digits} digits (at most 2**53)")
    if isinstance(value, str):
        if not _is_text(value):
            raise DocumentRefusedError(where, "a string with a lone surrogate (not Unicode text)")
    elif isinstance(value, int) and not isinstance(value, bool):
        if abs(value) > MAX_SAFE_INTEGER:
            raise DocumentRefusedError(where, "an integer beyond 2**53")
    elif isinstance(value, dict):
        for key, item in value.items():
            if not _is_text(key):
                raise DocumentRefusedError(
                    _key_path(path, key), "a key with a lone surrogate (not Unicode text)"
                )
            check_values(item, _key_path(path, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            check_values(item, _key_path(path, index))


_KEEP_STRUCTURE = bytes(set(range(256)) - set(b'[]{}"'))
"""Every byte but the brackets and the quote: what :func:`structure` deletes."""
_DEPTH_STEP = np.zeros(256, np.int8)
_DEPTH_STEP[list(b"[{")], _DEPTH_STEP[list(b"]}")] = 1, -1


def structure(data: bytes) -> bytes:
    """The brackets of ``data`` (JSON) outside its strings, in order: escaped
    backslashes and quotes removed, then every byte but brackets and quotes (C-speed
    ``bytes`` methods), then what lies between a quote and the next (an unterminated
    last string's brackets counted, as :func:`nesting_depth` counts them). The
    strings' contents never nest; a JSON number or name holds no bracket."""
    if b"\\" in data:  # one memchr; bytes.replace costs ~0.07 ms even where nothing matches
        data = data.replace(b"\\\\", b"").replace(b'\\"', b"")
    kept = data.translate(None, _KEEP_STRUCTURE)
    # the common case, no bracket in any string: every string is now an adjacent pair of
    # quotes, which one replace removes (left to right, the pairs are the strings' own:
    # a string with a bracket keeps at least its opening quote, and takes the split)
    bare = kept.replace(b'""', b"")
    if b'"' not in bare:
        return bare
    parts = kept.split(b'"')
    return b"".join(parts[::2] if len(parts) % 2 else [*parts[::2], parts[-1]])


def deepest_nesting(data: bytes) -> int:
    """The deepest nesting of ``data`` (JSON) as :func:`nesting_depth` counts it on
    valid JSON, in one cheap pass (:func:`structure`): 0.03 ms for the 75 KB of a
    12 x 132 solve body, where :func:`nesting_depth`'s string blanking takes 0.6 ms
    (issue 14). :func:`check_bytes` refuses only on :func:`nesting_depth`'s count."""
    brackets = np.frombuffer(structure(data), np.uint8)
    return int(np.cumsum(_DEPTH_STEP[brackets], dtype=np.int32).max(initial=0))


def nesting_depth(data: bytes) -> tuple[int, int]:
    """The deepest nesting of ``data`` (JSON) and the byte offset where it is first
    reached, counted on the brackets outside strings."""
    blanked = np.frombuffer(_STRING.sub(b'""', data), np.uint8)
    opens = (blanked == ord("[")) | (blanked == ord("{"))
    step = opens.astype(np.int32) - ((blanked == ord("]")) | (blanked == ord("}")))
    if not len(step):
        return 0, 0
    depth = np.cumsum(step)
    deepest = int(np.argmax(depth))
    return int(depth[deepest]), deepest


def check_bytes(data: bytes, max_bytes: int | None = None, max_depth: int = MAX_DEPTH) -> None:
    """The checks on the bytes, before any parsing: size, UTF-8, nesting depth."""
    if max_bytes is not None and len(data) > max_bytes:
        raise DocumentRefusedError(DOCUMENT, f"{len(data)} bytes; the limit is {max_bytes}")
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DocumentRefusedError(DOCUMENT, f"not UTF-8 at byte {exc.start}") from None
    if deepest_nesting(data) <= max_depth:
        return
    depth, offset = nesting_depth(data)  # the offset, for the refusal's message
    if depth > max_depth:
        raise DocumentRefusedError(
            DOCUMENT, f"nested {depth} levels deep at byte {offset}; the limit is {max_depth}"
        )


def load_document(data: bytes, max_bytes: int | None = None) -> Any:
    """``data`` guarded (:func:`check_bytes`), parsed, and its values checked
    (:func:`check_values`, where the parser met a huge integer or the bytes hold a
    surrogate escape); :class:`DocumentRefusedError` for any failure, JSON syntax
    included."""
    check_bytes(data, max_bytes)
    huge: list[str] = []

    def parse_int(text: str) -> int | HugeInteger:
        value = _parse_int(text)
        if isinstance(value, HugeInteger):
            huge.append(value)
        return value

    try:
        doc = json.loads(data, parse_int=parse_int)
    except json.JSONDecodeError as exc:
        raise DocumentRefusedError(
            DOCUMENT, f"not valid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})"
        ) from None
    if huge or _SURROGATE_ESCAPE.search(data):
        check_values(doc)
    return doc
