"""Right or silent where the chi-square sum is not enough (issue 9, session 6).

Two kinds of error passed the mechanism's chi-square test (99.9 %) and gave
``ok`` frames 5-6 of their own sd off on the random family (BENCHMARKS.md,
"Vision: the confident-wrong frames"):

- one petal disagreeing with the others (a side line wrong under blur) while
  the sum of all petals' whitened residuals stays inside the test: each petal
  is now tested against the pose of the others (leave one petal out);
- the illumination bias of petals whose light field failed the planarity test,
  left uncorrected and without any uncertainty: the shift the refused field
  would give is now the edge's possible bias (``shift^2 / 3`` on its offset),
  as for a corrected edge.

(session 8) And one error no residual of the fit can show: an edge of a short,
thin bar found 0.05 px off on every one of its few points (the image's own
profile, not noise: a noise-free render gives the same), on a mechanism left
with three petals, whose leave-one-petal-out test has too little redundancy to
see it.  The bar's two edges then disagree with its width at the fitted pose:
its centre line gets the variance that disagreement allows.

The frames are regenerated from the family's seeded generator as the family
benchmark draws them (design, then each case's frames and renders in order).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dockpose.testing.stranger_vision import render_image
from dockpose.testing.vision_scores import WRONG_SD
from dockpose.vision.consistency import (
    bar_width_residuals,
    chi2_quantile,
    edge_line_covariances,
    obs_covs_of_full_petals,
)
from dockpose.vision.correspond import ideal_px_from_camera_mm, mechanism_geometry
from dockpose.vision.family import (
    CASES,
    FamilyRanges,
    _scene,
    degradation,
    draw_design,
    draw_frame,
)
from dockpose.vision.lines import correct_illumination_ramps, fit_lines_tls, refine_edge_lines
from dockpose.vision.measure import (
    FrameInput,
    MeasureParams,
    _consistent_solve,
    _gls_fit,
    _solve_mechanism,
    _widened_for_bar_widths,
    measure_frames,
)
from dockpose.vision.roi import predict_rois
from dockpose.vision.vertices import base_ends_mm, centre_line, centre_line_bias_all_px, intersect

from .conftest import assert_pose_close, bar_edge_guesses, lit_bars

#: the family benchmark's default image sizes (benchmarks/bench_vision_family.py)
BENCH_RANGES = replace(FamilyRanges(), image_sizes=((1024, 1024), (1280, 1024), (1600, 1200)))


def _bench_case(design_index: int, case: str, seed: int = 1):
    """Design ``design_index`` of the family benchmark and its two frames of ``case``.

    Draws and renders in the benchmark's order (every earlier case's frames are
    rendered too: the renders draw from the same generator).  Returns
    ``(design, frames, images)``, the images as ``read_image`` gives them.
    """
    rng = np.random.default_rng([seed, design_index])
    design = draw_design(rng, BENCH_RANGES)
    for c in CASES:
        edge = c == "prior_edge"
        frames = [draw_frame(rng, design, BENCH_RANGES, at_edge=edge) for _ in range(2)]
        degs = [degradation(rng, c, design) for _ in frames]
        images = [render_image(design, fr, deg, rng) for fr, deg in zip(frames, degs, strict=True)]
        if c == case:
            full = 255.0 if design.bits == 8 else 65535.0
            return design, frames, [(img / full).astype(np.float32) for img in images]
    raise ValueError(case)


@pytest.mark.parametrize(
    ("design_index", "case", "frame"),
    [
        (29, "blur", 0),  # a passive petal's side line off by 6 of its sd, the sum inside the test
        (45, "gradient", 1),  # two passive petals whose light field was refused, uncorrected
        # (session 7) an active vertex 65 px off, left out; the other vertices' biases
        # still those of the pose it had pulled: 0.1 mm deeper, 5.6 and 8.4 sd
        (129, "gradient", 0),
        (129, "bar_occluded", 0),
        # tracked from frame 0's pose (mm off): two passive side lines sampled over the
        # ranges that prior predicted, biased at their base ends: 6.0 sd
        (156, "petal_occluded", 1),
        # (session 8) three active petals left; the inner edge of petal 0's tip bar
        # (3.8 px wide, 7 points) 0.05 px off: 5.1 sd in x
        (138, "petal_occluded", 1),
    ],
)
def test_family_frames_once_confident_wrong_are_right_or_silent(design_index, case, frame):
    """Measured within 5 sd or refused: they were ``ok`` 6.0, 5.1, 5.6, 8.4, 6.0, 5.1 sd off."""
    design, frames, images = _bench_case(design_index, case)
    inputs = [
        FrameInput(k, float(k), img, fr.A2A_home_cmd, fr.P2A_prior)
        for k, (fr, img) in enumerate(zip(frames, images, strict=True))
    ]
    # as the command measures them: the sequence, the command's bias mode
    params = MeasureParams(bias_correction="estimate")
    results = measure_frames(inputs, design.camera, design.active, design.passive, params=params)
    m = results[frame][1]
    if m.status != "ok":
        assert m.P2A is None
        return
    err = m.P2A.xyz_euler_deg() - frames[frame].P2A_true.xyz_euler_deg()
    z = np.abs(err) / m.std_user
    assert z.max() <= WRONG_SD, f"ok but {z.max():.1f} sd off"


def _mechanism_with_petals(n_min: int):
    """A seeded family design's mechanism of at least ``n_min`` petals, its camera and pose."""
    for seed in range(100):
        rng = np.random.default_rng([3, seed])
        design = draw_design(rng, BENCH_RANGES)
        fr = draw_frame(rng, design, BENCH_RANGES)
        A2C, P2C = _scene(design.camera, design.P_fixed2A_home, fr.P2A_true)
        for mech, M2C in ((design.active, A2C), (design.passive, P2C)):
            if len(mech.petals) >= n_min:
                return mech, design.camera, M2C
    raise AssertionError("no design with enough petals")


def test_one_petal_that_disagrees_inside_the_sum_is_left_out():
    """The whole mechanism's statistic passes, one petal's does not: it is left out.

    Exact vertices of a family mechanism with 4 or more petals, one petal's two
    vertices moved together so that the fit's chi-square lies at 80 % of the
    99.9 % quantile (the sum's test passes) while that petal against the pose
    of the others is far beyond the 99.9 % level shared by the petals.
    """
    mech, cam, M2C = _mechanism_with_petals(4)
    rois = predict_rois(cam, mech, M2C)
    truth = ideal_px_from_camera_mm(cam.K, M2C.apply(mech.vertices_mm()))
    sig = np.full(len(truth), 0.02)
    params = MeasureParams(bias_correction=False)
    direction = np.array([[0.6, -0.8], [0.6, -0.8]])
    bad = truth.copy()
    bad[:2] += 0.1 * direction
    fit = _solve_mechanism(mech, bad, sig, cam, params, M2C, rois)[0]
    scale = np.sqrt(0.8 * chi2_quantile(fit.dof) / fit.chi2)  # chi2 ~ bias^2 (no noise)
    bad = truth.copy()
    bad[:2] += 0.1 * scale * direction
    fit = _solve_mechanism(mech, bad, sig, cam, params, M2C, rois)[0]
    assert fit.chi2 < chi2_quantile(fit.dof)  # the sum alone lets it through
    res, used, _, st = _consistent_solve(mech, bad, sig, cam, params, M2C, rois)
    assert st == "ok"
    assert np.isnan(used[:2]).all() and np.isfinite(used[2:]).all()
    assert_pose_close(res.pose_obj2C, M2C, atol_mm=1e-6, atol_deg=1e-6)
    # switched off, the chain before: the petal is used and the pose moved
    old, used_old, _, st_old = _consistent_solve(
        mech, bad, sig, cam, replace(params, petal_outlier_test=False), M2C, rois
    )
    assert st_old == "ok" and np.isfinite(used_old).all()
    assert np.abs(old.pose_obj2C.t_mm - M2C.t_mm).max() > 1e-3
    # exact vertices: no petal disagrees, nothing is left out
    res, used, _, st = _consistent_solve(mech, truth, sig, cam, params, M2C, rois)
    assert st == "ok" and np.isfinite(used).all()


def test_a_refused_light_field_still_reports_the_bias_it_would_correct():
    """Three bars of one group under light rippled across them: the plane is refused.

    The edges are left where they were fitted (biased by the light), and each
    edge's ``ramp_shift_px`` is the shift the fitted field would give, the
    size of the bias the line may carry (so its offset variance gets
    ``shift^2 / 3`` as a corrected edge's does), not zero.  (A saddle,
    ``1 + c (u^2 - v^2)``, was refused here until session 11; the plane explains
    most of its slopes along these edges, so it is now corrected, which lowers
    the edges' RMS bias there by a third.)
    """
    bars = [(0.3, 60.0, 67.0), (0.3 + np.pi / 2, 40.0, 47.0), (2.5, -60.0, -53.0)]
    normals, offsets, ranges, _ = bar_edge_guesses(bars)
    args = (normals, offsets, ranges, [2.5] * 6)
    flat = refine_edge_lines(lit_bars(bars, lambda u, v: np.ones_like(u)), *args)

    def ripple(u, v):
        return 1.0 + 0.3 * np.sin(2 * np.pi * u / 40.0) * np.sin(2 * np.pi * v / 40.0)

    curved = refine_edge_lines(lit_bars(bars, ripple), *args)
    bias = np.abs(curved.offset_px - flat.offset_px)
    assert bias.max() > 0.03  # the light moved the edges
    out = correct_illumination_ramps(curved, [0] * 6)
    np.testing.assert_allclose(out.offset_px, curved.offset_px, atol=1e-9)  # refused: not moved
    assert np.all(out.ramp_shift_px > 0.001)
    assert out.ramp_shift_px.max() > 0.005


def test_a_left_out_gross_error_leaves_no_bias_of_the_pose_it_pulled():
    """Exact vertices with their perspective bias, one of them 63 px off (estimated bias).

    The first fit, pulled mm away by the wrong vertex, predicts every vertex's
    perspective bias wrongly; the vertex is left out, and the rest must be
    solved again with the biases at their own pose: the truth to 1e-5 mm, where
    the biases of the pulled pose leave an error hundreds of times larger.
    """
    mech, cam, M2C = _mechanism_with_petals(5)
    rois = predict_rois(cam, mech, M2C)
    geom = mechanism_geometry(mech)
    origins = np.array([r.centre_uv_px if r.inside else (0.0, 0.0) for r in rois])
    truth = ideal_px_from_camera_mm(cam.K, M2C.apply(mech.vertices_mm()))
    raw = truth + centre_line_bias_all_px(cam.K, geom, M2C, origins)
    sig = np.full(len(truth), 0.02)
    params = MeasureParams(bias_correction="estimate")
    bad = raw.copy()
    bad[4] += (-60.0, 20.0)
    res, used, _, st = _consistent_solve(mech, bad, sig, cam, params, M2C, rois)
    assert st == "ok"
    keep = np.isfinite(used).all(axis=1)
    assert not keep[4] and keep.sum() >= len(keep) - 2
    err = np.abs(res.pose_obj2C.t_mm - M2C.t_mm).max()
    assert err < 1e-5
    # the kept vertices with the biases of the first (pulled) fit
    fit, uv, ok, C4, sigma, sides = _solve_mechanism(mech, bad, sig, cam, params, M2C, rois)
    assert np.abs(fit.pose_obj2C.t_mm - M2C.t_mm).max() > 1.0
    old = _gls_fit(geom.vertices_mm, uv, keep, C4, sigma, cam, params, fit.pose_obj2C, sides)
    assert np.abs(old.pose_obj2C.t_mm - M2C.t_mm).max() > 100 * err


def _edge_lines_with_noise(mech, cam, M2C, rng, sd_px=0.02, n_points=20):
    """Each bar edge's TLS line through ``n_points`` points of its true image (ideal px)
    with Gaussian noise of ``sd_px`` across it: ``(normal, offset, line_cov)`` in side
    order, shapes (M, 6, 2), (M, 6), (M, 6, 3)."""
    geom = mechanism_geometry(mech)
    n = geom.n_petals
    ends = ideal_px_from_camera_mm(cam.K, M2C.apply(geom.edges_mm.reshape(-1, 3))).reshape(-1, 2, 2)
    t = np.linspace(0.25, 0.75, n_points)[None, :, None]
    a, b = ends[:, None, 0], ends[:, None, 1]
    d = (b - a) / np.linalg.norm(b - a, axis=2, keepdims=True)
    across = np.stack([-d[..., 1], d[..., 0]], axis=2)
    pts = a + t * (b - a) + rng.normal(0.0, sd_px, (len(ends), n_points, 1)) * across
    normal, offset, _ = fit_lines_tls(pts, np.ones(pts.shape[:2]))
    lcov = edge_line_covariances(pts, normal)
    return normal.reshape(n, 6, 2), offset.reshape(n, 6), lcov.reshape(n, 6, 3)


def _obs_of_lines(mech, cam, M2C, rois, normal, offset, lcov):
    """The ``(cov4, obs)`` that :func:`measure_vertices` gives for these edge lines."""
    geom = mechanism_geometry(mech)
    n = geom.n_petals
    base = ideal_px_from_camera_mm(cam.K, M2C.apply(base_ends_mm(geom)))
    verts = ideal_px_from_camera_mm(cam.K, M2C.apply(geom.vertices_mm)).reshape(n, 2, 2)
    origins = np.array([r.centre_uv_px for r in rois])
    cov6 = obs_covs_of_full_petals(normal, offset, lcov, verts, origins, base.reshape(n, 2, 2))
    obs = (base, np.full((2 * n, 2), np.nan), cov6, (normal, offset, lcov))
    return cov6[:, :4, :4].copy(), obs


def _petal_observations(normal6, offset6, origin, base2, shift_side=None, shift_px=0.0):
    """``(u0, v0, u1, v1, d0, d2)`` of one petal from its six edge lines, side
    ``shift_side``'s centre line moved by ``shift_px`` along its normal."""
    th = np.arctan2(normal6[:, 1], normal6[:, 0])
    lines = []
    for k in range(3):
        tk, rk = centre_line(
            (th[2 * k], offset6[2 * k]), (th[2 * k + 1], offset6[2 * k + 1]), origin
        )
        lines.append((tk, rk + (shift_px if k == shift_side else 0.0)))
    v0, v1 = intersect(lines[0], lines[1]), intersect(lines[1], lines[2])
    d = [
        np.cos(lines[k][0]) * p[0] + np.sin(lines[k][0]) * p[1] - lines[k][1]
        for k, p in ((0, base2[0]), (2, base2[1]))
    ]
    return np.array([*v0, *v1, *d])


def _four_petal_case(seed):
    """A four-petal mechanism, its camera and pose, its geometry and ROIs, and its edge
    lines with 0.02 px noise (``_edge_lines_with_noise``), from ``seed``."""
    mech, cam, M2C = _mechanism_with_petals(4)
    normal, offset, lcov = _edge_lines_with_noise(mech, cam, M2C, np.random.default_rng(seed))
    return (
        mech,
        cam,
        M2C,
        mechanism_geometry(mech),
        predict_rois(cam, mech, M2C),
        normal,
        offset,
        lcov,
    )


def test_one_bar_off_its_width_widens_its_centre_line_only():
    """One edge of one tip bar moved 0.15 px (its width then 0.15 px off, 20 sd):
    that side's centre line, and only that petal's observations, get the variance
    a shift of the residual's half allows; the bars at their widths, none.

    Exact edge images with 0.02 px noise on 20 points each: the width residuals
    are the noise (within 4.5 of their sd); the moved edge's is the move.  The
    increment on the petal's observations is ``(r / 2)^2 J J^T``, ``J`` their
    derivative with respect to a shift of that side's centre line (numerically).
    """
    mech, cam, M2C, geom, rois, normal, offset, lcov = _four_petal_case(11)
    r0, var0, n0, _ = bar_width_residuals(normal, offset, lcov, geom.edges_mm, M2C, cam.K)
    assert n0 == 3 * geom.n_petals
    assert np.all(np.abs(r0) < 4.5 * np.sqrt(var0))
    params = MeasureParams(bias_correction="estimate")
    found = np.ones(2 * geom.n_petals, dtype=bool)
    cov4, obs = _obs_of_lines(mech, cam, M2C, rois, normal, offset, lcov)
    assert _widened_for_bar_widths(mech, cam, params, M2C, rois, cov4, obs, found) is None
    moved = offset.copy()
    moved[0, 2] += 0.15  # petal 0, side 1 (the tip bar), its first edge
    r, var, _, _ = bar_width_residuals(normal, moved, lcov, geom.edges_mm, M2C, cam.K)
    assert abs(abs(r[0, 1] - r0[0, 1]) - 0.15) < 1e-6
    np.testing.assert_allclose(np.delete(r.ravel(), 1), np.delete(r0.ravel(), 1), atol=1e-12)
    cov4, obs = _obs_of_lines(mech, cam, M2C, rois, normal, moved, lcov)
    got = _widened_for_bar_widths(mech, cam, params, M2C, rois, cov4, obs, found)
    assert got is not None
    cov4_w, obs_w = got
    inc = obs_w[2] - obs[2]
    np.testing.assert_allclose(inc[1:], 0.0, atol=0.0)  # the other petals untouched
    np.testing.assert_allclose(cov4_w, obs_w[2][:, :4, :4], atol=0.0)
    origin = rois[0].centre_uv_px
    base2 = obs[0][:2]
    eps = 1e-4
    J = (
        _petal_observations(normal[0], moved[0], origin, base2, 1, eps)
        - _petal_observations(normal[0], moved[0], origin, base2, 1, -eps)
    ) / (2 * eps)
    want = 0.25 * r[0, 1] ** 2 * np.outer(J, J)
    np.testing.assert_allclose(inc[0], want, atol=1e-6 * np.abs(want).max())
    # the side's width now within the model: the increment is the residual's half squared
    assert 0.25 * r[0, 1] ** 2 > 10 * var[0, 1]
    # switched off: nothing widened (the chain before)
    off = replace(params, bar_width_test=False)
    assert _widened_for_bar_widths(mech, cam, off, M2C, rois, cov4, obs, found) is None


def test_widths_off_on_several_bars_widen_nothing():
    """Every tip bar 0.3 px narrower (both edges inwards, as blur thins a narrow
    bar's image): a cause common to the bars, which moves no centre line: none is
    widened."""
    mech, cam, M2C, geom, rois, normal, offset, lcov = _four_petal_case(12)
    r0, _, _, _ = bar_width_residuals(normal, offset, lcov, geom.edges_mm, M2C, cam.K)
    thin = offset.copy()
    for i in range(geom.n_petals):
        # each edge 0.15 px towards the other (along its own normal's sign)
        mid = 0.5 * (offset[i, 2] * normal[i, 2] + offset[i, 3] * normal[i, 3])
        for e in (2, 3):
            towards = np.sign(normal[i, e] @ mid - offset[i, e])
            thin[i, e] += 0.15 * towards
    r, _, _, _ = bar_width_residuals(normal, thin, lcov, geom.edges_mm, M2C, cam.K)
    np.testing.assert_allclose(r[:, 1] - r0[:, 1], -0.3, atol=0.01)
    cov4, obs = _obs_of_lines(mech, cam, M2C, rois, normal, thin, lcov)
    found = np.ones(2 * geom.n_petals, dtype=bool)
    params = MeasureParams(bias_correction="estimate")
    assert _widened_for_bar_widths(mech, cam, params, M2C, rois, cov4, obs, found) is None
