"""The refinement's optimiser (solver/refine/optimiser.py): what a fit leaves for the
questions asked of it afterwards, and the selection going on from a fit already made."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.refine import BAModel, camera_spec, estimate_uncertainty, flatten_observations
from solver.refine.jacobian import Objective
from solver.refine.optimiser import bundle_adjust, outcome_pixel_residuals, recentred
from solver.refine.start import initial_state


@pytest.fixture(scope="module")
def problem():
    doc, _ = seed000_scene(np.random.default_rng(0), seed000_pinhole_camera(), noise_px=0.5)
    obs = parse_observations(doc)
    problem = flatten_observations(obs)
    state, verdict, _ = initial_state(obs, problem, "auto", 0.5)
    assert state is not None, verdict
    return problem.data, BAModel(camera_spec(obs)), state


def _count_evaluations(monkeypatch) -> list[bool]:
    calls: list[bool] = []
    compute = Objective._compute

    def counted(self, x, with_jacobian):
        calls.append(with_jacobian)
        return compute(self, x, with_jacobian)

    monkeypatch.setattr(Objective, "_compute", counted)
    return calls


def test_a_fit_leaves_its_answer_evaluated(problem, monkeypatch) -> None:
    """After the fit (whose last trial step is rejected on this problem), the residuals and
    the uncertainty at its answer are the fit's own evaluation: no new one."""
    data, model, state = problem
    outcome = bundle_adjust(data, model, state)
    calls = _count_evaluations(monkeypatch)
    r = outcome_pixel_residuals(outcome, data, model)
    estimate_uncertainty(outcome, clustered=True)
    assert calls == []
    # the residuals of a new evaluation of the answer (to round-off: that one re-packs the
    # rotations about themselves, w ~ 1e-17 instead of its value)
    monkeypatch.undo()
    from solver.refine.jacobian import pixel_residuals
    from solver.refine.optimiser import full_state

    np.testing.assert_allclose(r, pixel_residuals(full_state(outcome), data, model), atol=1e-9)


def test_going_on_from_a_linear_fit_is_the_fit_from_the_start(problem) -> None:
    """bundle_adjust(linear=) from the linear-loss fit gives the fit from the start; re-referred
    to its solution (recentred) the answer is the same and the uncertainty that of a fit
    started there."""
    data, model, state = problem
    whole = bundle_adjust(data, model, state)
    linear = bundle_adjust(data, model, state, robust=False)
    going_on = bundle_adjust(data, model, state, linear=recentred(linear))
    assert [s.loss for s in going_on.stages] == [s.loss for s in whole.stages]
    np.testing.assert_allclose(going_on.state.camera.K, whole.state.camera.K, rtol=1e-12)
    again = bundle_adjust(data, model, going_on.state)  # a fit started at the solution
    u, v = estimate_uncertainty(going_on), estimate_uncertainty(again)
    np.testing.assert_allclose(u.covariance, v.covariance, rtol=1e-6, atol=1e-18)


def test_the_uncertainty_is_that_of_a_perturbation_at_the_solution(problem) -> None:
    """The result reports the rotations' covariance as a perturbation at the solution: a
    fit far from its start's rotations (this scene's start is 30 % off in fx) gives,
    through :func:`at_own_solution`, the covariance of a fit started at its own answer;
    the covariance of the start's ``w`` differs (the hand-eye wz 1-sigma by ~50 %)."""
    from solver.refine.optimiser import at_own_solution, full_state

    data, model, state = problem
    far = bundle_adjust(data, model, state, False)
    again = bundle_adjust(data, model, full_state(far), False)
    rot = slice(0, 3)  # wx, wy, wz
    names = estimate_uncertainty(far).names
    he = [i for i, n in enumerate(names) if n.startswith("hand_eye.w")]
    assert len(he) == 3
    cov_far = estimate_uncertainty(far).covariance
    cov_here = estimate_uncertainty(at_own_solution(far)).covariance
    cov_again = estimate_uncertainty(at_own_solution(again)).covariance
    sd = np.sqrt(np.diag(cov_again))
    assert np.all(np.abs(cov_here - cov_again) <= 1e-6 * np.outer(sd, sd))
    sd_far = np.sqrt(np.diag(cov_far))[he][rot]
    assert np.max(np.abs(sd_far / sd[he][rot] - 1)) > 0.1  # what the start's w reports


@pytest.mark.parametrize("variant", ["mono", "stereo", "target"])
def test_recentred_maps_the_rotation_columns_as_a_new_evaluation_gives_them(
    problem, variant
) -> None:
    """recentred() takes the fit's own evaluation with each rotation's columns mapped by the
    left Jacobian of SO(3): the Jacobian a new objective referred to the solution computes
    there, to round-off, for the hand-eye, the right-from-left and a target's rotation."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    from solver.camera_model import camera_matrix
    from solver.refine.layout import make_reference, pack
    from solver.refine.model import CameraSpec, CameraState
    from solver.refine.optimiser import _outcome

    data, model, state = problem
    rng = np.random.default_rng(3)
    if variant == "stereo":
        model = replace(model, right=CameraSpec(dist_terms=("k1",)))
        R_rl = Rotation.from_rotvec([0.01, 0.05, -0.02]).as_matrix()
        right = CameraState(camera_matrix(1400.0, 1405.0, 630.0, 470.0), np.zeros(5))
        state = replace(
            state, right=right, R_right_left=R_rl, t_right_left=np.array([-0.075, 0, 0])
        )
        data = replace(data, right=data.left)
    elif variant == "target":
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0.2, -0.1, 0.3]).as_matrix()
        T[:3, 3] = state.points_base.mean(axis=0)
        data = replace(data, target_points=(state.points_base - T[:3, 3]) @ T[:3, :3])
        state = replace(state, points_base=None, T_base_target=T)
    ref = make_reference(state, model)
    objective = Objective(data, model, ref)
    x = pack(state, objective.layout, ref)
    rotations = [b for b in ("he", "rl", "scene") if b in objective.layout.blocks]
    if variant != "target":
        rotations.remove("scene")
    for name in rotations:  # far from the reference: w of 0.1-0.3 rad
        x[objective.layout.blocks[name].start + np.arange(3)] = rng.uniform(-0.3, 0.3, 3)
    objective.blocks(x)
    inliers = np.ones(len(data.left), bool)
    right = None if data.right is None else np.ones(len(data.right), bool)
    outcome = _outcome(objective, x, [], data, inliers, 0.5, True, right)
    mapped = recentred(outcome)
    fresh = Objective(data, model, make_reference(outcome.state, model))
    x_fresh = pack(outcome.state, fresh.layout, fresh.ref)
    np.testing.assert_array_equal(mapped.x, x_fresh)
    r_new, groups_new = fresh.blocks(x_fresh)
    r_mapped, groups_mapped = mapped.objective.blocks(mapped.x)
    np.testing.assert_allclose(r_mapped, r_new, rtol=0, atol=1e-9)
    for a, b in zip(groups_mapped, groups_new, strict=True):
        scale = np.abs(b.by_column).max(axis=(1, 2))[:, None, None]
        assert np.all(np.abs(a.by_column - b.by_column) <= 1e-12 * scale)


def test_the_residuals_with_the_jacobian_are_those_without_to_the_bit(problem) -> None:
    """The fit evaluates a trial step after an accepted one with its Jacobian: those
    residuals must be the residual-only evaluation's to the bit, so that which evaluation
    a step got never changes the fit's path (a non-converged fit, run to its evaluation
    limit, amplifies any round-off)."""
    from dataclasses import replace

    from solver.refine.layout import make_reference, pack
    from solver.refine.model import CameraSpec

    data, model, state = problem
    rng = np.random.default_rng(4)
    for spec in (model.left, CameraSpec(True, None, ("k1", "k2", "p1", "p2", "k3"))):
        m = replace(model, left=spec)
        ref = make_reference(state, m)
        x = pack(state, Objective(data, m, ref).layout, ref)
        x = x + rng.normal(0, 1e-3, len(x))
        r_alone = Objective(data, m, ref).residuals(x)
        r_with, _ = Objective(data, m, ref).blocks(x)
        np.testing.assert_array_equal(r_with, r_alone)
