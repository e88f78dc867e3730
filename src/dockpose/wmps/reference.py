"""A reference instrument stand-in: a laser tracker with a 6-DOF probe (T-mac-like).

Paper 000, 5.1, compared the wMPS against a T-mac fixed on the AGV, triggered
by software at the same 20 Hz.  This stand-in measures a true trajectory with
its *own* errors and its *own* time stamps, so that an experiment can report
accuracy against it exactly as the paper did, besides against the truth:

- position: per-axis Gaussian noise of 1-sigma ``(pos_const_um + pos_per_m_um
  * range_m) / 2`` (the data-sheet "+-15 um + 6 um/m" read as a 2-sigma
  bound), ``range_m`` the distance from the tracker station to the probe;
- orientation: a Gaussian rotation vector of 1-sigma ``angle_deg / 2`` per axis
  (data-sheet "0.01 deg", also read as 2 sigma);
- timing: it samples at ``t_node + trigger_delay_s + N(0, trigger_jitter_s)``
  and stamps each sample with that true sample time (its own clock, assumed
  unified with the wMPS clock as in the paper); a user compares by
  interpolating its series to the wMPS nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from dockpose.geometry.series import PoseSeries


@dataclass(frozen=True)
class ReferenceInstrument:
    """Laser-tracker stand-in.

    Attributes
    ----------
    station_gcs_mm : tuple of float
        Tracker head position in the GCS, mm.
    pos_const_um, pos_per_m_um : float
        Position error bound ``+-(const + per_m * range_m)``, micrometres (2 sigma).
    angle_deg : float
        Orientation error bound per axis, deg (2 sigma).
    trigger_delay_s, trigger_jitter_s : float
        Mean delay and 1-sigma jitter of its sample instants after the node, s.
    """

    station_gcs_mm: tuple[float, float, float] = (-2500.0, 4000.0, 1500.0)
    pos_const_um: float = 15.0
    pos_per_m_um: float = 6.0
    angle_deg: float = 0.01
    trigger_delay_s: float = 0.0
    trigger_jitter_s: float = 50e-6

    def measure(self, pose_at, node_times_s, rng: np.random.Generator) -> PoseSeries:
        """Sample a trajectory near the nodes, with the instrument's errors.

        Parameters
        ----------
        pose_at : callable
            ``pose_at(times_s) -> (R (K, 3, 3), t_mm (K, 3))``, the true BCS -> GCS
            pose (e.g. ``Trajectory.pose_at``).
        node_times_s : ndarray, shape (K,)
            The trigger instants, s.
        rng : numpy.random.Generator

        Returns
        -------
        PoseSeries
            The instrument's measurements at its own (sorted, distinct) sample times.
        """
        nodes = np.asarray(node_times_s, dtype=float)
        t = nodes + self.trigger_delay_s + rng.normal(0.0, self.trigger_jitter_s, len(nodes))
        t = np.sort(t)
        t = np.maximum.accumulate(t + np.arange(len(t)) * 1e-12)  # strictly increasing
        R, p = pose_at(t)
        rng_m = np.linalg.norm(p - np.asarray(self.station_gcs_mm), axis=1) / 1000.0
        sigma_mm = (self.pos_const_um + self.pos_per_m_um * rng_m) / 2.0 / 1000.0
        p_meas = p + rng.normal(0.0, 1.0, p.shape) * sigma_mm[:, None]
        sig_rad = np.deg2rad(self.angle_deg / 2.0)
        dR = Rotation.from_rotvec(rng.normal(0.0, sig_rad, (len(t), 3))).as_matrix()
        R_meas = np.einsum("kij,kjl->kil", dR, R)
        return PoseSeries(t, p_meas, R_meas)
