"""Frames to observations: detect, track, reject outliers, match a stereo pair.

The image-processing front end of the calibration routine. From the frames of
one camera (or a stereo pair) grabbed at successive robot poses it builds a
:class:`~solver.documents.observations.Observations` value (the parsed
``motioncal.observations/1`` document) whose track ids name the same scene
point in every view:

1. detection in the first view: Shi-Tomasi corners (``goodFeaturesToTrack``)
   inside a region of interest; the patch around each is the track's template;
2. order: the views form a spanning tree of short steps (:func:`tracking_order`,
   from the robot poses), each view tracked from its parent;
3. prediction for large motions (:func:`predict_motion`): homographies of the
   scene's dominant planes from ORB matches, and dense DIS flow for the
   parallax off the background (the parent image warped by its homography);
4. subpixel refinement (:func:`affine_refine`): inverse compositional affine
   Lucas-Kanade of the *first view's* patch into the view (no drift, the
   patch's foreshortening followed), coarse to fine, accepted on normalised
   cross-correlation; failed tracks are tried again from the local affine map
   of their successful neighbours (:func:`refine_tracks`); the patch's projective
   part, held fixed, is then taken from homographies fitted to the tracks
   themselves and the tracks aligned again (:mod:`tracking.projective`);
5. geometric outlier rejection: a robust fit (LMedS) of the epipolar geometry
   between the first view and each later one; a track failing it anywhere is
   removed from every view (a mismatch may have started earlier);
6. stereo: every left point is matched into the right image of the same view
   (steps 3-4 with the left image as template) and kept only on its epipolar
   line of the rig's fundamental matrix, fitted robustly to the matches of all
   views at once (the rig is rigid, so one matrix holds for every view).

Modules, one stage each: :mod:`tracking.features` (1), :mod:`tracking.order`
(2), :mod:`tracking.prediction` (3), :mod:`tracking.lucas_kanade` and
:mod:`tracking.projective` (4), :mod:`tracking.epipolar` (5), :mod:`tracking.stereo` (6),
:mod:`tracking.build` (the :class:`~solver.documents.observations.Observations` value),
:mod:`tracking.tracker` (:func:`track_views`, composing them, and
:class:`IncrementalTracker`, the same for views that arrive one at a time, each
tracked once); :mod:`tracking.options` and
:mod:`tracking.report` (the knobs and the counts); :mod:`tracking.boards`
(known calibration boards found in images, for the target method). Imports
only :mod:`solver` (and numpy, scipy, OpenCV).

A lost track keeps its earlier observations (a solver that needs complete
tracks drops it and says so). :class:`TrackingReport` says how many tracks
survived each stage. A pure function of the images: no file I/O.

Pixels: origin at the centre of the top-left pixel, ``u`` right, ``v`` down
(OpenCV's and docs/observations.md's convention). Poses are passed through
unchanged as ``views[i].tcp_pose`` (``T_base_tcp``, UR ``[x, y, z, rx, ry, rz]``).
"""

from tracking.boards import Board, board_observations, detect
from tracking.epipolar import epipolar_distance, epipolar_inliers
from tracking.lucas_kanade import affine_refine, make_templates, refine_tracks
from tracking.options import TrackingError, TrackingOptions
from tracking.order import nearest_tracked, tracking_order
from tracking.prediction import predict_motion
from tracking.report import TrackingReport, ViewStats
from tracking.tracker import IncrementalTracker, track_views

__all__ = [
    "Board",
    "IncrementalTracker",
    "TrackingError",
    "TrackingOptions",
    "TrackingReport",
    "ViewStats",
    "affine_refine",
    "board_observations",
    "detect",
    "epipolar_distance",
    "epipolar_inliers",
    "make_templates",
    "nearest_tracked",
    "predict_motion",
    "refine_tracks",
    "track_views",
    "tracking_order",
]
