"""``dockpose body ...`` and ``dockpose network ...``: calibration from measurements.

``body calibrate``: receiver coordinates in the body frame from laser-tracker
measurements at several body stations (paper 000, 3.1).  ``network
calibrate``: transmitter poses from a scale bar moved through the field.
Each has a ``simulate`` command that writes the input files for tests and demos.
"""

from __future__ import annotations

import click
import numpy as np

from dockpose.wmps.noise import ARCSEC_RAD

#: The scale bar shipped with dockpose (``network calibrate`` / ``simulate`` default).
BUILTIN_BAR = "wmps/scale_bar_2m.yaml"


#: Why a plane event has no head angle (reasons of :func:`dockpose.wmps.angles.hits_from_events`).
_DROP_REASON = {
    "no_sync_before": "before the first sync of their transmitter",
    "no_sync_from_transmitter": "from a transmitter whose sync that receiver never saw",
    "beyond_last_sync": "more than a revolution after the last sync",
    "sync_gap": "inside a sync gap (receiver out of coverage and back)",
}


def _floats(text, n, name):
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise click.BadParameter(f"{name}: expected comma-separated numbers") from None
    if len(vals) != n:
        raise click.BadParameter(f"{name} needs {n} comma-separated numbers")
    return vals


# ------------------------------------------------------------------------- body


@click.group("body")
def body():
    """Body-frame construction from laser-tracker data (paper 000, 3.1)."""


def _noise(sigma_um, ppm_um_per_m, angle_sigma_urad):
    from dockpose.wmps.body_calibration import TrackerNoise

    if sigma_um < 0 or ppm_um_per_m < 0 or (angle_sigma_urad is not None and angle_sigma_urad < 0):
        raise click.BadParameter("tracker noise figures must be >= 0")
    return TrackerNoise(sigma_um / 1000.0, ppm_um_per_m / 1000.0, angle_sigma_urad)


_noise_options = [
    click.option("--sigma-um", type=float, default=15.0, show_default=True, help="Tracker, um."),
    click.option(
        "--ppm-um-per-m", type=float, default=6.0, show_default=True, help="Tracker, um per m."
    ),
    click.option(
        "--angle-sigma-urad",
        type=float,
        default=None,
        help="Across-line-of-sight sigma, urad (default: as the distance sigma).",
    ),
]


def _with_noise_options(f):
    for opt in reversed(_noise_options):
        f = opt(f)
    return f


@body.command("calibrate")
@click.option("--tracker", "tracker_path", required=True, type=click.Path(), help="Tracker CSV.")
@click.option("--datum", default="station1", show_default=True, help="station1 | triad:A,B,C")
@_with_noise_options
@click.option("--scale-by-residuals", is_flag=True, help="Scale covariance by chi2/dof.")
@click.option("--out", "out_path", required=True, type=click.Path(), help="Body YAML to write.")
def body_calibrate(tracker_path, datum, sigma_um, ppm_um_per_m, angle_sigma_urad,
                   scale_by_residuals, out_path):  # fmt: skip
    """Receiver coordinates in the body frame, with per-receiver sigma."""
    from dockpose.io.layout_files import read_tracker_csv
    from dockpose.io.wmps_files import write_body
    from dockpose.wmps.body_calibration import calibrate_body

    data = read_tracker_csv(tracker_path)
    cal = calibrate_body(
        data,
        noise=_noise(sigma_um, ppm_um_per_m, angle_sigma_urad),
        datum=datum,
        scale_by_residuals=scale_by_residuals,
        source=str(tracker_path),
    )
    write_body(out_path, cal.body)
    res = np.linalg.norm(cal.residuals_mm, axis=1)
    click.echo(
        f"{len(data.receiver_ids)} receivers, {len(data.station_ids)} stations, "
        f"{len(data)} points; datum {datum}; chi2/dof {cal.chi2_per_dof:.3f}"
        + (" (covariance scaled)" if cal.scaled else "")
    )
    rms_um = np.sqrt(np.mean(res**2)) * 1000
    click.echo(f"residuals: RMS {rms_um:.1f} um, max {res.max() * 1000:.1f} um")
    for rid, x, s in zip(cal.body.receiver_ids, cal.body.positions_bcs_mm, cal.body.sigma_bcs_mm,
                         strict=True):  # fmt: skip
        click.echo(
            f"  {rid}: [{x[0]:.4f}, {x[1]:.4f}, {x[2]:.4f}] mm  "
            f"sigma [{s[0] * 1000:.1f}, {s[1] * 1000:.1f}, {s[2] * 1000:.1f}] um"
        )
    click.echo(f"done: {len(cal.body.receiver_ids)} receivers calibrated; wrote {out_path}")


@body.command("simulate")
@click.option("--body", "body_path", required=True, type=click.Path(), help="True body YAML.")
@click.option("--stations", type=int, default=4, show_default=True)
@_with_noise_options
@click.option("--write-sigma", is_flag=True, help="Write the sigma_mm column.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", "out_path", required=True, type=click.Path(), help="Tracker CSV to write.")
def body_simulate(body_path, stations, sigma_um, ppm_um_per_m, angle_sigma_urad, write_sigma,
                  seed, out_path):  # fmt: skip
    """Tracker measurements of a body at several stations (station 1 = body frame)."""
    from dockpose.io.layout_files import write_tracker_csv
    from dockpose.io.wmps_files import read_body
    from dockpose.wmps.body_calibration import default_station_poses, simulate_tracker

    if stations < 2:
        raise click.BadParameter("--stations must be >= 2")
    b = read_body(body_path)
    rng = np.random.default_rng(seed)
    poses = default_station_poses(stations, rng)
    data = simulate_tracker(
        b, poses, _noise(sigma_um, ppm_um_per_m, angle_sigma_urad), rng, write_sigma=write_sigma
    )
    write_tracker_csv(out_path, data)
    click.echo(f"done: wrote {len(data)} points ({stations} stations) to {out_path}")


# ---------------------------------------------------------------------- network


@click.group("network")
def network():
    """wMPS network calibration with a scale bar (transmitter poses)."""


@network.command("calibrate")
@click.option("--events", "events_path", required=True, type=click.Path(), help="Events file.")
@click.option(
    "--network", "network_path", required=True, type=click.Path(), help="Nominal network YAML."
)
@click.option(
    "--body",
    "bar_path",
    type=click.Path(),
    default=None,
    help="Bar (body) YAML; default: the built-in 2 m bar (network bar-template writes others).",
)
@click.option("--bar-length-mm", type=float, help="Distance of the first two bar receivers.")
@click.option("--anchor", help="Transmitter whose nominal pose defines the GCS (default: first).")
@click.option("--gap-s", type=float, default=0.5, show_default=True, help="Station separation.")
@click.option("--angle-sigma-arcsec", type=float, default=2.0, show_default=True)
@click.option("--bar-sigma-mm", type=float, default=0.005, show_default=True)
@click.option("--max-point-sigma-mm", type=float, default=0.5, show_default=True)
@click.option("--refine-planes", is_flag=True, help="Also estimate the plane coefficients.")
@click.option("--skip-bad-rows", is_flag=True, help="Skip (and count) bad event rows.")
@click.option("--out", "out_path", required=True, type=click.Path(), help="Network YAML to write.")
def network_calibrate(events_path, network_path, bar_path, bar_length_mm, anchor, gap_s,
                      angle_sigma_arcsec, bar_sigma_mm, max_point_sigma_mm, refine_planes,
                      skip_bad_rows, out_path):  # fmt: skip
    """Estimate every transmitter's pose from scale-bar events; writes sigmas too."""
    from dockpose.cli.progress import stage
    from dockpose.configs import config_path
    from dockpose.errors import InputError
    from dockpose.io.wmps_files import read_body, read_events, read_network, write_network
    from dockpose.wmps.angles import hits_from_events
    from dockpose.wmps.network_calibration import bar_observations, calibrate_network

    if gap_s <= 0 or angle_sigma_arcsec <= 0 or bar_sigma_mm <= 0:
        raise click.BadParameter("--gap-s, --angle-sigma-arcsec and --bar-sigma-mm must be > 0")
    nominal = read_network(network_path)
    bar = read_body(bar_path or config_path(BUILTIN_BAR))
    events, report = read_events(events_path, nominal, bar, skip_bad_rows=skip_bad_rows)
    if report.n_skipped:
        click.echo(f"skipped {report.n_skipped} bad rows of {events_path}")
    hits = hits_from_events(events, nominal)
    if hits.n_dropped:
        why = ", ".join(f"{v} {_DROP_REASON.get(k, k)}" for k, v in dict(hits.dropped).items())
        click.echo(f"{hits.n_dropped} plane events not used (no head angle): {why}")
    if len(hits) == 0:
        raise InputError("no plane hits with a head angle", source=str(events_path))
    obs = bar_observations(hits, events.times_s, gap_s)
    try:
        with stage(f"adjusting {len(nominal)} transmitters on {obs.n_stations} stations", None):
            cal = calibrate_network(
                obs,
                nominal,
                bar,
                bar_length_mm=bar_length_mm,
                anchor=anchor,
                angle_sigma_rad=angle_sigma_arcsec * ARCSEC_RAD,
                sigma_bar_mm=bar_sigma_mm,
                max_point_sigma_mm=max_point_sigma_mm,
                refine_planes=refine_planes,
            )
    except KeyError as exc:
        raise InputError(str(exc), source=str(network_path)) from None
    write_network(out_path, cal.network, sigmas=cal.sigmas)
    n_used = obs.n_stations - len(cal.skipped_stations)
    click.echo(
        f"{obs.n_stations} bar stations, {n_used} used, {len(cal.skipped_stations)} not used; "
        f"{cal.n_hits} hits ({obs.n_unused_open_period} hits without a closing sync not used)"
    )
    for s, why in list(cal.skipped_stations.items())[:5]:
        t0, t1 = obs.station_times_s[s]
        click.echo(f"  station {s + 1} ({t0:.3f}-{t1:.3f} s) not used: {why}")
    if len(cal.skipped_stations) > 5:
        click.echo(f"  ... and {len(cal.skipped_stations) - 5} more")
    click.echo(
        f"anchor {cal.anchor}; RMS plane distance {cal.rms_plane_mm * 1000:.1f} um, "
        f"RMS bar error {cal.rms_bar_mm * 1000:.2f} um, chi2/dof {cal.chi2_per_dof:.3f}"
    )
    for t in cal.network:
        sp = cal.sigmas[t.id]["position_mm"]
        sr = cal.sigmas[t.id]["rotation_deg"]
        click.echo(
            f"  {t.id}: position sigma [{sp[0]:.3f}, {sp[1]:.3f}, {sp[2]:.3f}] mm, "
            f"rotation sigma [{sr[0] * 3600:.1f}, {sr[1] * 3600:.1f}, {sr[2] * 3600:.1f}] arcsec"
        )
        if refine_planes:
            sg = cal.sigmas[t.id]
            click.echo(
                f"      planes: plane 1 tilt sigma {sg['plane1_tilt_deg'] * 3600:.2f} arcsec, "
                f"plane 2 normal sigma {max(sg['plane2_normal_deg']) * 3600:.2f} arcsec, "
                f"plane 2 d sigma {sg['plane2_d_mm'] * 1000:.1f} um"
            )
    click.echo(
        f"done: {len(cal.network)} transmitters from {n_used} of {obs.n_stations} stations "
        f"(not used {len(cal.skipped_stations)}); wrote {out_path}"
    )


@network.command("bar-template")
@click.option("--length-mm", type=float, default=2000.0, show_default=True, help="Bar length.")
@click.option("--out", "out_path", required=True, type=click.Path(), help="Bar (body) YAML.")
def bar_template(length_mm, out_path):
    """Write a scale-bar file: two receivers B1, B2 length apart on the bar's x axis."""
    from dockpose.io.wmps_files import write_body
    from dockpose.wmps.body import Body

    if not 10.0 <= length_mm <= 20000.0:
        raise click.BadParameter("must lie in 10..20000 mm", param_hint="--length-mm")
    h = length_mm / 2.0
    write_body(out_path, Body(["B1", "B2"], [[-h, 0.0, 0.0], [h, 0.0, 0.0]]))
    click.echo(f"done: wrote {out_path} (bar of {length_mm:g} mm: receivers B1, B2)")


@network.command("simulate")
@click.option(
    "--network", "network_path", required=True, type=click.Path(), help="Nominal network YAML."
)
@click.option(
    "--body",
    "bar_path",
    type=click.Path(),
    default=None,
    help="Bar (body) YAML; default: the built-in 2 m bar.",
)
@click.option("--stations", type=int, default=200, show_default=True)
@click.option("--area", required=True, help="x0,x1,y0,y1 (mm) of the bar centres.")
@click.option("--height-band", default="0,3000", show_default=True, help="z0,z1 (mm).")
@click.option("--perturb-mm", type=float, default=50.0, show_default=True)
@click.option("--perturb-deg", type=float, default=0.5, show_default=True)
@click.option("--anchor", help="Transmitter left unperturbed (default: first).")
@click.option("--angle-sigma-arcsec", type=float, default=2.0, show_default=True)
@click.option("--duration-s", type=float, default=0.2, show_default=True, help="Per station.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--truth-out", required=True, type=click.Path(), help="True network YAML to write.")
@click.option("--out", "out_path", required=True, type=click.Path(), help="Events CSV to write.")
def network_simulate(network_path, bar_path, stations, area, height_band, perturb_mm,
                     perturb_deg, anchor, angle_sigma_arcsec, duration_s, seed, truth_out,
                     out_path):  # fmt: skip
    """Events of a static bar at random stations, from a disturbed copy of a network."""
    from dockpose.cli.progress import stage
    from dockpose.configs import config_path
    from dockpose.io.wmps_files import read_body, read_network, write_events, write_network
    from dockpose.wmps.network_calibration import (
        perturbed_network,
        random_bar_poses,
        simulate_bar_events,
    )

    nominal = read_network(network_path)
    bar = read_body(bar_path or config_path(BUILTIN_BAR))
    rng = np.random.default_rng(seed)
    keep = anchor or nominal.ids[0]
    true = perturbed_network(nominal, rng, perturb_mm, perturb_deg, keep=keep)
    poses = random_bar_poses(
        stations, _floats(area, 4, "--area"), _floats(height_band, 2, "--height-band"), rng
    )
    with stage(f"simulating {stations} bar stations", None):
        events = simulate_bar_events(
            true, bar, poses, rng, angle_sigma_arcsec * ARCSEC_RAD, duration_s=duration_s
        )
    write_events(out_path, events)
    write_network(truth_out, true)
    click.echo(
        f"done: wrote {len(events)} events ({stations} stations) to {out_path}, truth {truth_out}"
    )
