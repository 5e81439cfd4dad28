"""Named constants of the stereo-rig method (seed 001), with how each was chosen.

The stereo counterpart of :mod:`solver.affine.thresholds`: every number that decides
a verdict, a rejected motion or an excluded match in :mod:`solver.stereo.epipolar`,
:mod:`solver.stereo.collineation` and :mod:`solver.stereo.method` lives here.
"""

# ---- epipolar geometry -------------------------------------------------------

MIN_MATCHES_F = 8
"""The normalised 8-point algorithm needs 8 left/right matches."""

RANSAC_MAX_OUTLIER_FRACTION = 0.4
"""Share of mismatched stereo pairs the robust F estimate is sized for: the number of
8-point samples drawn gives a 99.9 % chance of one clean sample at this share. LMedS
scoring itself breaks down at 50 %."""

RANSAC_CONFIDENCE = 0.999
"""Probability of drawing at least one outlier-free sample (see above)."""

RANSAC_MAX_SAMPLES = 2000
"""Cap on the number of samples whatever the outlier fraction (time bound)."""

F_INLIER_SIGMAS = 3.0
"""A stereo pair is an inlier of F when its Sampson distance is below this many robust
standard deviations (1.4826 x the median, the LMedS scale estimate). 3 sigma keeps
99.7 % of Gaussian-noise pairs."""

F_INLIER_FLOOR_PX = 1.0e-3
"""... or below this absolute floor, so that exact data (Sampson distances ~1e-10 px)
never lose pairs to a robust scale of zero; far below any detector's precision."""

PLANAR_MATCHES_RATIO = 1.0e-6
"""Second-smallest over largest singular value of the normalised 8-point system below
which the matches do not fix F (coplanar points give a 3-dimensional null space).
Exact non-planar data give ~1e-2..1e-1; coplanar exact data ~1e-16; 1e-6 separates
them and noise lifts both."""

# ---- collineation between two projective reconstructions -------------------

MIN_POINTS_COLLINEATION = 5
"""A 4x4 collineation has 15 degrees of freedom, 3 equations per point: 5 points."""

MIN_POINTS_ROBUST_COLLINEATION = 8
"""Below this many points the collineation is fitted without outlier rejection
(no redundancy to tell a mismatch from noise)."""

H_OUTLIER_FACTOR = 5.0
"""A point whose symmetric transfer residual exceeds this many times the median
residual is a tracking mismatch (the median is robust to up to half the points being
bad; Gaussian noise alone stays below ~3x the median)."""

H_SUSPECT_FACTOR = 4.5
"""The least-squares fit over all points is suspected of mismatches (and the sampling
run) when one residual exceeds this many times the median. Simulated (40 points,
0.3-2 px, no mismatches): the largest residual is 2.5x the median (median), 3.2x (90th
percentile), 3.9x (99th); motions with 3 of 40 tracks mismatched: 6.7x (75th percentile)
to several hundred times."""

H_OUTLIER_FLOOR_PX = 1.0e-3
"""... and exceeds this absolute floor (pixels): far below any detector's precision,
far above the round-off of exact data (~1e-10 px), so exact data lose no points."""

H_SAMPLES = 60
"""Minimal 5-point samples drawn when mismatches are suspected: a 99.9 % chance of one
clean sample with 35 % of the points mismatched (0.65^5 = 0.116, 1 - 0.884^60)."""

H_OUTLIER_ITERATIONS = 3
"""Refit-and-reclassify rounds after the sampling."""

COLLINEATION_GAP_MAX = 0.6
"""Smallest over second-smallest singular value of the collineation's linear system
above which the points do not determine H12 (reason ``planar_points``): coplanar points
leave a 5-dimensional null space (H + v pi^T), so the second-smallest singular value is
noise too. Simulated (40 points): a plane gives 0.53-0.63 at the 5th percentile and
~0.8 at the median at any noise; the 0.7 x 0.45 x 0.45 m box gives 95th percentiles of
0.08 at 0.3 px, 0.29 at 1 px and 0.55 at 2 px on a 7.5 cm baseline (0.22 at 2 px on
20 cm): beyond 0.6 the scene's relief is lost in the noise. Exact coplanar data are
caught by ``DEGENERATE_RELATIVE`` on the second-smallest value itself."""


# ---- motions -----------------------------------------------------------------

MIN_ROTATION_DEG = 3.0
"""docs/seed_notes.md: rotations under ~3 degrees are exact without noise and useless with
it (the rotation-plane eigenvectors of H12 are not separated from the noise)."""

PLANAR_MOTION_RATIO = 0.08
"""Motion type: a motion is planar (geometric multiplicity 2 of the eigenvalue 1,
seed 001 section 4) when the third singular value of H12 - I over the first, in the
rho-decorrelated frame (:func:`solver.stereo.collineation.rho_decorrelation`), is below this.
Simulated (1 m scene, 40 points, 5 views): planar motions give 1e-16 exact, a 95th
percentile of 0.07 at 1 px on a 7.5 cm baseline (0.15 at 2 px, 0.05 at 2 px on 20 cm);
general screws with 8-20 cm of translation along the axis give a 5th percentile of
0.10-0.13 at any noise. Near the threshold a motion is close to planar either way."""

EIGENVECTOR_GAP_MAX = 0.35
"""Ill-conditioned H12 (section 7): the fixed-point eigenvector(s) of H12 are not
isolated when the smallest singular value of H12 - I that should be zero, over the
smallest that should not be (general: s4/s3, planar: s3/s2; rho-decorrelated frame),
exceeds this. Simulated at 1 px on 7.5 cm: median 0.02 (general) and 0.08 (planar),
95th percentiles 0.08 and 0.36; per-motion errors grow by about 1.5-2x in the top
fifth; at 0.35 only the worst few percent are rejected."""

TRACE_TOLERANCE = 0.05
"""Normalised H12 must have trace 2 + 2 cos(theta) in [0, 4] (section 3); beyond this
margin it is not similar to a rigid displacement."""

EIGENVALUE_MODULUS_TOLERANCE = 0.3
"""Normalised H12 is similar to a rigid motion only if all its eigenvalues have modulus 1
(section 3). A rig whose baseline changed by a factor s between the views (not rigid)
makes H12 similar to a similarity: moduli s^(1/4) and s^(-3/4), a deviation of 0.56 for
s = 3 and 1.28 for s = 1/3. Noise splits the double eigenvalue 1 (simulated, 99th
percentiles): 0.20 at 1 px and 0.37 at 2 px on 7.5 cm, 0.19 at 2 px on 20 cm; the
per-motion error grows only mildly with it, so the bound is set for gross violations."""

MIN_AXIS_PLANE_DEG = 5.0
"""Eq. (22) is 0/0 when the rotation axis lies in the camera's x-z or y-z plane
(docs/seed_notes.md); motions whose axis is within this angle of one are rejected (and,
for eq. (25), an axis within this angle of the optical axis)."""

DEGENERATE_RELATIVE = 1.0e-9
"""A closed-form numerator and denominator both this small relative to their scale is
the exact 0/0 of a degenerate axis."""

# ---- combination ---------------------------------------------------------------

MIN_VIEWS_STEREO = 2
"""One motion needs two views."""
