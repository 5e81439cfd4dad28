"""The planner's named constants: what a plan must clear, and by how much.

The solvers' thresholds (:mod:`solver.affine.thresholds`, :mod:`solver.stereo.thresholds`)
decide when data are refused; a plan must clear them with a margin, so that
pose noise, perspective and pixel noise on the real cell do not push it back
under. Every planner requirement is written here as a solver threshold times
a margin, or, where the solver has no counterpart (visibility, travel), with
the line that says how it was chosen. Angles in degrees, lengths in metres,
image quantities in pixels or fractions of the image.
"""

from __future__ import annotations

from solver.affine import thresholds as th
from solver.stereo import thresholds as sth

# ---- uniqueness (seed 000, section 4) ------------------------------------------

AXIS_ANGLE_MARGIN = 5.0
"""Condition (i): a plan's widest angle between two rotation axes must be this
many times the solver's :data:`solver.affine.thresholds.MIN_AXIS_ANGLE_DEG`."""

MIN_AXIS_ANGLE_DEG = AXIS_ANGLE_MARGIN * th.MIN_AXIS_ANGLE_DEG
"""15 degrees with the solver's 3, a little above the ~12 degrees of axis spread at
which the solver starts warning of weak motion (thresholds.py,
``EQ9_WEAK_MOTION_WARNING``); the planner's own designs spread axes over 60-90."""

EQ9_MARGIN = 2.0
"""The noise-free eq. (9) spectrum ``s8/s1`` of a plan must be this many times
the solver's weak-motion warning level :data:`solver.affine.thresholds.EQ9_WEAK_MOTION_WARNING`."""

MIN_EQ9_SECOND_SMALLEST = EQ9_MARGIN * th.EQ9_WEAK_MOTION_WARNING
"""0.1: the planner's 30-degree designs give 0.17-0.26 (3 views) to 0.35-0.45 (6 and
more); seed 000's jittered 12-view set 0.1-0.45 (thresholds.py)."""

FIXED_POINT_MARGIN = 2.0
"""Scale: the motions' common-fixed-point residual must be this many times the
solver's :data:`solver.affine.thresholds.SCALE_FIXED_POINT_TOL` (the solver refuses
below it even when eq. (10) is well conditioned)."""

MIN_FIXED_POINT_RESIDUAL = FIXED_POINT_MARGIN * th.SCALE_FIXED_POINT_TOL
"""0.04 of the translations' norm: a look-at orbit gives 0 (to round-off)."""

EQ10_CONDITION_MARGIN = 5.0
"""Scale: the noise-free eq. (10) condition number of a plan must be this many
times below the solver's :data:`solver.affine.thresholds.SCALE_CONDITION_MAX`."""

MAX_EQ10_CONDITION = th.SCALE_CONDITION_MAX / EQ10_CONDITION_MARGIN
"""200: the planner's designs give 30-150. The condition number catches what the
fixed-point test cannot: views that keep the scene centre on one image point
(look-at views, whatever their distances and rolls) leave eq. (10)'s
right-hand side zero and the system singular (condition ~1e15 in simulation)."""

# ---- stereo (seed 001) ---------------------------------------------------------

STEREO_ROTATION_MARGIN = 3.0
"""Each stereo motion must rotate by this many times the stereo solver's
:data:`solver.stereo.thresholds.MIN_ROTATION_DEG`."""

MIN_STEREO_ROTATION_DEG = STEREO_ROTATION_MARGIN * sth.MIN_ROTATION_DEG
"""9 degrees (docs/seed_notes.md: under ~3 degrees is useless with noise)."""

STEREO_AXIS_PLANE_MARGIN = 3.0
"""Each stereo motion's axis (camera frame) must be this many times the stereo
solver's :data:`solver.stereo.thresholds.MIN_AXIS_PLANE_DEG` away from the
camera's x-z and y-z planes (eq. (22) is 0/0 in them)."""

MIN_STEREO_AXIS_PLANE_DEG = STEREO_AXIS_PLANE_MARGIN * sth.MIN_AXIS_PLANE_DEG
"""15 degrees: pan (axis = camera y), tilt (x) and roll (z) are all in a plane."""

MIN_STEREO_SCREW_RATIO = 0.1
"""A stereo view pair is planar (eq. (22) rejects it) when the third over the
first singular value of ``H - I`` of its Euclidean motion, in a frame centred
on the scene with unit scene radius, is below this. The solver measures the
same rank on its projective reconstruction in another frame
(:data:`solver.stereo.thresholds.PLANAR_MOTION_RATIO`), so the two numbers do not
compare directly: on 4 planned stereo sets simulated at 0.5-1 px, every pair
with 0 here was classified planar by the solver, every pair at 0.13 or more
general."""

STEREO_ROLL_DEG = 15.0
"""Roll of the stereo designs (alternating in sign): neighbouring views of the design
differ by a 21-degree diagonal tilt step and twice this roll, an axis ~22 degrees
clear of the camera planes (first order), above :data:`MIN_STEREO_AXIS_PLANE_DEG`."""

STEREO_DEPTH_STEP = 0.06
"""Stereo designs alternate the scene distance by this fraction up and down:
look-at views at one distance differ by rotations about the scene centre, all
planar motions; +-6 % at 50 cm gives a few centimetres of screw pitch, far
above :data:`MIN_STEREO_SCREW_RATIO` for a 5 cm scene."""

STEREO_SHIFT_PX = 60.0
"""Image shift of the scene centre in the stereo designs, in a direction turning
from view to view: with the tilt axes in the image plane it gives pairs of
views a screw pitch of ~3 cm at 50 cm (60 px at 880 px focal length); the pinhole
model of seed 001 has no affine bias to lose by it."""

MIN_STEREO_GOOD_MOTIONS = 2
"""The stereo method combines motions (view pairs) by a median and rejects 14-56 %
of single noisy motions (docs/seed_notes.md): fewer than two good pairs is refused."""

# ---- the planner's designs -------------------------------------------------------

MAX_TILT_DEG = 30.0
"""How far a planned view's direction to the scene turns from the start's. In
simulation (1100 px, 5 cm scene at 50 cm, 0.5 px) the rotation error falls from
0.32 (10 degrees) to 0.11 (30 degrees); beyond ~30-40 degrees of viewpoint
change feature descriptors stop matching reliably (seed 000 used a 25-degree
cone)."""

MAX_ROLL_DEG = 30.0
"""Roll about the line of sight added to the tilt: it tilts the rotation axes
out of the image plane (rotation error 0.108 -> 0.082 deg at 30 degrees of tilt,
simulation), and rotation-invariant descriptors do not mind it. More would help the
refinement's rotation (its bound falls from 0.047 to 0.035 deg at 45 degrees on the
simulated cell, planner/bound.py), but the tracker is not measured beyond this."""

AFFINE_DEPTH_STEP = 0.1
"""The best affine designs are also tried with the scene distance alternating by this
fraction up and down: on the simulated cell (8 views, the bound at the tracker's noise)
it brings the camera centre's 1-sigma from 0.35 to 0.12 mm and fx's from 0.068 to
0.047 % for 0.27 deg of affine bias (0.21 without), inside :data:`MAX_DEPTH_VARIATION`;
the planner keeps whichever scores better (planner/bound.py)."""

DEPTH_VARIANTS_TRIED = 4
"""How many of the best affine designs are tried with :data:`AFFINE_DEPTH_STEP` too:
each costs a design's feasibility walk (the planner's main cost, ~30 ms for 8 views);
the designs' scores differ by a few per cent, the depth steps' by up to 3x in the
camera centre."""

TILT_FALLBACKS = (1.0, 0.75, 0.5, 0.35)
"""Fractions of the tilt tried, in turn, for a view out of reach or out of view."""

AZIMUTH_FALLBACKS_DEG = (0.0, 20.0, -20.0, 40.0, -40.0, 70.0, -70.0)
"""... and turns of its azimuth about the line of sight."""

FAR_AZIMUTH_FALLBACKS_DEG = (105.0, -105.0, 140.0, -140.0, 180.0)
"""Turns of the azimuth round to the far side, tried at every tilt of
:data:`TILT_FALLBACKS` when the nearer turns fail at all of them: a start next to
the workspace box's wall, or with a joint a few degrees from its +-360 degree
limit (the base, where the start's joints nearest
:data:`~planner.kinematics.HOME_JOINTS` can put it), has feasible views on one
side of the scene only (seen with 90-120 degrees of azimuth left, ur3e and ur10e)."""

SHIFT_STEPS_PX = (10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0, 80.0)
"""Image shifts of the scene centre (px, planned views against the start) tried,
smallest first, until eq. (10) and the fixed-point test clear their margins.
A shift is what makes the scale (and the sign of eq. (10)'s ``mu``, hence the
hand-eye rotation) observable, and what costs the affine bias on a real
camera: in simulation (one shift for all views) the bias about doubled from
20 to 40 px (0.4-0.7 to 1.0-1.2 degrees); the smallest shift that clears the
margins is taken (20-30 px for 30-degree designs)."""

SHIFT_DIRECTIONS = 8
"""Image directions of the shift tried (equally spaced); the one whose plan the
refinement's bound scores best is kept, of those with a predicted perspective bias
under :data:`MARGINAL_BIAS_DEG` if any (the bias varied 4x with direction)."""

SCORE_SHIFT_PX = 25.0
"""The provisional image shift (along the start image's x) with which candidate affine
designs are scored before their own shift is chosen: the shift the planner's 30-degree
designs usually take (:data:`SHIFT_STEPS_PX`)."""

# ---- visibility and the affine model ---------------------------------------------

IMAGE_MARGIN_FRACTION = 0.05
"""The scene's disc must stay this fraction of the image's smaller side inside
the image border (feature detectors ignore a border; lens distortion grows there)."""

MAX_CENTRE_OFFSET_FRACTION = 0.15
"""Reason ``off_centre`` (marginal) when the scene centre's image is farther
than this fraction of the smaller image side from the image centre: the affine
model's bias on a real camera is about the angle between the optical axis and
the ray to the scene (docs/seed_notes.md), ~7 degrees at 15 % with the default lens."""

MIN_SCENE_FRACTION = 0.05
"""Reason ``scene_small`` (marginal) when the scene's image diameter is below this
fraction of the smaller image side: few features, poor conditioning."""

MAX_RELIEF_RATIO = 0.25
"""Verdict ``depth_out_of_range`` (affine method) when the scene radius exceeds
this fraction of its distance in some view: perspective then dominates (at 0.25
the near and far sides of the scene differ by 67 % in magnification)."""

FAIR_RELIEF_RATIO = 0.12
"""Reason (marginal) above this relief ratio: seed 000's 5x4x4 cm box at 50 cm
has 0.075 and already costs ~2.7 degrees of affine bias (docs/seed_notes.md)."""

MAX_DEPTH_VARIATION = 0.15
"""Reason (marginal) when a view's scene distance differs from the start's by
more than this fraction: the affine camera is one fixed projection, so its
magnification must not change much between views."""

MARGINAL_BIAS_DEG = 2.0
"""Reason ``perspective_bias`` (marginal) when the predicted affine bias on a
pinhole camera of the stated field of view exceeds this (the perspective
refinement removes it; the closed form alone does not)."""

# ---- motion ---------------------------------------------------------------------

MAX_MOTION_TIME_S = 300.0
"""Reason ``slow`` (marginal) when the speed caps make the routine's motion take
longer than this (5 minutes: a calibration should not hold a cell longer)."""

MAX_ORDER_REPAIRS = 6
"""Orderings tried when a straight-line move of the shortest one is infeasible."""

MAX_ORDER_SEARCH_STEPS = 20_000
"""Steps of the depth-first search for an order of feasible moves when the repairs fail
(each step tries one move, checked once per design and cached): a 60-view plan has
3540 moves; the bound only stops a search lost among dead ends on a sparse set of
feasible moves."""

MOVE_END_TOLERANCE_RAD = 1e-6
"""A checked straight move must end on the joints reached continuously from the start
to within this (rad): inverse kinematics reproduces a solution to ~1e-9, a move that
ends on another solution differs by a large fraction of a turn."""

# ---- prediction ---------------------------------------------------------------------

PREDICTION_TRACKS = 100
"""Tracks assumed in the predicted accuracy (the error scales as 1/sqrt(tracks))."""

PREDICTION_TRIALS = 40
"""Monte Carlo trials of the predicted accuracy: the median of 40 trials is within
~15 % of the true median (its relative standard error ~1.25/sqrt(40))."""

# ---- the refinement's bound (planner/bound.py) ----------------------------------------
# The tracked scene the bound assumes (planner.scene.image_scene), measured on the
# simulated cell with the routine's tracker as it is since issue 13 (the central 90 % of
# the image tracked, service/routine.py ``SCENE_ROI_FRACTION``): sim_backend's UR5e and
# camera, 8 planned views, seeds 0-19, bench/planner_accuracy.py's second table.

BOUND_TRACKS = 291
"""Tracks the tracker keeps of the start image: 291 (mean of the 20 seeds; 296 at 5 views,
301 at 12). The bound observes each where it stays inside the image (89 % of the views
of an 8-view plan); the tracker keeps each in 78 % of them (it also loses tracks to
the relief's occlusions and facet edges, which the bound does not model). Before the
routine tracked the whole image: 63 full tracks."""

TRACKED_IMAGE_FRACTION = 0.89
"""Share of the start image's width and height the tracked points cover, as the width of
the uniform distribution of the same spread (``sqrt(12)`` times the standard deviation
of their first-view pixels over the image's width and height, averaged): 0.89 (0.88-0.89
at 5, 8, 12 views) of the 0.9 tracked; the features spread evenly over the region."""

TRACKED_RELIEF = 0.30
"""Height of the tracked points above the simulated table, in scene radii, as the width
of the uniform distribution of the same spread: 1.5 cm for the 5 cm ball (0.32 at 5
views, 0.37 at 12); the highest tracked point stands 0.56 radii (2.8 cm) above it. Most
tracks lie on the table, a few on the blocks and the pyramid."""

BOUND_DISTORTION = "full"
"""The lens distortion the bound estimates with the rest (solver.refine's
``DISTORTION_MODELS``: k1, k2, p1, p2): what the routine's distortion ``auto`` picks on
the simulated cell over the whole image (``full`` on 19 of 20 seeds, ``full_k3`` on
one; service/routine.py, ``SCENE_ROI_FRACTION``)."""

BOUND_STEREO_BASELINE_M = 0.075
"""The stereo pair's baseline the bound assumes for a stereo plan (the right camera this
far along the left one's x axis, of the same nominal camera): an OAK-D's 7.5 cm, the
simulated stereo camera's (sim_backend/camera.py, ``BASELINE_M``); a plan request
states no baseline."""

DEFAULT_ACCURACY = (0.1, 1.0, 0.2)
"""What a plan is designed for when the request states no accuracy: rotation (deg),
camera centre (mm) and fx (%), the worst of the bound's figures over these made small.
Issue 13's example request (0.1 deg, 1 mm, 0.2 %); at the simulated cell's tracker noise
an 8-view plan reaches 1/30 to 1/100 of each (the rotation the furthest, at 0.004 deg), and
3 views, the fewest a plan may have, reach it."""


ACCURACY_TIE_WEIGHT = 0.1
"""Designs are ranked by the worst of the bound's figures over the goal plus this times
their mean: of designs equal in the worst figure (the rotation, on the simulated cell,
whatever the distances) the one better in the others wins."""

ACCURACY_VIEWS_EXPONENT = 2.5
"""The fewest-views search estimates the count that reaches a goal as ``n r^2.5`` from a
plan of ``n`` views whose worst figure is ``r`` times its goal: the planner's bound
falls as ``n^-0.4`` (simulated cell: 8 views 1.61x a goal, 21 views 1.07x, 25 views
1.00x), a little slower than the ``n^-0.5`` of more observations of one geometry, the
views of a larger plan being less spread (fallbacks, azimuths closer)."""

MAX_ACCURACY_PLANS = 8
"""Plans tried (view counts) in the search for the fewest views that reach an accuracy:
the estimate of :data:`ACCURACY_VIEWS_EXPONENT` lands within a view or two of the
answer, so the bracket and bisection end in 3-5 plans (a 60-view plan takes 3-4 s)."""
