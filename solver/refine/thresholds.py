"""Named constants of the perspective refinement, the initialisation and the target method.

The counterpart of :mod:`solver.affine.thresholds` for :mod:`solver.refine`
(its initialisation :mod:`solver.refine.initialise` included) and :mod:`solver.target`.
Each constant says how it was chosen.
"""

# ---- optimiser ---------------------------------------------------------------

LSMR_TOL = 1.0e-12
"""(``engine="scipy"`` only.) ``atol`` and ``btol`` of scipy's ``lsmr``
sub-solver. docs/seed_notes.md: the
default (1e-6) stops ~5 % of the error short of the minimum; 1e-12 does not
move when tightened further (tests/test_refine.py checks it)."""

STEP_TOL = 1.0e-12
"""``ftol``, ``xtol`` and ``gtol`` of the linear-loss stages: zero-noise problems
reach the truth to ~1e-10 with it (1e-10 stopped a zero-noise box-target fit at
5e-9 degrees on ``xtol``); on noisy data ``ftol`` stops it first, at the same
evaluation count as scipy's 1e-8 plus 0-1."""

ROBUST_STEP_TOL = 1.0e-8
"""The same tolerances for the robust stage, scipy's default: it re-weights the
problem at every step, so convergence there is slower, and 1e-10 cost 100+
evaluations (with the piecewise Huber loss) for a change in the cost of 1e-7 of
itself (parameters moving by <1 % of their 1-sigma). The final linear fit on
the inliers polishes to STEP_TOL anyway."""

LM_INITIAL_DAMPING = 1.0e-4
"""Levenberg-Marquardt's starting damping ``lambda``, relative to the diagonal
of ``J^T J`` (Marquardt's scaling; :mod:`solver.refine.schur`): Ceres' default
(an initial trust region of 1e4). From the closed forms the first steps are
then nearly Gauss-Newton, and the damping adapts by Nielsen's rule."""

LM_MIN_DAMPING_FACTOR = 0.1
LM_MIN_DIAGONAL = 1.0e-6
"""Floor of a diagonal entry of ``J^T J`` in the damping (Ceres' ``min_lm_diagonal``),
so that an unknown without information still gets a damped, finite step."""

EXACT_SOLVER_MAX_PARAMS = 200
"""(``engine="scipy"`` only: the Schur solver's steps are always exact.)
Up to this many unknowns (and EXACT_SOLVER_MAX_ENTRIES Jacobian entries) the
linear-loss stages take exact steps (MINPACK's Levenberg-Marquardt, ``lm``)
instead of lsmr's: a known target leaves 20-30 unknowns plus 6 per view for
robot-pose corrections, and there lsmr's inexact steps crawl (the
robot_cal_tools set with pose corrections: 200 evaluations without
converging, against 10 exact ones). ``lm`` rather than trf's ``exact``: the
latter's SVD runs in threaded LAPACK, 100x slower on a loaded 2-core machine
(2 s against 20 ms for 3000 x 116). The seed-000 scene's 412 unknowns stay
with lsmr (~0.1 s)."""

EXACT_SOLVER_MAX_ENTRIES = 600_000
"""... a dense Jacobian of at most ~5 MB."""

MAX_EVALUATIONS = 200
"""Function evaluations per stage. From the closed forms the refinement
needs 6-30 (docs/seed_notes.md: ~6); a stage that uses all 200 has not converged."""

ROBUST_LOSS = "soft_l1"
"""The robust stage's loss: Huber's in its smooth form (pseudo-Huber,
``rho(z) = 2 (sqrt(1 + z) - 1)``, scipy's ``soft_l1``): quadratic for small
residuals, linear for large ones like Huber's. scipy's piecewise ``huber`` has
a second derivative that jumps at ``f_scale``, and its trust-region scaling
then converges linearly: 110-140 evaluations on the robot_cal_tools set
against 5 for ``soft_l1`` from the same linear-loss minimum."""

IRLS_MAX_ROUNDS = 10
"""(``engine="scipy"`` only.)
Re-weighting rounds of the robust stage on small problems (known target):
the weights settle to IRLS_WEIGHT_TOL in 3-6 rounds on the robot_cal_tools set
and on simulated mismatches."""

IRLS_WEIGHT_TOL = 1.0e-4
"""Largest change of a weight between rounds at which the re-weighting stops."""

HUBER_SCALE_SIGMAS = 3.0
"""Huber's ``f_scale`` in units of the robust (MAD) pixel-noise estimate of
the linear-loss fit: residuals of Gaussian noise stay in the quadratic zone
(99.7 %), so the robust stage costs no efficiency; mismatches are down-weighted."""

HUBER_MIN_SCALE_PX = 0.5
"""Floor of Huber's ``f_scale``: on exact or nearly exact data the MAD is
~0 and the loss would turn into L1; half a pixel is below any real noise."""

OUTLIER_SIGMAS = 5.0
"""An observation whose residual after the robust stage exceeds this many
robust sigmas is a mismatch: excluded from the final linear fit and listed.
Gaussian noise passes 5 sigma once in ~1.7 million observations."""

OUTLIER_MIN_PX = 2.0
"""... and exceeds this absolute floor, so that exact data never loses
observations to round-off (the same floor as the affine method's)."""

MAX_MEDIAN_RESIDUAL_PX = 5.0
"""Verdict ``not_converged`` when the median reprojection error (px) at the
end is above this: pixel noise of detected points is 0.1-2 px, a wrong local
minimum leaves tens of pixels (3-view simulations)."""

INFORMATION_CONDITION_MAX = 1.0e12
"""Condition number of the (column-normalised) reduced information matrix
above which a parameter is not determined by the data: verdict
``degenerate_motion`` with the weakest direction in the diagnostics. Well-posed
seed-000 scenes give 1e3-1e6; a pure-translation set gives > 1e14."""

POINT_BLOCK_CONDITION_MAX = 1.0e10
"""Condition number of a scene point's 3x3 information block above which the
point is undetermined (pseudo-inverse in the Schur complement, infinite
sigma). Measured: seed 000 scenes with a pinhole camera at 0.5 px give 14-40
(12x132 and 5x24); a point 100x farther than the views' baseline has about
(depth / baseline)^2 = 1e4; fits driven off by a 0.47 m robot pose error
give 1e6-1e18 (their points at hundreds of metres). 1e10 leaves five decades
above any real geometry and keeps the inverse accurate to ~6 digits."""

MIN_VIEWS_REFINE = 3
"""Views needed: with two views a known-motion bundle adjustment is barely
determined; seed 000 needs three as well."""

MIN_VIEWS_PER_POINT = 2
"""A scene point seen in fewer views carries no information on the camera."""

MIN_POINTS_REFINE = 6
"""Scene points needed (each seen in >= 2 views): the camera has 10-15
unknowns, each point adds 3 unknowns and >= 4 equations."""

DISTORTION_AUTO_CANDIDATES = ("none", "full", "full_k3")
"""The distortion models ``auto`` fits, each from the previous one's answer, and
chooses among by BIC: no distortion, OpenCV's k1, k2, p1, p2, and with k3
(the robot_cal_tools lens needs it: OpenCV's own calibration gives k3 ~0.5)."""

DISTORTION_BIC_MARGIN = 0.0
"""Distortion ``auto``: the model with distortion is chosen when its Bayesian
information criterion (m log(RSS/m) + p log m) is lower by more than this.
BIC's own penalty (log m per parameter, ~8 per coefficient here) keeps a
distortion-free simulation at no distortion in >99 % of trials."""

EXACT_RSS_FLOOR_PX = 1.0e-6
"""RMS (px) below which residuals are round-off: the BIC compares models with
their RSS floored at this, so two exact fits pick the simpler model."""

# ---- robot pose corrections ----------------------------------------------------

ROBOT_POSE_SIGMA_DEG = 0.05
"""Default prior on each view's robot orientation error (1 sigma, degrees):
UR e-series repeatability is +-0.03 mm, but the reported pose of a loaded arm
differs from the true flange pose by its kinematic model error, a few
hundredths of a degree (UR's own calibration reports)."""

ROBOT_POSE_SIGMA_MM = 0.5
"""Default prior on each view's robot position error (1 sigma, mm), the
same reasoning: absolute accuracy of an uncalibrated UR arm is ~0.5-1 mm."""

DISTORTION_OBSERVABLE_COVERAGE = 0.5
"""Below this reach of the points (largest distance from the image centre over the
half-diagonal), no distortion in the model is reported as not observable
(``distortion_unobservable``) rather than measured: radial distortion grows with the
cube of the radius, so a lens with 4 px at the corners (the simulated OAK's) moves
points at half the half-diagonal by 0.5 px, of the order of the trackers' noise,
and by 0.02 px at the simulated cell's 0.18 (issue 13: ``auto`` chose ``none`` on
every routine and ``full`` gave k2 = 1.4)."""

POSE_PRIOR_ITERATIONS = 6
POSE_PRIOR_TOLERANCE = 0.1
"""Variance-component estimation of the robot-pose prior's width
(solver.refine.pose_prior): at most this many estimates, stopping when neither width
changes by more than 10 % (well inside the estimate's own scatter: a group of
6 x 3 pseudo-observations estimates its width to about 1 / sqrt(2 r) ~ 17 %)."""

POSE_PRIOR_UPDATE_EVALUATIONS = 3
"""Evaluations of the fit's update between two variance-component estimates
(solver.refine.pose_prior): the start and two Levenberg-Marquardt steps. From the
previous widths' minimum a change of the prior's weights moves the minimum by a
Gauss-Newton step or two (the problem is nearly linear there); the widths and the
fit then converge together, and one converged fit at the final widths follows
(bench/refine_speed.py: the estimation's evaluations 39 -> 12 at 30x476, 54 -> 24 at
12x132)."""

POSE_PRIOR_RESOLVED_FRACTION = 0.1
"""A correction group's share of its redundancy (``r_k / n_k``) below which the data
do not resolve pose errors of the estimated width: for a width ``s`` and the data's
information ``d`` about a correction ``r_k / n_k = d s^2 / (1 + d s^2)``, so 0.1 is
a width of a third of the data's own 1-sigma of the corrections. Below it in both
groups the poses are as good as exact for these data and the fit takes them so (on
exact poses the estimator otherwise creeps towards zero without reaching it, and a
width near the data's resolution still costs ~10 % in accuracy). Measured on seed
000's synthetic scenes (12 views, 132 points, 0.5 px): with exact poses the share
falls 0.5 -> 0.2 -> 0.03 over three iterations; with UR-level errors (0.05 deg,
0.5 mm) it stays at 0.2-0.5 and the width at the true one."""

POSE_PRIOR_ABOVE_FACTOR = 1.5
"""A width estimated this many times over the arm's specification (the default
prior) gives the ``robot_pose_error_above_prior`` warning: the estimate scatters by
~20 % on a 12-view set (0.04-0.06 deg for UR-level errors of 0.05 deg on seed 000's
scenes), so 1.5 is beyond its scatter; the robot_cal_tools set's poses give 4x."""

PRIOR_PIXEL_SIGMA_FLOOR = 0.05
"""Floor (px) of the pixel noise that weighs the pose prior against the image
residuals. On exact data the measured noise is ~0 and the prior would vanish,
leaving the common part of the corrections (which is a hand-eye change) free;
0.05 px is below any real detector's noise (0.1-0.3 px for dots and corners)."""

# ---- initialisation (initialise.py) -----------------------------------------

NOMINAL_FOCAL_GRID = (0.5, 0.7, 0.9, 1.1, 1.4, 1.8, 2.4, 3.2)
"""Focal lengths tried by the general initialisation, in units of the image
width: lenses from ~100 degrees (0.5 w) down to ~18 degrees field of view
(3.2 w) horizontally; neighbouring values are 30 % apart, well inside the
refinement's basin of convergence (docs/seed_notes.md: a factor of 3 in the
assumed depth still converges)."""

PLANAR_HOMOGRAPHY_RMS_FRACTION = 0.002
"""A view pair whose homography transfer RMS is below this fraction of the
image diagonal is taken as a plane (homography decomposition rather than an
essential matrix): ~2 px on a 1280 x 960 image, well above detection noise,
far below the parallax of a 3-D scene seen from a few degrees apart."""

MIN_PAIR_ROTATION_DEG = 3.0
"""A view pair must rotate at least this much to enter the rotation-only
hand-eye solve (docs/seed_notes.md: rotations under ~3 degrees are useless with noise)."""

MIN_VIEW_SPREAD_PX = 2.0
"""A view whose points all lie within this RMS distance (px) of their centroid
is collapsed (a tracker fault: every point reported at one pixel) and is
excluded: 2 px is the top of detection noise (0.1-2 px), while a real view of
a scene spreads its points over tens to hundreds of pixels (seed 000's 5 cm
box at 50 cm: ~100 px)."""

MAX_INIT_RMS_PX = 50.0
"""The best initialisation must reproject to better than this (px) with its
nominal camera; otherwise the initialisation reports ``not_converged``."""

# ---- target method (solver/target.py) ---------------------------------------------

MIN_TARGET_POINTS_PER_VIEW = 6
"""Known-target points a view needs for its own pose (PnP): six is the
minimum of the DLT-based initialisation OpenCV uses for a non-planar target."""

# ---- result document ---------------------------------------------------------------

MAX_REPORTED_RESIDUALS = 20000
"""Residual vectors carried in the result for the report: every observation up
to this many, every n-th beyond (a 50 x 2000 problem would otherwise add
~10 MB of JSON). Per-view RMS always uses every observation."""
