"""The refinement's progress callback (solver/refine/progress.py): the stages in
order, the iterations of every fit with a cost that never rises, and the robust
refit where there are mismatches."""

from __future__ import annotations

import itertools

import numpy as np

from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.refine import solve_refine
from solver.refine.progress import ProgressEvent


def _events(doc: dict, **options) -> tuple[dict, list[ProgressEvent]]:
    events: list[ProgressEvent] = []
    result = solve_refine(parse_observations(doc), progress=events.append, **options)
    return result, events


def test_the_stages_are_reported_in_order_with_their_iterations() -> None:
    doc, _ = seed000_scene(np.random.default_rng(2), seed000_pinhole_camera(), noise_px=0.5)
    # a fixed prior width: the exact-poses fit, then the fit with the prior (the default
    # finds these exact poses exact and goes on with one fit, solver/refine/pose_prior.py)
    result, events = _events(doc, robot_pose_sigma=(0.05, 0.5))
    assert result["verdict"] == "ok"
    stages = [stage for stage, _ in itertools.groupby(e.stage for e in events)]
    assert stages == ["start", "selection", "uncertainty"]
    fits = [e for e in events if e.stage == "selection"]
    # every accepted iteration of every fit, costs falling within a fit
    runs = 0
    for i, e in enumerate(fits):
        assert e.iteration is not None and e.cost is not None and e.cost >= 0
        if e.iteration == 1:
            runs += 1
        else:
            assert e.iteration == fits[i - 1].iteration + 1 and e.cost <= fits[i - 1].cost
    nfev = sum(s["nfev"] for s in result["diagnostics"]["refinement"])
    assert runs >= 2 and len(fits) >= nfev - 2 * len(result["diagnostics"]["refinement"])


def test_the_robust_refit_is_reported_where_there_are_mismatches() -> None:
    doc, _ = seed000_scene(
        np.random.default_rng(7), seed000_pinhole_camera(), noise_px=0.5, outlier_tracks=4
    )
    result, events = _events(doc)
    assert result["diagnostics"]["outliers"]
    stages = [stage for stage, _ in itertools.groupby(e.stage for e in events)]
    assert stages[0] == "start" and stages[-1] == "uncertainty"
    assert "robust refit" in stages
    robust = [e for e in events if e.stage == "robust refit"]
    assert {e.detail["loss"] for e in robust} == {"soft_l1", "linear"}
