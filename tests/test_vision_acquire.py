"""The vision chain on designs and cameras other than the built-in ones, and acquisition.

Issue 9 items 1-2: distortion leaves no bias (edges fitted in undistorted
coordinates), flared and inward-leaning designs, 3 and 6 petals, the passive
mechanism found from ``p*`` = the nominal docking state with the true ``P2A`` at
the corners of the docking conditions, re-acquisition after a lost frame, and the
docking conditions' inputs.  Noise-free renders by the project's renderer (the
family benchmark and tests/test_vision_family.py use an independent one).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dockpose.errors import InputError
from dockpose.geometry.transforms import Pose
from dockpose.vision.acquire import AcquireParams, DockingConditions, passive_hypotheses
from dockpose.vision.camera import Camera
from dockpose.vision.grid import A2A_home_from_P2A
from dockpose.vision.measure import FrameInput, MeasureParams, measure_frame, measure_frames
from dockpose.vision.mechanism import Mechanism, Petal, petal_outline_mm
from dockpose.vision.render import RenderParams, render_frame

NOISE_FREE = RenderParams(noise=False)
NOISY = RenderParams()  # shot noise of a 10000 e- well, 10 e- read noise, PSF 0.8 px
NOMINAL = Pose.from_xyz_euler_deg([0.0, 0.0, 90.0, 0.0, 0.0, 0.0])


def _mechanism(name, n, direction, lean_deg, az0_deg, r=170.0, bw=110.0, tw=36.0, h=70.0, bar=8.0):
    lean = np.deg2rad(lean_deg)
    az = np.deg2rad(az0_deg + 360.0 / n * np.arange(n))
    length = h / np.cos(lean)
    petals = [
        Petal(f"{name[0].upper()}{k}", petal_outline_mm(a, direction, r, bw, tw, length, lean), bar)
        for k, a in enumerate(az)
    ]
    return Mechanism(name, petals)


def _camera(size=1024, f=727.0, k1=0.0, p=0.0, z_mm=420.0):
    K = np.array([[f, 0.0, size / 2 - 0.5 + 7.3], [0.0, f, size / 2 - 0.5 - 5.1], [0.0, 0.0, 1.0]])
    R = Rotation.from_euler("xyz", [0.4, -0.3, 0.5], degrees=True).as_matrix()
    dist = [k1, -0.3 * k1, p, -p, 0.0]
    return Camera(size, size, K, dist, Pose(R, [1.0, -1.5, z_mm]))


def _design(n=3, lean_passive=-30.0):
    w = min(110.0, 330.0 / n)
    act = _mechanism("active", n, 1.0, 30.0, -30.0, bw=w, tw=w / 3)
    pas = _mechanism("passive", n, -1.0, lean_passive, -30.0 + 180.0 / n, bw=w, tw=w / 3)
    return act, pas


def _measure(cam, act, pas, P2A_true, P2A_expected=NOMINAL, params=None, seed=0):
    A = A2A_home_from_P2A(P2A_true)
    img = render_frame(cam, act, pas, A, P2A_true, NOISY, np.random.default_rng(seed))
    return measure_frame(img, cam, act, pas, A, P2A_expected, params)


def _error(m, P2A_true):
    assert m.status == "ok", (m.status, m.active.status, m.passive.status)
    d = m.P2A.xyz_euler_deg() - P2A_true.xyz_euler_deg()
    return float(np.linalg.norm(d[:3])), float(np.abs(d[3:]).max())


@pytest.mark.parametrize("k1", [0.1, -0.1])
def test_strong_distortion_leaves_no_bias(k1):
    # |k1| = 0.1 with tangential terms, principal point off centre, mounting
    # rotated, noise-free: the edge points are undistorted before their lines
    # are fitted, so the vertices (ideal px) are off their true projections by
    # the perspective centre-line bias only, as without distortion (0.015 px)
    from dockpose.vision.correspond import mechanism_geometry
    from dockpose.vision.measure import measure_vertices
    from dockpose.vision.render import scene_poses
    from dockpose.vision.vertices import centre_line_bias_all_px

    cam = _camera(k1=k1, p=1e-3)
    act, pas = _design(3)
    A = A2A_home_from_P2A(NOMINAL)
    img = render_frame(cam, act, pas, A, NOMINAL, NOISE_FREE)
    for mech, M2C in zip((act, pas), scene_poses(cam, A, NOMINAL), strict=True):
        ((verts, _, rois, *_),) = measure_vertices(img, cam, (mech,), (M2C,), MeasureParams())
        x = M2C.apply(mech.vertices_mm())
        ideal = (x[:, :2] / x[:, 2:]) @ cam.K[:2, :2].T + cam.K[:2, 2]
        origins = np.array([r.centre_uv_px for r in rois])
        bias = centre_line_bias_all_px(cam.K, mechanism_geometry(mech), M2C, origins)
        assert np.abs(verts - ideal - bias).max() < 0.03, (mech.id, verts - ideal - bias)
    m = _measure(cam, act, pas, NOMINAL)
    pos, ang = _error(m, NOMINAL)
    assert pos < 0.1 and ang < 0.05, (pos, ang)


@pytest.mark.parametrize("n", [3, 6])
def test_three_and_six_petals_from_the_corners_of_the_docking_conditions(n):
    # p* is the nominal docking state; the truth at two opposite corners of the
    # default docking conditions (+-25 mm lateral, +-10 mm axial, +-5 deg)
    cam = _camera(k1=-0.05, p=5e-4)
    act, pas = _design(n)
    for s in (1.0, -1.0):
        truth = NOMINAL @ Pose.from_xyz_euler_deg(s * np.array([25.0, -25.0, 10.0, 5.0, -5.0, 5.0]))
        m = _measure(cam, act, pas, truth)
        pos, ang = _error(m, truth)
        assert pos < 0.1 and ang < 0.05, (n, s, pos, ang)
        assert m.passive.n_vertices >= 2 * n - 2  # (a petal may be left out by the test)


def test_without_acquisition_the_corners_are_not_measured():
    # the tracker alone (margin 12 mm) cannot reach a corner of the range: not
    # measured, and never a pose
    cam = _camera()
    act, pas = _design(3)
    truth = NOMINAL @ Pose.from_xyz_euler_deg([25.0, -25.0, 10.0, 5.0, -5.0, 5.0])
    m = _measure(cam, act, pas, truth, params=MeasureParams(acquire=False))
    assert m.status != "ok" and m.P2A is None


def test_issue_inward_design_from_the_nominal_state():
    # issue 9's case: both mechanisms' petals 12 deg inwards, r 232 mm, height
    # 96 mm, base/tip 150/34 mm, bars 9 mm, azimuths 7 + 120 k / 67 + 120 k deg;
    # f 1520 px, principal point (1019.3, 1027.8), k1 -0.021, k2 0.004, A_home2C
    # rotated (0.3, -0.2, 0.4) deg at (1.5, -2, 430) mm; the passive petals are
    # seen 11-14 deg from edge-on
    lean, h = 12.0, 96.0
    act = _mechanism("active", 3, 1.0, lean, 7.0, 232.0, 150.0, 34.0, h, 9.0)
    pas = _mechanism("passive", 3, -1.0, lean, 67.0, 232.0, 150.0, 34.0, h, 9.0)
    K = np.array([[1520.0, 0.0, 1019.3], [0.0, 1520.0, 1027.8], [0.0, 0.0, 1.0]])
    R = Rotation.from_euler("xyz", [0.3, -0.2, 0.4], degrees=True).as_matrix()
    cam = Camera(2048, 2048, K, [-0.021, 0.004, 0.0, 0.0, 0.0], Pose(R, [1.5, -2.0, 430.0]))
    nominal = Pose.from_xyz_euler_deg([0.0, 0.0, 110.0, 0.0, 0.0, 0.0])
    truth = nominal @ Pose.from_xyz_euler_deg([-18.0, 11.0, -6.0, 3.0, -4.0, 2.5])
    pos, ang = _error(_measure(cam, act, pas, truth, nominal), truth)
    assert pos < 0.15 and ang < 0.05, (pos, ang)


def test_hypotheses_lie_near_the_truth():
    cam = _camera(k1=0.05)
    act, pas = _design(4)
    truth = NOMINAL @ Pose.from_xyz_euler_deg([-20.0, 15.0, -8.0, -4.0, 3.0, -4.5])
    A = A2A_home_from_P2A(truth)
    img = render_frame(cam, act, pas, A, truth, NOISE_FREE)
    hyps = passive_hypotheses(img, cam, pas, cam.A_home2C @ A, NOMINAL, active=act)
    assert 1 <= len(hyps) <= AcquireParams().max_hypotheses
    d = (hyps[0].inverse() @ truth).xyz_euler_deg()
    # coarse (the tracker's margin is 12 mm): translations to a few mm
    assert np.abs(d[:3]).max() < 8.0 and np.abs(d[3:]).max() < 8.0, d


def test_sequence_tracks_then_reacquires_after_a_lost_frame():
    cam = _camera()
    act, pas = _design(3)
    offsets = ([10.0, -5.0, 3.0, 1.0, -1.0, 2.0], [11.0, -4.0, 3.0, 1.2, -1.0, 2.1], None,
               [-22.0, 20.0, -8.0, -4.0, 4.0, -4.0])  # fmt: skip
    frames, truths = [], []
    for i, off in enumerate(offsets):
        truth = NOMINAL @ Pose.from_xyz_euler_deg(off if off is not None else offsets[1])
        A = A2A_home_from_P2A(truth)
        img = render_frame(cam, act, pas, A, truth, NOISY, np.random.default_rng(i))
        if off is None:
            img = np.full_like(img, img.min())  # a lost frame: nothing to see
        frames.append(FrameInput(i, 0.1 * i, img, A, NOMINAL))
        truths.append(truth)
    res = measure_frames(frames, cam, act, pas)
    statuses = [m.status for _, m in res]
    assert statuses[2] != "ok" and res[2][1].P2A is None
    for i in (0, 1, 3):
        pos, ang = _error(res[i][1], truths[i])
        assert pos < 0.1 and ang < 0.05, (i, pos, ang)


def test_docking_conditions_corners_and_contains():
    cond = DockingConditions(20.0, 8.0, 4.0)
    corners = cond.corners(NOMINAL)
    assert len(corners) == 64
    rows = np.array([(NOMINAL.inverse() @ c).xyz_euler_deg() for c in corners])
    np.testing.assert_allclose(np.abs(rows), np.tile([20, 20, 8, 4, 4, 4], (64, 1)), atol=1e-9)
    assert all(cond.contains(c, NOMINAL) for c in corners)
    outside = NOMINAL @ Pose.from_xyz_euler_deg([0.0, 0.0, 0.0, 0.0, 4.5, 0.0])
    assert not cond.contains(outside, NOMINAL) and cond.contains(outside, NOMINAL, slack=1.2)
    with pytest.raises(ValueError, match="lateral_mm"):
        DockingConditions(lateral_mm=-1.0)


def test_docking_conditions_key_of_the_passive_file(tmp_path):
    from dockpose.io.vision_files import read_docking_conditions, read_mechanism, write_mechanism

    _, pas = _design(3)
    path = tmp_path / "passive.yaml"
    write_mechanism(path, pas)
    assert read_docking_conditions(path) is None
    text = path.read_text()
    path.write_text(text + "docking_conditions: {lateral_mm: 15, angle_deg: 3}\n")
    assert read_docking_conditions(path) == DockingConditions(15.0, 10.0, 3.0)
    assert read_mechanism(path).n_petals == 3
    for bad in ("{lateral_mm: -2}", "{lateral: 2}", "[1, 2]", "{axial_mm: true}"):
        path.write_text(text + f"docking_conditions: {bad}\n")
        with pytest.raises(InputError, match="docking_conditions"):
            read_docking_conditions(path)


def test_cli_docking_conditions_option_is_checked():
    from click.testing import CliRunner

    from dockpose.cli.vision_measure import measure

    args = ["--camera", "c", "--active", "a", "--passive", "p", "--frames", "f", "--out", "o"]
    r = CliRunner().invoke(measure, args + ["--docking-conditions", "25,10"])
    assert r.exit_code != 0 and "--docking-conditions" in r.output
