"""A textured 3-D scene with relief for the simulated camera: blocks on a table.

Seed 000's affine method needs depth in the scene (a flat board gives a rank-2
affine shape, the ``planar_scene`` verdict), and a feature tracker needs
texture. The scene is a set of planar rectangular :class:`Facet` s, each with
its own random high-contrast texture: a large table and a few boxes standing
on it. :mod:`sim_backend.render` rasterises it; :meth:`Scene.raycast` finds
the 3-D point seen along a ray (ground truth for tests, never for a solver).

Frames: facets are given in the robot base frame. The scene is built in a
local ``scene`` frame (origin on the table surface, ``z`` up out of the table)
and placed by ``T_base_scene``. Textures: texel ``(s, t)`` (column, row) of an
``H x W`` texture sits at ``origin + (s + 0.5) / W * edge_u + (t + 0.5) / H * edge_v``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

TABLE_SIZE_M = 1.6
"""Side of the square table: fills the view of a 72-degree camera 0.5 m above
it even when tilted by 30 degrees."""

TABLE_TEXEL_M = 0.001
BLOCK_TEXEL_M = 0.0005
"""Texture resolution (m per texel): at 0.5 m a 880 px camera sees 0.57 mm per pixel."""

TEXTURE_BLOB_M = (0.0015, 0.004)
"""Gaussian scales (m) of the two octaves of the texture's random blobs: a few
pixels to a few tens of pixels at 0.5 m, what corner detectors and KLT like."""

LIGHT_DIRECTION_SCENE = (0.3, -0.4, 0.87)
UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
"""Direction towards the light in the scene frame: faces differ in brightness."""


@dataclass(frozen=True)
class Facet:
    """A textured planar rectangle in the base frame; its front is ``edge_u x edge_v``."""

    origin: np.ndarray  # (3,) corner, base frame, m
    edge_u: np.ndarray  # (3,) along the texture's columns (s), m
    edge_v: np.ndarray  # (3,) along the texture's rows (t), m
    texture: np.ndarray  # (H, W) uint8
    shade: float = 1.0  # brightness factor (fixed lighting)
    mipmaps: tuple[np.ndarray, ...] = field(default=(), repr=False)
    outline: np.ndarray = field(default_factory=lambda: UNIT_SQUARE)  # (m, 2) convex, in (a, b)

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.edge_u, self.edge_v)
        return n / np.linalg.norm(n)

    def corners(self) -> np.ndarray:
        """The outline's vertices ``(m, 3)`` in order around the facet."""
        return self.origin + self.outline[:, :1] * self.edge_u + self.outline[:, 1:] * self.edge_v

    def contains(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether facet coordinates ``(a, b)`` (``X = origin + a edge_u + b edge_v``)
        lie inside the (convex, counter-clockwise) outline."""
        inside = np.ones(np.shape(a), bool)
        m = len(self.outline)
        for i in range(m):
            (a0, b0), (a1, b1) = self.outline[i], self.outline[(i + 1) % m]
            inside &= (a1 - a0) * (b - b0) - (b1 - b0) * (a - a0) >= -1e-12
        return inside

    def texel_to_base(self) -> np.ndarray:
        """3x3 ``M`` with ``X_base = M @ [s, t, 1]`` for texel coordinates of level 0."""
        h, w = self.texture.shape
        du, dv = self.edge_u / w, self.edge_v / h
        return np.column_stack([du, dv, self.origin + 0.5 * du + 0.5 * dv])


@dataclass(frozen=True)
class Scene:
    """Facets and the grey level of what lies beyond them."""

    facets: tuple[Facet, ...]
    background: float = 90.0
    T_base_scene: np.ndarray = field(default_factory=lambda: np.eye(4))
    object_corners_base: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def raycast(
        self, origins_base: np.ndarray, directions_base: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """First facet hit by each ray: points ``(m, 3)`` (NaN on a miss) and facet index
        ``(m,)`` (-1 on a miss). Rays hit the front of facets only."""
        o = np.atleast_2d(np.asarray(origins_base, dtype=float))
        d = np.atleast_2d(np.asarray(directions_base, dtype=float))
        o = np.broadcast_to(o, d.shape)
        best_t = np.full(len(d), np.inf)
        best_f = np.full(len(d), -1)
        for index, f in enumerate(self.facets):
            n = f.normal
            denom = d @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((f.origin - o) @ n) / denom
            x = o + t[:, None] * d
            rel = x - f.origin
            a = rel @ f.edge_u / (f.edge_u @ f.edge_u)
            b = rel @ f.edge_v / (f.edge_v @ f.edge_v)
            hit = (denom < 0) & (t > 0) & (t < best_t) & f.contains(a, b)
            best_t[hit] = t[hit]
            best_f[hit] = index
        points = o + np.where(np.isfinite(best_t), best_t, np.nan)[:, None] * d
        return points, best_f


# --------------------------------------------------------------------------- textures


def random_texture(
    rng: np.random.Generator, shape: tuple[int, int], texel_m: float, contrast: float = 1.0
) -> np.ndarray:
    """Random high-contrast blobs (two octaves of smoothed noise, contrast-stretched), uint8."""
    acc = np.zeros(shape, np.float32)
    for scale_m, weight in zip(TEXTURE_BLOB_M, (1.0, 0.8), strict=True):
        sigma = max(scale_m / texel_m, 0.8)
        noise = rng.standard_normal(shape).astype(np.float32)
        blurred = cv2.GaussianBlur(noise, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        acc += weight * blurred / (blurred.std() + 1e-12)
    acc /= acc.std() + 1e-12
    img = 128.0 + 110.0 * contrast * np.tanh(1.2 * acc)  # high contrast, saturating smoothly
    return np.clip(img, 0, 255).astype(np.uint8)


def _mipmaps(texture: np.ndarray) -> tuple[np.ndarray, ...]:
    levels = [texture]
    while min(levels[-1].shape) >= 16:
        levels.append(cv2.pyrDown(levels[-1]))
    return tuple(levels)


def make_facet(
    rng: np.random.Generator,
    origin: np.ndarray,
    edge_u: np.ndarray,
    edge_v: np.ndarray,
    texel_m: float,
    shade: float,
    contrast: float = 1.0,
    outline: np.ndarray | None = None,
) -> Facet:
    """A facet with a fresh random texture of ``texel_m`` resolution spanning the
    parallelogram of its edges (the outline, default the whole of it, cuts it)."""
    w = max(4, round(np.linalg.norm(edge_u) / texel_m))
    h = max(4, round(np.linalg.norm(edge_v) / texel_m))
    tex = random_texture(rng, (h, w), texel_m, contrast)
    return Facet(
        np.asarray(origin, float), np.asarray(edge_u, float), np.asarray(edge_v, float), tex,
        shade, _mipmaps(tex), UNIT_SQUARE if outline is None else np.asarray(outline, float),
    )  # fmt: skip


# --------------------------------------------------------------------------- the scene


@dataclass(frozen=True)
class Block:
    """A box standing on the table: centre of its footprint (scene frame, m), size, yaw."""

    centre_xy: tuple[float, float]
    size: tuple[float, float, float]  # along its x, y, and height
    yaw_rad: float


@dataclass(frozen=True)
class Frustum:
    """A square truncated pyramid standing on the table (scene frame, m): its four
    sloped faces are seen from straight above as well as from the side."""

    centre_xy: tuple[float, float]
    base: float  # side of the square base
    top: float  # side of the square top
    height: float
    yaw_rad: float


DEFAULT_FRUSTUM = Frustum((0.0, 0.0), 0.085, 0.03, 0.03, 0.35)
"""8.5 cm base, 3 cm top, 3 cm high: faces sloped at 47 degrees, visible from the
start view and from the planner's 30-degree tilts."""

DEFAULT_BLOCKS = (
    Block((0.050, -0.012), (0.020, 0.030, 0.020), 0.35),
    Block((-0.046, 0.022), (0.025, 0.020, 0.015), 0.35),
)
"""Two small boxes beside the pyramid, all inside the planner's default 5 cm scene
ball: relief for the affine method (an affine shape far from rank 2,
solver.affine.thresholds.PLANAR_SINGULAR_RATIO), yet a depth range of ~6 % of a 0.5 m
viewing distance, where the affine model is fair (seed 000: 4 cm at 50 cm)."""

TABLE_CONTRAST = 0.45
"""The table's texture contrast relative to the objects': the corner detector then
prefers the objects (the relief) but still finds the table."""


def _shade(normal_scene: np.ndarray) -> float:
    light = np.asarray(LIGHT_DIRECTION_SCENE) / np.linalg.norm(LIGHT_DIRECTION_SCENE)
    return float(0.55 + 0.45 * max(0.0, float(normal_scene @ light)))


def _frustum_faces(f: Frustum) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """``(origin, edge_u, edge_v, outline)`` of the frustum's top and sloped faces
    (scene frame), ``edge_u x edge_v`` pointing outwards."""
    R_yaw = Rotation.from_rotvec([0.0, 0.0, f.yaw_rad]).as_matrix()
    c = np.array([*f.centre_xy, 0.0])
    hb, ht = f.base / 2, f.top / 2
    faces = []
    top_corner = c + R_yaw @ np.array([-ht, -ht, f.height])
    faces.append((top_corner, R_yaw[:, 0] * f.top, R_yaw[:, 1] * f.top, UNIT_SQUARE))
    # each sloped face: from its bottom edge (length base) up to its top edge (top)
    inset = (hb - ht) / f.base
    trapezoid = np.array([[0.0, 0.0], [1.0, 0.0], [1.0 - inset, 1.0], [inset, 1.0]])
    for k in range(4):
        R_k = R_yaw @ Rotation.from_rotvec([0.0, 0.0, k * np.pi / 2]).as_matrix()
        bottom_left = c + R_k @ np.array([-hb, -hb, 0.0])
        edge_u = R_k @ np.array([f.base, 0.0, 0.0])
        edge_v = R_k @ np.array([0.0, hb - ht, f.height])
        faces.append((bottom_left, edge_u, edge_v, trapezoid))
    return faces


def _block_faces(b: Block) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """``(origin, edge_u, edge_v, outline)`` of a box's top and sides (scene frame)."""
    R_yaw = Rotation.from_rotvec([0.0, 0.0, b.yaw_rad]).as_matrix()
    ex, ey, ez = (R_yaw[:, i] * b.size[i] for i in range(3))
    c = np.array([*b.centre_xy, 0.0]) - ex / 2 - ey / 2  # bottom corner
    return [
        (c + ez, ex, ey, UNIT_SQUARE),  # top
        (c, ez, ey, UNIT_SQUARE),  # -x side: ez x ey = -ex
        (c + ex, ey, ez, UNIT_SQUARE),  # +x side
        (c, ex, ez, UNIT_SQUARE),  # -y side: ex x ez = -ey
        (c + ey, ez, ex, UNIT_SQUARE),  # +y side
    ]


def blocks_on_table(
    rng: np.random.Generator,
    T_base_scene: np.ndarray,
    blocks: tuple[Block, ...] = DEFAULT_BLOCKS,
    frustums: tuple[Frustum, ...] = (DEFAULT_FRUSTUM,),
    table_size: float = TABLE_SIZE_M,
) -> Scene:
    """The table (top at the scene origin, ``z`` up) with ``frustums`` and ``blocks``
    standing on it, in the base frame."""
    R, t = T_base_scene[:3, :3], T_base_scene[:3, 3]

    def to_base(p: np.ndarray) -> np.ndarray:
        return R @ p + t

    facets = []
    half = table_size / 2
    facets.append(
        make_facet(
            rng,
            to_base(np.array([-half, -half, 0.0])),
            R @ np.array([table_size, 0.0, 0.0]),
            R @ np.array([0.0, table_size, 0.0]),
            TABLE_TEXEL_M,
            _shade(np.array([0.0, 0.0, 1.0])),
            TABLE_CONTRAST,
        )
    )
    faces = [face for f in frustums for face in _frustum_faces(f)]
    faces += [face for b in blocks for face in _block_faces(b)]
    corners = []
    for origin, eu, ev, outline in faces:
        n = np.cross(eu, ev)
        facet = make_facet(
            rng, to_base(origin), R @ eu, R @ ev, BLOCK_TEXEL_M, _shade(n / np.linalg.norm(n)),
            outline=outline,
        )  # fmt: skip
        facets.append(facet)
        corners.extend(origin + outline[:, :1] * eu + outline[:, 1:] * ev)
    corners_base = np.array(corners) @ R.T + t if corners else np.zeros((0, 3))
    return Scene(tuple(facets), T_base_scene=T_base_scene, object_corners_base=corners_base)


def scene_frame_in_front(T_base_camera: np.ndarray, distance: float) -> np.ndarray:
    """``T_base_scene`` of a table facing the camera, its origin ``distance`` along the
    optical axis: scene ``x`` along the camera's ``x``, scene ``z`` towards the camera."""
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    flip[2, 3] = distance
    return T_base_camera @ flip
