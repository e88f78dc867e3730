"""Guide-petal geometry, default designs and the Table 3 grid."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.vision.camera import Camera
from dockpose.vision.grid import A2A_home_from_P2A, table3_grid, table3_rows
from dockpose.vision.mechanism import Mechanism, Petal, default_active, default_passive


def _point_line_distance(x, p, d):
    v = x - p
    return np.linalg.norm(v - np.outer(v @ d, d), axis=-1)


@pytest.mark.parametrize("mech", [default_active(), default_passive()])
def test_default_design_shape(mech):
    assert mech.n_petals == 3
    v = mech.vertices_mm()
    assert v.shape == (6, 3)
    # vertices are outline[1], outline[2] in petal order
    for i, p in enumerate(mech.petals):
        np.testing.assert_allclose(v[2 * i], p.outline_mm[1])
        np.testing.assert_allclose(v[2 * i + 1], p.outline_mm[2])
        assert p.planarity_mm < 1e-9
    # all six vertices coplanar (z = const)
    assert np.ptp(v[:, 2]) < 1e-9
    assert mech.petal_centres_mm().shape == (3, 3)


def test_directions_and_azimuths():
    a, p = default_active(), default_passive()
    assert np.all(a.vertices_mm()[:, 2] > 60.0)  # active petals point +z
    assert np.all(p.vertices_mm()[:, 2] < -60.0)  # passive petals point -z
    # +Y through active petal 3 (paper Table 1)
    c3 = a.petal_centres_mm()[a.petal_ids.index("A3")]
    assert abs(c3[0]) < 1e-9 and c3[1] > 0
    az_a = np.rad2deg(np.arctan2(a.petal_centres_mm()[:, 1], a.petal_centres_mm()[:, 0]))
    az_p = np.rad2deg(np.arctan2(p.petal_centres_mm()[:, 1], p.petal_centres_mm()[:, 0]))
    gaps = np.abs((az_a[:, None] - az_p[None, :] + 180) % 360 - 180)
    assert gaps.min() == pytest.approx(60.0)


def test_bar_edges_and_quads():
    petal = default_active().petals[1]
    w = petal.bar_width_mm
    edges = petal.bar_edge_lines()
    lines = petal.side_centre_lines()
    quads = petal.bar_quads_mm()
    n, d_plane = petal.plane()[:3], petal.plane()[3]
    for k in range(3):
        dirc = (lines[k, 1] - lines[k, 0]) / np.linalg.norm(lines[k, 1] - lines[k, 0])
        for e in range(2):
            p0, de = edges[k, e]
            np.testing.assert_allclose(de, dirc)
            assert _point_line_distance(p0[None], lines[k, 0], dirc)[0] == pytest.approx(w / 2)
            assert abs(n @ p0 + d_plane) < 1e-9
        # quad corners lie on the edge lines: 0,1 on edge 0; 2,3 on edge 1
        np.testing.assert_allclose(_point_line_distance(quads[k, :2], *edges[k, 0]), 0, atol=1e-9)
        np.testing.assert_allclose(_point_line_distance(quads[k, 2:], *edges[k, 1]), 0, atol=1e-9)
    # mitred joints: neighbouring bars share their corner points
    np.testing.assert_allclose(quads[0, 1], quads[1, 0], atol=1e-9)
    np.testing.assert_allclose(quads[0, 2], quads[1, 3], atol=1e-9)
    np.testing.assert_allclose(quads[1, 1], quads[2, 0], atol=1e-9)
    # the vertex lies midway between the inner and outer mitre points' lines
    np.testing.assert_allclose(0.5 * (quads[0, 1] + quads[0, 2]), petal.outline_mm[1], atol=1e-9)


def test_petal_rejects_bad_outline():
    with pytest.raises(ValueError):
        Petal("x", np.zeros((3, 3)), 8.0)


def test_table3_grid():
    rows = table3_rows()
    assert len(rows) == 8 * 243
    g1 = np.array([r for g, r in rows if g == 1])
    assert set(g1[:, 0]) == {-25.0, 0.0, 25.0} and set(g1[:, 1]) == {-25.0, 0.0, 25.0}
    assert set(g1[:, 2]) == {110.0}
    for c in (3, 4, 5):
        assert set(g1[:, c]) == {-5.0, 0.0, 5.0}
    assert len({tuple(r) for r in g1}) == 243
    g8 = np.array([r for g, r in rows if g == 8])
    assert set(g8[:, 2]) == {40.0} and set(g8[:, 0]) == {-10.0, 0.0, 10.0}
    assert len(table3_grid([2, 3])) == 486
    with pytest.raises(ValueError):
        table3_rows([9])


def test_grid_pose_chain_keeps_passive_fixed():
    cam = Camera.paper_default()
    P2C_ref = None
    for _, P2A in table3_grid([1, 8])[::37]:
        A2C = cam.A_home2C @ A2A_home_from_P2A(P2A)
        P2C = A2C @ P2A
        if P2C_ref is None:
            P2C_ref = P2C
        np.testing.assert_allclose(P2C.matrix4(), P2C_ref.matrix4(), atol=1e-9)


def test_every_outline_point_in_image_for_the_whole_grid():
    """Both mechanisms' petals (all outline points and bar corners) stay inside the image."""
    cam = Camera.paper_default()
    a, p = default_active(), default_passive()
    qa = a.bar_quads_mm().reshape(-1, 3)
    qp = p.bar_quads_mm().reshape(-1, 3)
    worst = np.inf
    for _, P2A in table3_grid():
        A2C = cam.A_home2C @ A2A_home_from_P2A(P2A)
        uv = np.concatenate([cam.project_from(A2C, qa), cam.project_from(A2C @ P2A, qp)])
        assert cam.in_image(uv, margin_px=100.0).all()
        worst = min(worst, np.min(np.concatenate([uv, cam.width - 1 - uv])))
    assert worst > 150.0


def test_empty_mechanism():
    m = Mechanism("none", [])
    assert m.vertices_mm().shape == (0, 3)


def test_builtin_configs_are_the_defaults():
    from dockpose.configs import config_path
    from dockpose.io.vision_files import read_camera, read_mechanism

    cam = read_camera(config_path("vision/paper_camera.yaml"))
    ref = Camera.paper_default()
    np.testing.assert_allclose(cam.K, ref.K)
    np.testing.assert_allclose(cam.A_home2C.t_mm, [0, 0, 400])
    for name, mech in (("active", default_active()), ("passive", default_passive())):
        m = read_mechanism(config_path(f"vision/default_{name}.yaml"))
        assert m.id == name and m.petal_ids == mech.petal_ids
        np.testing.assert_allclose(m.vertices_mm(), mech.vertices_mm(), atol=1e-12)
