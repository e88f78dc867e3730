"""The optional rerun viewer: poses, covariance ellipsoids, transmitters and receivers.

``pip install 'dockpose[viewer]'`` installs the rerun SDK; nothing else in
dockpose imports it (the import happens when a :class:`RerunViewer` is made).
Every command that measures poses takes ``--rerun TARGET``:

* ``spawn``: start a rerun viewer on this machine and stream to it;
* a path ending in ``.rrd``: save the recording (headless; open it later with
  ``rerun FILE.rrd``);
* a ``rerun+http://...`` address: stream to a running viewer.

Layout of the recording (units: mm, seconds on the ``time`` timeline, the
data's own clock: events' or frames' ``time_s``):

* ``world``: the fixed frame of the chain (wMPS: GCS; vision: the active
  mechanism's frame A), right-handed;
* ``world/transmitters``: wMPS transmitter origins (points, labelled by id),
  and ``world/transmitters/<id>``: each one's axes (LCS);
* ``world/<stream>``: the measured pose of a body or of the passive mechanism
  (``BCS2GCS``, ``P2A``) as a transform at each ok epoch, with the body's
  receivers or the mechanism's vertices as points in its own frame
  (``world/<stream>/points``);
* ``world/<stream>_cov``: the position covariance as an ellipsoid of
  ``ellipsoid_sd`` standard deviations, magnified ``magnify`` times (a
  docking measurement's sds are micrometres to tenths of a mm, invisible at
  the scene's scale otherwise); the magnification is in the entity's name;
* ``plots/<stream>/x_mm`` ... ``rz_deg``: the pose as time series;
* ``log/<stream>``: a text entry for every pose that is not ok (its status).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

POSE_PLOTS = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")


def ellipsoid_axes(cov_xyz_mm2, n_sd: float = 3.0):
    """Half sizes (3,) and orientation quaternion ``(x, y, z, w)`` of a covariance ellipsoid.

    Parameters
    ----------
    cov_xyz_mm2 : array_like, shape (3, 3)
        Position covariance, mm^2 (symmetrised; negative eigenvalues from
        round-off are clipped to 0).
    n_sd : float
        Standard deviations the half axes span.

    Returns
    -------
    half_sizes_mm : ndarray, shape (3,)
        Along the ellipsoid's own axes (the eigenvectors).
    quat_xyzw : ndarray, shape (4,)
        Rotation from the ellipsoid's axes to the covariance's frame.
    """
    C = np.asarray(cov_xyz_mm2, dtype=float).reshape(3, 3)
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]  # a proper rotation (the axes are signless)
    return n_sd * np.sqrt(np.clip(w, 0.0, None)), Rotation.from_matrix(V).as_quat()


class RerunViewer:
    """A rerun recording of one command's poses (see the module docstring).

    Parameters
    ----------
    target : str
        ``"spawn"``, a ``.rrd`` path, or a ``rerun+http://`` address.
    app_id : str
        The recording's application id (shown by the viewer).
    ellipsoid_sd : float
        Standard deviations of the covariance ellipsoids.
    magnify : float
        Scale of the ellipsoids against the scene.
    """

    def __init__(
        self, target: str, app_id: str = "dockpose", ellipsoid_sd: float = 3.0, magnify=100.0
    ):
        try:
            import rerun as rr
        except ImportError:
            from dockpose.errors import InputError

            raise InputError(
                "the rerun viewer is an optional extra: pip install 'dockpose[viewer]'",
                key="--rerun",
            ) from None
        self.rr = rr
        self.rec = rr.RecordingStream(app_id)
        target = str(target)
        if target == "spawn":
            self.rec.spawn()
        elif target.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            self.rec.connect_grpc(target)
        elif target.endswith(".rrd"):
            from dockpose.io.common import check_writable

            check_writable(target)
            self.rec.save(target)
        else:
            from dockpose.errors import InputError

            raise InputError(
                f"{target!r}: give spawn, a .rrd file or a rerun+http:// address", key="--rerun"
            )
        self.ellipsoid_sd = float(ellipsoid_sd)
        self.magnify = float(magnify)
        self._streams: list[str] = []
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def _lay_out(self, stream: str) -> None:
        """Send the viewer layout once per new stream.

        The 3-D scene takes most of the window, each stream gets one plot of its
        position (mm) and one of its angles (deg) beside it (the two units on
        one axis would flatten the angles), and the epochs that are not ok are
        listed under the scene. Without it rerun's own layout gives the six
        coordinates a plot each and leaves the scene a small tile.
        """
        if stream in self._streams:
            return
        self._streams.append(stream)
        rrb = self.rr.blueprint
        plots = []
        for s in self._streams:
            for unit, names in (("mm", POSE_PLOTS[:3]), ("deg", POSE_PLOTS[3:])):
                plots.append(
                    rrb.TimeSeriesView(
                        name=f"{s} {'position' if unit == 'mm' else 'angles'}, {unit}",
                        contents=[f"/plots/{s}/{n}" for n in names],
                    )
                )
        scene = rrb.Vertical(
            rrb.Spatial3DView(origin="/world", name="world (mm)"),
            rrb.TextLogView(origin="/log", name="epochs not ok"),
            row_shares=[4, 1],
        )
        layout = rrb.Horizontal(scene, rrb.Vertical(*plots), column_shares=[3, 2])
        self.rec.send_blueprint(rrb.Blueprint(layout, collapse_panels=True))

    # ------------------------------------------------------------ static scene

    def transmitters(self, network, axis_mm: float = 300.0) -> None:
        """wMPS transmitters: origins (labelled points) and their LCS axes, in the GCS."""
        rr = self.rr
        pos = np.array([t.p_lcs_in_gcs_mm for t in network.transmitters], dtype=float)
        ids = [t.id for t in network.transmitters]
        self.rec.log("world/transmitters", rr.Points3D(pos, labels=ids, radii=40.0), static=True)
        for t in network.transmitters:
            self.rec.log(
                f"world/transmitters/{t.id}",
                rr.Transform3D(
                    translation=np.asarray(t.p_lcs_in_gcs_mm, dtype=float),
                    mat3x3=np.asarray(t.R_lcs2gcs, dtype=float),
                ),
                rr.TransformAxes3D(axis_mm),
                static=True,
            )

    def body_points(self, stream: str, points_mm, labels=None, radius_mm: float = 5.0) -> None:
        """Points fixed in a measured frame (a body's receivers, a mechanism's vertices)."""
        rr = self.rr
        pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
        self.rec.log(
            f"world/{stream}/points",
            rr.Points3D(pts, labels=labels, radii=radius_mm),
            rr.TransformAxes3D(50.0),
            static=True,
        )

    def fixed_points(self, name: str, points_mm, labels=None, radius_mm: float = 5.0) -> None:
        """Points fixed in the world frame (the active mechanism's vertices in A)."""
        pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
        self.rec.log(
            f"world/{name}", self.rr.Points3D(pts, labels=labels, radii=radius_mm), static=True
        )

    # ------------------------------------------------------------ over time

    def pose(self, stream: str, t_s: float, R, t_mm, cov_xyz_mm2=None, status: str = "ok"):
        """One epoch: the pose (ok) with its ellipsoid and plots, or the status otherwise.

        Parameters
        ----------
        stream : str
            Entity name, e.g. ``"P2A"`` or a body's name.
        t_s : float
            Time of validity, s (the data's clock).
        R : ndarray, shape (3, 3) or None
            Rotation of the measured frame into the world frame.
        t_mm : ndarray, shape (3,) or None
        cov_xyz_mm2 : ndarray, shape (3, 3), optional
            Position covariance in the world frame, mm^2.
        status : str
            The epoch's status; anything but ``ok`` is logged as text, no pose.
        """
        rr = self.rr
        self._lay_out(stream)
        self.rec.set_time("time", duration=float(t_s))
        if str(status) != "ok" or R is None or t_mm is None:
            self.rec.log(f"log/{stream}", rr.TextLog(str(status), level=rr.TextLogLevel.WARN))
            return
        R = np.asarray(R, dtype=float)
        t = np.asarray(t_mm, dtype=float).reshape(3)
        self.rec.log(f"world/{stream}", rr.Transform3D(translation=t, mat3x3=R))
        if cov_xyz_mm2 is not None and np.all(np.isfinite(cov_xyz_mm2)):
            half, q = ellipsoid_axes(cov_xyz_mm2, self.ellipsoid_sd)
            name = f"world/{stream}_cov_{self.ellipsoid_sd:g}sd_x{self.magnify:g}"
            self.rec.log(
                name,
                rr.Ellipsoids3D(
                    centers=[t],
                    half_sizes=[self.magnify * half],
                    quaternions=[rr.Quaternion(xyzw=q)],
                ),
            )
        rxryrz = Rotation.from_matrix(R).as_euler("ZYX", degrees=True)[::-1]
        for name, v in zip(POSE_PLOTS, (*t, *rxryrz), strict=True):
            self.rec.log(f"plots/{stream}/{name}", rr.Scalars(float(v)))

    def message(self, msg) -> None:
        """A live stream's :class:`~dockpose.stream.messages.PoseMessage` (pose kinds only)."""
        if msg.kind != "pose" or not math.isfinite(msg.t_valid_s):
            return
        if msg.ok:
            from dockpose.geometry.rotations import R_from_quat_wxyz

            cov = msg.cov_6x6()
            self.pose(
                msg.stream,
                msg.t_valid_s,
                R_from_quat_wxyz(msg.quat_wxyz),
                msg.t_mm,
                None if cov is None else cov[:3, :3],
            )
        else:
            self.pose(msg.stream, msg.t_valid_s, None, None, status=msg.status)

    def close(self) -> None:
        """Flush everything to the target (the .rrd file is complete after this)."""
        self.rec.flush()
        self.rec.disconnect()


# ---------------------------------------------------------------- the chains


def log_mechanisms(viewer: RerunViewer, active, passive, stream: str = "P2A") -> None:
    """The active mechanism's vertices fixed in ``world`` (frame A), the passive's in ``stream``."""
    viewer.fixed_points("active", active.vertices_mm())
    viewer.body_points(stream, passive.vertices_mm())


def log_vision(viewer: RerunViewer, results, active, passive, stream: str = "P2A") -> None:
    """``measure_frames`` results: each frame's ``P2A`` (frame A is the world) or its status."""
    from dockpose.geometry.so3 import cov_user_from_tangent

    log_mechanisms(viewer, active, passive, stream)
    for fr, m in results:
        if m.status == "ok" and m.P2A is not None:
            cov = None
            if m.cov_6x6 is not None:
                cov = cov_user_from_tangent(np.asarray(m.cov_6x6), m.P2A.R)[:3, :3]
            viewer.pose(stream, fr.time_s, m.P2A.R, m.P2A.t_mm, cov)
        else:
            viewer.pose(stream, fr.time_s, None, None, status=m.status)


def log_wmps(viewer: RerunViewer, poses, network, body, stream: str = "body") -> None:
    """``measure_poses`` results: transmitters, the body's receivers and its ``BCS2GCS`` poses."""
    viewer.transmitters(network)
    viewer.body_points(stream, body.positions_bcs_mm, list(body.receiver_ids), radius_mm=8.0)
    for k, t in enumerate(poses.times_s):
        st = poses.status[k]
        if st == "ok":
            viewer.pose(stream, t, poses.R_body2gcs[k], poses.t_mm[k], poses.cov[k][:3, :3])
        else:
            viewer.pose(stream, t, None, None, status=st)
