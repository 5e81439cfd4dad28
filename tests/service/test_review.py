"""service.review's parts: exclusion of views (from 1) and tracks, re-solves kept under
new names, the overlay of tracked points."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.review import (
    ExclusionError,
    exclude,
    overlay_png,
    parse_numbers,
    review_views,
    save_resolved,
)
from solver.documents.observations import Observations, View


def observations(n: int = 4) -> Observations:
    views = tuple(
        View((0.1 * i, 0, 0.5, 3.1, 0, 0), {"1": (10.0 + i, 20.0), "2": (30.0, 40.0 + i)})
        for i in range(n)
    )
    meta = {"frames": [f"frames/view_{i:03d}.png" for i in range(n)]}
    return Observations("mono", (64, 48), views, meta=meta)


def test_exclude_numbers_views_from_one_and_keeps_the_frames_in_step() -> None:
    obs = observations()
    kept = exclude(obs, [1, 3], ["2"])
    assert [v.tcp_pose[0] for v in kept.views] == pytest.approx([0.1, 0.3])
    assert all(set(v.points) == {"1"} for v in kept.views)
    assert kept.meta["frames"] == ["frames/view_001.png", "frames/view_003.png"]
    assert kept.meta["excluded"] == {"views": [1, 3], "tracks": ["2"]}
    assert exclude(obs) is obs


@pytest.mark.parametrize(
    ("views", "tracks", "words"),
    [([0], [], "no view 0"), ([5], [], "no view 5"), ([], ["9"], "no track '9'"),
     ([1, 2, 3], [], "leaves 1 of 4")],
)  # fmt: skip
def test_exclude_refuses_what_it_cannot_exclude(views, tracks, words) -> None:
    with pytest.raises(ExclusionError, match=words):
        exclude(observations(), views, tracks)


def test_parse_numbers_names_the_option() -> None:
    assert parse_numbers("3, 5", "--exclude-views") == [3, 5]
    with pytest.raises(ExclusionError, match="--exclude-views"):
        parse_numbers("three", "--exclude-views")


def test_review_rows_take_the_result_figures_only_for_the_same_views() -> None:
    doc = {
        "views": [{"tcp_pose": [0] * 6, "points": {"1": [1, 2]}}] * 2,
        "meta": {"frames": ["a.png", "b.png"]},
    }
    result = {
        "diagnostics": {
            "views": 2,
            "per_view_rms_px": [0.1, 0.2],
            "outliers": [{"view": 1, "track": "1", "camera": "left"}],
        }
    }
    rows = review_views(doc, result)
    assert [(r.view, r.rms_px, r.outliers, r.frame) for r in rows] == [
        (1, 0.1, 0, "a.png"), (2, 0.2, 1, "b.png"),
    ]  # fmt: skip
    other = {"diagnostics": {"views": 1, "per_view_rms_px": [0.3]}}
    assert [r.rms_px for r in review_views(doc, other)] == [None, None]


def test_save_resolved_never_takes_a_kept_name(tmp_path) -> None:
    names = [save_resolved(tmp_path, {"verdict": "ok"}, [2], ["7"], "auto") for _ in range(3)]
    assert names == ["001", "002", "003"]
    (tmp_path / "resolved" / "002.json").unlink()
    assert save_resolved(tmp_path, {}, [], [], "auto") == "004"


def test_overlay_draws_inliers_green_and_mismatches_red() -> None:
    image = np.full((48, 64), 100, np.uint8)
    png = overlay_png(image, {"1": (16, 16), "2": (48, 32)}, outliers={"2"})
    out = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)
    green = out[..., 1] - out[..., 2]
    assert green[10:23, 10:23].max() > 80 and green[26:39, 42:55].min() < -80
