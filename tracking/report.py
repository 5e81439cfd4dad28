"""What the tracker did: how many tracks survived each stage, per view."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class ViewStats:
    """Tracks of one view through the stages (view 0: only ``alive``)."""

    view: int
    parent: int = -1  # the view it was tracked from (-1: the first view)
    entering: int = 0  # alive tracks of the parent view
    prediction_inliers: int = 0  # ORB matches explained by the predicted planes
    retried: int = 0  # failed from the first plane's guess, tracked from another's
    recovered: int = 0  # failed from every plane, tracked from their neighbours' motion
    lost_affine: int = 0  # the affine refinement diverged or matched badly: lost
    rejected_epipolar: int = 0  # RANSAC outliers against the first view: removed everywhere
    alive: int = 0
    stereo_candidates: int = 0
    stereo_lost_affine: int = 0
    stereo_rejected_epipolar: int = 0
    stereo_matched: int = 0


@dataclass
class TrackingReport:
    """How many tracks survived each stage."""

    detected: int = 0
    views: list[ViewStats] = field(default_factory=list)
    outlier_tracks: int = 0  # removed from every view by the epipolar test
    straddling_tracks: int = 0  # removed from every view: NCC below track_min_ncc somewhere
    complete_tracks: int = 0  # seen in every view (after outlier removal)
    stereo_complete_tracks: int | None = None  # seen in every view on both sides
    rig_fundamental_inliers: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        last = self.views[-1].alive if self.views else 0
        line = (
            f"{self.detected} detected, {last} tracked to the last view, "
            f"{self.outlier_tracks} outlier tracks removed, {self.complete_tracks} complete"
        )
        if self.stereo_complete_tracks is not None:
            line += f", {self.stereo_complete_tracks} complete on both cameras"
        return line
