"""Edge lines in a ROI: filter, Canny, Hough, sub-pixel refinement; centre lines and vertices."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.geometry.transforms import Pose
from dockpose.vision.correspond import bar_edges_mm, ideal_px_from_camera_mm, line_through
from dockpose.vision.lines import (
    canny_edges,
    canny_thresholds,
    correct_illumination_ramps,
    fit_lines_tls,
    hough_lines,
    hough_lines_in_range,
    median_filtered,
    median_kernel,
    refine_edge_lines,
    sample_profile_kernel,
)
from dockpose.vision.mechanism import Petal
from dockpose.vision.vertices import (
    centre_line,
    centre_line_bias_px,
    intersect,
    vertices_from_centre_lines,
)
from tests.conftest import bar_edge_guesses, lit_bars

K = np.array([[1000.0, 0, 320], [0, 1000.0, 240], [0, 0, 1]])


def bar_image(theta, c_lo, c_hi, size=120, bg=20.0, fg=200.0, ss=16, blur=0.8):
    """Anti-aliased bright bar ``c_lo < u cos + v sin < c_hi`` (supersampled), float32."""
    off = (np.arange(ss) + 0.5) / ss - 0.5
    g = np.arange(size)
    u = (g[None, :, None, None] + off[None, None, None, :]).repeat(size, 0)
    v = (g[:, None, None, None] + off[None, None, :, None]).repeat(size, 1)
    d = np.cos(theta) * u + np.sin(theta) * v
    cover = ((d > c_lo) & (d < c_hi)).mean(axis=(2, 3))
    img = (bg + (fg - bg) * cover).astype(np.float32)
    return cv2.GaussianBlur(img, (0, 0), blur) if blur > 0 else img


def test_median_filter_removes_salt():
    img = np.full((40, 40), 50, np.uint8)
    img[10, 10] = 255
    assert median_filtered(img, 3)[10, 10] == 50
    assert median_filtered(img, 5)[10, 10] == 50
    assert median_filtered(img, 1) is img


def test_canny_thresholds_follow_contrast():
    a = bar_image(0.3, 40.0, 60.0).astype(np.uint8)
    b = (a.astype(float) * 0.5).astype(np.uint8)
    la, ha = canny_thresholds(a)
    lb, hb = canny_thresholds(b)
    assert ha == pytest.approx(2 * hb, rel=0.05) and la < ha
    # the bar's two edges are found at both contrasts
    for img in (a, b):
        assert canny_edges(img).sum() > 0


def test_hough_finds_both_edges():
    theta = 0.7
    img = bar_image(theta, 50.0, 62.0).astype(np.uint8)
    edges = canny_edges(median_filtered(img, 3))
    lines = hough_lines(edges, 30)
    assert len(lines) >= 2
    rhos = []
    for t, r in lines:
        if abs(t - theta) < np.deg2rad(1.5):
            rhos.append(r)
    assert min(abs(np.array(rhos) - 50.0)) < 1.5
    assert min(abs(np.array(rhos) - 62.0)) < 1.5


def test_hough_in_range_wraps_through_zero():
    # a nearly vertical bar: theta close to 0 (or pi with negative rho)
    img = bar_image(np.deg2rad(1.0), 50.0, 62.0).astype(np.uint8)
    edges = canny_edges(img)
    lines = hough_lines_in_range(edges, np.deg2rad(179.5), np.deg2rad(4.0), 30)
    assert len(lines) >= 2 and lines.shape[1] == 3
    assert np.all(np.diff(lines[:, 2]) <= 0)  # strongest first
    d = (lines[:, 0] - np.deg2rad(179.5) + np.pi / 2) % np.pi - np.pi / 2
    assert np.all(np.abs(d) <= np.deg2rad(4.0) + 1e-6)
    # a range that excludes the bar finds nothing of it
    other = hough_lines_in_range(edges, np.deg2rad(90.0), np.deg2rad(4.0), 30)
    assert len(other) == 0


@pytest.mark.parametrize("theta", [0.35, 1.2, 2.6])
def test_refine_is_subpixel(theta, rng):
    mid = 60.0 * (np.cos(theta) + np.sin(theta))  # the bar passes the image centre
    c_lo, c_hi = mid - 6.7, mid + 6.9
    img = bar_image(theta, c_lo, c_hi)
    n = np.array([[np.cos(theta), np.sin(theta)]] * 2)
    # start from lines 0.8 px and 0.4 deg off, as the Hough grid leaves them
    dt = np.deg2rad(0.4)
    n0 = np.array([[np.cos(theta + dt), np.sin(theta + dt)]] * 2)
    c0 = np.array([c_lo + 0.8, c_hi - 0.8])
    # t along the line around the image centre
    centre = np.array([60.0, 60.0])
    d = np.array([-n[0, 1], n[0, 0]])
    tc = centre @ d
    t_range = np.array([[tc - 35, tc + 35]] * 2)
    fit = refine_edge_lines(img, n0, c0, t_range, [4.0, 4.0], step_px=1.0, profile_step_px=0.5)
    assert np.all(fit.n_points > 40)
    assert np.all(np.abs(fit.normal @ n[0] - 1.0) < 1e-6)
    np.testing.assert_allclose(fit.offset_px, [c_lo, c_hi], atol=0.01)
    assert fit.contrast[0] > 0 > fit.contrast[1]  # rising, then falling along +normal
    # with noise: still well below a tenth of a pixel
    noisy = img + rng.normal(0, 3.0, img.shape).astype(np.float32)
    fit = refine_edge_lines(noisy, n0, c0, t_range, [4.0, 4.0])
    np.testing.assert_allclose(fit.offset_px, [c_lo, c_hi], atol=0.08)
    # adaptive passes: a good seed keeps its one full-density pass, the far one
    # (0.8 px, 0.4 deg off) is refined again with both passes: equal to the full fit
    n1 = np.array([n0[0], n[1]])
    c1 = np.array([c_lo + 0.8, c_hi - 0.02])
    kw = dict(step_px=1.0, profile_step_px=0.5)
    full = refine_edge_lines(img, n1, c1, t_range, [4.0, 4.0], **kw)
    one = refine_edge_lines(img, n1, c1, t_range, [4.0, 4.0], passes=1, **kw)
    ada = refine_edge_lines(img, n1, c1, t_range, [4.0, 4.0], redo_shift_px=0.25, **kw)
    np.testing.assert_allclose(ada.offset_px[0], full.offset_px[0], atol=1e-12)
    np.testing.assert_allclose(ada.normal[0], full.normal[0], atol=1e-12)
    np.testing.assert_allclose(ada.offset_px[1], one.offset_px[1], atol=1e-12)
    np.testing.assert_allclose(ada.offset_px, [c_lo, c_hi], atol=0.01)
    assert ada.points_px.shape == full.points_px.shape
    # a negative threshold redoes every edge: the full fit
    every = refine_edge_lines(img, n1, c1, t_range, [4.0, 4.0], redo_shift_px=-1.0, **kw)
    np.testing.assert_allclose(every.offset_px, full.offset_px, atol=1e-12)
    # per-edge thresholds: edge 0 all passes at once, edge 1 adaptive (one pass)
    mixed = refine_edge_lines(img, n1, c1, t_range, [4.0, 4.0], redo_shift_px=[-1.0, 0.25], **kw)
    np.testing.assert_allclose(mixed.offset_px, [full.offset_px[0], one.offset_px[1]], atol=1e-12)
    np.testing.assert_allclose(mixed.normal, ada.normal, atol=1e-12)
    assert (mixed.n_points == ada.n_points).all()
    assert np.array_equal(np.isnan(mixed.points_px), np.isnan(ada.points_px))


def _bar_seeds(theta, c_lo, c_hi, half_len=35.0, miss_px=0.5):
    """Seed lines ``miss_px`` inside a bar's two edges and a range about the image centre."""
    n0 = np.array([[np.cos(theta), np.sin(theta)]] * 2)
    c0 = np.array([c_lo + miss_px, c_hi - miss_px])
    tc = np.array([60.0, 60.0]) @ np.array([-n0[0, 1], n0[0, 0]])
    return n0, c0, np.array([[tc - half_len, tc + half_len]] * 2)


def test_refine_grows_the_profile_of_a_blurred_edge():
    theta = 0.35
    mid = 60.0 * (np.cos(theta) + np.sin(theta))
    c_lo, c_hi = mid - 9.7, mid + 9.9
    img = bar_image(theta, c_lo, c_hi, blur=2.5)
    n0, c0, t_range = _bar_seeds(theta, c_lo, c_hi)
    # a 4 px half window is too short for PSF sigma 2.5 px: the plateaus are missed
    # (the truncation correction recovers most of it)
    short = refine_edge_lines(img, n0, c0, t_range, [4.0, 4.0], truncation_correction=False)
    assert np.all(np.abs(short.offset_px - [c_lo, c_hi]) > 0.05)
    corrected = refine_edge_lines(img, n0, c0, t_range, [4.0, 4.0])
    assert np.all(
        np.abs(corrected.offset_px - [c_lo, c_hi]) < 0.5 * np.abs(short.offset_px - [c_lo, c_hi])
    )
    # allowed to grow (up to 9 px, inside the 19.6 px bar): 3 sigma + 1 px, and the
    # sampled range is trimmed (fewer profiles); adaptive passes regrow it too
    for redo in (None, 0.25):
        fit = refine_edge_lines(
            img, n0, c0, t_range, [4.0, 4.0], max_half_window_px=[9.0, 9.0], redo_shift_px=redo
        )
        np.testing.assert_allclose(fit.offset_px, [c_lo, c_hi], atol=0.01)
        assert np.all(fit.n_profiles < short.n_profiles)
    # a sharp edge keeps its window (and its range)
    sharp = bar_image(theta, c_lo, c_hi, blur=0.8)
    fit = refine_edge_lines(sharp, n0, c0, t_range, [4.0, 4.0], max_half_window_px=[9.0, 9.0])
    assert np.all(fit.n_profiles == short.n_profiles)


@pytest.mark.parametrize("blur", [0.7, 1.0])
def test_refine_short_profile_is_not_pulled_to_its_seed(blur):
    """A thin bar's profiles (1.7 px half length) from a seed 0.25 px off, one pass.

    Without the truncation correction the edge stays 25-50 % of the way back at the
    seed; with it the pull is gone (each end of the edge within 3 % of the miss).
    """
    theta = 0.35
    mid = 60.0 * (np.cos(theta) + np.sin(theta))
    c_lo, c_hi = mid - 2.8, mid + 2.8
    img = bar_image(theta, c_lo, c_hi, blur=blur)
    for miss in (0.25, -0.25):
        n0, c0, t_range = _bar_seeds(theta, c_lo, c_hi, miss_px=miss)
        kw = dict(passes=1)
        raw = refine_edge_lines(img, n0, c0, t_range, [1.7, 1.7], truncation_correction=False, **kw)
        fit = refine_edge_lines(img, n0, c0, t_range, [1.7, 1.7], **kw)
        assert np.all(np.abs(raw.offset_px - [c_lo, c_hi]) > 0.2 * abs(miss))
        np.testing.assert_allclose(fit.offset_px, [c_lo, c_hi], atol=0.03 * abs(miss) + 0.002)


def test_refine_same_for_every_image_dtype():
    theta = 1.2
    mid = 60.0 * (np.cos(theta) + np.sin(theta))
    c_lo, c_hi = mid - 6.7, mid + 6.9
    img = np.rint(bar_image(theta, c_lo, c_hi))  # integer grey levels 20..200
    n0, c0, t_range = _bar_seeds(theta, c_lo, c_hi)
    fits = [
        refine_edge_lines(img.astype(dt), n0, c0, t_range, [4.0, 4.0])
        for dt in (np.uint8, np.uint16, np.float32, np.float64, np.int32)
    ]
    for f in fits[1:]:
        np.testing.assert_allclose(f.offset_px, fits[0].offset_px, atol=1e-9)
        assert (f.n_points == fits[0].n_points).all()
    np.testing.assert_allclose(fits[0].offset_px, [c_lo, c_hi], atol=0.02)


def test_refine_drops_profiles_off_the_image():
    # a vertical bar at u ~ 60 sampled along v from -30 to 90: the profiles beyond the
    # top border are not used, the others still give the edge (edges between the
    # 1/16 px supersamples of bar_image, where its coverage is exact)
    c_lo, c_hi = 52.5 + 13 / 16, 66.5 + 6 / 16
    img = bar_image(0.0, c_lo, c_hi)
    n0 = np.array([[1.0, 0.0], [1.0, 0.0]])
    c0 = np.array([c_lo + 0.5, c_hi - 0.5])
    t_range = np.array([[-30.0, 90.0]] * 2)  # t runs along +v
    fit = refine_edge_lines(img, n0, c0, t_range, [4.0, 4.0])
    assert np.all(fit.n_profiles == 121)
    assert np.all(fit.n_points <= 91) and np.all(fit.n_points > 80)
    pts = fit.points_px[np.isfinite(fit.points_px[..., 1])]
    assert pts[:, 1].min() >= 0.0 and pts[:, 1].max() <= 119.0
    np.testing.assert_allclose(fit.offset_px, [c_lo, c_hi], atol=0.005)


def test_refine_without_edges():
    img = np.zeros((10, 10), np.uint8)
    fit = refine_edge_lines(img, np.empty((0, 2)), [], np.empty((0, 2)), [])
    assert fit.normal.shape == (0, 2) and fit.points_px.shape[0] == 0


def test_fit_lines_tls_weights_and_residuals(rng):
    # two lines, the second with unused (weight 0, NaN) points
    t = np.linspace(-50, 50, 40)
    n_true = np.array([[np.cos(0.3), np.sin(0.3)], [np.cos(2.0), np.sin(2.0)]])
    c_true = np.array([120.0, -40.0])
    pts = (
        c_true[:, None, None] * n_true[:, None, :]
        + t[None, :, None] * np.stack([-n_true[:, 1], n_true[:, 0]], axis=1)[:, None, :]
    )
    noise = rng.normal(0, 0.01, t.shape)
    pts = pts + noise[None, :, None] * n_true[:, None, :]
    w = np.ones((2, 40))
    w[1, ::3] = 0.0
    pts[1, ::3] = np.nan
    normal, offset, resid = fit_lines_tls(pts, w)
    sign = np.sign((normal * n_true).sum(axis=1))
    np.testing.assert_allclose(normal * sign[:, None], n_true, atol=1e-3)
    np.testing.assert_allclose(offset * sign, c_true, atol=0.01)
    # residuals are the signed distances n . p - offset
    np.testing.assert_allclose(resid[0], (pts[0] @ normal[0]) - offset[0], atol=1e-9)
    assert np.all(np.isnan(resid[1, ::3]))
    assert np.abs(resid[w > 0]).max() < 0.05


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 6), min_size=1, max_size=40))
def test_median_kernel_is_the_median(values):
    a = np.array(values, dtype=float)
    buf = np.concatenate([a, [99.0, -99.0]])  # only the first n count
    assert median_kernel(buf, len(a)) == np.median(a)


def test_profile_sampler_is_bilinear_with_replicated_border(rng):
    img = rng.uniform(0, 255, (40, 50)).astype(np.float32)
    # positions on OpenCV's 1/32 px grid, where its remap is exact bilinear too
    s = np.arange(-12, 13) * 0.5
    for bx, by, nx, ny in [(20.0, 17.0, 0.6, 0.8), (1.0, 30.0, -0.8, 0.6), (48.0, 2.0, 0.0, 1.0)]:
        out = np.empty(len(s))
        tot = sample_profile_kernel(img, img.ravel(), bx, by, nx, ny, s, out)
        mx = (bx + s * nx).astype(np.float32)[None, :]
        my = (by + s * ny).astype(np.float32)[None, :]
        ref = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]
        np.testing.assert_allclose(out, ref, atol=1e-3)
        assert tot == pytest.approx(out.sum())


def test_profile_sampler_reads_uint8_as_its_float_values_to_the_bit(rng):
    # uint8 pixels go through a table instead of a conversion: the same samples
    img = rng.integers(0, 256, (60, 70)).astype(np.uint8)
    as_float = img.astype(np.float64)
    s = np.arange(-40, 41) * 0.37
    for bx, by, nx, ny in [(30.0, 25.0, 0.6, 0.8), (2.0, 50.0, -0.8, 0.6), (69.5, -3.0, 0.0, 1.0)]:
        out8, out64 = np.empty(len(s)), np.empty(len(s))
        t8 = sample_profile_kernel(img, img.ravel(), bx, by, nx, ny, s, out8)
        t64 = sample_profile_kernel(as_float, as_float.ravel(), bx, by, nx, ny, s, out64)
        assert np.array_equal(out8, out64) and t8 == t64


def test_profile_sampler_inside_the_image_equals_the_clamped_loop_to_the_bit(rng):
    # a profile a pixel inside the image skips the clamps: its samples are those of
    # a longer profile from the same start (same positions) that leaves the image
    img = rng.uniform(0, 255, (40, 50)).astype(np.float32)
    for bx, by, nx, ny in [(20.3, 17.1, 0.6, 0.8), (30.7, 5.2, -0.8, 0.6), (3.5, 2.5, 1.0, 0.0)]:
        long_s, short_s = np.arange(80.0), np.arange(12.0)
        out_long, out_short = np.empty(80), np.empty(12)
        sample_profile_kernel(img, img.ravel(), bx, by, nx, ny, long_s, out_long)
        tot = sample_profile_kernel(img, img.ravel(), bx, by, nx, ny, short_s, out_short)
        assert np.array_equal(out_short, out_long[:12]) and tot == sum(out_short.tolist())


def test_centre_line_eq13_and_wrap():
    assert centre_line((0.5, 10.0), (0.52, 20.0)) == pytest.approx((0.51, 15.0))
    # the same line written as (theta + pi, -rho) averages to the same centre line
    t, r = centre_line((0.01, 10.0), (np.pi - 0.01, -20.0))
    assert np.cos(t) * 15 / np.cos(0.0) == pytest.approx(np.cos(t) * r / np.cos(t) * 1, rel=1e-9)
    assert t == pytest.approx(0.0, abs=1e-12) and r == pytest.approx(15.0)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(0.0, np.pi - 1e-3),
    st.floats(0.2, np.pi - 0.2),
    st.floats(-500, 500),
    st.floats(-500, 500),
)
def test_intersect_eq16_solves_eq15(t1, dt, r1, r2):
    t2 = (t1 + dt) % np.pi
    uv = intersect((t1, r1), (t2, r2))
    A = np.array([[np.cos(t1), np.sin(t1)], [np.cos(t2), np.sin(t2)]])
    np.testing.assert_allclose(A @ uv, [r1, r2], atol=1e-7 * (1 + abs(r1) + abs(r2)))


def test_parallel_lines_and_missing_sides():
    assert np.all(np.isnan(intersect((0.3, 1.0), (0.3, 5.0))))
    a, b, c = (0.1, 5.0), (1.6, 7.0), (2.8, 1.0)
    v = vertices_from_centre_lines([a, b, c])
    np.testing.assert_allclose(v[0], intersect(a, b))
    np.testing.assert_allclose(v[1], intersect(b, c))
    v = vertices_from_centre_lines([None, b, c])
    assert np.all(np.isnan(v[0])) and np.all(np.isfinite(v[1]))
    assert np.all(np.isnan(vertices_from_centre_lines([a, None, c])))


def _petal():
    outline = np.array([[-60.0, 0, 0], [-20, 0, 80], [20, 0, 80], [60, 0, 0]])
    return Petal("T", outline, 8.0)


def test_perspective_bias_zero_when_fronto_parallel_and_corrects_tilt():
    petal = _petal()
    # petal plane y = 0 rotated to face the camera: its plane is z = const in C
    face = Pose.from_euler_deg([0, 0, 500], [90, 0, 0])
    np.testing.assert_allclose(centre_line_bias_px(K, petal, face), 0.0, atol=1e-9)
    tilted = Pose.from_euler_deg([30, -20, 450], [40, 25, 10])
    bias = centre_line_bias_px(K, petal, tilted)
    assert np.abs(bias).max() > 0.01  # a real, sub-pixel effect
    # average of the projected edges minus the bias = the projected vertices, exactly
    e = ideal_px_from_camera_mm(K, tilted.apply(bar_edges_mm(petal.outline_mm, 8.0).reshape(-1, 3)))
    e = e.reshape(3, 2, 2, 2)
    lines = [centre_line(line_through(*e[k, 0]), line_through(*e[k, 1])) for k in range(3)]
    v = vertices_from_centre_lines(lines) - bias
    truth = ideal_px_from_camera_mm(K, tilted.apply(petal.outline_mm[1:3]))
    np.testing.assert_allclose(v, truth, atol=1e-9)


def _lit_bars(bars, light_dir, ramp):
    """:func:`lit_bars` under one linear field ``1 + ramp (x . light_dir - 80)`` (relative
    per px): the step at every edge grows along ``light_dir``."""
    return lit_bars(bars, lambda u, v: 1.0 + ramp * (light_dir[0] * u + light_dir[1] * v - 80.0))


def test_illumination_ramp_correction_removes_the_shift():
    """Two bars in one group under a light field rising 0.4 %/px across one of them.

    The step-integral edges move towards the brighter side (about 0.01 px); the
    group's planar field, fitted along the edges, takes that out (to the fit of
    the same bars unlit).  A group of
    one direction only (the field across it is not observable) is left alone.
    """
    bars = [(0.3, 60.0, 67.0), (0.3 + np.pi / 2, 40.0, 47.0)]
    light = np.array([np.cos(0.3), np.sin(0.3)])  # across bar 0, along bar 1
    img = _lit_bars(bars, light, ramp=0.004)
    normals, offsets, ranges, truth = bar_edge_guesses(bars)
    args = (normals, offsets, ranges, [2.5] * 4)
    # the same bars without the field: what the fit gives without the shift
    flat = refine_edge_lines(_lit_bars(bars, light, ramp=0.0), *args)
    np.testing.assert_allclose(flat.offset_px, truth, atol=0.006)
    fit = refine_edge_lines(img, *args)
    assert np.all(np.abs(fit.offset_px - flat.offset_px)[:2] > 0.005)  # across bar 0
    both = correct_illumination_ramps(fit, [0, 0, 0, 0])
    np.testing.assert_allclose(both.offset_px, flat.offset_px, atol=0.0015)
    # one direction per group: nothing to fit, nothing moved
    alone = correct_illumination_ramps(fit, [0, 0, 1, 1])
    np.testing.assert_allclose(alone.offset_px, fit.offset_px, atol=1e-9)
    # no field: the correction moves nothing beyond a clean fit's noise
    none = correct_illumination_ramps(flat, [0] * 4)
    np.testing.assert_allclose(none.offset_px, flat.offset_px, atol=1e-3)


def test_a_nearly_planar_field_is_corrected_though_its_slopes_are_significantly_off():
    """Light falling off across one bar times a ramp along it: a plane to a few per cent.

    Noise-free, the planarity test sees the field's curvature at once; refused,
    the edges would keep their whole shift (about 0.01 px here, and one shift for
    all of a mechanism's petals under one light: a pose bias in depth).  What the
    plane misses of the edges' slopes is small beside them (``RAMP_NONPLANAR_MAX``),
    so it is applied.
    """
    bars = [(0.3, 60.0, 67.0), (0.3 + np.pi / 2, 40.0, 47.0)]
    light = np.array([np.cos(0.3), np.sin(0.3)])
    other = np.array([-light[1], light[0]])

    def field(u, v):
        a = light[0] * u + light[1] * v - 80.0
        b = other[0] * u + other[1] * v - 80.0
        # the product of the two ramps, and a little more curvature
        return (1.0 + 0.004 * a) * (1.0 + 0.004 * b) + 1e-5 * a * b

    normals, offsets, ranges, _ = bar_edge_guesses(bars)
    args = (normals, offsets, ranges, [2.5] * 4)
    flat = refine_edge_lines(lit_bars(bars, lambda u, v: np.ones_like(u)), *args)
    fit = refine_edge_lines(lit_bars(bars, field), *args)
    assert np.all(np.abs(fit.offset_px - flat.offset_px) > 0.007)
    out = correct_illumination_ramps(fit, [0, 0, 0, 0])
    # (refused, every edge would keep its 0.008-0.010 px)
    np.testing.assert_allclose(out.offset_px, flat.offset_px, atol=0.004)


def test_a_group_of_parallel_edges_is_not_corrected_whatever_its_points_scatter():
    """One bar's two edges alone say nothing of the light across them.

    Points scattered across their edges (a failed profile, a Hough seed's wide
    window) with step heights that happen to follow the scatter must not be read
    as a field across the bar: the session-11 regression saw 1-16 px "corrections"
    of such single-side groups.
    """
    bars = [(0.3, 60.0, 67.0), (0.3 + np.pi / 2, 40.0, 47.0)]
    light = np.array([np.cos(0.3), np.sin(0.3)])
    normals, offsets, ranges, _ = bar_edge_guesses(bars)
    fit = refine_edge_lines(_lit_bars(bars, light, ramp=0.004), normals, offsets, ranges, [2.5] * 4)
    pts, con = fit.points_px.copy(), fit.point_contrast.copy()
    sign = np.where(np.arange(pts.shape[1]) % 2 == 0, 1.0, -1.0)
    for e in (0, 1):
        pts[e] += 2.0 * sign[:, None] * fit.normal[e]
        con[e] *= 1.0 + 0.05 * sign
    scattered = dataclasses.replace(fit, points_px=pts, point_contrast=con)
    alone = correct_illumination_ramps(scattered, [0, 0, 1, 1])
    ok = np.isfinite(pts[:2]).all(axis=2)
    np.testing.assert_allclose(alone.points_px[:2][ok], pts[:2][ok], atol=1e-12)
    np.testing.assert_allclose(alone.ramp_shift_px[:2], 0.0, atol=1e-12)


@pytest.mark.parametrize(("L", "sigma"), [(1.7, 0.8), (2.5, 0.8), (4.0, 1.0), (6.0, 2.0)])
def test_ramp_gain_matches_a_blurred_ramp_profile(L, sigma):
    """The kernel's gain against the estimate on a finely blurred ``(1 + g s) H(s)``.

    The profile is sampled as the refinement samples it (``2 S + 1`` points,
    two-sample plateaus, truncation gain divided out); the blur is found from
    the truncation factor, as on a real edge.
    """
    from scipy.ndimage import gaussian_filter1d

    from dockpose.vision.lines import ramp_gain_kernel

    S = int(np.ceil(L / 0.5))
    s = np.linspace(-L, L, 2 * S + 1)
    x = np.linspace(-30.0, 30.0, 60001)

    def estimate(g):
        f = gaussian_filter1d((1.0 + g * x) * (x > 0), sigma / (x[1] - x[0]))
        p = np.interp(s, x, f)
        a = 0.5 * (p[0] + p[1])
        cn = 0.5 * (p[-2] + p[-1]) - a
        tot = p.sum() - 0.5 * (p[0] + p[-1]) - (len(p) - 1) * a
        alpha = (p[1] - p[0] + p[-1] - p[-2]) * (S - 0.5) / cn
        return (L - (s[1] - s[0]) * tot / cn) / (1.0 - alpha), alpha

    g = 2e-3
    e, alpha = estimate(g)
    e0, alpha0 = estimate(0.0)
    assert abs(e0 - 0.0005) < 1e-4  # (the step lies between two fine samples)
    assert ramp_gain_kernel(L, S, alpha0) == pytest.approx((e - e0) / g, rel=0.03)


@pytest.mark.parametrize("blur", [0.5, 0.7])
def test_an_edge_along_a_pixel_axis_is_found_whatever_its_sub_pixel_phase(blur):
    """A sharp bar along a pixel column, at 16 sub-pixel offsets: every edge within 0.003 px.

    The profile's samples keep the profile step exactly (each half window in whole
    steps), so every pixel centre's kink of the bilinear profile sits at the same
    offset from the samples and their trapezoid sum is the exact integral.  With
    samples spaced to fit the half window (3.1 / 7 px here) the same edges were
    0.008-0.011 px off at some phases, the same for every point of the edge (in a
    family frame 0.05 px, its pose 4 sd off).
    """
    from scipy import ndimage

    v, u = np.mgrid[:120, :160].astype(float)
    hw = 3.5
    n0 = np.array([[1.0, 0.0], [1.0, 0.0]])
    t_range = np.array([[20.0, 100.0], [20.0, 100.0]])
    worst = 0.0
    for phase in np.arange(16) / 16.0:
        centre = 80.0 + phase
        # exact pixel areas of a vertical bar, then a Gaussian blur (both keep an
        # edge's step-integral position)
        area = np.clip(hw + 0.5 - np.abs(u - centre), 0.0, 1.0)
        img = (30.0 + 180.0 * ndimage.gaussian_filter(area, blur)).astype(np.float32)
        c0 = np.array([centre - hw + 0.2, centre + hw - 0.2])
        fit = refine_edge_lines(img, n0, c0, t_range, [3.1, 3.1], step_px=2.0)
        err = fit.offset_px - np.array([centre - hw, centre + hw])
        worst = max(worst, float(np.abs(err).max()))
    assert worst < 0.003
