"""The per-frame measurement of ``P2A`` (paper 001, section 4) and the batch over frames.

One frame (:func:`measure_frame`):

1. ROI prediction from the commanded poses (:mod:`dockpose.vision.roi`, eq. 6-11);
2. seed lines of each petal's side edges: by default each bar is tracked near
   its line predicted from the commanded poses (:mod:`dockpose.vision.track`,
   one compiled kernel for the frame; ``MeasureParams.seed``); a petal not found
   that way takes the paper's path: per ROI median filter, Canny, standard Hough
   (:mod:`dockpose.vision.lines`); to keep the cost independent of the ROI size
   these run on the ROI reduced by an integer factor s (every s-th pixel) such
   that its side is at most ``params.work_side_px`` and the bar stays at least
   ``params.min_bar_work_px`` wide: the Hough lines only seed the sub-pixel fit,
   which uses the full resolution ROI;
3. correspondence of the lines to the petal sides by predicted angular ranges
   (:mod:`dockpose.vision.correspond`, sec. 4.2.1), sub-pixel refinement of each
   edge, centre lines (eq. 13) and vertices (eq. 15-16,
   :mod:`dockpose.vision.vertices`), in ideal (undistorted) pixels;
4. PnP per mechanism (:func:`dockpose.vision.pnp.solve_pnp`, 4..6 vertices);
   optionally the perspective centre-line bias is predicted from that pose,
   subtracted from the vertices and the PnP solved again (one iteration);
5. ``P2A = inverse(A2C) @ P2C`` with its covariance (eq. 21,
   :mod:`dockpose.vision.relative`).

A frame that cannot be measured returns a status (see :data:`STATUSES`) and no
pose.  This module reads no files: :func:`measure_frames` takes the frames as an
iterable and an image loader (the CLI passes :mod:`dockpose.io.vision_files`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from enum import StrEnum

import cv2
import numpy as np
from numba import njit

from dockpose.choices import member_of
from dockpose.geometry.transforms import Pose
from dockpose.status import Status, for_mechanism
from dockpose.vision.acquire import DockingConditions, iter_passive_hypotheses
from dockpose.vision.camera import NO_DISTORTION
from dockpose.vision.consistency import (
    CHI2_LEVEL,
    bar_width_residuals_kernel,
    chi2_quantile,
    chi2_test,
    edge_line_covariances,
    frame_test,
    mechanism_gls_kernel,
    mechanism_gls_lines_kernel,
    mechanism_variance_factors,
    obs_cov_of_petal,
    obs_covs_of_full_petals,
    pool_few_point_edges,
    widened_obs_covs,
)
from dockpose.vision.correspond import (
    DEFAULT_ANGLE_TOL_RAD,
    PredictedPetal,
    ideal_px_from_camera_mm,
    match_side_edges,
    mechanism_geometry,
)
from dockpose.vision.lines import (
    canny_thresholds,
    correct_illumination_ramps,
    fit_lines_tls,
    hough_lines_in_range,
    median_filtered,
    refine_edge_lines,
    to_uint8,
)
from dockpose.vision.pnp import GLSResult, PnPRefine, solve_pnp
from dockpose.vision.relative import relative_pose
from dockpose.vision.roi import (
    DEFAULT_MARGIN_MM,
    PetalROI,
    camera_poses_from_commanded,
    predict_rois_and_petals,
)
from dockpose.vision.track import (
    PROFILE_HALF_OF_BAR,
    PetalEdges,
    side_end_trims_kernel,
    track_petal_edges,
)
from dockpose.vision.vertices import (
    base_ends_mm,
    centre_line,
    centre_line_bias_all_px,
    centre_line_bias_kernel,
    centre_line_kernel,
    intersect,
    intersect_kernel,
    vertices_from_centre_lines,
)

STATUSES = (
    Status.OK,
    Status.ROI_OUTSIDE_IMAGE,
    Status.TOO_FEW_VERTICES_ACTIVE,
    Status.TOO_FEW_VERTICES_PASSIVE,
    Status.PNP_FAILED_ACTIVE,
    Status.PNP_FAILED_PASSIVE,
    Status.INCONSISTENT_VERTICES_ACTIVE,
    Status.INCONSISTENT_VERTICES_PASSIVE,
    Status.RELATIVE_FAILED,
    Status.INCONSISTENT,
    Status.OUTSIDE_DOCKING_CONDITIONS,
    Status.IMPRECISE,
)
"""The statuses a frame can have (members of the one vocabulary, :class:`Status`)."""

STEPS = (
    "roi",
    "track",
    "filter",
    "canny",
    "hough",
    "correspond",
    "refine",
    "vertices",
    "pnp",
    "acquire",
    "relative",
)


class MechanismStatus(StrEnum):
    """One mechanism's outcome in a frame; a failure names the frame status ``<value>_<mechanism>``
    (:func:`dockpose.status.for_mechanism`), except ``ROI_OUTSIDE_IMAGE``, which is the frame's."""

    OK = "ok"
    ROI_OUTSIDE_IMAGE = "roi_outside_image"
    TOO_FEW_VERTICES = "too_few_vertices"
    PNP_FAILED = "pnp_failed"
    INCONSISTENT_VERTICES = "inconsistent_vertices"


_TRACKING_FAILED = (MechanismStatus.TOO_FEW_VERTICES, MechanismStatus.INCONSISTENT_VERTICES)
_FIT_FAILED = (MechanismStatus.INCONSISTENT_VERTICES, MechanismStatus.PNP_FAILED)


class SeedSource(StrEnum):
    """Where the sub-pixel edge fit takes its seed lines from (``MeasureParams.seed``)."""

    TRACK = "track"  #: tracked from the predicted poses; Hough where that fails
    HOUGH = "hough"  #: the paper's median / Canny / Hough in every ROI


class BiasCorrection(StrEnum):
    """How the perspective centre-line bias is removed (``MeasureParams.bias_correction``)."""

    COMMANDED = "commanded"  #: predicted from the commanded pose, one PnP
    ESTIMATE = "estimate"  #: predicted from a first PnP estimate, then solved again
    NONE = "none"  #: not removed


SEEDS = tuple(SeedSource)
"""Sources of the sub-pixel fit's seed lines (``MeasureParams.seed``)."""


@dataclass(frozen=True)
class MeasureParams:
    """Parameters of the measurement (defaults used by the CLI and the experiment).

    Attributes
    ----------
    margin_mm : float
        ROI margin per side for the commanded-pose error, mm (:mod:`~dockpose.vision.roi`).
    median_ksize : int
        Median filter size, 3 or 5 (1: none).
    canny_low_ratio, canny_high_ratio : float
        Canny thresholds relative to the ROI contrast
        (:func:`~dockpose.vision.lines.canny_thresholds`).
    hough_rho_px, hough_theta_rad : float
        Hough accumulator resolution (at the reduced ROI scale).
    hough_vote_ratio : float
        Hough threshold as a fraction of the shortest predicted side (reduced px).
    work_side_px, min_bar_work_px : int, float
        Reduction of the ROI for filter/Canny/Hough (see the module docstring).
    angle_tol_rad : float
        Half-width of the predicted angular range of each side.
    subpixel : bool
        Refine the edges to sub-pixel accuracy (False: the paper's Hough lines).
    profile_half_px, profile_step_px, profile_spacing_px, refine_passes
        Sub-pixel fit: half-length of each profile across the edge (at most), its
        sample step (keep it a divisor of 1 px), the spacing of the profiles along
        the edge, and the re-centring passes
        (:func:`~dockpose.vision.lines.refine_edge_lines`).
    refine_redo_shift_px : float or None
        Adaptive sub-pixel passes for tracked seeds
        (``refine_edge_lines(redo_shift_px=...)``): one full-density pass from the
        seeds, and all ``refine_passes`` again only for the edges whose line moved
        by more than this at an end (or whose profile should grow for blur); None:
        always ``refine_passes``.  Hough seeds always get all passes.
    min_support : float
        Smallest share of an edge's profiles that must give an accepted edge point.
    bias_correction : BiasCorrection
        Perspective centre-line bias: subtract it as predicted from the commanded
        pose before the PnP (``COMMANDED``, one PnP), or from a first PnP
        estimate and solve again (``ESTIMATE``, two PnPs), or not at all
        (``NONE``).  The strings, and True (``ESTIMATE``) / False (``NONE``),
        are accepted and converted.
    hough_max_lines : int
        Strongest Hough lines kept per side.
    adapt_to_blur : bool
        Lengthen the edge profiles (up to half the bar width) and shorten the
        sampled ranges for blurred edges, from the edge spread measured in the
        first sub-pixel pass.
    reduce_by_area : bool
        Reduce the ROI by pixel-area averaging (``cv2.INTER_AREA``) instead of
        taking every s-th pixel (same accuracy, slower).
    pnp_refine : PnPRefine
        Passed to ``solve_pnp`` (its string or None is accepted and converted).
    vertex_sigma_scale : float
        The scalar vertex sigma: the median of the per-vertex estimates from the
        edge fits (line residual RMS over the root of the profile count,
        combined over the two crossing centre lines) times this factor.  It
        sets the warm-start test of the PnP, and the noise of petals without
        the propagated covariance (Hough-only vertices).  The raw estimate is
        the offset error at the centre of the sampled range, the vertices lie
        beyond it, hence the factor.
    min_sigma_px : float
        Added in quadrature to every vertex coordinate's sigma, px: a floor of
        the model for systematic vertex errors that leave no trace in the edge
        residuals (our noise-free renders: 0.002-0.003 px; at the default
        sensor noise the edge-fit model alone gives 0.0065 px, and 0.003 made
        the Table 3 grid's sds 1.3x pessimistic).
    max_rms_hard_px : float
        Not used by the consistency test (kept for the option's users; the test
        is the chi-square test of ``docs/vision-uncertainty.md``).
    seed : {"track", "hough"}
        Seed lines of the sub-pixel fit.  ``"hough"``: the paper's path (median
        filter, Canny, Hough and the angular-range correspondence in every ROI).
        ``"track"`` (default): each side's bar is searched for on
        ``track_profiles`` profiles across its line predicted by the commanded
        poses (:func:`dockpose.vision.track.track_petal_edges`, a matched filter
        for the two edges of a bar of the predicted width, within the
        commanded-pose margin; one compiled kernel for all sides); a petal
        with a side not found that way, or whose tracked sides do not give both
        vertices after the sub-pixel fit, falls back to the Hough path, and so
        does a whole mechanism whose tracked vertices end as
        ``too_few_vertices`` or ``inconsistent_vertices``.  Same
        accuracy as ``HOUGH`` (the sub-pixel fit decides it), at a fraction of its cost
        (no median filter, Canny or Hough transform over the ROIs).
    track_profiles : int
        Profiles per side for ``seed="track"`` (over the middle 60 % of the side).
    track_min_support : float
        Smallest share of those profiles that must agree on the bar.
    warm_start : bool
        Start each mechanism's PnP refinement from the pose predicted by the
        commanded poses (``solve_pnp(initial_pose_obj2C=...)``; it falls back to
        the closed-form solve when that start does not converge to a good fit).
    acquire : bool
        When the passive mechanism cannot be tracked from its prior, search for
        it over the docking conditions (:mod:`dockpose.vision.acquire`).
    docking : DockingConditions
        The initial docking conditions: how far the true ``P2A`` may lie from
        the frames file's ``p*`` (default +-25 mm lateral, +-10 mm axial, +-5 deg).
    acquire_margin_mm, acquire_angle_tol_rad : float
        Tracking margin (mm) and angular range (rad) from an acquisition
        hypothesis (at least ``margin_mm`` and ``angle_tol_rad``).
    vertex_cov_scale : float
        Multiplies the vertex covariance propagated from the edge fits
        (:mod:`dockpose.vision.consistency`; 1: the model as derived).
    variance_factor_floor : float or None
        The frame's covariance is scaled by ``max(floor, pooled chi2 / dof)``
        of its two mechanisms; None: not scaled.
    bias_refresh_mm, bias_refresh_rad : float
        Where a mechanism's measured pose is this far from the one the
        commanded poses predict, the perspective bias is predicted again from
        the measured pose and the PnP solved again.
    retrack_shift_px : float or None
        A passive mechanism whose measured pose moves its vertices by more than
        this from where the pose it was tracked from put them (a prior mm or
        degrees off: the previous frame's pose, ``p*``) is tracked
        once more from its measured pose, so that no edge is sampled over the
        range the wrong prior predicted; the second measurement is kept if it
        passes with at least as many vertices.  None: no second pass.
    min_vertices_after_drop : int
        Gross-error removal: the fewest vertices that may remain.
    max_sd_growth_after_drop : float
        Gross-error removal: the largest growth of the position sd accepted.
    petal_outlier_test : bool
        Also where a mechanism's statistic passes, test each petal against the
        pose of the others (leave one petal out, :func:`_disagreeing_petal`):
        a petal that disagrees is left out on the terms of the gross-error
        removal, otherwise the mechanism is ``inconsistent_vertices``.  Off:
        the sum's test only (the chain before session 6).
    max_std_mm, max_std_deg : float
        The precision a frame must reach: one whose ``P2A`` sd exceeds these on
        a position / angle axis is ``imprecise``, not ``ok``.  The defaults,
        0.4 mm and 0.1 deg, are twice the chain's accuracy target (0.2 mm,
        0.05 deg RMS on clean images): a degraded frame (blur, low contrast,
        noise) that its own covariance says is several times less precise than
        a clean one is refused with that reason instead of reported.
    docking_slack : float or None
        A measured ``P2A`` outside ``docking`` (scaled by this) around ``p*`` is
        ``outside_docking_conditions``: by the spec the truth lies inside, so it
        is a wrong lock.  None: no check.
    illumination_ramps : bool
        Correct each petal's edges for one planar illumination field fitted to
        their brightness slopes, where that field explains them
        (:func:`~dockpose.vision.lines.correct_illumination_ramps`).  Off: the
        edges as fitted (for lighting that is far from planar over a petal).
    side_lines : bool
        Besides the vertices, fit the side lines 0 and 2 of each petal (their
        distance from the image of the base end,
        :func:`~dockpose.vision.consistency.petal_obs_cov_kernel`): the
        vertices alone lose those sides' directions, the best measured part of
        a petal whose tip bar is short, and the base ends lie off the tips'
        plane.
    bar_width_test : bool
        Test each bar's measured width (its two edge lines' distance) against
        its image at the fitted pose; a bar whose width disagrees (99.9 %,
        shared by the bars tested) has an edge off by about the difference,
        which its own residuals cannot show (a shift common to a short edge's
        points leaves none), so its centre line, the edges' mean, gets
        ``difference^2 / 4`` more offset variance and the mechanism is solved
        again (:func:`_widened_for_bar_widths`).  Skipped where the widths
        disagree as a whole (blur thins a narrow bar's image symmetrically:
        every width off, no centre line moved).  Off: the chain before
        session 8.
    """

    margin_mm: float = DEFAULT_MARGIN_MM
    median_ksize: int = 3
    canny_low_ratio: float = 0.4
    canny_high_ratio: float = 1.0
    hough_rho_px: float = 1.0
    hough_theta_rad: float = float(np.deg2rad(0.5))
    hough_vote_ratio: float = 0.3
    work_side_px: int = 160
    min_bar_work_px: float = 5.0
    angle_tol_rad: float = DEFAULT_ANGLE_TOL_RAD
    subpixel: bool = True
    profile_half_px: float = 4.0
    profile_step_px: float = 0.5
    profile_spacing_px: float = 2.0
    refine_passes: int = 2
    refine_redo_shift_px: float | None = 0.25
    min_support: float = 0.33
    hough_max_lines: int = 16
    adapt_to_blur: bool = True
    reduce_by_area: bool = False
    bias_correction: BiasCorrection = BiasCorrection.COMMANDED
    pnp_refine: PnPRefine = PnPRefine.GN
    vertex_sigma_scale: float = 3.0
    min_sigma_px: float = 0.002
    max_rms_hard_px: float = 1.0
    seed: SeedSource = SeedSource.TRACK
    track_profiles: int = 16
    track_min_support: float = 0.6
    warm_start: bool = True
    acquire: bool = True
    docking: DockingConditions = DockingConditions()
    acquire_margin_mm: float = 20.0
    acquire_angle_tol_rad: float = 0.25
    vertex_cov_scale: float = 1.0
    variance_factor_floor: float | None = 1.0
    bias_refresh_mm: float = 1.0
    bias_refresh_rad: float = float(np.deg2rad(0.2))
    retrack_shift_px: float | None = 3.0
    min_vertices_after_drop: int = 5
    max_sd_growth_after_drop: float = 2.0
    petal_outlier_test: bool = True
    max_std_mm: float = 0.4
    max_std_deg: float = 0.1
    docking_slack: float | None = 1.5
    illumination_ramps: bool = True
    side_lines: bool = True
    bar_width_test: bool = True

    def __post_init__(self):
        # the options arrive as strings from files and the CLI: one conversion, one message
        bias = self.bias_correction
        if isinstance(bias, bool):
            bias = BiasCorrection.ESTIMATE if bias else BiasCorrection.NONE
        refine = PnPRefine.NONE if self.pnp_refine is None else self.pnp_refine
        for name, enum_type, value in (
            ("bias_correction", BiasCorrection, bias),
            ("pnp_refine", PnPRefine, refine),
            ("seed", SeedSource, self.seed),
        ):
            object.__setattr__(self, name, member_of(enum_type, value, f"MeasureParams.{name}"))


@dataclass
class MechanismMeasurement:
    """Vertices and pose of one mechanism in one frame.

    Attributes
    ----------
    status : str
        A :class:`MechanismStatus`.
    vertices_px : ndarray, shape (2 * n_petals, 2)
        Measured vertices in ideal (undistorted) px, rows as
        ``Mechanism.vertices_mm()``; NaN where not found.
    n_vertices : int
        Vertices used (found, less any dropped by the reprojection check).
    pose_M2C : Pose or None
        Mechanism pose in the camera frame.
    cov_6x6 : ndarray or None
        Its covariance (left perturbation in C, ``(dtheta rad, dt mm)``).
    rms_px : float
        Reprojection RMS of the vertices, px (NaN without a pose).
    sigma_px : float
        Vertex noise estimate from the edge fits, px.
    rois : list of PetalROI
    chi2 : float
        Whitened squared residual of the vertices at the pose (the consistency
        test's statistic; NaN without a fit).
    dof : int
        Its degrees of freedom, ``2 N - 6``.
    """

    status: str
    vertices_px: np.ndarray
    n_vertices: int = 0
    pose_M2C: Pose | None = None
    cov_6x6: np.ndarray | None = None
    rms_px: float = float("nan")
    sigma_px: float = float("nan")
    rois: list = field(default_factory=list)
    chi2: float = float("nan")
    dof: int = 0


@dataclass
class FrameMeasurement:
    """The measurement of one frame.

    Attributes
    ----------
    status : str
        One of :data:`STATUSES`.
    P2A : Pose or None
        Measured passive mechanism in the active frame (None unless ``ok``).
    cov_6x6 : ndarray or None
        Covariance of ``P2A``: left perturbation in frame A, ``(dtheta rad, dt mm)``
        (see :func:`dockpose.vision.relative.relative_pose`).
    active, passive : MechanismMeasurement
    std_user : ndarray, shape (6,), or None
        Standard deviations of ``(x, y, z mm, rx, ry, rz deg)``.
    variance_factor : float
        The a-posteriori variance factor that scaled the covariance (NaN unless ``ok``).
    """

    status: str
    P2A: Pose | None
    cov_6x6: np.ndarray | None
    active: MechanismMeasurement
    passive: MechanismMeasurement
    std_user: np.ndarray | None = None
    variance_factor: float = float("nan")

    def std_user_or_nan(self) -> np.ndarray:
        """Standard deviations of ``(x, y, z mm, rx, ry, rz deg)`` of ``P2A``; NaN without."""
        if self.std_user is None:
            return np.full(6, np.nan)
        return np.asarray(self.std_user, dtype=float)


class _Timer:
    """Accumulates wall time per step into a dict (or does nothing)."""

    def __init__(self, sink: dict | None):
        self.sink = sink
        self.t = time.perf_counter()

    def lap(self, step: str):
        if self.sink is None:
            return
        now = time.perf_counter()
        self.sink[step] = self.sink.get(step, 0.0) + (now - self.t)
        self.t = now


def _work_factor(roi: PetalROI, pred: PredictedPetal, params: MeasureParams) -> int:
    bar_px = 2.0 * float(pred.half_width_px.min())
    by_side = roi.side_px / params.work_side_px
    by_bar = bar_px / params.min_bar_work_px
    return int(max(1, np.floor(min(by_side, by_bar))))


def _ideal_from_pixels(camera, uv_px: np.ndarray) -> np.ndarray:
    """Distorted pixels (N, 2) -> ideal pixels ``K @ normalised`` (N, 2)."""
    if not camera.has_distortion:
        return uv_px
    xy = camera.normalized_from_pixels(uv_px)
    return xy @ camera.K[:2, :2].T + camera.K[:2, 2]


def detect_petal_edges(
    image: np.ndarray, camera, roi: PetalROI, pred: PredictedPetal, params, timer=None
) -> PetalEdges:
    """Median filter, Canny and per-side Hough in one ROI, and the edge pairs of each side.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The whole grey-level frame (uint8, uint16 or float).
    camera : Camera
    roi : PetalROI
    pred : PredictedPetal
        The petal's sides predicted from the commanded pose (real image px).
    params : MeasureParams
    timer : _Timer, optional

    Returns
    -------
    PetalEdges
        Seeds in full-image px.
    """
    timer = timer or _Timer(None)
    sub = roi.crop(image)
    s = _work_factor(roi, pred, params)
    # reduce by taking every s-th pixel (no averaging: the median filter below
    # removes the noise, and the Hough lines only seed the full-resolution fit);
    # reduced pixel j is full pixel s j + s // 2
    if params.reduce_by_area and s > 1:
        off0 = 0.5 * (s - 1)
        hs, ws = sub.shape[0] // s, sub.shape[1] // s
        work = cv2.resize(sub[: hs * s, : ws * s], (ws, hs), interpolation=cv2.INTER_AREA)
    else:
        off0 = s // 2
        work = sub[off0::s, off0::s] if s > 1 else sub
    work = median_filtered(np.ascontiguousarray(to_uint8(work)), params.median_ksize)
    timer.lap("filter")
    low, high = canny_thresholds(work, params.canny_low_ratio, params.canny_high_ratio)
    edges = cv2.Canny(work, low, high, apertureSize=3, L2gradient=True)
    timer.lap("canny")
    # one Hough transform per side, over the side's predicted angular range and
    # corridor only; lines map back from reduced ROI px: u = s u_w + s // 2 + x0
    x0, y0 = roi.offset_px
    depth = max(roi.depth_mm, 1e-6)
    margin_px = params.margin_mm * camera.focal_px / depth
    offset_tol = margin_px + 2.0 * float(pred.half_width_px.max())
    # corridors of the three sides at once, in reduced ROI px
    ends = (pred.centre_ends_px - np.array([x0 + off0, y0 + off0])) / s  # (3, 2, 2)
    d = ends[:, 1] - ends[:, 0]
    d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    w = np.stack([-d[:, 1], d[:, 0]], axis=1) * (offset_tol / s)
    a = ends[:, 0] - d * (margin_px / s)
    b = ends[:, 1] + d * (margin_px / s)
    quads = np.round(np.stack([a - w, b - w, b + w, a + w], axis=1) * 16).astype(np.int32)
    votes = (params.hough_vote_ratio / s) * pred.length_px
    shift_u, shift_v = off0 + x0, off0 + y0
    per_side = []
    side_mask = np.empty_like(edges)
    for k in range(3):
        side_mask.fill(0)
        cv2.fillConvexPoly(side_mask, quads[k], 255, cv2.LINE_8, 4)
        hl = hough_lines_in_range(
            cv2.bitwise_and(edges, side_mask),
            float(pred.theta_rad[k]),
            params.angle_tol_rad,
            int(votes[k]),
            params.hough_rho_px,
            params.hough_theta_rad,
            max_lines=params.hough_max_lines,
        )
        th = hl[:, 0]
        hl[:, 1] = s * hl[:, 1] + shift_u * np.cos(th) + shift_v * np.sin(th)
        per_side.append(hl)
    timer.lap("hough")
    pairs = match_side_edges(per_side, pred, params.angle_tol_rad, offset_tol)
    found = [k for k in range(3) if pairs[k] is not None]
    sel = np.array([per_side[k][i, :2] for k in found for i in pairs[k]]).reshape(-1, 2)
    pe = petal_edges_from_lines(found, sel, roi, pred, params, margin_px, 0.5 * s)
    timer.lap("correspond")
    return pe


def petal_edges_from_lines(
    found, sel, roi: PetalROI, pred: PredictedPetal, params, margin_px: float, seed_sigma_px
) -> PetalEdges:
    """The :class:`PetalEdges` of a petal from its sides' chosen edge-line pairs.

    Parameters
    ----------
    found : list of int
        Sides (0, 1, 2) whose two edges were found.
    sel : ndarray, shape (2 * len(found), 2)
        ``(theta_rad, rho_px)`` of the edges (full image px), per found side the
        ``-`` edge then the ``+`` edge.
    roi : PetalROI
    pred : PredictedPetal
    params : MeasureParams
    margin_px : float
        Commanded-pose margin in the image, px.
    seed_sigma_px : float
        Position uncertainty of the seeds, px.

    Returns
    -------
    PetalEdges
    """
    if not found:
        e = np.zeros((0, 2))
        return PetalEdges([], e, np.zeros(0), e, np.zeros(0), seed_sigma_px, np.zeros(0))
    normal = np.stack([np.cos(sel[:, 0]), np.sin(sel[:, 0])], axis=1)
    # extent along each line: the predicted side, trimmed at both ends (below)
    d = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
    ends = np.array([pred.edge_ends_px[k, e] for k in found for e in range(2)])  # (E, 2, 2)
    # tip ends from the detected lines where both sides of a vertex were found
    # (the commanded pose can be off by more than the trims allow)
    seeds = {
        k: centre_line(sel[2 * j], sel[2 * j + 1], roi.centre_uv_px) for j, k in enumerate(found)
    }
    for vtx in (1, 2):  # vertex between sides vtx - 1 and vtx
        if vtx - 1 in seeds and vtx in seeds:
            v = intersect(seeds[vtx - 1], seeds[vtx])
            if np.all(np.isfinite(v)):
                for j, k in enumerate(found):
                    if k == vtx - 1:
                        ends[2 * j : 2 * j + 2, 1] = v  # end of side vtx - 1
                    elif k == vtx:
                        ends[2 * j : 2 * j + 2, 0] = v  # start of side vtx
    t_ends = np.einsum("ekj,ej->ek", ends, d)
    hw = np.repeat([pred.half_width_px[k] for k in found], 2)
    half_window = np.clip(PROFILE_HALF_OF_BAR * hw, 1.5, params.profile_half_px)
    # clear of the neighbouring bar at a tip vertex and of the square base ends,
    # with some slack for the commanded-pose error (per edge: the inner edge of
    # a corner stops at the neighbouring bar, the outer one runs on)
    slack = 2.0 + 0.1 * margin_px
    hw3 = np.ascontiguousarray(pred.half_width_px, dtype=float)
    side_trims = np.empty((3, 2, 2))
    side_end_trims_kernel(
        np.ascontiguousarray(pred.centre_ends_px, dtype=float),
        np.ascontiguousarray(pred.theta_rad, dtype=float),
        hw3,
        np.clip(PROFILE_HALF_OF_BAR * hw3, 1.5, params.profile_half_px),
        float(slack),
        side_trims,
    )
    trim = side_trims[found].reshape(-1, 2)  # rows as sel: per side the - edge, then the +
    forward = t_ends[:, 1] >= t_ends[:, 0]
    lo = np.where(forward, t_ends[:, 0] + trim[:, 0], t_ends[:, 1] + trim[:, 1])
    hi = np.where(forward, t_ends[:, 1] - trim[:, 1], t_ends[:, 0] - trim[:, 0])
    t_range = np.stack([lo, hi], axis=1)
    return PetalEdges(
        found, normal, sel[:, 1], t_range, half_window, seed_sigma_px, np.maximum(hw, 1.5)
    )


def _centre_lines(
    pe: PetalEdges, normal, offset, sigma_edge, contrast, pred: PredictedPetal, origin_px
) -> tuple[list, np.ndarray]:
    """Centre lines (eq. 13) of the sides whose refined edge pairs pass the checks."""
    out: list = [None, None, None]
    sig = np.full(3, np.nan)
    theta = np.arctan2(normal[:, 1], normal[:, 0])
    for j, k in enumerate(pe.sides):
        a, b = 2 * j, 2 * j + 1
        if not (np.isfinite(sigma_edge[a]) and np.isfinite(sigma_edge[b])):
            continue
        if contrast is not None:
            # the two borders of one bar: opposite polarity, about a bar width apart
            same = float(normal[a] @ normal[b])
            pol_a = np.sign(contrast[a])
            pol_b = np.sign(contrast[b]) * np.sign(same)
            # spacing at the middle of edge a's sampled range
            t_mid = 0.5 * (pe.t_range_px[a, 0] + pe.t_range_px[a, 1])
            d_a = np.array([-normal[a, 1], normal[a, 0]])
            p_mid = offset[a] * normal[a] + t_mid * d_a
            sep = abs(offset[b] - normal[b] @ p_mid)
            width = 2.0 * float(pred.half_width_px[k])
            if not (pol_a * pol_b < 0 and abs(sep - width) <= 0.4 * width):
                continue
        out[k] = centre_line((theta[a], offset[a]), (theta[b], offset[b]), origin_px)
        sig[k] = 0.5 * np.hypot(sigma_edge[a], sigma_edge[b])
    return out, sig


@njit(cache=True, nogil=True)
def _edge_sigmas_kernel(n_points, n_profiles, rms, min_support, good, sigma):
    """Per refined edge: the support test and the line's sigma, into ``good`` and ``sigma``.

    ``good`` where the fit has at least 3 points and ``min_support`` of its
    profiles; ``sigma = max(rms / sqrt(max(n, 1)), 1e-3)`` there, NaN elsewhere
    (the arithmetic of the array form it replaced, to the bit: one loop instead
    of seven array operations).
    """
    for e in range(n_points.shape[0]):
        g = n_points[e] >= 3 and n_points[e] >= min_support * n_profiles[e]
        good[e] = g
        s = rms[e] / np.sqrt(max(n_points[e], 1)) if g else np.nan
        sigma[e] = s if not s < 1e-3 else 1e-3  # (NaN stays NaN, as np.maximum)


def refine_frame_edges(
    image,
    camera,
    petal_edges: list[PetalEdges],
    params: MeasureParams,
    line_covs=None,
    stacked: dict | None = None,
    per_petal: bool = True,
):
    """Sub-pixel refinement of every seed of a frame in one vectorised pass.

    Returns, per petal, ``(normal (E, 2), offset (E,), sigma (E,), contrast (E,) or None)``
    in full-image ideal px.  When ``line_covs`` is a list (and the edges are
    sub-pixel), each petal's edge-line covariances (E, 3) are appended to it
    (:func:`dockpose.vision.consistency.edge_line_covariances`, NaN rows for
    failed fits).  When ``stacked`` is a dict (and the edges are sub-pixel), it
    receives the same results for all petals' edges in one array each, in
    petal order (``normal``, ``offset``, ``sigma``, ``contrast``, ``t_range``,
    ``lcov`` or None, and ``counts``, the edges per petal), so that the
    per-frame kernels after it need not stack the per-petal views again.
    With ``per_petal`` False (and ``stacked`` filled) the per-petal list and
    ``line_covs`` are left empty: a caller that uses the stacked arrays only
    need not pay for a dozen views per petal.
    """
    counts = [len(pe.offset_px) for pe in petal_edges]
    if not params.subpixel or sum(counts) == 0:
        return [
            (pe.normal, pe.offset_px, np.full(len(pe.offset_px), pe.hough_sigma_px), None)
            for pe in petal_edges
        ]
    seeded = [pe for pe in petal_edges if len(pe.offset_px)]
    counts_seeded = [len(pe.offset_px) for pe in seeded]
    normal = np.concatenate([pe.normal for pe in seeded])
    offset = np.concatenate([pe.offset_px for pe in seeded])
    t_range = np.concatenate([pe.t_range_px for pe in seeded])
    hw = np.concatenate([pe.half_window_px for pe in seeded])
    cap = np.concatenate([pe.max_half_window_px for pe in seeded])
    src = image if image.dtype in (np.uint8, np.uint16, np.float32) else image.astype(np.float32)
    redo = None
    if params.refine_redo_shift_px is not None:
        # Hough seeds (half a Hough cell) always get every pass
        if all(pe.tracked for pe in seeded):
            redo = np.full(len(offset), float(params.refine_redo_shift_px))
        else:
            redo = np.repeat(
                [params.refine_redo_shift_px if pe.tracked else -1.0 for pe in seeded],
                counts_seeded,
            )
    fit = refine_edge_lines(
        src,
        normal,
        offset,
        t_range,
        hw,
        step_px=params.profile_spacing_px,
        profile_step_px=params.profile_step_px,
        passes=params.refine_passes,
        max_half_window_px=cap if params.adapt_to_blur else None,
        redo_shift_px=redo,
    )
    # a smooth illumination field shifts the edges; each petal's edges share one
    if params.illumination_ramps:
        fit = correct_illumination_ramps(fit, np.repeat(np.arange(len(seeded)), counts_seeded))
    n_fit, c_fit = fit.normal, fit.offset_px
    if camera.has_distortion:
        flat = fit.points_px.reshape(-1, 2)
        okp = np.isfinite(flat).all(axis=1)
        ideal = np.full_like(flat, np.nan)
        ideal[okp] = _ideal_from_pixels(camera, flat[okp])
        ideal = ideal.reshape(fit.points_px.shape)
        w = np.isfinite(ideal).all(axis=2).astype(float)
        n_fit, c_fit, _ = fit_lines_tls(np.nan_to_num(ideal), w)
        flip = (n_fit * fit.normal).sum(axis=1) < 0
        n_fit[flip] *= -1.0
        c_fit[flip] *= -1.0
    good, sigma = np.empty(len(offset), dtype=bool), np.empty(len(offset))
    _edge_sigmas_kernel(
        fit.n_points, fit.n_profiles, fit.rms_px, float(params.min_support), good, sigma
    )
    if line_covs is not None:
        pts = ideal if camera.has_distortion else fit.points_px
        lcov = edge_line_covariances(pts, n_fit)
        # a short edge's own scatter is a poor estimate: floored by its petal's
        pool_few_point_edges(pts, n_fit, np.repeat(np.arange(len(seeded)), counts_seeded), lcov)
        if fit.ramp_shift_px is not None:
            # the illumination correction's own uncertainty, on the offset: the
            # truth lies between the corrected and the uncorrected edge (a
            # rectangular distribution of the correction's validity, variance
            # shift^2 / 3 about the corrected one)
            lcov[:, 2] += fit.ramp_shift_px**2 / 3.0
        lcov[~good] = np.nan
    if stacked is not None:
        stacked.update(
            normal=n_fit,
            offset=c_fit,
            sigma=sigma,
            contrast=fit.contrast,
            t_range=t_range,
            lcov=lcov if line_covs is not None else None,
            counts=counts,
        )
    out = []
    if stacked is not None and not per_petal:
        return out
    i = 0
    for c in counts:
        sl = slice(i, i + c)
        out.append((n_fit[sl], c_fit[sl], sigma[sl], fit.contrast[sl]))
        if line_covs is not None:
            line_covs.append(lcov[sl])
        i += c
    return out


def _vertex_sigma(lines, sl) -> np.ndarray:
    """Vertex standard deviations from two crossing lines: ``hypot(s1, s2) / sin(angle)``."""
    sig = np.full(2, np.nan)
    for j, (k1, k2) in enumerate(((0, 1), (1, 2))):
        if lines[k1] is not None and lines[k2] is not None:
            sin_a = abs(np.sin(lines[k1][0] - lines[k2][0]))
            sig[j] = np.hypot(sl[k1], sl[k2]) / max(sin_a, 0.1)
    return sig


def measure_vertices(image, camera, mechanisms, M2C_preds, params: MeasureParams, timer=None):
    """Vertices of the petals of several mechanisms in one frame.

    Parameters
    ----------
    image : ndarray, shape (H, W)
    camera : Camera
    mechanisms : sequence of Mechanism
    M2C_preds : sequence of Pose
        Each mechanism's pose in the camera frame predicted from the commanded poses.
    params : MeasureParams
    timer : _Timer, optional

    Returns
    -------
    list of (vertices_px (2 n, 2), sigma_px (2 n,), rois, cov_4x4 (n, 4, 4), obs)
        Per mechanism: vertices in ideal px, rows as ``Mechanism.vertices_mm()``
        (NaN where not found), their standard deviation estimates, the ROIs, and
        per petal the covariance of its two vertices ``(u0, v0, u1, v1)``
        propagated from the edge fits, px^2 (NaN where not found or without
        sub-pixel edges; :mod:`dockpose.vision.consistency`); ``obs`` is
        ``(base_px (2 n, 2), base_lines (2 n, 2), cov_6x6 (n, 6, 6), edges)``:
        the predicted base ends of sides 0 and 2 (ideal px), the measured centre
        lines of those sides ``(theta, rho)`` (NaN where not found), per
        petal the covariance of its vertices and side-line distances
        (:func:`dockpose.vision.consistency.petal_obs_cov_kernel`), and
        ``edges = (normal (n, 6, 2), offset (n, 6), line_cov (n, 6, 3))`` each
        petal's edge lines in side order (ideal px; NaN where a side was not
        fitted or failed its checks), for the bars' width test
        (:func:`_widened_for_bar_widths`).
    """
    timer = timer or _Timer(None)
    todo = []  # (mechanism index, petal index, pred, roi)
    per_mech = []
    for mi, (mech, M2C) in enumerate(zip(mechanisms, M2C_preds, strict=True)):
        # one projection for the ROIs and the sides, predicted in the real image
        # (with distortion), where the edges are seen
        rois, preds = predict_rois_and_petals(camera, mech, M2C, params.margin_mm, mech.id)
        n = len(rois)
        # the side lines 0 and 2 at their base ends (ideal px), for the side-line
        # observations: where they are predicted, their line parameters, and the
        # petal's 6x6 covariance of vertices and side-line distances
        base_px = ideal_px_from_camera_mm(
            camera.K, M2C.apply(base_ends_mm(mechanism_geometry(mech)))
        )
        edges6 = (np.full((n, 6, 2), np.nan), np.full((n, 6), np.nan), np.full((n, 6, 3), np.nan))
        obs = (base_px, np.full((2 * n, 2), np.nan), np.full((n, 6, 6), np.nan), edges6)
        per_mech.append(
            (
                np.full((2 * n, 2), np.nan),
                np.full(2 * n, np.nan),
                rois,
                np.full((n, 4, 4), np.nan),
                obs,
            )
        )
        todo.extend(
            (mi, i, pred, roi)
            for i, (pred, roi) in enumerate(zip(preds, rois, strict=True))
            if roi.inside
        )
    timer.lap("roi")
    if params.seed is SeedSource.TRACK:
        tracked = track_petal_edges(
            image, camera, [j[3] for j in todo], [j[2] for j in todo], params
        )
    else:
        tracked = [None] * len(todo)
    timer.lap("track")
    edges = [
        pe if pe is not None else detect_petal_edges(image, camera, roi, pred, params, timer)
        for (_, _, pred, roi), pe in zip(todo, tracked, strict=True)
    ]
    retry = _petal_vertices(image, camera, todo, edges, per_mech, params, timer)
    # tracked petals that did not give both vertices: the paper's Hough path
    retry = [j for j in retry if tracked[j] is not None]
    if retry:
        sub = [todo[j] for j in retry]
        edges = [
            detect_petal_edges(image, camera, roi, pred, params, timer) for _, _, pred, roi in sub
        ]
        _petal_vertices(image, camera, sub, edges, per_mech, params, timer)
    return per_mech


def _petal_vertices(image, camera, todo, edges, per_mech, params, timer) -> list[int]:
    """Refine the seeds, then centre lines and vertices into ``per_mech``.

    Returns the indices (into ``todo``) of the petals without both vertices.
    """
    full, rest = [], []
    for j, pe in enumerate(edges):
        (full if pe.sides == [0, 1, 2] else rest).append(j)
    lcov = [] if params.subpixel else None  # edge-line covariances, for the vertex covariance
    stk: dict = {}
    refined = refine_frame_edges(
        image, camera, edges, params, line_covs=lcov, stacked=stk, per_petal=bool(rest)
    )
    if lcov is not None and not stk and len(lcov) != len(edges):
        lcov = None  # (no edge was refined)
    timer.lap("refine")
    missing = []
    if full:
        M = len(full)
        lines_all = np.empty((M, 3, 2))
        origins = np.array([todo[j][3].centre_uv_px for j in full])  # the ROI centres
        half_width = np.array([todo[j][2].half_width_px for j in full], dtype=float)
        if stk:
            # the full petals' six rows each of the frame's stacked fit (all of
            # them, in order, when every petal is full)
            counts = np.asarray(stk["counts"])
            if M == len(edges):
                rows = slice(None)
            else:
                rows = ((np.cumsum(counts) - counts)[full][:, None] + np.arange(6)).ravel()
            normal, offset = stk["normal"][rows], stk["offset"][rows]
            v_all, s_all = _vertices_of_stacked(
                normal,
                offset,
                stk["sigma"][rows],
                stk["contrast"][rows],
                True,
                stk["t_range"][rows],
                half_width,
                origins,
                lines_all,
            )
            lcov_full = None if stk["lcov"] is None else stk["lcov"][rows]
        else:
            v_all, s_all = vertices_of_petals(
                [edges[j] for j in full],
                [refined[j] for j in full],
                [todo[j][2] for j in full],
                origins,
                lines_out=lines_all,
            )
        v_ok = np.isfinite(v_all).all(axis=2)  # (M, 2)
        found = v_ok.all(axis=1)
        if lcov is not None:
            base = np.array(
                [per_mech[todo[j][0]][4][0][2 * todo[j][1] : 2 * todo[j][1] + 2] for j in full]
            )
            if stk and lcov_full is not None:
                # (M, 6, ...) arrays: the function stacks its per-petal inputs
                c_all = obs_covs_of_full_petals(
                    normal.reshape(M, 6, 2),
                    offset.reshape(M, 6),
                    lcov_full.reshape(M, 6, 3),
                    v_all,
                    origins,
                    base,
                )
            else:
                c_all = obs_covs_of_full_petals(
                    [refined[j][0] for j in full],
                    [refined[j][1] for j in full],
                    [lcov[j] for j in full],
                    v_all,
                    origins,
                    base,
                )
        # into each mechanism's arrays: one slice assignment per array for each
        # run of consecutive petals of one mechanism (todo is in mechanism and
        # petal order: usually one run per mechanism); a petal's rows are 2 i,
        # 2 i + 1, a side line kept where its vertex was found
        b_all = np.where(v_ok[:, :, None], lines_all[:, 0::2], np.nan)  # sides 0 and 2
        q0 = 0
        while q0 < M:
            mi, i0 = todo[full[q0]][0], todo[full[q0]][1]
            q1 = q0 + 1
            while q1 < M and todo[full[q1]][0] == mi and todo[full[q1]][1] == i0 + (q1 - q0):
                q1 += 1
            i1 = i0 + (q1 - q0)
            verts, sig, _, cov4, (_, base_lines, cov6, edges6) = per_mech[mi]
            verts[2 * i0 : 2 * i1] = v_all[q0:q1].reshape(-1, 2)
            sig[2 * i0 : 2 * i1] = s_all[q0:q1].reshape(-1)
            base_lines[2 * i0 : 2 * i1] = b_all[q0:q1].reshape(-1, 2)
            if lcov is not None:
                cov6[i0:i1] = c_all[q0:q1]
                cov4[i0:i1] = c_all[q0:q1, :4, :4]
                if stk and lcov_full is not None:
                    edges6[0][i0:i1] = normal.reshape(M, 6, 2)[q0:q1]
                    edges6[1][i0:i1] = offset.reshape(M, 6)[q0:q1]
                    edges6[2][i0:i1] = lcov_full.reshape(M, 6, 3)[q0:q1]
                else:
                    for q in range(q0, q1):
                        j = full[q]
                        edges6[0][i0 + q - q0] = refined[j][0]
                        edges6[1][i0 + q - q0] = refined[j][1]
                        edges6[2][i0 + q - q0] = lcov[j]
            q0 = q1
        missing.extend(j for q, j in enumerate(full) if not found[q])
    for j in rest:
        (mi, i, pred, _roi), pe, (nrm, off, sig_e, con) = todo[j], edges[j], refined[j]
        origin = per_mech[mi][2][i].centre_uv_px
        lines, sl = _centre_lines(pe, nrm, off, sig_e, con, pred, origin)
        verts, sig, _, cov4, (base_px, base_lines, cov6, edges6) = per_mech[mi]
        v = vertices_from_centre_lines(lines)
        verts[2 * i : 2 * i + 2] = v
        sig[2 * i : 2 * i + 2] = _vertex_sigma(lines, sl)
        for jj, k in ((0, 0), (1, 2)):
            ok_k = lines[k] is not None and np.isfinite(v[jj]).all()
            base_lines[2 * i + jj] = lines[k] if ok_k else np.nan
        if lcov is not None:
            c6 = obs_cov_of_petal(
                pe.sides, nrm, off, lcov[j], lines, origin, base_px[2 * i : 2 * i + 2]
            )
            cov6[i] = c6
            cov4[i] = c6[:4, :4]
            for jj, k in enumerate(pe.sides):
                if lines[k] is not None:  # (a side that failed its checks is not tested)
                    edges6[0][i, 2 * k : 2 * k + 2] = nrm[2 * jj : 2 * jj + 2]
                    edges6[1][i, 2 * k : 2 * k + 2] = off[2 * jj : 2 * jj + 2]
                    edges6[2][i, 2 * k : 2 * k + 2] = lcov[j][2 * jj : 2 * jj + 2]
        if not np.isfinite(v).all():
            missing.append(j)
    timer.lap("vertices")
    return sorted(missing)


@njit(cache=True, nogil=True)
def _petal_vertices_kernel(
    normal, offset, sigma, contrast, has_contrast, t_range, half_width, origins, verts, sig, lines
):
    """:func:`vertices_of_petals` on stacked arrays: six edges per petal (rows ``6 m .. 6 m + 5``).

    ``normal`` (6 M, 2), ``offset``/``sigma``/``contrast`` (6 M,), ``t_range`` (6 M, 2),
    ``half_width`` (M, 3), ``origins`` (M, 2) -> ``verts`` (M, 2, 2), ``sig`` (M, 2) and the
    sides' centre lines ``lines`` (M, 3, 2) ``(theta, rho)`` (NaN where a side fails).
    """
    tm = np.empty(3)
    rm = np.empty(3)
    sl = np.empty(3)
    ok = np.empty(3, dtype=np.bool_)
    for m in range(half_width.shape[0]):
        ou, ov = origins[m, 0], origins[m, 1]
        for k in range(3):
            a, b = 6 * m + 2 * k, 6 * m + 2 * k + 1
            good = np.isfinite(sigma[a]) and np.isfinite(sigma[b])
            if has_contrast:
                # the two borders of one bar: opposite polarity, about a bar width
                # apart at the middle of edge a's sampled range
                same = normal[a, 0] * normal[b, 0] + normal[a, 1] * normal[b, 1]
                pol_a = np.sign(contrast[a])
                pol_b = np.sign(contrast[b]) * np.sign(same)
                t_mid = 0.5 * (t_range[a, 0] + t_range[a, 1])
                pmx = offset[a] * normal[a, 0] - t_mid * normal[a, 1]
                pmy = offset[a] * normal[a, 1] + t_mid * normal[a, 0]
                sep = abs(offset[b] - (normal[b, 0] * pmx + normal[b, 1] * pmy))
                width = 2.0 * half_width[m, k]
                good = good and pol_a * pol_b < 0 and abs(sep - width) <= 0.4 * width
            ok[k] = good
            # eq. 13 about the origin
            ta = np.arctan2(normal[a, 1], normal[a, 0])
            tb = np.arctan2(normal[b, 1], normal[b, 0])
            tm[k], rm[k] = centre_line_kernel(ta, offset[a], tb, offset[b], ou, ov)
            sl[k] = 0.5 * np.hypot(sigma[a], sigma[b])
            lines[m, k, 0] = tm[k] if good else np.nan
            lines[m, k, 1] = rm[k] if good else np.nan
        for j in range(2):  # vertex j between sides j and j + 1 (eq. 15-16)
            if ok[j] and ok[j + 1]:
                verts[m, j, 0], verts[m, j, 1] = intersect_kernel(
                    tm[j], rm[j], tm[j + 1], rm[j + 1]
                )
                s_a = max(abs(np.sin(tm[j] - tm[j + 1])), 0.1)
                sig[m, j] = np.hypot(sl[j], sl[j + 1]) / s_a
            else:
                verts[m, j, 0] = verts[m, j, 1] = sig[m, j] = np.nan


def vertices_of_petals(
    edges, refined, preds, origins_px, lines_out=None
) -> tuple[np.ndarray, np.ndarray]:
    """Centre lines (eq. 13) and vertices (eq. 15-16) of petals with all three sides seeded.

    The batched form of the per-petal checks and eq. 13-16 (one kernel): a side
    counts when both its refined edges have a finite sigma and (with contrasts)
    opposite polarity and a spacing within 40 % of the predicted bar width.

    Parameters
    ----------
    edges : sequence of PetalEdges, length M
        Each with ``sides == [0, 1, 2]`` (six seeds).
    refined : sequence of (normal (6, 2), offset (6,), sigma (6,), contrast (6,) or None)
        From :func:`refine_frame_edges`.
    preds : sequence of PredictedPetal
    origins_px : ndarray, shape (M, 2)
        Averaging origin of each petal's centre lines (its ROI centre), px.
    lines_out : ndarray, shape (M, 3, 2), optional
        Filled with the sides' centre lines ``(theta, rho)`` (NaN where a side
        fails its checks).

    Returns
    -------
    vertices_px : ndarray, shape (M, 2, 2)
        NaN where a needed side is missing.
    sigma_px : ndarray, shape (M, 2)
    """
    M = len(edges)
    verts, sig = np.empty((M, 2, 2)), np.empty((M, 2))
    lines = np.empty((M, 3, 2)) if lines_out is None else lines_out
    if M == 0:
        return verts, sig
    n_con = sum(r[3] is not None for r in refined)
    if 0 < n_con < M:
        raise ValueError("vertices_of_petals: contrasts for some petals only")
    offset = np.concatenate([r[1] for r in refined], dtype=float)
    return _vertices_of_stacked(
        np.concatenate([r[0] for r in refined], dtype=float),
        offset,
        np.concatenate([r[2] for r in refined], dtype=float),
        np.concatenate([r[3] for r in refined], dtype=float) if n_con else offset,  # unused
        n_con > 0,
        np.concatenate([pe.t_range_px for pe in edges], dtype=float),
        np.array([p.half_width_px for p in preds], dtype=float),
        origins_px,
        lines,
        verts,
        sig,
    )


def _vertices_of_stacked(
    normal, offset, sigma, contrast, has_contrast, t_range, half_width, origins, lines, verts=None,
    sig=None,
):  # fmt: skip
    """:func:`vertices_of_petals` on the M petals' stacked rows (6 M, ...): ``(verts, sig)``."""
    M = len(half_width)
    verts = np.empty((M, 2, 2)) if verts is None else verts
    sig = np.empty((M, 2)) if sig is None else sig
    c = np.ascontiguousarray
    _petal_vertices_kernel(
        c(normal, dtype=float),
        c(offset, dtype=float),
        c(sigma, dtype=float),
        c(contrast, dtype=float),
        bool(has_contrast),
        c(t_range, dtype=float),
        c(half_width, dtype=float),
        c(origins, dtype=float),
        verts,
        sig,
        lines,
    )
    return verts, sig


def _normalised(camera, uv):
    """``K^-1 (u, v, 1)`` of ideal px (N, 2) for ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``."""
    (fx, skew, cx), (_, fy, cy) = camera.K[:2].tolist()
    out = np.empty((len(uv), 2))
    y = out[:, 1]
    np.divide(uv[:, 1] - cy, fy, out=y)
    np.divide(uv[:, 0] - cx - skew * y, fx, out=out[:, 0])
    return out


def _median_sigma(sig, ok, params) -> float:
    """The mechanism's scalar vertex sigma: median of the edge-fit estimates, scaled, floored."""
    # the median of the finite values, on Python floats (a dozen values: numpy's
    # per-call overhead would dominate)
    s_ok = sorted(x for x in sig[ok].tolist() if math.isfinite(x))
    n = len(s_ok)
    sigma = 0.5 * (s_ok[(n - 1) // 2] + s_ok[n // 2]) if n else float("nan")
    if params.subpixel:
        sigma *= params.vertex_sigma_scale
    return max(sigma, params.min_sigma_px) if np.isfinite(sigma) else params.min_sigma_px


def _gls_fit(P_all, uv, found, cov4, sigma, camera, params, start, sides=None) -> GLSResult | None:
    """The GLS PnP of the ``found`` vertices, whitened by ``cov4`` (one compiled call).

    ``cov4`` (n, 4, 4) is the edge-fit propagation times ``params.vertex_cov_scale``;
    a petal without it (no sub-pixel edges) gets independent coordinates of the
    scalar ``sigma``; ``params.min_sigma_px`` floors every coordinate.  With
    ``sides = (B_all, foot, base_n, base_ok, cov6)`` the side lines 0 and 2 of
    each petal whose vertex is used enter too, as distances from their base
    ends (:func:`~dockpose.vision.consistency.mechanism_gls_lines_kernel`).
    None when the fit is degenerate.
    """
    noise = (sigma, params.min_sigma_px**2, params.vertex_cov_scale, camera.K)
    start_rt = (np.ascontiguousarray(start.R), np.ascontiguousarray(start.t_mm), 10)
    if sides is not None:
        B_all, foot, base_n, base_ok, cov6 = sides
        st, R, t, chi2, cov, it, rms, n_obs = mechanism_gls_lines_kernel(
            P_all, B_all, uv, foot, base_n, found, found & base_ok, cov6, *noise, *start_rt
        )
    else:
        n = int(found.sum())
        n_obs = 2 * n
        st, R, t, chi2, cov, it, rms = mechanism_gls_kernel(
            P_all, uv, found, cov4, *noise, *start_rt, np.empty((2 * n, 2 * n))
        )
    if st == 2:
        return None
    return GLSResult(
        "ok" if st == 0 else "not_converged", Pose(R, t), cov, chi2, n_obs - 6, it, rms
    )


_NAN_TO_NUM_MAX = float(np.finfo(float).max)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _nan_to_num(x):
    """``np.nan_to_num`` of one float (NaN 0, infinities the largest finite floats)."""
    if math.isnan(x):
        return 0.0
    if math.isinf(x):
        return _NAN_TO_NUM_MAX if x > 0.0 else -_NAN_TO_NUM_MAX
    return x


@njit(cache=True, nogil=True)
def _side_observations_kernel(
    verts, vb, base_px, base_lines, bb, found, K, P_all, uv, foot, n, ok, P_used, xy_used
):
    """The arithmetic of :func:`_side_observations` on its (2 n, 2) arrays, into ``uv`` ..

    Per row: ``uv = verts - vb``; the measured side line's normal ``n`` and the
    point ``foot`` of it near the base end, moved by the line's bias ``bb``
    (both NaN-free as ``np.nan_to_num`` leaves them; ``ok`` where ``foot`` was
    finite).  The ``found`` rows, in order, also give
    :func:`~dockpose.vision.pnp.solve_pnp`'s inputs: their object points
    ``P_used`` (rows of ``P_all``) and ``uv`` normalised by ``K^-1``
    (``xy_used``; the arithmetic of :func:`_normalised`).  One loop instead of a
    few dozen small array operations per fit.
    """
    m = verts.shape[0]
    for r in range(m):
        uv[r, 0] = verts[r, 0] - vb[r, 0]
        uv[r, 1] = verts[r, 1] - vb[r, 1]
        nx = np.cos(base_lines[r, 0])
        ny = np.sin(base_lines[r, 0])
        d = (nx * base_px[r, 0] + ny * base_px[r, 1]) - base_lines[r, 1]
        d = d - (nx * bb[r, 0] + ny * bb[r, 1])
        fx = base_px[r, 0] - d * nx
        fy = base_px[r, 1] - d * ny
        ok[r] = np.isfinite(fx) and np.isfinite(fy)
        foot[r, 0] = _nan_to_num(fx)
        foot[r, 1] = _nan_to_num(fy)
        n[r, 0] = _nan_to_num(nx)
        n[r, 1] = _nan_to_num(ny)
    f_x, skew, c_x = K[0, 0], K[0, 1], K[0, 2]
    f_y, c_y = K[1, 1], K[1, 2]
    j = 0
    for r in range(m):
        if found[r]:
            for c in range(3):
                P_used[j, c] = P_all[r, c]
            y = (uv[r, 1] - c_y) / f_y
            xy_used[j, 0] = (uv[r, 0] - c_x - skew * y) / f_x
            xy_used[j, 1] = y
            j += 1


def _side_observations(camera, geom, M2C, origins, verts, obs, found):
    """Bias-corrected vertices and the side-line inputs of :func:`_gls_fit` at a pose.

    ``obs`` is ``(base_px, base_lines, cov6)`` of :func:`measure_vertices`; the
    perspective biases of the vertices and of the side lines at their base ends
    are predicted from ``M2C`` (``centre_line_bias_kernel``, the kernel of
    :func:`~dockpose.vision.vertices.centre_line_biases_px`, called directly).
    Returns ``(uv, sides, P_used, xy_used)``, the last two the ``found``
    vertices' object points and normalised image points (the PnP's inputs).
    """
    base_px, base_lines, cov6 = obs[:3]
    m = len(verts)
    c = np.ascontiguousarray
    vb, bb = np.empty((m, 2)), np.empty((m, 2))
    P_all = c(geom.vertices_mm, dtype=float)
    K = c(camera.K, dtype=float)
    centre_line_bias_kernel(
        c(geom.edges_mm, dtype=float).reshape(geom.n_petals, 3, 2, 2, 3),
        P_all,
        base_ends_mm(geom),
        c(M2C.R),
        c(M2C.t_mm),
        K,
        c(origins, dtype=float),
        NO_DISTORTION,
        vb,
        bb,
    )
    uv, foot, n, ok = np.empty((m, 2)), np.empty((m, 2)), np.empty((m, 2)), np.empty(m, bool)
    n_used = int(found.sum())
    P_used, xy_used = np.empty((n_used, 3)), np.empty((n_used, 2))
    _side_observations_kernel(
        c(verts, dtype=float),
        vb,
        c(base_px, dtype=float),
        c(base_lines, dtype=float),
        bb,
        found,
        K,
        P_all,
        uv,
        foot,
        n,
        ok,
        P_used,
        xy_used,
    )
    return uv, (base_ends_mm(geom), foot, n, ok, cov6), P_used, xy_used


def _solve_mechanism(mechanism, verts, sig, camera, params, M2C_pred, rois, cov4=None, obs=None):
    """PnP on the found vertices, with the bias correction, whitened by the vertex covariance.

    The closed-form / warm-started PnP (:func:`~dockpose.vision.pnp.solve_pnp`)
    gives the start; the generalised least-squares refinement with the per-petal
    vertex covariances gives the pose, its covariance and the chi-square
    statistic.  The perspective bias is subtracted as predicted from the
    commanded pose and, where the measured pose predicts it differently (the
    passive mechanism can be 5 deg / 25 mm from ``p*``), from the measured pose
    and solved again.

    With ``obs`` (:func:`measure_vertices`) and ``params.side_lines``, the side
    lines 0 and 2 enter the GLS too (:func:`_gls_fit`).

    Returns ``(fit, uv, found, C4, sigma, sides)``: the
    :class:`~dockpose.vision.pnp.GLSResult` (None when the PnP failed), the
    bias-corrected vertices (2 n, 2), the mask of those used, the vertex
    covariances (n, 4, 4), the scalar sigma and the side-line inputs (or None).
    """
    geom = mechanism_geometry(mechanism)
    origins = _roi_origins(rois)
    ok = np.isfinite(verts).all(axis=1)
    P_all = geom.vertices_mm
    sigma = _median_sigma(sig, ok, params)
    if cov4 is not None and params.subpixel:
        C4 = cov4
    else:  # (no edge-fit propagation: the scalar sigma for every petal)
        C4 = np.full((len(ok) // 2, 4, 4), np.nan)
    bias_mode = params.bias_correction
    uv = verts
    use_sides = _uses_side_lines(params, obs, cov4)
    sides = None
    P_used = xy_used = None
    if bias_mode is BiasCorrection.COMMANDED:
        # the bias varies slowly with the pose: the commanded pose predicts it well
        if use_sides:
            uv, sides, P_used, xy_used = _side_observations(
                camera, geom, M2C_pred, origins, verts, obs, ok
            )
        else:
            uv = verts - centre_line_bias_all_px(camera.K, geom, M2C_pred, origins)
    if P_used is None:
        P_used, xy_used = P_all[ok], _normalised(camera, uv[ok])
    res = solve_pnp(
        P_used,
        xy_used,
        refine=params.pnp_refine,
        sigma_px=sigma,
        focal_px=camera.focal_px,
        initial_pose_obj2C=M2C_pred if params.warm_start else None,
    )
    if res.status != "ok":
        return None, uv, ok, C4, sigma, sides
    fit = _gls_fit(P_all, uv, ok, C4, sigma, camera, params, res.pose_obj2C, sides)
    if fit is None or not fit.ok:
        return None, uv, ok, C4, sigma, sides
    # the bias again from the measured pose where it is far from the predicted one
    refresh = bias_mode is BiasCorrection.ESTIMATE
    if bias_mode is BiasCorrection.COMMANDED:
        # (trace form of the angle: exact enough at the threshold, and no scipy call)
        est = fit.pose_obj2C
        cos_ang = 0.5 * (float(np.sum(est.R * M2C_pred.R)) - 1.0)
        d = est.t_mm - M2C_pred.t_mm
        dt_mm = math.sqrt(float(d @ d))  # (np.linalg.norm's arithmetic)
        refresh = dt_mm > params.bias_refresh_mm or cos_ang < np.cos(params.bias_refresh_rad)
    if refresh:
        uv2, sides2 = _biased_observations(
            camera, geom, fit.pose_obj2C, origins, verts, obs, use_sides, ok
        )
        fit2 = _gls_fit(P_all, uv2, ok, C4, sigma, camera, params, fit.pose_obj2C, sides2)
        if fit2 is not None and fit2.ok:
            return fit2, uv2, ok, C4, sigma, sides2
    return fit, uv, ok, C4, sigma, sides


def _uses_side_lines(params, obs, cov4) -> bool:
    """Whether the GLS takes the side lines too (``params.side_lines``, and the edge fits'
    observations and covariances there to give them)."""
    return obs is not None and params.side_lines and params.subpixel and cov4 is not None


def _biased_observations(camera, geom, M2C, origins, verts, obs, use_sides, found):
    """The vertices less their perspective bias predicted at ``M2C``, and the side-line
    inputs of :func:`_gls_fit` (None without ``use_sides``): ``(uv, sides)``."""
    if use_sides:
        uv, sides, _, _ = _side_observations(camera, geom, M2C, origins, verts, obs, found)
        return uv, sides
    return verts - centre_line_bias_all_px(camera.K, geom, M2C, origins), None


def _roi_origins(rois) -> np.ndarray:
    """Each petal's averaging origin of its centre lines (its ROI's centre, or (0, 0)
    outside the image), (n, 2) px."""
    return np.array([r.centre_uv_px if r.inside else (0.0, 0.0) for r in rois])


def _rebiased_fit(mechanism, verts, camera, params, rois, obs, cov4, keep, C4, sigma, g):
    """The fit ``g`` of the ``keep`` vertices again, with the perspective biases predicted
    at its own pose (None when that fit fails).

    A fit that left out a gross error started from observations whose biases were
    predicted at the pose that error had pulled (mm off, with the estimated
    correction): every kept vertex then carries a shared error of some 0.05 px,
    which the pose absorbs as a depth shift of several sd while the test passes.
    Returns ``(fit, uv)``.
    """
    geom = mechanism_geometry(mechanism)
    origins = _roi_origins(rois)
    use_sides = _uses_side_lines(params, obs, cov4)
    uv, sides = _biased_observations(
        camera, geom, g.pose_obj2C, origins, verts, obs, use_sides, keep
    )
    P_all = geom.vertices_mm
    g2 = _gls_fit(P_all, uv, keep, C4, sigma, camera, params, g.pose_obj2C, sides)
    if g2 is None or not g2.ok:
        return None
    return g2, uv


#: the widths as a whole disagree (blur, a wrong width in the file) when the median
#: squared whitened width residual exceeds this: 4, a median |z| of 2 (a consistent
#: mechanism's median is 0.45, the chi-square median of one degree of freedom)
_WIDTHS_COMMON_MEDIAN = 4.0


def _widened_for_bar_widths(mechanism, camera, params, M2C, rois, cov4, obs, found):
    """``(cov4, obs)`` with the centre lines of the bars whose width disagrees widened, or None.

    Each used side's width residual at ``M2C`` against its modelled variance
    (:func:`~dockpose.vision.consistency.bar_width_residuals`): a side whose
    squared whitened residual exceeds the chi-square quantile of one degree of
    freedom at the 99.9 % level shared by the sides tested (Bonferroni) has an
    edge off by about the residual ``r``, so its centre line may be off by
    ``r / 2`` (which edge is unknown): ``r^2 / 4`` on the centre line's offset
    variance (:func:`~dockpose.vision.consistency.widened_obs_covs`).  None when
    no side disagrees, when the widths disagree as a whole (median whitened
    square above :data:`_WIDTHS_COMMON_MEDIAN`: a common cause such as blur,
    which moves both edges of a bar alike), or without the edge lines.
    """
    if not (params.bar_width_test and _uses_side_lines(params, obs, cov4)) or len(obs) < 4:
        return None
    normal6, offset6, lcov6 = obs[3]
    M = len(offset6)
    r, var = np.empty((M, 3)), np.empty((M, 3))
    c = np.ascontiguousarray
    # (the kernel itself: it runs on every mechanism of every frame)
    n, z2_max = bar_width_residuals_kernel(
        normal6.reshape(6 * M, 2),
        offset6.reshape(6 * M),
        lcov6.reshape(6 * M, 3),
        mechanism_geometry(mechanism).edges_mm,
        c(M2C.R, dtype=float),
        c(M2C.t_mm, dtype=float),
        c(camera.K, dtype=float),
        found,
        r,
        var,
    )
    if n == 0:
        return None
    limit = chi2_quantile(1, 1.0 - (1.0 - CHI2_LEVEL) / n)
    if z2_max <= limit:  # (most mechanisms: no side disagrees)
        return None
    tested = np.isfinite(r)
    z2 = np.where(tested, r * r / np.where(tested, var, 1.0), 0.0)
    if float(np.median(z2[tested])) > _WIDTHS_COMMON_MEDIAN:
        return None
    bad = tested & (z2 > limit)
    if int(bad.sum()) != 1:
        # none, or several bars at once: a common cause (blur thins every narrow
        # bar alike), not one edge
        return None
    extra = np.where(bad, 0.25 * r * r, 0.0)
    base_px, base_lines, cov6 = obs[:3]
    cov6_w = widened_obs_covs(normal6, offset6, extra, _roi_origins(rois), base_px, cov6)
    return np.ascontiguousarray(cov6_w[:, :4, :4]), (base_px, base_lines, cov6_w, obs[3])


def _drop_candidates(ok):
    """Masks of the vertices to drop in the gross-error search: each petal, then each vertex."""
    n = len(ok) // 2
    out = []
    for i in range(n):
        if ok[2 * i] and ok[2 * i + 1]:
            m = np.zeros(2 * n, dtype=bool)
            m[2 * i : 2 * i + 2] = True
            out.append(m)
    for j in np.flatnonzero(ok):
        m = np.zeros(2 * n, dtype=bool)
        m[j] = True
        out.append(m)
    return out


def _disagreeing_petal(fit, P_all, uv, ok, C4, sigma, camera, params, sides):
    """The petal that disagrees most with the pose of the others, or None (leave one petal out).

    For each petal with a used vertex, the fit without it (``g``) and the drop
    of the statistic ``D = chi2 - chi2_g`` on the ``r = dof - dof_g`` degrees of
    freedom it removes: with the model right, ``D`` is chi-square with ``r``
    degrees of freedom (the petal's residual against the others' prediction of
    it, whitened by its own and the prediction's covariance: its studentised
    residual).  It is judged against the others' own scatter,
    ``D / max(1, chi2_g / dof_g)`` (noise above the model in every petal is the
    variance factor's business, not an outlier), at the 99.9 % level shared by
    the ``n`` petals tested (Bonferroni, ``1 - 0.001 / n`` each).  ``D <= chi2``,
    so a fit whose whole statistic is below every petal's threshold needs no
    refit (most frames).

    Returns ``(g, keep)`` of the most significant disagreeing petal (its fit
    without it and the mask of the vertices kept), or None when none disagrees
    or fewer than two petals can be tested.
    """
    n = len(ok) // 2
    # (on Python ints: a dozen numpy scalar operations per petal cost more than the test)
    okl = ok.tolist()
    used = [int(okl[2 * i]) + int(okl[2 * i + 1]) for i in range(n)]
    n_used = sum(used)
    cand = [i for i in range(n) if used[i] and n_used - used[i] >= 4]
    if len(cand) < 2:
        return None
    level = 1.0 - (1.0 - CHI2_LEVEL) / len(cand)
    # a petal removes at least 2 degrees of freedom per vertex it has (the
    # count, not numpy's logical sum of two bools, which gave 2 for both)
    if all(fit.chi2 <= chi2_quantile(2 * used[i], level) for i in cand):
        return None
    worst, worst_excess = None, 0.0
    for i in cand:
        keep = ok.copy()
        keep[2 * i : 2 * i + 2] = False
        g = _gls_fit(P_all, uv, keep, C4, sigma, camera, params, fit.pose_obj2C, sides)
        if g is None or not g.ok or g.dof <= 0:
            continue
        removed = fit.dof - g.dof
        drop = (fit.chi2 - g.chi2) / max(1.0, g.chi2 / g.dof)
        excess = drop / chi2_quantile(removed, level)
        if excess > 1.0 and excess > worst_excess:
            worst, worst_excess = (g, keep), excess
    return worst


def _consistent_solve(mechanism, verts, sig, camera, params, M2C_pred, rois, cov4=None, obs=None):
    """PnP and the chi-square test of its whitened residuals; gross-error removal.

    The test (:func:`dockpose.vision.consistency.chi2_test`): the GLS statistic
    at 99.9 % with ``2 N - 6`` degrees of freedom.  A mechanism that fails it
    has a vertex (or petal) off by more than its noise: each petal, and each
    vertex, is left out in turn, and the best of those fits is taken only if
    at least ``params.min_vertices_after_drop`` vertices remain, it passes the
    test with margin (99 %), leaving out explains the failure (the statistic
    drops by more than the 99.9 % quantile of the removed degrees of freedom),
    and the position sd grows by at most ``params.max_sd_growth_after_drop``;
    otherwise ``INCONSISTENT_VERTICES`` (a refusal, not a confident error).
    A mechanism that passes is also tested petal by petal against the pose of
    the others (:func:`_disagreeing_petal`, ``params.petal_outlier_test``): a
    petal that disagrees is left out on the same terms, or the mechanism is
    ``INCONSISTENT_VERTICES``.

    Returns ``(fit, vertices used (2 n, 2; NaN rows unused), sigma_px, status)``
    with a :class:`MechanismStatus` (``OK``, ``PNP_FAILED`` or ``INCONSISTENT_VERTICES``).
    """
    fit, uv, ok, C4, sigma, sides = _solve_mechanism(
        mechanism, verts, sig, camera, params, M2C_pred, rois, cov4, obs
    )
    if fit is None:
        return None, np.where(ok[:, None], uv, np.nan), sigma, MechanismStatus.PNP_FAILED
    # a bar whose width disagrees at the fitted pose has an edge off that the
    # tests below may lack the redundancy to see (three petals for six pose
    # parameters): its centre line widened, the mechanism solved again
    widened = _widened_for_bar_widths(
        mechanism, camera, params, fit.pose_obj2C, rois, cov4, obs, ok
    )
    if widened is not None:
        cov4, obs = widened
        fit, uv, ok, C4, sigma, sides = _solve_mechanism(
            mechanism, verts, sig, camera, params, M2C_pred, rois, cov4, obs
        )
        if fit is None:
            return None, np.where(ok[:, None], uv, np.nan), sigma, MechanismStatus.PNP_FAILED
    P_all = mechanism_geometry(mechanism).vertices_mm
    pos_var = float(np.trace(fit.cov_6x6[3:, 3:]))
    if chi2_test(fit.chi2, fit.dof):
        if not params.petal_outlier_test:
            return fit, np.where(ok[:, None], uv, np.nan), sigma, MechanismStatus.OK
        # the sum can pass while one petal disagrees with the others (a wrong
        # side line under blur, an edge biased by the light): each petal
        # against the pose of the others
        worst = _disagreeing_petal(fit, P_all, uv, ok, C4, sigma, camera, params, sides)
        if worst is None:
            return fit, np.where(ok[:, None], uv, np.nan), sigma, MechanismStatus.OK
        g, keep = worst
        if (
            keep.sum() >= params.min_vertices_after_drop
            and chi2_test(g.chi2, g.dof, level=0.99)
            and np.trace(g.cov_6x6[3:, 3:]) <= params.max_sd_growth_after_drop**2 * pos_var
        ):
            return _left_out(
                mechanism, verts, camera, params, rois, obs, cov4, keep, C4, sigma, g, uv, fit
            )
        return fit, np.where(ok[:, None], uv, np.nan), sigma, MechanismStatus.INCONSISTENT_VERTICES
    best, best_ok = None, None
    for drop in _drop_candidates(ok):
        keep = ok & ~drop
        if keep.sum() < params.min_vertices_after_drop:
            continue
        g = _gls_fit(P_all, uv, keep, C4, sigma, camera, params, fit.pose_obj2C, sides)
        if g is None or not g.ok or (best is not None and g.chi2 >= best.chi2):
            continue
        removed = fit.dof - g.dof  # (a side line goes with the vertex it bounds)
        if (
            chi2_test(g.chi2, g.dof, level=0.99)
            and fit.chi2 - g.chi2 > chi2_quantile(removed)
            and np.trace(g.cov_6x6[3:, 3:]) <= params.max_sd_growth_after_drop**2 * pos_var
        ):
            best, best_ok = g, keep
    if best is not None:
        return _left_out(
            mechanism, verts, camera, params, rois, obs, cov4, best_ok, C4, sigma, best, uv, fit
        )
    return fit, np.where(ok[:, None], uv, np.nan), sigma, MechanismStatus.INCONSISTENT_VERTICES


def _left_out(mechanism, verts, camera, params, rois, obs, cov4, keep, C4, sigma, g, uv, fit):
    """:func:`_consistent_solve`'s result once a petal or vertex is left out: the fit of
    the rest with the biases at its own pose (:func:`_rebiased_fit`), tested again
    (99.9 %); ``INCONSISTENT_VERTICES`` when that fit fails or does not pass."""
    if params.bias_correction is BiasCorrection.NONE:  # no biases to predict again
        return g, np.where(keep[:, None], uv, np.nan), sigma, MechanismStatus.OK
    again = _rebiased_fit(mechanism, verts, camera, params, rois, obs, cov4, keep, C4, sigma, g)
    if again is None:
        return (
            fit,
            np.where(keep[:, None], uv, np.nan),
            sigma,
            MechanismStatus.INCONSISTENT_VERTICES,
        )
    g2, uv2 = again
    if not chi2_test(g2.chi2, g2.dof):
        return (
            g2,
            np.where(keep[:, None], uv2, np.nan),
            sigma,
            MechanismStatus.INCONSISTENT_VERTICES,
        )
    return g2, np.where(keep[:, None], uv2, np.nan), sigma, MechanismStatus.OK


def _measure_mechanism(
    mech, M2C, verts, sig, rois, camera, params, timer, cov4=None, obs=None
) -> MechanismMeasurement:
    """Status, PnP and consistency test of one mechanism from its vertices."""
    n_found = int(np.isfinite(verts).all(axis=1).sum())
    n_inside = sum(r.inside for r in rois)
    if 2 * n_inside < 4:
        return MechanismMeasurement(MechanismStatus.ROI_OUTSIDE_IMAGE, verts, n_found, rois=rois)
    if n_found < 4:
        return MechanismMeasurement(MechanismStatus.TOO_FEW_VERTICES, verts, n_found, rois=rois)
    fit, used, sigma, st = _consistent_solve(mech, verts, sig, camera, params, M2C, rois, cov4, obs)
    timer.lap("pnp")
    n_used = int(np.isfinite(used).all(axis=1).sum())
    if fit is None:
        return MechanismMeasurement(st, used, n_used, sigma_px=sigma, rois=rois)
    rms = float(fit.rms_px)
    if st != "ok":
        return MechanismMeasurement(
            st, used, n_used, rms_px=rms, sigma_px=sigma, rois=rois, chi2=fit.chi2, dof=fit.dof
        )
    return MechanismMeasurement(
        MechanismStatus.OK,
        used,
        n_used,
        fit.pose_obj2C,
        fit.cov_6x6,
        rms,
        sigma,
        rois,
        fit.chi2,
        fit.dof,
    )


def _mechanism_tracked(img, camera, mech, M2C, vertices, params, timer) -> MechanismMeasurement:
    """A mechanism's PnP and test from its vertices, with the Hough path as fallback."""
    m = _measure_mechanism(mech, M2C, *vertices[:3], camera, params, timer, *vertices[3:])
    if params.seed is SeedSource.TRACK and m.status in _TRACKING_FAILED:
        # a tracked seed may have locked onto the wrong edge (large
        # commanded-pose errors): the whole mechanism again by the Hough path
        hough = replace(params, seed="hough")
        (vh,) = measure_vertices(img, camera, (mech,), (M2C,), hough, timer)
        m = _measure_mechanism(mech, M2C, *vh[:3], camera, hough, timer, *vh[3:])
    return m


def _pose_from_vertices(camera, mech, verts_px, M2C_guess: Pose) -> Pose | None:
    """``M2C`` fitted to ideal-px vertices (2 n, 2) from a guess, untested; None if < 4."""
    ok = np.isfinite(verts_px).all(axis=1)
    if ok.sum() < 4:
        return None
    rvec, _ = cv2.Rodrigues(M2C_guess.R)
    tvec = np.asarray(M2C_guess.t_mm, dtype=float).reshape(3, 1)
    obj = mechanism_geometry(mech).vertices_mm[ok]
    good, rvec, tvec = cv2.solvePnP(
        obj, verts_px[ok], camera.K, None, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE
    )
    if not good or not np.isfinite(tvec).all():
        return None
    return Pose(cv2.Rodrigues(rvec)[0], tvec.ravel())


def _passive_tracked_from(
    img, camera, passive, P2C, params, timer, refit_params=None
) -> MechanismMeasurement:
    """The passive mechanism tracked from one predicted pose (no Hough fallback).

    A coarse pose (an acquisition hypothesis) can give the right vertices but a
    poor prediction of their perspective bias and a poor PnP start: when the
    test fails with enough vertices, they fix a better pose to track from once
    more.  If that fails too, once more with ``refit_params`` (the ordinary
    tracking margins, when ``params`` has an acquisition's wide ones): wide
    margins let a side lock onto a neighbouring petal's parallel bar (a 6-petal
    mechanism at a corner of the docking conditions), which the pose from the
    vertices, good to a few px, does not need.
    """
    (v,) = measure_vertices(img, camera, (passive,), (P2C,), params, timer)
    m = _measure_mechanism(passive, P2C, *v[:3], camera, params, timer, *v[3:])
    if m.status in _FIT_FAILED and m.n_vertices >= 4:
        P2C_v = _pose_from_vertices(camera, passive, m.vertices_px, P2C)
        if P2C_v is not None:
            for prm in (params, refit_params):
                if prm is None:
                    break
                (v,) = measure_vertices(img, camera, (passive,), (P2C_v,), prm, timer)
                m = _measure_mechanism(passive, P2C_v, *v[:3], camera, prm, timer, *v[3:])
                if m.status not in _FIT_FAILED:
                    break
    return m


def _passive_from_priors(
    img, camera, active, passive, A2C, P2A_expected, P2A_prior, failed, params, timer
) -> MechanismMeasurement:
    """The passive mechanism from ``p*`` and then from acquisition hypotheses (or ``failed``)."""
    if P2A_prior is not None:
        m = _passive_tracked_from(img, camera, passive, A2C @ P2A_expected, params, timer)
        if m.status == "ok":
            return m
    if not params.acquire or params.seed != "track":
        return failed
    hyps = iter_passive_hypotheses(
        img, camera, passive, A2C, P2A_expected, params.docking, active
    )  # (lazy: the search stops at the first hypothesis that passes)
    # a coarse hypothesis can be off by more than the tracking margin and
    # angular range (a few degrees of tilt turn the sides of a petal seen
    # obliquely): wider ones from it
    wide = replace(
        params,
        margin_mm=max(params.margin_mm, params.acquire_margin_mm),
        angle_tol_rad=max(params.angle_tol_rad, params.acquire_angle_tol_rad),
    )
    A2C_inv = A2C.inverse()
    for P2A in hyps:
        timer.lap("acquire")
        m = _passive_tracked_from(img, camera, passive, A2C @ P2A, wide, timer, params)
        # a hypothesis that passes the test but lies outside the docking
        # conditions is a wrong lock (the frame would refuse it): try the next
        if m.status == "ok" and (
            params.docking_slack is None
            or params.docking.contains(A2C_inv @ m.pose_M2C, P2A_expected, params.docking_slack)
        ):
            return m
    return failed


def _completed(
    img, camera, mech, m: MechanismMeasurement, params, timer, M2C_pred: Pose | None = None
) -> MechanismMeasurement:
    """Track a measured mechanism once more from its measured pose when vertices are
    missing, or when that pose is far from ``M2C_pred``, the one it was tracked from.

    A prior that is off (a coarse acquisition hypothesis, the previous frame's
    pose) may leave some petals outside their tracking margins while the others
    give a consistent pose; from that pose all visible petals are in reach.  And
    edges sampled over the ranges a prior several px off predicted can carry a bias
    the test does not see (a side line's base end); from the measured pose they are
    sampled where they are (``params.retrack_shift_px``).
    """
    if m.status != "ok":
        return m
    far = (
        M2C_pred is not None
        and params.retrack_shift_px is not None
        and _vertex_shift_px(camera, mech, M2C_pred, m.pose_M2C) > params.retrack_shift_px
    )
    if not far and m.n_vertices >= 2 * sum(r.inside for r in m.rois):
        return m
    (v,) = measure_vertices(img, camera, (mech,), (m.pose_M2C,), params, timer)
    m2 = _measure_mechanism(mech, m.pose_M2C, *v[:3], camera, params, timer, *v[3:])
    if far:
        return m2 if m2.status == "ok" and m2.n_vertices >= m.n_vertices else m
    return m2 if m2.status == "ok" and m2.n_vertices > m.n_vertices else m


def _vertex_shift_px(camera, mech, M2C_a: Pose, M2C_b: Pose) -> float:
    """The largest image distance between the vertices at two poses, px."""
    P = mechanism_geometry(mech).vertices_mm
    d = camera.project_from(M2C_a, P) - camera.project_from(M2C_b, P)
    return float(np.sqrt((d * d).sum(axis=1)).max())


def measure_frame(
    image: np.ndarray,
    camera,
    active,
    passive,
    A2A_home: Pose,
    P2A_expected: Pose,
    params: MeasureParams | None = None,
    timings: dict | None = None,
    P2A_prior: Pose | None = None,
) -> FrameMeasurement:
    """Measure ``P2A`` in one frame (paper 001, section 4).

    Parameters
    ----------
    image : ndarray, shape (H, W), uint8, uint16 or float32
        The grey-level frame.
    camera : dockpose.vision.camera.Camera
        Intrinsics, distortion and ``A_home2C``.
    active, passive : Mechanism
        The two mechanisms (frames A and P, mm).
    A2A_home : Pose
        Commanded active pose (frames file ``a*``), mm.
    P2A_expected : Pose
        The nominal ``P2A`` (frames file ``p*``), mm: the true ``P2A`` lies within
        ``params.docking`` of it.  Used only to find the passive petals.
    params : MeasureParams, optional
    timings : dict, optional
        When given, wall time per step (:data:`STEPS`) is added to it, s.
    P2A_prior : Pose, optional
        A better guess of ``P2A`` than ``p*`` (the previous frame's measurement,
        :func:`measure_frames`): the passive petals are tracked from it first.

    Returns
    -------
    FrameMeasurement

    Notes
    -----
    The passive mechanism is tracked from ``P2A_prior`` (or ``p*``); when that
    fails, from ``p*``, and then (``params.acquire``) from each pose hypothesis
    of :func:`dockpose.vision.acquire.passive_hypotheses`, searched over the
    docking conditions around ``p*``, the first that passes the consistency test
    kept.
    """
    params = params or MeasureParams()
    timer = _Timer(timings)
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"measure_frame: need a grey-level (H, W) image, got shape {img.shape}")
    if img.dtype.kind not in "uif":
        raise ValueError(f"measure_frame: need integer or float grey levels, got dtype {img.dtype}")
    P2A_first = P2A_expected if P2A_prior is None else P2A_prior
    A2C_pred, P2C_pred = camera_poses_from_commanded(camera.A_home2C, A2A_home, P2A_first)
    timer.lap("roi")
    per_mech = measure_vertices(img, camera, (active, passive), (A2C_pred, P2C_pred), params, timer)
    a = _mechanism_tracked(img, camera, active, A2C_pred, per_mech[0], params, timer)
    p = _mechanism_tracked(img, camera, passive, P2C_pred, per_mech[1], params, timer)
    if p.status != "ok":
        # the passive mechanism from the measured active pose: again from p* when
        # the prior was the previous frame's, then acquired over the docking conditions
        A2C = a.pose_M2C if a.status == "ok" else A2C_pred
        p = _passive_from_priors(
            img, camera, active, passive, A2C, P2A_expected, P2A_prior, p, params, timer
        )
    a = _completed(img, camera, active, a, params, timer)
    # (the passive mechanism only: its prior, p* or the previous frame's pose, may be
    # 25 mm / 5 deg off, the active's commanded pose 2 mm / 0.5 deg)
    p = _completed(img, camera, passive, p, params, timer, P2C_pred)
    results = {"active": a, "passive": p}
    a, p = results["active"], results["passive"]
    status = Status.OK
    for m, name in ((a, "active"), (p, "passive")):
        if m.status != "ok" and status == "ok":
            status = (
                Status.ROI_OUTSIDE_IMAGE
                if m.status == MechanismStatus.ROI_OUTSIDE_IMAGE
                else for_mechanism(m.status, name)
            )
    if status != "ok":
        return FrameMeasurement(status, None, None, a, p)
    # both mechanisms passed their tests; so must their pooled statistic (more
    # power against noise above the model), and the frame's a-posteriori variance
    # factor (pooled over the two, never below the floor) scales the covariances
    if not frame_test((a.chi2, p.chi2), (a.dof, p.dof)):
        return FrameMeasurement(Status.INCONSISTENT, None, None, a, p)
    f_a = f_p = 1.0
    if params.variance_factor_floor is not None:
        # each mechanism's own, never below the frame's pooled factor
        f_a, f_p = mechanism_variance_factors(
            (a.chi2, p.chi2), (a.dof, p.dof), params.variance_factor_floor
        )
    f = max(f_a, f_p)
    rel = relative_pose(a.pose_M2C, p.pose_M2C, f_a * a.cov_6x6, f_p * p.cov_6x6)
    timer.lap("relative")
    if rel.status != "ok" or rel.pose_P2A is None or not np.isfinite(rel.std_user).all():
        return FrameMeasurement(Status.RELATIVE_FAILED, None, None, a, p)
    std = rel.std_user
    if max(std[0], std[1], std[2]) > params.max_std_mm or max(std[3], std[4], std[5]) > (
        params.max_std_deg
    ):
        return FrameMeasurement(Status.IMPRECISE, None, None, a, p)
    if params.docking_slack is not None and not params.docking.contains(
        rel.pose_P2A, P2A_expected, slack=params.docking_slack
    ):
        return FrameMeasurement(Status.OUTSIDE_DOCKING_CONDITIONS, None, None, a, p)
    return FrameMeasurement(Status.OK, rel.pose_P2A, rel.cov_6x6, a, p, rel.std_user, f)


@dataclass(frozen=True)
class FrameInput:
    """One row of a frames file: the image reference and the commanded poses."""

    frame: int
    time_s: float
    image: object  # a path for the loader, or an in-memory ndarray
    A2A_home: Pose
    P2A_expected: Pose


def measure_frames(
    frames: Iterable[FrameInput],
    camera,
    active,
    passive,
    load_image: Callable[[object], np.ndarray] | None = None,
    params: MeasureParams | None = None,
    progress: Callable[[int], None] | None = None,
    timings: dict | None = None,
) -> list[tuple[FrameInput, FrameMeasurement]]:
    """Measure every frame of a sequence; one result per input frame, in order.

    Tracking state: a frame is first tracked from the previous frame's measured
    ``P2A`` (while that was ``ok`` and within the docking conditions of its
    ``p*``); when that fails, from its own ``p*``, then acquired
    (:func:`measure_frame`).

    Parameters
    ----------
    frames : iterable of FrameInput
    camera, active, passive
        As :func:`measure_frame`.
    load_image : callable, optional
        ``load_image(frame.image) -> ndarray``; None when ``image`` is already an array.
    params : MeasureParams, optional
    progress : callable, optional
        Called with 1 after each frame (e.g. a rich progress bar's advance).
    timings : dict, optional
        Per-step wall time, s (see :func:`measure_frame`), plus ``"load"``.

    Returns
    -------
    list of (FrameInput, FrameMeasurement)
    """
    params = params or MeasureParams()
    out = []
    prior = None  # the previous frame's P2A while it was measured and within the range
    for fr in frames:
        t0 = time.perf_counter()
        img = load_image(fr.image) if load_image is not None else fr.image
        if timings is not None:
            timings["load"] = timings.get("load", 0.0) + time.perf_counter() - t0
        m = measure_frame(
            img, camera, active, passive, fr.A2A_home, fr.P2A_expected, params, timings, prior
        )
        out.append((fr, m))
        prior = None
        if m.status == "ok" and params.docking.contains(m.P2A, fr.P2A_expected, slack=1.5):
            prior = m.P2A
        if progress is not None:
            progress(1)
    return out


EXTRA_COLUMNS = (
    "n_vertices_active",
    "n_vertices_passive",
    "rms_px_active",
    "rms_px_passive",
    "std_x_mm",
    "std_y_mm",
    "std_z_mm",
    "std_rx_deg",
    "std_ry_deg",
    "std_rz_deg",
)


def measurement_columns(results: list[FrameMeasurement]) -> tuple[list, list[str], dict]:
    """Per-frame output columns of a batch of measurements.

    Parameters
    ----------
    results : list of FrameMeasurement

    Returns
    -------
    poses : list of (Pose or None)
        Measured ``P2A`` (None for a frame not measured).
    status : list of str
    extra : dict of str -> list
        :data:`EXTRA_COLUMNS`: vertices used per mechanism, reprojection RMS (px)
        and the standard deviations of ``P2A`` (mm, deg); NaN where not available.
    """
    poses = [r.P2A for r in results]
    status = [r.status for r in results]
    extra: dict[str, list] = {c: [] for c in EXTRA_COLUMNS}
    for r in results:
        extra["n_vertices_active"].append(int(r.active.n_vertices))
        extra["n_vertices_passive"].append(int(r.passive.n_vertices))
        extra["rms_px_active"].append(float(r.active.rms_px))
        extra["rms_px_passive"].append(float(r.passive.rms_px))
        std = r.std_user_or_nan()
        for c, v in zip(EXTRA_COLUMNS[4:], std, strict=True):
            extra[c].append(float(v))
    return poses, status, extra
