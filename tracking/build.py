"""The Observations builder: tracks by view to the solver's :class:`Observations` value.

Track ids become strings in numeric order, pixels ``(u, v)`` floats (origin at
the centre of the top-left pixel), poses ``T_base_tcp`` in UR's ``[x, y, z, rx,
ry, rz]``. The value is built directly, never as a document to be parsed again:
whoever writes it out serialises it once
(:func:`solver.documents.observations.observations_to_document`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from solver.documents.observations import Observations, View


def observations_of(
    points: list[dict[int, np.ndarray]],
    right_points: list[dict[int, np.ndarray]] | None,
    tcp_poses: Sequence[Sequence[float] | None],
    image_size: tuple[int, int],
    meta: dict[str, Any],
) -> Observations:
    """View *i* sees ``points[i]`` (track id -> ``(u, v)``), and ``right_points[i]`` in the
    right camera of a stereo rig (``None``: a mono rig), from ``tcp_poses[i]``."""
    views = tuple(
        View(
            None if tcp_poses[i] is None else tuple(float(v) for v in tcp_poses[i]),  # type: ignore[union-attr]
            _image_points(view),
            None if right_points is None else _image_points(right_points[i]),
        )
        for i, view in enumerate(points)
    )
    rig = "mono" if right_points is None else "stereo"
    size = (int(image_size[0]), int(image_size[1]))
    return Observations(rig, size, views, meta=meta)


def _image_points(view: dict[int, np.ndarray]) -> dict[str, tuple[float, float]]:
    return {str(j): (float(p[0]), float(p[1])) for j, p in sorted(view.items())}
