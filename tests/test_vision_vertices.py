"""Centre-line bias (perspective offset of the edge-average vertices) and line intersections."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.correspond import geometry_from_petals, mechanism_geometry
from dockpose.vision.mechanism import Petal, default_active, default_passive
from dockpose.vision.vertices import (
    centre_line_bias_all_px,
    centre_line_bias_px,
    intersect,
    intersect_many,
)

K = Camera.paper_default().K


def _bias_reference(geom, M2C, origins):
    """The bias from its definition, in homogeneous coordinates (independent of the module)."""
    out = []
    for i in range(geom.n_petals):
        o = np.asarray(origins[i], dtype=float)
        centres = []
        for k in range(3):
            normals, rhos = [], []
            for e in range(2):
                h = M2C.apply(geom.edges_mm[i, k, e]) @ K.T
                line = np.cross(h[0], h[1])  # l . (u, v, 1) = 0
                line /= np.hypot(line[0], line[1])
                n, rho = line[:2], -line[2] - line[:2] @ o  # about the origin
                if normals and n @ normals[0] < 0:  # the same side's normal
                    n, rho = -n, -rho
                normals.append(n)
                rhos.append(rho)
            n0, n1 = normals
            half_angle = 0.5 * np.arctan2(n0[0] * n1[1] - n0[1] * n1[0], n0 @ n1)
            theta = np.arctan2(n0[1], n0[0]) + half_angle
            centres.append((np.array([np.cos(theta), np.sin(theta)]), np.mean(rhos)))
        for a, b in ((0, 1), (1, 2)):
            A = np.array([centres[a][0], centres[b][0]])
            uv = o + np.linalg.solve(A, [centres[a][1], centres[b][1]])
            h = M2C.apply(geom.outline_mm[i, a + 1]) @ K.T
            out.append(uv - h[:2] / h[2])
    return np.array(out)


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(["active", "passive"]),
    st.lists(st.floats(-40.0, 40.0), min_size=3, max_size=3),
    st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3),
    st.floats(-300.0, 300.0),
)
def test_bias_of_every_petal_follows_its_definition(which, t_mm, r_deg, o_px):
    mech = default_active() if which == "active" else default_passive()
    geom = mechanism_geometry(mech)
    M2C = Pose.from_euler_deg(np.add(t_mm, [0, 0, 450.0]), r_deg)
    centres = M2C.apply(geom.centre_mm) @ K.T
    origins = centres[:, :2] / centres[:, 2:] + o_px  # about the ROI centres, and off them
    bias = centre_line_bias_all_px(K, geom, M2C, origins)
    np.testing.assert_allclose(bias, _bias_reference(geom, M2C, origins), atol=1e-8)
    assert 1e-4 < np.abs(bias).max() < 1.0  # a real, sub-pixel effect
    for i, petal in enumerate(mech.petals):
        one = centre_line_bias_px(K, petal, M2C, origins[i])
        np.testing.assert_allclose(one, bias[2 * i : 2 * i + 2], atol=1e-12)


def test_bias_default_origin_and_vanishing_with_the_bar_width():
    petal = default_active().petals[1]
    M2C = Pose.from_euler_deg([15.0, -30.0, 420.0], [12.0, -8.0, 5.0])
    geom = mechanism_geometry(default_active())
    np.testing.assert_allclose(
        centre_line_bias_all_px(K, geom, M2C),
        _bias_reference(geom, M2C, np.zeros((3, 2))),
        atol=1e-8,
    )
    # the offset is a second-order effect of the bar's width under perspective
    wide = centre_line_bias_px(K, petal, M2C)
    thin = centre_line_bias_px(K, Petal("t", petal.outline_mm, 0.8), M2C)
    assert np.abs(thin).max() < 0.02 * np.abs(wide).max()
    assert geometry_from_petals([]).n_petals == 0
    assert centre_line_bias_all_px(K, geometry_from_petals([]), M2C).shape == (0, 2)


def test_intersect_many_shapes_and_parallel_lines(rng):
    t1 = rng.uniform(0, np.pi, (5, 2))
    t2 = t1 + rng.uniform(0.3, 2.5, (5, 2))
    r1, r2 = rng.uniform(-900, 900, (2, 5, 2))
    uv = intersect_many(t1, r1, t2, r2)
    assert uv.shape == (5, 2, 2)
    for idx in np.ndindex(5, 2):
        np.testing.assert_allclose(uv[idx], intersect((t1[idx], r1[idx]), (t2[idx], r2[idx])))
        for t, r in ((t1[idx], r1[idx]), (t2[idx], r2[idx])):
            assert np.cos(t) * uv[idx][0] + np.sin(t) * uv[idx][1] == pytest.approx(r, abs=1e-6)
    par = intersect_many([0.3, 0.3], [1.0, 2.0], [0.3, 0.3 + np.pi], [5.0, 5.0])
    assert np.isnan(par).all()
    assert intersect_many(0.1, 1.0, 1.2, 2.0).shape == (2,)
