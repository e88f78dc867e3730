"""The per-frame measurement chain and ``dockpose vision measure`` on rendered images."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.correspond import (
    ideal_px_from_camera_mm,
    mechanism_geometry,
    predict_petals,
)
from dockpose.vision.measure import (
    EXTRA_COLUMNS,
    STEPS,
    FrameInput,
    MeasureParams,
    measure_frame,
    measure_frames,
    measurement_columns,
)
from dockpose.vision.mechanism import Mechanism, default_active, default_passive
from dockpose.vision.render import RenderParams, render_frame, scene_poses
from dockpose.vision.roi import camera_poses_from_commanded, predict_rois
from dockpose.vision.track import PetalEdges, track_petal_edges

from .conftest import assert_pose_close, half_paper_camera, table3_case

CAM = half_paper_camera()
ACT, PAS = default_active(), default_passive()
NOISE_FREE = RenderParams().noise_free()


def _true_vertices(camera, A2A, P2A):
    A2C, P2C = scene_poses(camera, A2A, P2A)
    return (
        ideal_px_from_camera_mm(camera.K, A2C.apply(ACT.vertices_mm())),
        ideal_px_from_camera_mm(camera.K, P2C.apply(PAS.vertices_mm())),
    )


@pytest.fixture(scope="module")
def noise_free_case():
    A2A, P2A = table3_case(1, 200)
    img = render_frame(CAM, ACT, PAS, A2A, P2A, NOISE_FREE)
    return img, A2A, P2A


@pytest.mark.parametrize("seed", ["track", "hough"])
def test_noise_free_vertices_and_pose(noise_free_case, seed):
    img, A2A, P2A = noise_free_case
    timings = {}
    m = measure_frame(img, CAM, ACT, PAS, A2A, P2A, MeasureParams(seed=seed), timings=timings)
    assert m.status == "ok"
    assert m.active.n_vertices == 6 and m.passive.n_vertices == 6
    va, vp = _true_vertices(CAM, A2A, P2A)
    assert np.abs(m.active.vertices_px - va).max() < 0.05
    assert np.abs(m.passive.vertices_px - vp).max() < 0.05
    # vertices within 0.05 px at half the paper resolution: 0.02 mm, 0.02 deg
    assert_pose_close(m.P2A, P2A, atol_mm=0.02, atol_deg=0.02)
    assert m.active.rms_px < 0.05 and m.passive.rms_px < 0.05
    assert set(timings) <= set(STEPS) and timings[seed] > 0
    if seed == "track":  # every petal tracked: no Hough fallback
        assert timings.get("hough", 0.0) == 0.0
    std = m.std_user_or_nan()
    assert np.all(np.isfinite(std)) and np.all(std > 0)


def test_without_subpixel_and_bias_correction_it_is_worse(noise_free_case):
    img, A2A, P2A = noise_free_case
    va, _ = _true_vertices(CAM, A2A, P2A)
    full = measure_frame(img, CAM, ACT, PAS, A2A, P2A)
    hough = measure_frame(img, CAM, ACT, PAS, A2A, P2A, MeasureParams(subpixel=False))
    nobias = measure_frame(img, CAM, ACT, PAS, A2A, P2A, MeasureParams(bias_correction=False))
    e_full = np.abs(full.active.vertices_px - va).max()
    e_hough = np.abs(hough.active.vertices_px - va).max()
    e_nobias = np.abs(nobias.active.vertices_px - va).max()
    assert e_hough > 3 * e_full
    assert e_nobias > e_full


def test_bit_depths_and_float_images_agree():
    A2A, P2A = table3_case(4, 30)
    img16 = render_frame(CAM, ACT, PAS, A2A, P2A, RenderParams(bits=16).noise_free())
    m16 = measure_frame(img16, CAM, ACT, PAS, A2A, P2A)
    mf = measure_frame(img16.astype(np.float32) / 65535.0, CAM, ACT, PAS, A2A, P2A)
    assert m16.status == mf.status == "ok"
    assert_pose_close(m16.P2A, mf.P2A, atol_mm=1e-3, atol_deg=1e-4)
    assert_pose_close(m16.P2A, P2A, atol_mm=0.02, atol_deg=0.02)


def test_noisy_frame_with_commanded_pose_errors(rng):
    A2A_cmd, P2A_cmd = table3_case(8, 121)
    err = Pose.from_euler_deg([1.5, -1.0, 1.0], [0.3, -0.2, 0.25])
    A2A_true = A2A_cmd @ err
    P2A_true = A2A_true.inverse() @ A2A_cmd @ P2A_cmd
    img = render_frame(CAM, ACT, PAS, A2A_true, P2A_true, RenderParams(), rng)
    m = measure_frame(img, CAM, ACT, PAS, A2A_cmd, P2A_cmd)
    assert m.status == "ok"
    assert_pose_close(m.P2A, P2A_true, atol_mm=0.3, atol_deg=0.05)
    assert not np.allclose(m.P2A.t_mm, P2A_cmd.t_mm, atol=0.5)  # it measured, not echoed


@pytest.mark.parametrize(
    "dist, case",
    [([-0.1, 0.03, 1e-4, -2e-4, 0.0], (2, 60)), ([-0.25, 0.08, 5e-4, -5e-4, 0.0], (8, 242))],
)
def test_distorted_camera(dist, case):
    cam = Camera(CAM.width, CAM.height, CAM.K, dist, CAM.A_home2C)
    A2A, P2A = table3_case(*case)
    img = render_frame(cam, ACT, PAS, A2A, P2A, NOISE_FREE)
    m = measure_frame(img, cam, ACT, PAS, A2A, P2A)
    assert m.status == "ok"
    va, vp = _true_vertices(cam, A2A, P2A)
    assert np.abs(m.active.vertices_px - va).max() < 0.1
    assert np.abs(m.passive.vertices_px - vp).max() < 0.1
    assert_pose_close(m.P2A, P2A, atol_mm=0.05, atol_deg=0.05)


def test_missing_and_hidden_petals():
    A2A, P2A = table3_case(3, 100)
    # (default sensor noise: without it the model's sigma is the renders' aliasing
    # alone, 0.001-0.002 px, and our renderer's edges are up to 0.004 px off: with
    # only two petals left, the side lines and vertices fail the test)
    rng = np.random.default_rng(5)
    # the passive mechanism lacks one petal in the scene: 4 passive vertices
    two = Mechanism("passive", PAS.petals[:2])
    img = render_frame(CAM, ACT, two, A2A, P2A, RenderParams(), rng)
    m = measure_frame(img, CAM, ACT, PAS, A2A, P2A)
    assert m.status == "ok" and m.passive.n_vertices == 4 and m.active.n_vertices >= 5
    assert np.all(np.isnan(m.passive.vertices_px[4:]))
    assert_pose_close(m.P2A, P2A, atol_mm=0.05, atol_deg=0.05)
    # a dark patch over one active petal's tip side: its two vertices are lost
    img = render_frame(CAM, ACT, PAS, A2A, P2A, RenderParams(), rng)
    A2C, _ = scene_poses(CAM, A2A, P2A)
    tip = CAM.project(A2C.apply(ACT.petals[1].outline_mm[1:3])).mean(axis=0)
    u, v = np.round(tip).astype(int)
    img[v - 25 : v + 25, u - 25 : u + 25] = img.min()
    m = measure_frame(img, CAM, ACT, PAS, A2A, P2A)
    assert m.status == "ok" and m.active.n_vertices == 4
    va, _ = _true_vertices(CAM, A2A, P2A)
    assert np.all(np.isnan(m.active.vertices_px[2:4]))
    assert np.nanmax(np.abs(m.active.vertices_px - va)) < 0.05
    # four coplanar vertices of two petals constrain the tilt less well than six
    assert_pose_close(m.P2A, P2A, atol_mm=0.3, atol_deg=0.3)
    # two passive petals missing: too few vertices, no pose
    one = Mechanism("passive", PAS.petals[:1])
    img = render_frame(CAM, ACT, one, A2A, P2A, RenderParams(), rng)
    m = measure_frame(img, CAM, ACT, PAS, A2A, P2A)
    assert m.status == "too_few_vertices_passive" and m.P2A is None
    assert m.passive.n_vertices == 2


def test_roi_outside_image():
    A2A, P2A = table3_case(1, 0)
    img = render_frame(CAM, ACT, PAS, A2A, P2A, NOISE_FREE)
    far = A2A @ Pose(np.eye(3), [900.0, 0.0, 0.0])  # commanded far to the side
    m = measure_frame(img, CAM, ACT, PAS, far, P2A)
    assert m.status == "roi_outside_image" and m.P2A is None


def test_blank_frame_is_reported_not_solved():
    A2A, P2A = table3_case()
    m = measure_frame(np.zeros((CAM.height, CAM.width), np.uint8), CAM, ACT, PAS, A2A, P2A)
    assert m.status == "too_few_vertices_active" and m.P2A is None
    with pytest.raises(ValueError, match="shape"):
        measure_frame(np.zeros((4, 4, 3), np.uint8), CAM, ACT, PAS, A2A, P2A)
    with pytest.raises(ValueError, match="dtype bool"):
        measure_frame(np.zeros((CAM.height, CAM.width), bool), CAM, ACT, PAS, A2A, P2A)


def test_batch_and_columns(noise_free_case):
    img, A2A, P2A = noise_free_case
    blank = np.zeros_like(img)
    frames = [FrameInput(0, 0.0, img, A2A, P2A), FrameInput(1, 0.1, blank, A2A, P2A)]
    ticks = []
    t = {}
    out = measure_frames(frames, CAM, ACT, PAS, progress=ticks.append, timings=t)
    assert [fr.frame for fr, _ in out] == [0, 1] and ticks == [1, 1]
    poses, status, extra = measurement_columns([m for _, m in out])
    assert status == ["ok", "too_few_vertices_active"]
    assert poses[0] is not None and poses[1] is None
    assert list(extra) == list(EXTRA_COLUMNS)
    assert extra["n_vertices_active"] == [6, 0]
    assert np.isfinite(extra["std_z_mm"][0]) and np.isnan(extra["std_z_mm"][1])


# ----------------------------------------------------------------------------- CLI


@pytest.fixture
def files(tmp_path, rng):
    from dockpose.io.vision_files import write_camera, write_frames, write_image, write_mechanism

    write_camera(tmp_path / "camera.yaml", CAM)
    write_mechanism(tmp_path / "active.yaml", ACT)
    write_mechanism(tmp_path / "passive.yaml", PAS)
    cases = [table3_case(1, 13), table3_case(6, 222)]
    names = []
    for k, (A2A, P2A) in enumerate(cases):
        write_image(
            tmp_path / f"img{k}.png", render_frame(CAM, ACT, PAS, A2A, P2A, RenderParams(), rng)
        )
        names.append(f"img{k}.png")
    write_image(tmp_path / "blank.png", np.zeros((CAM.height, CAM.width), np.uint8))
    names.append("blank.png")
    cases.append(cases[0])
    write_frames(
        tmp_path / "frames.csv",
        [0, 1, 2],
        [0.0, 0.1, 0.2],
        names,
        [a for a, _ in cases],
        [p for _, p in cases],
    )
    return tmp_path, cases


def _args(d, out):
    return [
        "vision", "measure", "--camera", str(d / "camera.yaml"), "--active", str(d / "active.yaml"),
        "--passive", str(d / "passive.yaml"), "--frames", str(d / "frames.csv"), "--out", str(out),
    ]  # fmt: skip


def test_cli_measure(files, capsys):
    from dockpose.cli.main import main
    from dockpose.io.poses_csv import read_poses

    d, cases = files
    with pytest.raises(SystemExit) as exc:
        main(_args(d, d / "poses.csv"))
    assert exc.value.code == 0
    assert "done: 3 frames (ok 2, too_few_vertices_active 1); wrote" in capsys.readouterr().out
    table = read_poses(d / "poses.csv")
    assert table.status == ["ok", "ok", "too_few_vertices_active"]
    assert table.ok.tolist() == [True, True, False]
    for i in range(2):
        assert_pose_close(table.pose(i), cases[i][1], atol_mm=0.3, atol_deg=0.05)
    assert table.extra["n_vertices_passive"].tolist()[:2] == [6, 6]
    header = (d / "poses.csv").read_text().splitlines()[0].split(",")
    assert header[:8] == ["frame", "time_s", "x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"]
    assert header[8] == "status"
    # the paper's Hough seeds: same statuses and the same format
    with pytest.raises(SystemExit) as exc:
        main([*_args(d, d / "poses_hough.csv"), "--seed", "hough"])
    assert exc.value.code == 0
    hough = read_poses(d / "poses_hough.csv")
    assert hough.status == table.status
    for i in range(2):
        assert_pose_close(hough.pose(i), table.pose(i), atol_mm=0.05, atol_deg=0.02)
    assert (d / "poses_hough.csv").read_text().splitlines()[0].split(",") == header


def test_cli_bad_input(files, capsys):
    from dockpose.cli.main import main
    from dockpose.io.vision_files import write_camera

    d, _ = files
    small = Camera(640, 480, CAM.K)
    write_camera(d / "camera.yaml", small)
    with pytest.raises(SystemExit) as exc:
        main(_args(d, d / "poses.csv"))
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "img0.png" in err and len(err.strip().splitlines()) == 1
    (d / "frames.csv").write_text("frame,time_s\n0,0\n")
    with pytest.raises(SystemExit) as exc:
        main(_args(d, d / "poses.csv"))
    assert exc.value.code == 1 and "frames.csv" in capsys.readouterr().err


def test_gross_vertex_error_is_dropped_or_reported_not_solved():
    from dockpose.vision.measure import _consistent_solve
    from dockpose.vision.roi import predict_rois

    A2A, P2A = table3_case(5, 77)
    A2C, _ = scene_poses(CAM, A2A, P2A)
    rois = predict_rois(CAM, ACT, A2C)
    truth = ideal_px_from_camera_mm(CAM.K, A2C.apply(ACT.vertices_mm()))
    sig = np.full(len(truth), 0.01)
    params = MeasureParams(bias_correction=False)
    res, used, _, st = _consistent_solve(ACT, truth, sig, CAM, params, A2C, rois)
    assert st == "ok" and np.isfinite(used).all()
    assert_pose_close(res.pose_obj2C, A2C, atol_mm=1e-6, atol_deg=1e-6)
    bad = truth.copy()
    bad[2] += [8.0, -6.0]  # a grossly wrong vertex: found by the test and left out
    res, used, _, st = _consistent_solve(ACT, bad, sig, CAM, params, A2C, rois)
    assert st == "ok" and np.isnan(used[2]).all() and np.isfinite(np.delete(used, 2, 0)).all()
    assert_pose_close(res.pose_obj2C, A2C, atol_mm=1e-6, atol_deg=1e-6)
    bad[4] += [-5.0, 7.0]  # and a second one, in another petal: no single culprit, refused
    res, _, _, st = _consistent_solve(ACT, bad, sig, CAM, params, A2C, rois)
    assert st == "inconsistent_vertices"
    assert res.chi2 > 1e4 and res.dof == 6


def test_tracking_falls_back_to_hough(noise_free_case):
    img, A2A, P2A = noise_free_case
    ref = measure_frame(img, CAM, ACT, PAS, A2A, P2A, MeasureParams(seed="hough"))
    timings = {}
    # no side can reach a support above 1: every petal goes to the Hough path
    prm = MeasureParams(seed="track", track_min_support=1.01)
    m = measure_frame(img, CAM, ACT, PAS, A2A, P2A, prm, timings=timings)
    assert m.status == "ok" and timings["hough"] > 0
    np.testing.assert_allclose(m.active.vertices_px, ref.active.vertices_px, atol=1e-9)
    np.testing.assert_allclose(m.passive.vertices_px, ref.passive.vertices_px, atol=1e-9)
    with pytest.raises(ValueError, match="seed"):
        measure_frame(img, CAM, ACT, PAS, A2A, P2A, MeasureParams(seed="nope"))


def test_wrong_tracked_seeds_fall_back_to_hough(noise_free_case, monkeypatch):
    import dockpose.vision.measure as measure_mod

    img, A2A, P2A = noise_free_case
    ref_h = measure_frame(img, CAM, ACT, PAS, A2A, P2A, MeasureParams(seed="hough"))
    ref_t = measure_frame(img, CAM, ACT, PAS, A2A, P2A)
    real = measure_mod.track_petal_edges

    def wrong(*args, **kwargs):
        out = real(*args, **kwargs)
        # petal 1's seeds 30 px off its bars: the sub-pixel fit finds no bar there
        pe = out[1]
        out[1] = PetalEdges(
            pe.sides,
            pe.normal,
            pe.offset_px + 30.0,
            pe.t_range_px,
            pe.half_window_px,
            pe.hough_sigma_px,
            pe.max_half_window_px,
        )
        return out

    monkeypatch.setattr(measure_mod, "track_petal_edges", wrong)
    timings = {}
    m = measure_frame(img, CAM, ACT, PAS, A2A, P2A, timings=timings)
    assert m.status == "ok" and m.active.n_vertices == 6 and timings["hough"] > 0
    # petal 1 (rows 2, 3) by the Hough path, the other petals tracked
    v = m.active.vertices_px
    np.testing.assert_allclose(v[2:4], ref_h.active.vertices_px[2:4], atol=1e-9)
    np.testing.assert_allclose(v[[0, 1, 4, 5]], ref_t.active.vertices_px[[0, 1, 4, 5]], atol=1e-9)
    np.testing.assert_allclose(m.passive.vertices_px, ref_t.passive.vertices_px, atol=1e-9)


@pytest.mark.parametrize("seed", ["track", "hough"])
@pytest.mark.parametrize("subpixel", [True, False])
def test_batched_vertices_equal_the_per_petal_path(rng, seed, subpixel):
    import dockpose.vision.measure as mm
    from dockpose.vision.vertices import vertices_from_centre_lines

    A2A, P2A = table3_case(5, 100)
    img = render_frame(CAM, ACT, PAS, A2A, P2A, RenderParams(), rng)
    prm = MeasureParams(seed=seed, subpixel=subpixel)
    A2C, _ = camera_poses_from_commanded(CAM.A_home2C, A2A, P2A)
    rois = predict_rois(CAM, ACT, A2C)
    preds = predict_petals(CAM.K, mechanism_geometry(ACT), A2C)
    if seed == "track":
        edges = track_petal_edges(img, CAM, rois, preds, prm)
    else:
        edges = [
            mm.detect_petal_edges(img, CAM, r, p, prm) for r, p in zip(rois, preds, strict=True)
        ]
    assert all(pe is not None and pe.sides == [0, 1, 2] for pe in edges)
    refined = mm.refine_frame_edges(img, CAM, edges, prm)
    # one petal's side 2 made to fail its checks: its second vertex must go
    nrm, off, sig, con = refined[1]
    sig = sig.copy()
    sig[5] = np.nan
    refined[1] = (nrm, off, sig, con)
    origins = np.array([r.centre_uv_px for r in rois])
    v, s = mm.vertices_of_petals(edges, refined, preds, origins)
    for i, (pe, (nrm, off, sg, con), pred) in enumerate(zip(edges, refined, preds, strict=True)):
        lines, sl = mm._centre_lines(pe, nrm, off, sg, con, pred, origins[i])
        np.testing.assert_allclose(v[i], vertices_from_centre_lines(lines), atol=1e-9)
        np.testing.assert_allclose(s[i], mm._vertex_sigma(lines, sl), atol=1e-12)
    assert np.isfinite(v[1, 0]).all() and np.isnan(v[1, 1]).all()


def test_vertex_sigma_matches_the_measured_vertex_errors(rng):
    # the calibrated vertex noise (MeasureParams.vertex_sigma_scale) against the
    # vertices' coordinate errors on noisy renders: the same size (the raw
    # edge-fit estimate alone is about 3x too small)
    err2, sig2, raw2 = [], [], []
    raw_params = MeasureParams(vertex_sigma_scale=1.0, min_sigma_px=0.0)
    for g, i in ((1, 13), (3, 100), (5, 40), (8, 222)):
        A2A, P2A = table3_case(g, i)
        img = render_frame(CAM, ACT, PAS, A2A, P2A, RenderParams(), rng)
        m = measure_frame(img, CAM, ACT, PAS, A2A, P2A)
        raw = measure_frame(img, CAM, ACT, PAS, A2A, P2A, raw_params)
        for mm, mr, truth in zip((m.active, m.passive), (raw.active, raw.passive),
                                 _true_vertices(CAM, A2A, P2A), strict=True):  # fmt: skip
            d = mm.vertices_px - truth
            ok = np.isfinite(d).all(axis=1)
            err2.append(np.mean(d[ok] ** 2))
            sig2.append(mm.sigma_px**2)
            raw2.append(mr.sigma_px**2)
    ratio = np.sqrt(np.mean(err2) / np.mean(sig2))
    assert 0.5 <= ratio <= 2.0, ratio  # 1.49 on these 8 mechanisms
    # the raw estimate is too small (1.8x here since the sampled ranges reach the
    # tip vertices' outer corners; 3x before)
    assert np.sqrt(np.mean(err2) / np.mean(raw2)) > 1.5
