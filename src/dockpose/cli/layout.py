"""``dockpose layout ...``: coverage/accuracy maps and layout optimisation."""

from __future__ import annotations

import time

import click
import numpy as np

from dockpose.errors import InputError
from dockpose.wmps.noise import ARCSEC_RAD


def _floats(text: str, n: int | None, name: str) -> list[float]:
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {text!r}") from None
    if n is not None and len(vals) != n:
        raise click.BadParameter(f"{name} needs {n} comma-separated numbers, got {len(vals)}")
    return vals


def _area(text, name="--area"):
    x0, x1, y0, y1 = _floats(text, 4, name)
    if not (x1 > x0 and y1 > y0):
        raise click.BadParameter(f"{name}: need x0 < x1 and y0 < y1")
    return (x0, x1, y0, y1)


def _default_area(network, pad_mm=8000.0):
    xy = np.array([t.p_lcs_in_gcs_mm[:2] for t in network])
    lo, hi = xy.min(axis=0) - pad_mm, xy.max(axis=0) + pad_mm
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


def _print_summary(s, prefix=""):
    cov = "  ".join(f">={k}: {100 * v:5.1f}%" for k, v in s.share_covered.items())
    click.echo(f"{prefix}grid points: {s.n_points}")
    click.echo(f"{prefix}share of area reached by N transmitters: {cov}")
    click.echo(
        f"{prefix}single receiver: determined on {100 * s.share_point_determined:.1f}% ; "
        f"RSS 3-D sigma median {s.point_median_mm:.4f} mm, p95 {s.point_p95_mm:.4g} mm, "
        f"worst {s.point_worst_mm:.4g} mm"
    )
    if s.pose_pos_median_mm is not None:
        click.echo(
            f"{prefix}body pose: determined on {100 * s.share_pose_determined:.1f}% ; "
            f"position sigma median {s.pose_pos_median_mm:.4f} mm, p95 {s.pose_pos_p95_mm:.4g} mm, "
            f"worst {s.pose_pos_worst_mm:.4g} mm; orientation sigma median "
            f"{s.pose_rot_median_deg:.5f} deg, p95 {s.pose_rot_p95_deg:.4g} deg, "
            f"worst {s.pose_rot_worst_deg:.4g} deg"
        )


@click.group("layout")
def layout():
    """wMPS network design: coverage and accuracy maps, layout optimisation."""


@layout.command("map")
@click.option("--network", "network_path", required=True, type=click.Path(), help="Network YAML.")
@click.option("--height", type=float, help="Receiver height z (mm) of a one-layer grid.")
@click.option("--box", help="x0,x1,y0,y1,z0,z1 (mm): a 3-D grid instead of --height/--area.")
@click.option("--area", help="x0,x1,y0,y1 (mm); default: transmitters' extent + 8 m.")
@click.option("--spacing", type=float, default=100.0, show_default=True, help="Grid step (mm).")
@click.option("--z-spacing", type=float, default=500.0, show_default=True, help="--box layers.")
@click.option("--body", "body_path", type=click.Path(), help="Body YAML: also map its pose sigma.")
@click.option("--body-rotation", default="0,0,0", show_default=True, help="rx,ry,rz (deg).")
@click.option("--angle-sigma-arcsec", type=float, default=2.0, show_default=True)
@click.option("--vmax-mm", type=float, default=0.3, show_default=True, help="Colour range top.")
@click.option("--out", "out_dir", required=True, type=click.Path(), help="Output directory.")
def map_cmd(
    network_path,
    height,
    box,
    area,
    spacing,
    z_spacing,
    body_path,
    body_rotation,
    angle_sigma_arcsec,
    vmax_mm,
    out_dir,
):
    """Coverage, single-receiver and body-pose uncertainty maps over a grid.

    Writes DIR/map.csv, DIR/*.png and prints a summary.
    """
    from dockpose.cli.progress import stage
    from dockpose.geometry import R_from_euler_zyx
    from dockpose.io.common import output_dir
    from dockpose.io.layout_files import write_map_csv
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.plots.layout_figures import write_map_figures
    from dockpose.wmps.layout import accuracy_map, grid_points_gcs, summarise_map

    network = read_network(network_path)
    if (height is None) == (box is None):
        raise click.UsageError("give exactly one of --height and --box")
    if spacing <= 0 or z_spacing <= 0:
        raise click.BadParameter("spacings must be positive")
    if angle_sigma_arcsec <= 0:
        raise click.BadParameter("--angle-sigma-arcsec must be positive")
    if box is not None:
        x0, x1, y0, y1, z0, z1 = _floats(box, 6, "--box")
        if z1 < z0:
            raise click.BadParameter("--box: need z0 <= z1")
        ar = _area(f"{x0},{x1},{y0},{y1}", "--box")
        heights = z0 + z_spacing * np.arange(int(np.floor((z1 - z0) / z_spacing + 1e-9)) + 1)
    else:
        ar = _area(area) if area else _default_area(network)
        heights = [height]
    body = read_body(body_path) if body_path else None
    rx, ry, rz = np.deg2rad(_floats(body_rotation, 3, "--body-rotation"))
    pts, axes = grid_points_gcs(ar, spacing, heights)
    n = len(pts) * (1 + (len(body) if body else 0))
    if n > 5e7:
        raise InputError(f"grid of {len(pts)} points is too large; use a coarser --spacing")
    t0 = time.perf_counter()
    with stage(f"mapping {len(pts)} grid points", 1, "maps") as advance:
        amap = accuracy_map(
            network,
            pts,
            axes,
            body=body,
            R_body2gcs=R_from_euler_zyx(rx, ry, rz),
            angle_sigma_rad=angle_sigma_arcsec * ARCSEC_RAD,
        )
        advance(1)
    dt = time.perf_counter() - t0
    out = output_dir(out_dir)
    write_map_csv(out / "map.csv", amap)
    figs = write_map_figures(amap, network, out, point_vmax_mm=vmax_mm)
    click.echo(
        f"area x {ar[0]:g}..{ar[1]:g}, y {ar[2]:g}..{ar[3]:g} mm, "
        f"z {', '.join(f'{z:g}' for z in heights)} mm; spacing {spacing:g} mm; "
        f"angle sigma {angle_sigma_arcsec:g} arcsec; computed in {dt:.1f} s"
    )
    _print_summary(summarise_map(amap))
    click.echo(f"done: wrote {out / 'map.csv'} and {', '.join(p.name for p in figs)}")


def _parse_objective(text: str):
    t = text.strip().lower()
    if t == "worst":
        return "worst", 100.0
    if t.startswith("p"):
        try:
            q = float(t[1:])
        except ValueError:
            q = -1.0
        if 0 < q < 100:
            return "percentile", q
    raise click.BadParameter(f"--objective must be 'worst' or 'pNN' (e.g. p95), not {text!r}")


def _layout_problem(o):
    """The optimiser's problem, body, body rotation and objective from the options."""
    from dockpose.configs import config_path
    from dockpose.geometry import R_from_euler_zyx
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.wmps.layout import LayoutProblem

    z0, z1 = _floats(o.height_band, 2, "--height-band")
    if z1 < z0 or o.layers < 1 or o.n_tx < 1:
        raise click.BadParameter("need z0 <= z1, --layers >= 1 and --n >= 1")
    body = None
    if not o.point:
        body = read_body(o.body_path or config_path("wmps/table3_body.yaml"))
    R_body = R_from_euler_zyx(*np.deg2rad(_floats(o.body_rotation, 3, "--body-rotation")))
    planes_net = read_network(o.planes_from or config_path("wmps/table1_roof_network.yaml"))
    problem = LayoutProblem(
        area_mm=_area(o.area),
        heights_mm=tuple(np.linspace(z0, z1, o.layers)) if z1 > z0 else (z0,),
        n=o.n_tx,
        kind=o.kind,
        mount_height_mm=o.roof_height if o.kind == "roof" else o.floor_height,
        keep_out_mm=tuple(_area(k, "--keep-out") for k in o.keep_out),
        bounds_mm=_area(o.bounds, "--bounds") if o.bounds else None,
        planes_lcs=np.stack([t.planes_lcs for t in planes_net]),
        max_tilt_rad=np.deg2rad(o.max_tilt_deg),
    )
    return problem, body, R_body, _parse_objective(o.objective)


@layout.command("optimise")
@click.option("--area", required=True, help="x0,x1,y0,y1 (mm): the region to measure.")
@click.option("--height-band", default="1500,1500", show_default=True, help="z0,z1 (mm).")
@click.option("--layers", type=int, default=2, show_default=True, help="Heights in the band.")
@click.option("--n", "n_tx", type=int, default=10, show_default=True, help="Transmitters.")
@click.option("--kind", type=click.Choice(["roof", "floor"]), default="roof", show_default=True)
@click.option("--roof-height", type=float, default=9000.0, show_default=True, help="Roof z (mm).")
@click.option("--floor-height", type=float, default=1500.0, show_default=True, help="Head z (mm).")
@click.option("--max-tilt-deg", type=float, default=10.0, show_default=True, help="Floor only.")
@click.option("--bounds", help="x0,x1,y0,y1 (mm) where transmitters may stand; default --area.")
@click.option("--keep-out", multiple=True, help="x0,x1,y0,y1 (mm); repeatable.")
@click.option("--objective", default="worst", show_default=True, help="worst | pNN (e.g. p95).")
@click.option(
    "--body", "body_path", type=click.Path(), help="Body YAML (default: built-in Table 3 body)."
)
@click.option("--body-rotation", default="0,0,0", show_default=True, help="rx,ry,rz (deg).")
@click.option("--point", is_flag=True, help="Optimise a single receiver's sigma, not a body's.")
@click.option(
    "--planes-from",
    type=click.Path(),
    help="Network YAML whose transmitters' planes the design uses (default: built-in Table 1).",
)
@click.option("--start", "start_path", type=click.Path(), help="Start layout (network YAML).")
@click.option("--compare", "compare_path", type=click.Path(), help="Reference layout to compare.")
@click.option("--angle-sigma-arcsec", type=float, default=2.0, show_default=True)
@click.option("--coarse-spacing", type=float, default=2000.0, show_default=True)
@click.option("--fine-spacing", type=float, default=500.0, show_default=True)
@click.option("--maxiter", type=int, default=20, show_default=True, help="DE generations.")
@click.option("--popsize", type=int, default=3, show_default=True, help="DE members per param.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--figures", "fig_dir", type=click.Path(), help="Write layout/map PNGs here.")
@click.option("--out", "out_path", required=True, type=click.Path(), help="Network YAML to write.")
def optimise_cmd(**options):
    """Choose transmitter positions minimising the worst (or pNN) predicted sigma."""
    from types import SimpleNamespace

    from dockpose.cli.progress import stage
    from dockpose.io.wmps_files import read_network, write_network
    from dockpose.wmps.layout import (
        grid_points_gcs,
        layout_cost,
        optimise_layout,
        params_from_network,
    )

    o = SimpleNamespace(**options)
    problem, body, R_body, (obj, q) = _layout_problem(o)
    ar, heights, n_tx, kind = problem.area_mm, problem.heights_mm, o.n_tx, o.kind
    start_path, compare_path, fig_dir, out_path = (
        o.start_path,
        o.compare_path,
        o.fig_dir,
        o.out_path,
    )
    coarse_spacing, fine_spacing, objective = o.coarse_spacing, o.fine_spacing, o.objective
    point = o.point
    init = None
    if start_path:
        try:
            init = params_from_network(problem, read_network(start_path))
        except ValueError as exc:
            raise InputError(f"{exc} (--n {n_tx})", source=start_path) from None
    sig = o.angle_sigma_arcsec * ARCSEC_RAD
    t0 = time.perf_counter()
    with stage("optimising", None, "evaluations") as advance:
        res = optimise_layout(
            problem,
            body=body,
            R_body2gcs=R_body,
            objective=obj,
            percentile=q,
            angle_sigma_rad=sig,
            grid_spacing_mm=coarse_spacing,
            seed=o.seed,
            de_maxiter=o.maxiter,
            de_popsize=o.popsize,
            initial_params=init,
            progress=advance,
        )
    dt = time.perf_counter() - t0
    write_network(out_path, res.network)
    what = "single-receiver 3-D sigma" if point else "body-pose position sigma"
    click.echo(
        f"optimised {n_tx} {kind} transmitters in {dt:.1f} s ({res.n_evaluations} evaluations); "
        f"objective {objective} of the {what} on the {coarse_spacing:g} mm grid: "
        f"start {res.start_cost_mm:.4g} mm -> {res.cost_mm:.4g} mm"
    )
    fine, _ = grid_points_gcs(ar, fine_spacing, heights)
    nets = {"optimised": res.network}
    if compare_path:
        nets["reference"] = read_network(compare_path)
    for name, net in nets.items():
        c = layout_cost(net, fine, body, R_body, obj, q, sig)
        click.echo(f"{name}: objective on the {fine_spacing:g} mm grid {c:.4g} mm")
    if fig_dir:
        from dockpose.io.common import output_dir
        from dockpose.plots.layout_figures import plot_layouts

        plot_layouts(nets, ar, output_dir(fig_dir) / "layout.png")
    click.echo(
        f"done: {res.n_evaluations} evaluations in {time.perf_counter() - t0:.1f} s; "
        f"wrote {out_path}"
    )
