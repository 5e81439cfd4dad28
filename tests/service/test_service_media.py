"""service.media: the frames and the report the operator's page shows of a job."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from service.media import REPORT_DIR, build_job_report, frame_png, job_report, report_file
from service.report import ReportError
from service.routine import frame_path
from sim_backend.synthetic import seed000_scene
from solver.documents.observations import parse_observations
from solver.methods import solve


def _decode(png: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)


def test_a_frame_is_served_by_index_and_scaled_down_on_request(tmp_path) -> None:
    image = np.random.default_rng(0).integers(0, 255, (30, 40), dtype=np.uint8)
    path = tmp_path / frame_path(2)
    path.parent.mkdir(parents=True)
    cv2.imwrite(str(path), image)
    assert np.array_equal(_decode(frame_png(tmp_path, 2, False, None)), image)
    assert _decode(frame_png(tmp_path, 2, False, 20)).shape == (15, 20)
    assert _decode(frame_png(tmp_path, 2, False, 400)).shape == (30, 40)  # never enlarged
    assert frame_png(tmp_path, 2, True, None) is None  # no right frame
    assert frame_png(tmp_path, 3, False, None) is None


def test_the_report_is_made_once_and_only_its_own_files_are_served(tmp_path) -> None:
    doc, _ = seed000_scene(np.random.default_rng(1), n_views=6)
    result = json.loads(json.dumps(solve(parse_observations(doc), "affine")))
    assert job_report(tmp_path) is None  # reading never makes one (finding 12)
    assert not (tmp_path / REPORT_DIR).exists()
    skipped = build_job_report(tmp_path, result, title="job")
    plots, read_skipped = job_report(tmp_path)
    assert read_skipped == skipped
    assert plots and all(p.parent == tmp_path / REPORT_DIR for p in plots)
    made = (tmp_path / REPORT_DIR / "index.html").stat().st_mtime_ns
    assert job_report(tmp_path) == (plots, skipped)  # what it skipped is kept too
    assert (tmp_path / REPORT_DIR / "index.html").stat().st_mtime_ns == made
    assert report_file(tmp_path, "index.html") == tmp_path / REPORT_DIR / "index.html"
    assert report_file(tmp_path, plots[0].name) == plots[0]
    (tmp_path / "result.json").write_text("{}")
    for name in ("../result.json", "result.json", "nope.png"):
        assert report_file(tmp_path, name) is None
    assert report_file(tmp_path / "other_job", "index.html") is None


def test_a_document_that_is_not_a_result_has_no_report(tmp_path) -> None:
    with pytest.raises(ReportError, match="format"):
        build_job_report(tmp_path, {"format": "nonsense"}, title="job")
    assert job_report(tmp_path) is None
