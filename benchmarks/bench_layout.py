"""Network design benchmark: map speed, fig. 4 reproduction, Monte Carlo check, optimiser.

    .venv/bin/python benchmarks/bench_layout.py [--figures docs/figures] [--quick]

1. Speed: the Table 1 layout over the 40 m x 30 m platform at 100 mm spacing
   (~120,000 points), single receiver and Table 3 body; ratio against a
   per-point loop baseline (same code, one point at a time) in the same process.
2. The map's summary (paper 000 fig. 4: better than 0.15 mm in most of the
   region, max under 0.25 mm).
3. Predicted vs Monte Carlo sigma at grid points: single receiver (head-angle
   noise + ML location), body pose (project simulator ``static_hits`` +
   solver ``solve_pose``).
4. Layout optimisation for ten roof transmitters at 9 m vs Table 1, judged by
   the same cost on a finer grid.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from dockpose.configs import config_path
from dockpose.geometry import Pose, R_from_euler_zyx
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps import layout as L
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD

AREA = (1000.0, 41000.0, 1000.0, 31000.0)  # 40 m x 30 m centred on the Table 1 layout
SIG = DEFAULT_ANGLE_SIGMA_RAD


def bench_speed(net, body):
    pts, axes = L.grid_points_gcs(AREA, 100.0, [1500.0])
    t0 = time.perf_counter()
    amap_pt = L.accuracy_map(net, pts, axes, angle_sigma_rad=SIG)
    t_pt = time.perf_counter() - t0
    t0 = time.perf_counter()
    amap = L.accuracy_map(net, pts, axes, body=body, angle_sigma_rad=SIG)
    t_all = time.perf_counter() - t0
    sub = pts[:: max(1, len(pts) // 300)]
    t0 = time.perf_counter()
    for x in sub:
        L.accuracy_map(net, x[None], body=body, angle_sigma_rad=SIG)
    t_loop = (time.perf_counter() - t0) / len(sub) * len(pts)
    print(f"[speed] {len(pts)} grid points (Table 1, 40 x 30 m, 100 mm, z = 1500 mm)")
    print(f"  single-receiver map: {t_pt:.1f} s; with Table 3 body pose: {t_all:.1f} s")
    print(
        f"  per-point loop baseline (extrapolated from {len(sub)} points): {t_loop:.0f} s "
        f"-> vectorised is {t_loop / t_all:.0f}x faster"
    )
    return amap_pt, amap


def print_summary(tag, amap):
    s = L.summarise_map(amap)
    cov = ", ".join(f">={k}: {100 * v:.1f}%" for k, v in s.share_covered.items())
    fin = amap.point_sigma_mm
    print(f"[{tag}] share reached by N transmitters: {cov}")
    print(
        f"  single receiver determined on {100 * s.share_point_determined:.1f}%; "
        f"median {s.point_median_mm:.3f} mm; share of the area < 0.15 mm: "
        f"{100 * np.mean(fin < 0.15):.1f}%, < 0.25 mm: {100 * np.mean(fin < 0.25):.1f}%"
    )
    for k in (2, 3, 4):
        sel = amap.n_tx >= k
        if sel.any():
            v = fin[sel]
            print(
                f"  where >= {k} transmitters reach ({100 * sel.mean():.1f}% of the area): "
                f"median {np.median(v):.3f} mm, share < 0.15 mm {100 * np.mean(v < 0.15):.1f}%, "
                f"worst {np.max(v):.3g} mm"
            )
    if amap.pose_pos_sigma_mm is not None:
        print(
            f"  body pose determined on {100 * s.share_pose_determined:.1f}%; position median "
            f"{s.pose_pos_median_mm:.3f} mm, p95 {s.pose_pos_p95_mm:.3g} mm; orientation median "
            f"{s.pose_rot_median_deg * 3600:.1f} arcsec"
        )


def bench_monte_carlo(net, body, n_points, n_trials, rng):
    from dockpose.wmps.solve import EpochConstraints, solve_pose
    from dockpose.wmps.sync import planes_gcs_from_angles
    from dockpose.wmps.synthetic import static_hits

    pts, _ = L.grid_points_gcs(AREA, 2000.0, [1500.0])
    amap = L.accuracy_map(net, pts)
    # half of the points where only two transmitters reach (enough with the V-shaped
    # plane pair), half where three or more do
    ok = amap.point_sigma_mm < 1.0
    picks = []
    for sel, n in ((amap.n_tx == 2, n_points // 2), (amap.n_tx >= 3, n_points - n_points // 2)):
        cand = pts[sel & ok]
        picks.append(cand[rng.choice(len(cand), size=min(n, len(cand)), replace=False)])
    pick = np.concatenate(picks)
    print(f"[monte carlo] {len(pick)} grid points, {n_trials} trials each, 2 arcsec")
    ratios = []
    for x in pick:
        pred = L.accuracy_map(net, x[None]).point_sigma_mm[0]
        mc = L.monte_carlo_point_sigma(net, x, SIG, n_trials, rng)
        ratios.append(mc / pred)
        n_k = int(L.coverage_count(net, x[None])[0])
        print(f"  point {x[0]:7.0f} {x[1]:7.0f} ({n_k} tx): predicted {pred:.4f} mm, MC {mc:.4f}")
    print(f"  point: MC / predicted in [{min(ratios):.3f}, {max(ratios):.3f}]")
    R = R_from_euler_zyx(np.pi / 2, 0.0, 0.0)
    pose_ratios = []
    for x in pick:
        truth = Pose(R, x)
        a = L.accuracy_map(net, x[None], body=body, R_body2gcs=R, angle_sigma_rad=SIG)
        pred = a.pose_pos_sigma_mm[0]
        pred_rot = np.rad2deg(a.pose_rot_sigma_rad[0])
        vis = L.reach_mask(net, truth.apply(body.positions_bcs_mm)).T
        e_t, e_r = [], []
        for _ in range(n_trials):
            h = static_hits(net, body, truth, rng, SIG, visible=vis)
            planes = planes_gcs_from_angles(net, h.transmitter_index, h.plane_index, h.theta_rad)
            cons = EpochConstraints.from_planes(
                net, body, planes, h.receiver_index, h.transmitter_index
            )
            sol = solve_pose(cons, prior=truth, angle_sigma_rad=SIG)
            if sol.status != "ok":
                continue
            e_t.append(np.sum((sol.pose.t_mm - x) ** 2))
            dR = sol.pose.R @ truth.R.T
            e_r.append(np.sum(np.rad2deg(_rotvec(dR)) ** 2))
        mc, mc_r = np.sqrt(np.mean(e_t)), np.sqrt(np.mean(e_r))
        pose_ratios.append((mc / pred, mc_r / pred_rot))
        print(
            f"  pose {x[0]:7.0f} {x[1]:7.0f}: position predicted {pred:.4f} mm, MC {mc:.4f} mm; "
            f'orientation predicted {pred_rot * 3600:.2f}", MC {mc_r * 3600:.2f}"'
        )
    pr = np.array(pose_ratios)
    print(
        f"  pose: MC / predicted position in [{pr[:, 0].min():.3f}, {pr[:, 0].max():.3f}], "
        f"orientation in [{pr[:, 1].min():.3f}, {pr[:, 1].max():.3f}]"
    )


def _rotvec(R):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def bench_optimiser(net, body, quick, fig_dir):
    planes = np.stack([t.planes_lcs for t in net])
    prob = L.LayoutProblem(area_mm=AREA, heights_mm=(1500.0,), n=10, kind="roof", planes_lcs=planes)
    kw = dict(grid_spacing_mm=2000.0, de_maxiter=3 if quick else 12, de_popsize=3, seed=1)
    fine, axes = L.grid_points_gcs(AREA, 500.0, prob.heights_mm)
    t1_xy = np.array([t.p_lcs_in_gcs_mm[:2] for t in net])
    a_t1 = L.accuracy_map(net, fine, axes, body=body)
    print_summary("Table 1, 500 mm grid", a_t1)
    runs = [
        ("p95", "percentile", 95.0, None),
        ("p95 from Table 1", "percentile", 95.0, t1_xy),
        ("worst from Table 1", "worst", 100.0, t1_xy),
    ]
    for name, objective, q, start in runs:
        t0 = time.perf_counter()
        res = L.optimise_layout(
            prob, body=body, objective=objective, percentile=q, initial_params=start, **kw
        )
        dt = time.perf_counter() - t0
        c_t1 = L.layout_cost(net, fine, body, None, objective, q, SIG)
        c_opt = L.layout_cost(res.network, fine, body, None, objective, q, SIG)
        print(
            f"[optimise {name}] {res.n_evaluations} evaluations in {dt:.0f} s; coarse cost "
            f"start {res.start_cost_mm:.2f} -> {res.cost_mm:.2f} mm; on the 500 mm grid: "
            f"Table 1 {c_t1:.2f} mm, optimised {c_opt:.2f} mm"
        )
        a_opt = L.accuracy_map(res.network, fine, axes, body=body)
        print_summary(f"optimised {name}, 500 mm grid", a_opt)
        print("  optimised positions (m): " + ", ".join(
            f"({t.p_lcs_in_gcs_mm[0] / 1000:.1f}, {t.p_lcs_in_gcs_mm[1] / 1000:.1f})"
            for t in res.network
        ))  # fmt: skip
        if fig_dir and name == "p95":
            from dockpose.plots.layout_figures import plot_layouts, plot_sigma

            plot_layouts(
                {"Table 1": net, "optimised (p95)": res.network},
                AREA,
                fig_dir / "layout_optimised_vs_table1.png",
            )
            plot_sigma(
                a_opt,
                res.network,
                a_opt.pose_pos_sigma_mm,
                fig_dir / "layout_optimised_pose_sigma.png",
                "RSS position sigma (mm)",
                "Optimised layout: body pose position sigma",
                1.0,
            )
            plot_sigma(
                a_t1,
                net,
                a_t1.pose_pos_sigma_mm,
                fig_dir / "layout_table1_pose_sigma.png",
                "RSS position sigma (mm)",
                "Table 1 layout: body pose position sigma",
                1.0,
            )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--figures", type=Path, help="write README figures here")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/table3_body.yaml"))
    rng = np.random.default_rng(7)
    amap_pt, amap = bench_speed(net, body)
    print_summary("Table 1, 100 mm grid, z = 1500 mm", amap)
    if args.figures:
        from dockpose.plots.layout_figures import plot_coverage, plot_sigma

        args.figures.mkdir(parents=True, exist_ok=True)
        plot_coverage(amap, net, args.figures / "layout_table1_coverage.png")
        plot_sigma(
            amap,
            net,
            amap.point_sigma_mm,
            args.figures / "layout_table1_point_sigma.png",
            "RSS 3-D sigma (mm)",
            "Table 1: single receiver 3-D sigma (2 arcsec), z = 1.5 m",
            0.3,
        )
    bench_monte_carlo(net, body, 3 if args.quick else 8, 100 if args.quick else 400, rng)
    bench_optimiser(net, body, args.quick, args.figures)


if __name__ == "__main__":
    main()
