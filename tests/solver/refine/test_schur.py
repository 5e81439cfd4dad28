"""The Schur-reduced normal equations (solver/refine/schur.py) against the sparse
Jacobian's own ``J^T W J`` and a dense solve of the damped normal equations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_backend.synthetic import PinholeCamera, seed000_pinhole_camera, seed000_scene
from solver.camera_model import camera_matrix
from solver.documents.observations import parse_observations
from solver.refine import (
    BAModel,
    BAState,
    CameraSpec,
    CameraState,
    Objective,
    flatten_observations,
    make_reference,
    pack,
)
from solver.refine.schur import damped_step, normal_equations

DIST = np.array([-0.12, 0.05, 0.0008, -0.0006, 0.0])


def _objective(variant: str, rng: np.random.Generator):
    doc, truth = seed000_scene(
        rng, camera=PinholeCamera(seed000_pinhole_camera().K, DIST), n_views=6, n_points=40
    )
    problem = flatten_observations(parse_observations(doc))
    idx = [truth.track_ids.index(t) for t in problem.track_ids]
    state = BAState(
        CameraState(truth.camera.K, DIST.copy()),
        truth.R_camera_tcp,
        truth.T_camera_tcp[:3, 3],
        points_base=truth.points_base[idx],
    )
    data, model = problem.data, BAModel(CameraSpec(dist_terms=("k1", "k2")))
    if variant == "pose":
        model = BAModel(CameraSpec(True, None, ("k1", "k2", "p1", "p2")), None, (1e-3, 1e-3), 0.7)
        state = replace(state, corrections=rng.normal(0, 1e-3, (data.n_views, 6)))
    elif variant == "target":
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0.2, -0.1, 0.3]).as_matrix()
        T[:3, 3] = [0.6, 0.0, 0.0]
        data = replace(data, target_points=(state.points_base - T[:3, 3]) @ T[:3, :3])
        state = replace(state, points_base=None, T_base_target=T)
    elif variant == "stereo":
        model = BAModel(
            CameraSpec(dist_terms=("k1",)), CameraSpec(dist_terms=("k1", "k2")), (1e-3, 1e-3)
        )
        state = replace(
            state,
            right=CameraState(camera_matrix(1400.0, 1405.0, 630.0, 470.0), DIST),
            R_right_left=Rotation.from_rotvec([0.01, 0.05, -0.02]).as_matrix(),
            t_right_left=np.array([-0.075, 0.001, 0.002]),
            corrections=rng.normal(0, 1e-3, (data.n_views, 6)),
        )
        # the right camera sees a shuffled subset of the left's observations
        keep = rng.permutation(len(data.left))[: len(data.left) // 2]
        data = replace(data, right=data.left.subset(keep))
    ref = make_reference(state, model)
    obj = Objective(data, model, ref)
    x = pack(state, obj.layout, ref) + rng.normal(0, 1e-4, obj.layout.size)
    return obj, x


@pytest.mark.parametrize("variant", ["plain", "pose", "target", "stereo"])
def test_normal_equations_and_step_match_the_sparse_jacobian(variant: str) -> None:
    rng = np.random.default_rng(3)
    obj, x = _objective(variant, rng)
    r, groups = obj.blocks(x)
    J = obj.jacobian(x).toarray()
    w = rng.uniform(0.5, 1.0, len(r))  # a robust loss's row scale
    ne = normal_equations(obj, r, groups, w)
    Jw, rw = J * w[:, None], r * w
    H, g = Jw.T @ Jw, Jw.T @ rw
    c, p = ne.c_index, ne.p_index
    scale = np.abs(H).max()
    assert np.allclose(ne.H_cc, H[np.ix_(c, c)], rtol=1e-12, atol=1e-12 * scale)
    assert np.allclose(ne.gradient(), g, rtol=1e-12, atol=1e-12 * np.abs(g).max())
    assert np.allclose(ne.diagonal(), np.diag(H), rtol=1e-12)
    if variant == "target":
        assert ne.H_cp is None and len(p) == 0
    else:
        assert ne.H_cp is not None and ne.H_pp is not None
        H_cp = ne.H_cp.reshape(len(c), -1)
        assert np.allclose(H_cp, H[np.ix_(c, p)], rtol=1e-12, atol=1e-12 * scale)
        point_columns = p.reshape(-1, 3)
        blocks = np.stack([H[np.ix_(q, q)] for q in point_columns])
        assert np.allclose(ne.H_pp, blocks, rtol=1e-12, atol=1e-12 * scale)
    damping = 1e-3
    dx = damped_step(ne, damping)
    expected = np.linalg.solve(H + damping * np.diag(np.diag(H)), -g)
    assert np.allclose(dx, expected, rtol=1e-7, atol=1e-9 * np.abs(expected).max())
