"""Named constants that decide the affine method's verdicts and warnings, with how each was chosen.

Every threshold seed 000's method (:mod:`solver.affine`) compares a diagnostic
against lives here, so that a verdict can always be traced to one number and
the reason it has that value. The stereo method's are in
:mod:`solver.stereo.thresholds`, the refinement's in :mod:`solver.refine.thresholds`.
"""

# ---- affine method (seed 000) ------------------------------------------------

MIN_VIEWS_AFFINE = 3
"""Seed 000, section 3: 12 unknowns, 8 equations per motion, so n >= 3 positions."""

MIN_COMPLETE_TRACKS_AFFINE = 4
"""Four non-coplanar points span the affine frame (seed 000, section 5)."""

PLANAR_SINGULAR_RATIO = 0.09
"""3rd / 2nd singular value of the centred measurement matrix below which the
affine shape is taken as rank 2 (a planar scene). docs/seed_notes.md: real planar
targets with distortion and perspective gave 0.026-0.068; seed 000's 3-D scene
0.14-0.20. 0.09 sits between them with margin on both sides. The ratio also
falls with the rotation angles (depth is seen only through rotation): seed
000's box seen through rotations of 10-15 degrees gives about 0.09 too, so
plans should rotate by 20 degrees or more."""

MIN_ROTATION_DEG = 1.0
"""A motion rotating less than this is treated as a translation when testing
for distinct rotation axes (seed 000, section 4, condition (i))."""

MIN_AXIS_ANGLE_DEG = 3.0
"""Two rotation axes closer than this count as one axis (condition (i)): robot
pose repeatability and noise make smaller spreads indistinguishable from one
axis. Spreads just above it are caught, if still too weak, by the eq. (9)
spectrum test below, which weighs the axis spread with the rotation angles."""

EQ9_SECOND_SMALLEST_MIN = 0.02
"""Eq. (9): the second-smallest singular value of the 6(n-1) x 9 system over
its largest, below which X1 is not fixed up to scale (a second null vector).
A single rotation axis leaves a 3-dimensional null space (the commutant of
R_i). The ratio is geometric: in simulation (rotations of 20-50 degrees) two
axes 4 degrees apart give 0.015, 6 degrees 0.022, 20 degrees 0.077, well-spread
12-view sets 0.1-0.45; noise hardly moves it. The ratio s9/s8 is reported
too but cannot decide: perspective alone raises it to 0.3-0.7 on a pinhole
camera with zero noise."""

EQ9_WEAK_MOTION_WARNING = 0.05
"""Below this (axes about 12 degrees apart for 20-50 degree rotations) the
solution is unique but noise-sensitive: warning `weak_motion_conditioning`.
In simulation at 2 px, 6 degrees of axis spread gave 2-7 degree rotation
errors, against 0.5-1.3 degrees for 45 degrees of spread."""

SCALE_FIXED_POINT_TOL = 0.02
"""Motion-based test for an unobservable scale: if every motion is, within
this fraction of the translations' norm, a pure rotation about an axis through
one common point q (t_i = (I - R_i) q), eq. (10) has rank 3 (docs/seed_notes.md).
Robot pose noise is far below 2 % of a calibration motion's translation."""

NO_TRANSLATION_M = 1.0e-6
"""Motions whose translations together amount to less than this (a micron,
below any robot's repeatability) have no translation: every such motion fixes
the origin, and the fixed-point test must not divide round-off by round-off."""

SCALE_CONDITION_MAX = 1.0e3
"""Condition number (columns scaled to unit norm) of the 2(n-1) x 4 (mu, x1)
system above which the scale is declared unobservable. docs/seed_notes.md: with
noise, an orbit gives condition numbers in the hundreds to thousands; the
jittered 12-view seed 000 set gives about 10-30."""

CAMERA_RANK_MIN = 1.0e-3
"""Verdict `degenerate_camera`: the recovered 2x3 affine camera N = A R_2x3
must have rank 2 (eq. (5) is unique only then); its singular value ratio
below this means one image direction carries no information (a real camera
gives about fy/fx, near 1)."""

WEAK_PERSPECTIVE_MAX_SKEW = 0.05
"""Seed 000, section 5.3: |b/c| below this is 'small compared to the diagonal',
the camera is reported as weak perspective; above it, paraperspective."""

OUTLIER_RESIDUAL_FACTOR = 5.0
"""A track whose RMS residual to the rank-3 affine fit exceeds this many times
the median track residual is excluded as a mismatch (the median is robust to
up to half the tracks being bad)."""

OUTLIER_MIN_RESIDUAL_PX = 2.0
"""... and exceeds this absolute floor, so that an exact or nearly exact set
never loses tracks to round-off."""

OUTLIER_MAX_ITERATIONS = 6
"""Refit-and-reclassify rounds of the track outlier rejection."""

PERSPECTIVE_RESIDUAL_RATIO = 1.5
"""Warning `perspective_effects`, for either of two residual ratios: the
Euclidean affine model's RMS over the free factorization's (pixel noise alone:
1.07-1.09 in simulation; a 1500 px pinhole camera on seed 000's scene: 3-50),
and the rank-3 over the rank-6 per-entry residual of the factorization (noise
alone 1.04-1.06). Below EXACT_RESIDUAL_PX no warning is given."""

EXACT_RESIDUAL_PX = 1.0e-6
"""Residuals below this are round-off: the data fit the model exactly."""
