"""The vision chain on a random family (issue 9): generator, stranger renderer, properties.

The property tests render a few random designs with the independent renderer
(:mod:`dockpose.testing.stranger_vision`), write them as a stranger's tool would,
run ``dockpose vision measure`` on the files and read the poses file back.  Each
frame must be measured within bounds or refused, and never reported ``ok`` with
an axis more than 5 of its own sd off; the shares measured are issue 9's
"Done when" bars (clean >= 95 %, each other case >= 80 %).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dockpose.geometry.transforms import Pose
from dockpose.io.poses_csv import read_truth
from dockpose.io.vision_files import read_camera, read_frames, read_image, read_mechanism
from dockpose.testing.stranger_vision import fill_coverage, write_case
from dockpose.testing.vision_scores import WRONG_SD, FrameScores, score_files
from dockpose.vision.family import (
    CASES,
    DEGRADATIONS,
    FamilyRanges,
    degradation,
    draw_design,
    draw_frame,
)

RANGES = FamilyRanges()
#: the family's smallest image size keeps the file fast
SMALL = replace(RANGES, image_sizes=((1024, 1024),))
N_DESIGNS = 3
POS_BOUND_MM = 1.0
ANG_BOUND_DEG = 0.3


def _euler_deg(R) -> np.ndarray:
    """``(rx, ry, rz)`` deg of ``R = Rz Ry Rx``."""
    return Rotation.from_matrix(R).as_euler("ZYX", degrees=True)[::-1]


@pytest.fixture(scope="module")
def designs():
    return [draw_design(np.random.default_rng([7, i]), SMALL) for i in range(4)]


# --------------------------------------------------------------------------- generator


def test_seeded_draws_repeat_and_differ():
    a = draw_design(np.random.default_rng(11), SMALL)
    b = draw_design(np.random.default_rng(11), SMALL)
    c = draw_design(np.random.default_rng(12), SMALL)
    for m in ("active", "passive"):
        pa, pb = getattr(a, m).petals, getattr(b, m).petals
        assert [p.id for p in pa] == [p.id for p in pb]
        for x, y in zip(pa, pb, strict=True):
            np.testing.assert_array_equal(x.outline_mm, y.outline_mm)
    np.testing.assert_array_equal(a.camera.K, b.camera.K)
    np.testing.assert_array_equal(a.camera.A_home2C.t_mm, b.camera.A_home2C.t_mm)
    assert not np.array_equal(a.camera.K, c.camera.K)
    fa = draw_frame(np.random.default_rng(3), a, SMALL)
    fb = draw_frame(np.random.default_rng(3), b, SMALL)
    np.testing.assert_array_equal(fa.P2A_true.t_mm, fb.P2A_true.t_mm)
    np.testing.assert_array_equal(fa.A2A_home_cmd.R, fb.A2A_home_cmd.R)


def test_designs_within_family_ranges(designs):
    for d in designs:
        cam = d.camera
        w, h = cam.width, cam.height
        assert abs(cam.dist[0]) <= RANGES.k1_max
        assert abs(cam.dist[1]) <= RANGES.k2_max
        assert np.all(np.abs(cam.dist[2:4]) <= RANGES.p_max)
        assert abs(cam.K[0, 2] - 0.5 * (w - 1)) <= RANGES.pp_offset_frac * w
        assert abs(cam.K[1, 2] - 0.5 * (h - 1)) <= RANGES.pp_offset_frac * h
        hfov = np.degrees(2 * np.arctan(0.5 * w / cam.K[0, 0]))
        assert RANGES.hfov_deg[0] - 1e-6 <= hfov <= RANGES.hfov_deg[1] + 1e-6
        assert np.all(np.abs(_euler_deg(cam.A_home2C.R)) <= RANGES.mount_rot_deg + 1e-9)
        assert np.all(np.abs(cam.A_home2C.t_mm[:2]) <= RANGES.mount_offset_mm)
        assert d.bits in (8, 16)
        for mech, sign in ((d.active, 1.0), (d.passive, -1.0)):
            assert RANGES.n_petals[0] <= mech.n_petals <= RANGES.n_petals[1]
            for p in mech.petals:
                o = p.outline_mm
                assert RANGES.bar_width_mm[0] <= p.bar_width_mm <= RANGES.bar_width_mm[1]
                assert p.planarity_mm < 1e-9
                base_r = np.hypot(*(0.5 * (o[0] + o[3]))[:2])
                assert RANGES.r_base_mm[0] - 1e-9 <= base_r <= RANGES.r_base_mm[1] + 1e-9
                assert abs(o[0, 2]) < 1e-9 and abs(o[3, 2]) < 1e-9  # base on the ring plane
                tip = 0.5 * (o[1] + o[2])
                assert sign * tip[2] > 0  # active petals towards +z, passive towards -z
                lean = np.degrees(np.arctan2(base_r - np.hypot(*tip[:2]), abs(tip[2])))
                assert RANGES.lean_deg[0] - 1e-6 <= lean <= RANGES.lean_deg[1] + 1e-6
                base_w = np.linalg.norm(o[3] - o[0])
                tip_w = np.linalg.norm(o[2] - o[1])
                assert tip_w < base_w - 2 * p.bar_width_mm
            # neighbouring petals of one mechanism do not share azimuth range
            centres = np.degrees([np.arctan2(*p.centre_mm[1::-1]) for p in mech.petals])
            gaps = np.diff(np.sort(np.concatenate([centres, centres + 360.0])))
            assert gaps.min() > 10.0


def test_frames_within_docking_conditions_and_in_view(designs):
    rng = np.random.default_rng(5)
    for d in designs:
        for at_edge in (False, True):
            fr = draw_frame(rng, d, SMALL, at_edge=at_edge)
            nominal = d.P_fixed2A_home
            assert fr.P2A_prior is nominal  # p* is the nominal docking state
            dt = fr.P2A_true.t_mm - nominal.t_mm
            dang = _euler_deg(fr.P2A_true.R @ nominal.R.T)
            lim = np.array([RANGES.lateral_mm, RANGES.lateral_mm, RANGES.axial_mm])
            assert np.all(np.abs(dt) <= lim + 1e-9)
            assert np.all(np.abs(dang) <= RANGES.angle_deg + 1e-9)
            if at_edge:
                np.testing.assert_allclose(np.abs(dt), lim)
            # the platform realises the truth with the passive mechanism fixed
            np.testing.assert_allclose(
                (fr.A2A_home_true @ fr.P2A_true).t_mm, nominal.t_mm, atol=1e-9
            )
            err = fr.A2A_home_true.inverse() @ fr.A2A_home_cmd
            assert np.all(np.abs(err.t_mm) <= RANGES.cmd_error_mm + 1e-9)
            assert np.all(np.abs(_euler_deg(err.R)) <= RANGES.cmd_error_deg + 1e-9)
            # every vertex and bar corner in view with margin, no petal near edge-on
            A2C = d.camera.A_home2C @ fr.A2A_home_true
            P2C = A2C @ fr.P2A_true
            margin = RANGES.margin_frac * min(d.camera.width, d.camera.height)
            for mech, M2C in ((d.active, A2C), (d.passive, P2C)):
                uv = d.camera.project_from(M2C, mech.bar_quads_mm().reshape(-1, 3))
                assert np.all(d.camera.in_image(uv, margin))
                for p in mech.petals:
                    c = M2C.apply(p.centre_mm)
                    n = M2C.R @ p.normal
                    view = np.degrees(np.arcsin(abs(n @ c) / np.linalg.norm(c)))
                    assert view >= RANGES.min_view_deg


def test_degradations_at_the_family_limits(designs):
    rng = np.random.default_rng(2)
    d = designs[0]
    got = {name: degradation(rng, name, d) for name in CASES}
    assert got["clean"].read_noise_dn == 2.0
    assert got["blur"].blur_sigma_px == 2.0
    assert got["contrast"].contrast == 0.25
    assert got["read_noise"].read_noise_dn == 8.0
    assert got["gradient"].gradient > 0
    assert got["bar_occluded"].occluded_bar is not None
    assert got["petal_occluded"].occluded_petal is not None
    assert len(got["clutter"].clutter) >= 2
    assert got["specular"].specular is not None
    with pytest.raises(ValueError, match="unknown case"):
        degradation(rng, "fog", d)


# --------------------------------------------------------------------------- stranger renderer


def _clipped_area(poly, x0, y0, x1, y1) -> float:
    """Area of a convex polygon inside the box (Sutherland-Hodgman, then the shoelace)."""
    pts = [tuple(p) for p in poly]
    for axis, bound, keep_below in ((0, x0, False), (0, x1, True), (1, y0, False), (1, y1, True)):
        out = []
        for i, p in enumerate(pts):
            q = pts[(i + 1) % len(pts)]
            p_in = (p[axis] <= bound) if keep_below else (p[axis] >= bound)
            q_in = (q[axis] <= bound) if keep_below else (q[axis] >= bound)
            if p_in:
                out.append(p)
            if p_in != q_in:
                t = (bound - p[axis]) / (q[axis] - p[axis])
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
        pts = out
        if not pts:
            return 0.0
    P = np.array(pts)
    return 0.5 * abs(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1]))


def test_fill_is_the_exact_pixel_area():
    """Every pixel's coverage is the exact area of the polygon inside it, at any angle."""
    rng = np.random.default_rng(0)
    for k in range(12):
        c = rng.uniform(20, 28, 2)
        a = 0.0 if k < 3 else rng.uniform(0, np.pi)  # axis-aligned first
        half = rng.uniform(3, 12, 2)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        poly = c + (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half) @ R.T
        y0, x0, cov = fill_coverage([poly[::-1] if k % 2 else poly], (48, 48))
        cols = range(x0, x0 + cov.shape[1])
        rows = range(y0, y0 + cov.shape[0])
        ref = np.array(
            [[_clipped_area(poly, x - 0.5, y - 0.5, x + 0.5, y + 0.5) for x in cols] for y in rows]
        )
        np.testing.assert_allclose(cov, ref, atol=1e-5)
        assert abs(cov.sum() - 4 * half[0] * half[1]) < 1e-3


def test_stranger_case_reads_back_through_dockpose_io(tmp_path, designs):
    rng = np.random.default_rng(9)
    d = designs[1]
    frames = [draw_frame(rng, d, SMALL) for _ in range(2)]
    degs = [degradation(rng, "clean", d), degradation(rng, "specular", d)]
    paths = write_case(tmp_path / "case", d, frames, degs, rng)
    cam = read_camera(paths["camera"])
    assert (cam.width, cam.height) == (d.camera.width, d.camera.height)
    np.testing.assert_allclose(cam.K, d.camera.K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cam.dist, d.camera.dist, rtol=0, atol=1e-15)
    np.testing.assert_allclose(cam.A_home2C.R, d.camera.A_home2C.R, atol=1e-12)
    np.testing.assert_allclose(cam.A_home2C.t_mm, d.camera.A_home2C.t_mm, atol=1e-12)
    for key, mech in (("active", d.active), ("passive", d.passive)):
        got = read_mechanism(paths[key])
        assert got.petal_ids == mech.petal_ids
        for p, q in zip(got.petals, mech.petals, strict=True):
            np.testing.assert_allclose(p.outline_mm, q.outline_mm, atol=1e-12)
            assert p.bar_width_mm == q.bar_width_mm
    table = read_frames(paths["frames"])
    truth = read_truth(paths["truth"])
    assert list(table.frames) == list(truth.frames) == [0, 1]
    for k, fr in enumerate(frames):
        np.testing.assert_allclose(table.A2A_home[k].R, fr.A2A_home_cmd.R, atol=1e-9)
        np.testing.assert_allclose(table.A2A_home[k].t_mm, fr.A2A_home_cmd.t_mm, atol=1e-9)
        np.testing.assert_allclose(table.P2A[k].t_mm, d.P_fixed2A_home.t_mm, atol=1e-9)
        np.testing.assert_allclose(truth.pose(k).R, fr.P2A_true.R, atol=1e-9)
        np.testing.assert_allclose(truth.pose(k).t_mm, fr.P2A_true.t_mm, atol=1e-9)
        A2C = d.camera.A_home2C @ fr.A2A_home_true
        P2C = A2C @ fr.P2A_true
        for prefix, M2C in (("a2c_", A2C), ("p2c_", P2C)):
            got = Pose.from_xyz_euler_deg(truth.columns6(prefix)[k])
            np.testing.assert_allclose(got.R, M2C.R, atol=1e-9)
            np.testing.assert_allclose(got.t_mm, M2C.t_mm, atol=1e-9)
        img, bits = read_image(table.images[k], return_bits=True)
        assert img.shape == (d.camera.height, d.camera.width)
        assert bits == d.bits


def test_stranger_image_has_the_bars_where_the_spec_puts_them(tmp_path, designs):
    """Near full level at each projected vertex and bar centre line, dark inside the frame.

    Bars are at least 3 px wide and the clean blur is 0.7 px, so a centre-line
    point keeps over 80 % of the bar's contrast; a half-bar offset would give 50 %.
    """
    rng = np.random.default_rng(4)
    d = designs[2]
    fr = draw_frame(rng, d, SMALL)
    paths = write_case(tmp_path / "c", d, [fr], [degradation(rng, "clean", d)], rng)
    img = read_image(read_frames(paths["frames"]).images[0])
    A2C = d.camera.A_home2C @ fr.A2A_home_true
    P2C = A2C @ fr.P2A_true
    bg = d.levels["background"]
    for mech, M2C in ((d.active, A2C), (d.passive, P2C)):
        for p in mech.petals:
            o = p.outline_mm
            pts = np.concatenate([o[1:3], 0.5 * (o[:3] + o[1:])])
            uv = np.rint(d.camera.project_from(M2C, pts)).astype(int)
            lowest = bg + 0.8 * 0.75 * (d.levels[mech.id] - bg)  # 0.75: the darkest shading
            assert np.all(img[uv[:, 1], uv[:, 0]] > lowest)
            inside = np.rint(d.camera.project_from(M2C, p.centre_mm[None])).astype(int)[0]
            assert img[inside[1], inside[0]] < bg + 0.1


# ------------------------------------------------------------------ the chain on the family


@pytest.fixture(scope="module")
def family_scores(tmp_path_factory):
    """Scores per case over ``N_DESIGNS`` random designs, measured by the CLI from the files."""
    from dockpose.cli.main import cli

    root = tmp_path_factory.mktemp("family")
    out: dict = {c: [] for c in CASES}
    for i in range(N_DESIGNS):
        rng = np.random.default_rng([2026, i])
        d = draw_design(rng, SMALL)
        for case in CASES:
            n = 2 if case == "clean" else 1
            frames = [draw_frame(rng, d, SMALL, at_edge=case == "prior_edge") for _ in range(n)]
            degs = [degradation(rng, case, d) for _ in frames]
            paths = write_case(root / f"d{i}" / case, d, frames, degs, rng)
            poses = paths["frames"].parent / "poses.csv"
            args = ["vision", "measure", "--quiet", "--out", str(poses)]
            for key in ("camera", "active", "passive", "frames"):
                args += [f"--{key}", str(paths[key])]
            cli.main(args=args, prog_name="dockpose", standalone_mode=False)
            out[case].append(score_files(poses, paths["truth"]))
    return {c: FrameScores.concat(v) for c, v in out.items()}


def _describe(s: FrameScores, mask) -> str:
    rows = []
    for k in np.nonzero(mask)[0]:
        rows.append(
            f"frame {k}: {s.status[k]} pos {s.position_mm[k]:.2f} mm ang {s.angle_deg[k]:.3f} "
            f"deg |e|/sd {np.array2string(s.z[k], precision=1)}"
        )
    return "; ".join(rows)


@pytest.mark.parametrize("case", CASES)
def test_family_measured_within_bounds_or_refused(family_scores, case):
    s = family_scores[case]
    bad = s.ok & ((s.position_mm > POS_BOUND_MM) | (s.angle_deg > ANG_BOUND_DEG))
    assert not bad.any(), f"{case}: ok frames beyond the bounds: {_describe(s, bad)}"


@pytest.mark.parametrize("case", CASES)
def test_family_never_confident_wrong(family_scores, case):
    s = family_scores[case]
    wrong = s.ok & ~np.all(s.z <= WRONG_SD, axis=1)
    assert not wrong.any(), f"{case}: ok frames off by > {WRONG_SD} sd: {_describe(s, wrong)}"


@pytest.mark.parametrize("case", CASES)
def test_family_share_measured(family_scores, case):
    s = family_scores[case]
    need = 0.95 if case == "clean" else 0.80
    share = s.ok.mean()
    assert share >= need, (
        f"{case}: {s.ok.sum()}/{len(s.ok)} measured (need {need:.0%}); statuses {s.status}"
    )


def test_family_cases_cover_every_degradation():
    assert set(DEGRADATIONS) < set(CASES)
    assert {"clean", "prior_edge"} < set(CASES)
