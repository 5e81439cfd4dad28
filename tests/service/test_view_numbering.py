"""Views are numbered from 1 in every message an operator reads (issue 16, "one
numbering"): the tracker's and the routine's refusals of a view's frames said ``view 0``
for the first view; and ``serve --help`` states the data directory's default."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner import plan
from service.calibration import plan_request_for
from service.cli import build_parser
from service.registry import open_arm, open_camera
from service.routine import run_routine
from tracking import TrackingError, TrackingOptions, track_views


def test_tracker_numbers_the_faulty_view_from_one() -> None:
    rng = np.random.default_rng(0)
    first = (rng.random((120, 160)) * 255).astype(np.uint8)
    other = (rng.random((100, 160)) * 255).astype(np.uint8)  # the second view: another size
    with pytest.raises(TrackingError) as info:
        track_views([first, other], [None, None], TrackingOptions())
    message = str(info.value)
    assert message.startswith("view 2:"), message
    assert "view 1's" in message, message


def test_routine_numbers_a_missing_right_image_from_one(tmp_path) -> None:
    arm = open_arm("sim")
    camera = open_camera("sim:stereo", arm)
    grab = camera.grab
    calls = {"n": 0}

    def grab_without_right():
        frame = grab()
        calls["n"] += 1
        if calls["n"] == 2:  # the second view comes back without its right image
            return dataclasses.replace(frame, image_right=None)
        return frame

    camera.grab = grab_without_right  # type: ignore[method-assign]
    the_plan = plan(plan_request_for(arm, camera, n_views=4))
    outcome = run_routine(arm, camera, the_plan, tmp_path, method="stereo", settle_s=0.0)
    assert outcome.state == "failed"
    assert "view 2: the stereo camera returned no right image" in (outcome.error or "")


def test_serve_help_states_the_data_directory_default(capsys) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--data-dir" in text
    assert "default $XDG_DATA_HOME/motioncal" in text
