"""Renderer: edges where the projection says, occlusion, bit depths, noise, partial views."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.grid import A2A_home_from_P2A
from dockpose.vision.mechanism import Mechanism, Petal, default_active, default_passive
from dockpose.vision.render import (
    Patch,
    RenderParams,
    _halfplane_coverage,
    render_frame,
    render_irradiance,
    render_patches,
    scene_poses,
)

P2A_NOMINAL = Pose.from_euler_deg([5.0, -8.0, 90.0], [1.0, -1.5, 2.0])
A2A_HOME = A2A_home_from_P2A(P2A_NOMINAL)


def _distorted_camera():
    cam = Camera.paper_default()
    return Camera(cam.width, cam.height, cam.K, [-0.12, 0.04, 2e-4, -1e-4, 0.0], cam.A_home2C)


def test_halfplane_coverage_exact():
    # axis-aligned: linear ramp; diagonal: quadratic; symmetric: F(d) + F(-d) = 1
    assert _halfplane_coverage(np.array([0.25]), 1.0, 0.0)[0] == pytest.approx(0.75)
    a = b = np.sqrt(0.5)
    assert _halfplane_coverage(np.array([0.0]), a, b)[0] == pytest.approx(0.5)
    # a corner cut off by a 45 deg line at distance d from the centre: area (h + d)^2 / (2ab)
    d = -0.5
    h = (a + b) / 2
    assert _halfplane_coverage(np.array([d]), a, b)[0] == pytest.approx((h + d) ** 2 / (2 * a * b))
    dd = np.linspace(-1, 1, 41)
    for a, b in ((0.9, np.sqrt(1 - 0.81)), (1.0, 0.0)):
        c = _halfplane_coverage(dd, a, b)
        np.testing.assert_allclose(c + _halfplane_coverage(-dd, a, b), 1.0, atol=1e-12)
        assert np.all(np.diff(c) >= 0)


def _edge_crossing_errors(camera, image, quads_C):
    """50 % crossings along image rows vs the projected edge, for the long edges of bars."""
    errs = []
    for quad in quads_C:
        for i0, i1 in ((0, 1), (2, 3)):  # the two long edges
            s = np.linspace(0.3, 0.7, 400)
            pts = quad[i0][None] + s[:, None] * (quad[i1] - quad[i0])[None]
            uv = camera.project(pts)
            du, dv = uv[-1] - uv[0]
            if abs(dv) < 0.5 * abs(du) or abs(dv) < 20:  # need edges crossing rows steeply
                continue
            for row in np.arange(np.ceil(uv[:, 1].min()) + 2, np.floor(uv[:, 1].max()) - 2, 7):
                u_edge = (
                    np.interp(row, uv[:, 1], uv[:, 0])
                    if dv > 0
                    else np.interp(row, uv[::-1, 1], uv[::-1, 0])
                )
                r = int(row)
                cols = np.arange(int(u_edge) - 6, int(u_edge) + 7)
                prof = image[r, cols].astype(float)
                if prof[0] > prof[-1]:  # make it dark -> bright
                    prof, cols = prof[::-1], cols[::-1]
                lo, hi = prof[:2].mean(), prof[-2:].mean()
                half = 0.5 * (lo + hi)
                j = np.nonzero((prof[:-1] < half) & (prof[1:] >= half))[0]
                assert len(j) == 1
                j = j[0]
                frac = (half - prof[j]) / (prof[j + 1] - prof[j])
                u_cross = cols[j] + frac * (cols[j + 1] - cols[j])
                errs.append(u_cross - u_edge)
    return np.array(errs)


@pytest.mark.parametrize("distorted", [False, True])
def test_bar_edges_cross_half_level_at_the_projected_edge(distorted):
    cam = _distorted_camera() if distorted else Camera.paper_default()
    active, passive = default_active(), default_passive()
    params = RenderParams(noise=False)
    img = render_irradiance(cam, active, passive, A2A_HOME, P2A_NOMINAL, params)
    A2C, P2C = scene_poses(cam, A2A_HOME, P2A_NOMINAL)
    quads = np.concatenate(
        [
            A2C.apply(active.bar_quads_mm().reshape(-1, 3)).reshape(-1, 4, 3),
            P2C.apply(passive.bar_quads_mm().reshape(-1, 3)).reshape(-1, 4, 3),
        ]
    )
    errs = _edge_crossing_errors(cam, img, quads)
    assert len(errs) > 100
    print("edge crossing errors px: max", np.max(np.abs(errs)), "mean", np.mean(errs), len(errs))
    assert np.max(np.abs(errs)) < 0.05, np.max(np.abs(errs))
    assert abs(np.mean(errs)) < 0.01


def test_vertices_land_on_bright_pixels():
    cam = Camera.paper_default()
    active, passive = default_active(), default_passive()
    img = render_frame(cam, active, passive, A2A_HOME, P2A_NOMINAL, RenderParams(noise=False))
    A2C, P2C = scene_poses(cam, A2A_HOME, P2A_NOMINAL)
    uv = np.concatenate(
        [cam.project_from(A2C, active.vertices_mm()), cam.project_from(P2C, passive.vertices_mm())]
    )
    vals = img[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
    assert np.all(vals > 0.5 * 255 * 0.8 * 0.6)
    assert np.median(img) == round(0.03 * 255)  # dark background


def test_occlusion_near_hides_far():
    cam = Camera.paper_default()
    near = np.array([[-50, -50, 300], [50, -50, 300], [50, 50, 300], [-50, 50, 300]], float)
    far = near * [2.0, 2.0, 500 / 300] + [40, 0, 0]
    for order in ([0, 1], [1, 0]):
        patches = [
            Patch(near[None], np.array([0.3]), 300.0),
            Patch(far[None], np.array([0.9]), 500.0),
        ]
        img = render_patches(cam, [patches[i] for i in order], 0.0, 0.0)
        c = cam.project(np.array([[40.0, 0.0, 300.0]]))[0].astype(int)  # inside both
        assert img[c[1], c[0]] == pytest.approx(0.3)
        c = cam.project(np.array([[115.0, 0.0, 500.0]]))[0].astype(int)  # far only
        assert img[c[1], c[0]] == pytest.approx(0.9)


def test_occlusion_between_mechanisms():
    """A passive petal placed right behind an active one is hidden where the active covers."""
    cam = Camera.paper_default()
    active = Mechanism("active", [default_active().petals[1]])
    behind = default_active().petals[1]
    passive = Mechanism("passive", [Petal("P", behind.outline_mm * [1.3, 1.3, -1.0], 16.0)])
    P2A = Pose(np.eye(3), [0, 0, 110.0])
    params = RenderParams(noise=False, blur_sigma_px=0.0)
    both = render_irradiance(cam, active, passive, Pose.identity(), P2A, params)
    alone = render_irradiance(cam, active, Mechanism("none", []), Pose.identity(), P2A, params)
    back = render_irradiance(cam, Mechanism("none", []), passive, Pose.identity(), P2A, params)
    full = alone > 0.3
    # erode so only pixels fully covered by the active petal count
    inner = (
        full
        & np.roll(full, 2, 0)
        & np.roll(full, -2, 0)
        & np.roll(full, 2, 1)
        & np.roll(full, -2, 1)
    )
    overlap = inner & (back > 0.3)
    assert overlap.sum() > 200
    np.testing.assert_allclose(both[overlap], alone[overlap], atol=1e-6)
    assert np.any(np.abs(both - alone) > 0.3)  # the passive petal is visible elsewhere


def test_bit_depths_agree():
    cam = Camera.paper_default()
    a, p = default_active(), default_passive()
    i8 = render_frame(cam, a, p, A2A_HOME, P2A_NOMINAL, RenderParams(bits=8, noise=False))
    i16 = render_frame(cam, a, p, A2A_HOME, P2A_NOMINAL, RenderParams(bits=16, noise=False))
    assert i8.dtype == np.uint8 and i16.dtype == np.uint16 and i8.shape == (2048, 2048)
    assert np.max(np.abs(i16 / 65535.0 - i8 / 255.0)) <= 0.5 / 255 + 1e-6
    with pytest.raises(ValueError):
        RenderParams(bits=12)


def test_noise_level_and_seed(rng):
    cam = Camera.paper_default()
    a, p = default_active(), default_passive()
    params = RenderParams(bits=16)
    img = render_frame(cam, a, p, A2A_HOME, P2A_NOMINAL, params, np.random.default_rng(3))
    again = render_frame(cam, a, p, A2A_HOME, P2A_NOMINAL, params, np.random.default_rng(3))
    np.testing.assert_array_equal(img, again)
    bg = img[:200, :200].astype(float) / 65535.0
    e = params.background * params.full_well_e
    expect_sd = np.sqrt(e + params.read_noise_e**2) / params.full_well_e
    # the blur acts before the noise: background sd is the sensor's
    assert bg.mean() == pytest.approx(params.background, rel=0.01)
    assert bg.std() == pytest.approx(expect_sd, rel=0.05)
    with pytest.raises(ValueError):
        render_frame(cam, a, p, A2A_HOME, P2A_NOMINAL, params, None)


def test_partial_view_is_cut():
    cam = Camera.paper_default()
    a, p = default_active(), default_passive()
    # shift the active mechanism far sideways: a petal leaves the image
    A2A = Pose(np.eye(3), [230.0, 0.0, 0.0])
    img = render_frame(cam, a, p, A2A, P2A_NOMINAL, RenderParams(noise=False))
    A2C, _ = scene_poses(cam, A2A, P2A_NOMINAL)
    inside = cam.in_image(cam.project_from(A2C, a.outline_points_mm()))
    assert not inside.all() and inside.any()
    assert img[:, -1].max() > 100  # the cut petal reaches the right border


def test_ideal_pixel_map_matches_camera_undistortion(rng):
    from dockpose.vision.render import ideal_pixel_map

    cam = _distorted_camera()
    qx, qy = ideal_pixel_map(cam)
    iy, ix = rng.integers(0, cam.height, 500), rng.integers(0, cam.width, 500)
    xn = cam.normalized_from_pixels(np.stack([ix, iy], axis=1).astype(float))
    ideal = xn @ cam.K[:2, :2].T + cam.K[:2, 2]
    assert np.abs(qx[iy, ix] - ideal[:, 0]).max() < 1e-5
    assert np.abs(qy[iy, ix] - ideal[:, 1]).max() < 1e-5
