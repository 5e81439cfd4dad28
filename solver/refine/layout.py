"""The parameter vector of the bundle adjustment: which unknowns, where, and how packed.

Rotations are parameterised as ``R = exp([w]_x) R_0`` about the reference
``R_0`` (``w`` starts at zero and stays far from pi); every conversion goes
through ``scipy.spatial.transform.Rotation``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from solver.camera_model import (
    DIST_TERMS,
    camera_matrix,
    full_dist,
)
from solver.refine.model import BAData, BAModel, BAState, CameraSpec, CameraState


class Layout:
    """Where each unknown sits in the parameter vector, in column order:
    left intrinsics, left distortion, hand-eye (w, t), right intrinsics, right
    distortion, right-from-left (w, t), scene, robot pose corrections."""

    def __init__(self, data: BAData, model: BAModel) -> None:
        self.data, self.model = data, model
        names: list[str] = []
        self.blocks: dict[str, slice] = {}

        def add(block: str, block_names: list[str]) -> None:
            self.blocks[block] = slice(len(names), len(names) + len(block_names))
            names.extend(block_names)

        add("intr", model.left.intrinsic_names())
        add("dist", list(model.left.dist_terms))
        add("he", [f"hand_eye.{a}" for a in ("wx", "wy", "wz", "tx", "ty", "tz")])
        if model.right is not None:
            add("intr_r", [f"right.{n}" for n in model.right.intrinsic_names()])
            add("dist_r", [f"right.{n}" for n in model.right.dist_terms])
            add("rl", [f"right_left.{a}" for a in ("wx", "wy", "wz", "tx", "ty", "tz")])
        if data.target_points is not None:
            add("scene", [f"target.{a}" for a in ("wx", "wy", "wz", "tx", "ty", "tz")])
        else:
            add("scene", [f"point[{j}].{a}" for j in range(data.n_points) for a in "xyz"])
        if model.pose_sigma is not None:
            add(
                "corr",
                [
                    f"pose[{i}].{a}"
                    for i in range(data.n_views)
                    for a in ("rx", "ry", "rz", "tx", "ty", "tz")
                ],
            )
        self.names = names
        self.size = len(names)

    def is_point_column(self) -> np.ndarray:
        """Boolean mask of the scene-point columns (eliminated by the Schur complement)."""
        mask = np.zeros(self.size, dtype=bool)
        if self.data.target_points is None:
            mask[self.blocks["scene"]] = True
        return mask


def _intrinsics_vector(cam: CameraState, spec: CameraSpec) -> list[float]:
    K = cam.K
    values = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "skew": K[0, 1]}
    return [float(values[n]) for n in spec.intrinsic_names()]


def _camera_from_vector(
    x_intr: np.ndarray,
    x_dist: np.ndarray,
    spec: CameraSpec,
    fixed_dist: np.ndarray,
    fixed_matrix: np.ndarray,
) -> CameraState:
    if spec.fixed_intrinsics:
        return CameraState(fixed_matrix, fixed_dist)
    v = dict(zip(spec.intrinsic_names(), x_intr, strict=True))
    fy = v["fx"] * spec.aspect_ratio if spec.aspect_ratio is not None else v["fy"]
    dist = fixed_dist.copy()
    for name, value in zip(spec.dist_terms, x_dist, strict=True):
        dist[DIST_TERMS.index(name)] = value
    return CameraState(camera_matrix(v["fx"], fy, v["cx"], v["cy"], v.get("skew", 0.0)), dist)


@dataclass(frozen=True)
class Reference:
    """The rotations the parameter vector perturbs (``R = exp([w]_x) R_0``) and the
    distortion terms held fixed."""

    R_camera_tcp: np.ndarray
    R_right_left: np.ndarray | None
    R_base_target: np.ndarray | None
    fixed_dist: np.ndarray
    fixed_dist_right: np.ndarray | None
    fixed_matrix: np.ndarray  # the K used when the intrinsics are not estimated
    fixed_matrix_right: np.ndarray | None


def make_reference(state: BAState, model: BAModel) -> Reference:
    def fixed(dist: np.ndarray, spec: CameraSpec) -> np.ndarray:
        out = full_dist(dist)
        if spec.fixed_intrinsics:
            return out
        for name in spec.dist_terms:
            out[DIST_TERMS.index(name)] = 0.0
        return out

    return Reference(
        state.R_camera_tcp.copy(),
        None if state.R_right_left is None else state.R_right_left.copy(),
        None if state.T_base_target is None else state.T_base_target[:3, :3].copy(),
        fixed(state.camera.dist, model.left),
        None
        if state.right is None or model.right is None
        else fixed(state.right.dist, model.right),
        state.camera.K.copy(),
        None if state.right is None else state.right.K.copy(),
    )


def pack(state: BAState, layout: Layout, ref: Reference) -> np.ndarray:
    """The parameter vector of ``state`` (rotations relative to ``ref``)."""
    model = layout.model
    x = np.zeros(layout.size)
    b = layout.blocks

    def rel(R: np.ndarray, R0: np.ndarray) -> np.ndarray:
        return Rotation.from_matrix(R @ R0.T).as_rotvec()

    x[b["intr"]] = _intrinsics_vector(state.camera, model.left)
    x[b["dist"]] = [state.camera.dist[DIST_TERMS.index(n)] for n in model.left.dist_terms]
    x[b["he"]] = np.concatenate([rel(state.R_camera_tcp, ref.R_camera_tcp), state.t_camera_tcp])
    if model.right is not None:
        assert state.right is not None and ref.R_right_left is not None
        assert state.R_right_left is not None and state.t_right_left is not None
        x[b["intr_r"]] = _intrinsics_vector(state.right, model.right)
        x[b["dist_r"]] = [state.right.dist[DIST_TERMS.index(n)] for n in model.right.dist_terms]
        x[b["rl"]] = np.concatenate([rel(state.R_right_left, ref.R_right_left), state.t_right_left])
    if layout.data.target_points is not None:
        assert state.T_base_target is not None and ref.R_base_target is not None
        T = state.T_base_target
        x[b["scene"]] = np.concatenate([rel(T[:3, :3], ref.R_base_target), T[:3, 3]])
    else:
        assert state.points_base is not None
        x[b["scene"]] = state.points_base.ravel()
    if model.pose_sigma is not None:
        corr = state.corrections
        x[b["corr"]] = 0.0 if corr is None else corr.ravel()
    return x


def unpack(x: np.ndarray, layout: Layout, ref: Reference) -> BAState:
    """The :class:`BAState` of parameter vector ``x``."""
    model, b = layout.model, layout.blocks

    def rot(w: np.ndarray, R0: np.ndarray) -> np.ndarray:
        return Rotation.from_rotvec(w).as_matrix() @ R0

    camera = _camera_from_vector(
        x[b["intr"]], x[b["dist"]], model.left, ref.fixed_dist, ref.fixed_matrix
    )
    he = x[b["he"]]
    right = R_rl = t_rl = None
    if model.right is not None:
        assert ref.fixed_dist_right is not None and ref.R_right_left is not None
        assert ref.fixed_matrix_right is not None
        right = _camera_from_vector(
            x[b["intr_r"]],
            x[b["dist_r"]],
            model.right,
            ref.fixed_dist_right,
            ref.fixed_matrix_right,
        )
        rl = x[b["rl"]]
        R_rl, t_rl = rot(rl[:3], ref.R_right_left), rl[3:].copy()
    points = T_bt = None
    if layout.data.target_points is not None:
        assert ref.R_base_target is not None
        s = x[b["scene"]]
        T_bt = np.eye(4)
        T_bt[:3, :3] = rot(s[:3], ref.R_base_target)
        T_bt[:3, 3] = s[3:]
    else:
        points = x[b["scene"]].reshape(-1, 3).copy()
    corr = x[b["corr"]].reshape(-1, 6).copy() if model.pose_sigma is not None else None
    return BAState(
        camera, rot(he[:3], ref.R_camera_tcp), he[3:].copy(), points, T_bt, corr, right, R_rl, t_rl
    )
