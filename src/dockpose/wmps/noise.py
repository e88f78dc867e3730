"""Noise models of wMPS data: what the simulator adds, and what the solver assumes.

:class:`NoiseModel` is every imperfection the simulator puts on ideal event
times (defaults: paper 000, section 2).  :class:`MeasurementNoise` is the
solver's model of the same noise, per transmitter, as data: the network file's
optional ``angle_sigma_arcsec`` and ``sync_jitter_ns`` keys (defaults below),
overridable from the command line.  It gives the standard deviation of every
head angle the solver uses, with the sync jitter mapped to an angle error
through the revolution period (the spec's rule ``theta = 2 pi (t - s0) /
(s1 - s0)``: an error ``ds0`` or ``ds1`` moves ``theta`` by ``2 pi / T`` times
``(1 - phase) ds0`` or ``phase ds1``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: One second of arc, rad: the one arcsec constant of the package.
ARCSEC_RAD = np.pi / (180.0 * 3600.0)
#: Head-angle noise of one plane hit of a wMPS-grade transmitter (paper 000: better than 2").
DEFAULT_ANGLE_SIGMA_RAD = 2.0 * ARCSEC_RAD
#: Time jitter of one recorded sync event (the simulator's default detection jitter).
DEFAULT_SYNC_JITTER_S = 10e-9


@dataclass(frozen=True)
class Occlusion:
    """A receiver that sees nothing from a transmitter during a time window.

    Attributes
    ----------
    receiver : str
        Receiver id (body file).
    t_begin_s, t_end_s : float
        Window, s (events with ``t_begin_s <= t < t_end_s`` are lost).
    transmitter : str or None
        Transmitter id; None blocks every transmitter.  Blocks syncs and hits.
    """

    receiver: str
    t_begin_s: float
    t_end_s: float
    transmitter: str | None = None


@dataclass(frozen=True)
class NoiseModel:
    """Every imperfection the simulator adds to ideal event times.

    Attributes
    ----------
    angle_sigma_arcsec : float
        1-sigma head-angle error of a plane hit, arcsec (paper: "better than 2
        arc seconds"; default 2).  Applied as Gaussian hit-time jitter
        ``sigma_t = angle_sigma / omega`` with ``omega`` the revolution's actual
        angular speed, independently on every ``plane1``/``plane2`` hit.
    sync_sigma_s : float
        1-sigma Gaussian jitter of each recorded sync time, s (default 10 ns;
        independent per receiver and pulse: detection timing, not emission).
    speed_wander_rpm : float
        Bound of the head-speed deviation from nominal, rev/min (paper: within
        +-1 rev/min).  The speed is constant within each revolution.
    speed_wander_kind : str
        ``"walk"`` (default): a random walk over revolutions, Gaussian steps of
        ``speed_walk_step_rpm`` (1-sigma), reflected at +-``speed_wander_rpm``,
        starting uniformly within the bound.  ``"uniform"``: independent
        per-revolution values, uniform in +-``speed_wander_rpm``.
    speed_walk_step_rpm : float
        Step of the walk, rev/min per revolution (default 0.05).
    hit_dropout_prob : float
        Probability that a plane hit is lost at random (default 0.001).
    sync_dropout_prob : float
        Probability that a receiver misses a sync pulse (default 0).
    occlusions : tuple of Occlusion
        Receiver occlusion windows (default none).
    random_phase : bool
        Each transmitter's first sync is at a random phase of its first
        revolution (default True; also in :meth:`none`, since it is not noise
        but the unsynchronised network itself).
    """

    angle_sigma_arcsec: float = 2.0
    sync_sigma_s: float = 10e-9
    speed_wander_rpm: float = 1.0
    speed_wander_kind: str = "walk"
    speed_walk_step_rpm: float = 0.05
    hit_dropout_prob: float = 0.001
    sync_dropout_prob: float = 0.0
    occlusions: tuple[Occlusion, ...] = field(default_factory=tuple)
    random_phase: bool = True

    def __post_init__(self):
        object.__setattr__(self, "occlusions", tuple(self.occlusions))
        for name in ("angle_sigma_arcsec", "sync_sigma_s", "speed_wander_rpm"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"NoiseModel.{name} must be >= 0")
        if not self.speed_walk_step_rpm >= 0:
            raise ValueError("NoiseModel.speed_walk_step_rpm must be >= 0")
        for name in ("hit_dropout_prob", "sync_dropout_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"NoiseModel.{name} must lie in [0, 1]")
        if self.speed_wander_kind not in ("walk", "uniform"):
            raise ValueError("NoiseModel.speed_wander_kind must be 'walk' or 'uniform'")
        for occ in self.occlusions:
            if not occ.t_end_s >= occ.t_begin_s:
                raise ValueError(f"occlusion of {occ.receiver}: window ends before it begins")

    @classmethod
    def paper(cls) -> NoiseModel:
        """The defaults (paper 000): 2 arcsec, 10 ns, +-1 rev/min, 0.1 % dropouts."""
        return cls()

    @classmethod
    def none(cls) -> NoiseModel:
        """Exact data: no jitter, constant nominal speeds, no dropouts or occlusions."""
        return cls(
            angle_sigma_arcsec=0.0,
            sync_sigma_s=0.0,
            speed_wander_rpm=0.0,
            hit_dropout_prob=0.0,
            sync_dropout_prob=0.0,
        )

    @property
    def angle_sigma_rad(self) -> float:
        """1-sigma hit angle error, rad."""
        return self.angle_sigma_arcsec * ARCSEC_RAD

    def speed_offsets_rev_s(self, n_rev: int, rng: np.random.Generator) -> np.ndarray:
        """Per-revolution speed deviation from nominal, rev/s, shape (n_rev,)."""
        w = self.speed_wander_rpm / 60.0
        if w == 0.0 or n_rev == 0:
            return np.zeros(n_rev)
        if self.speed_wander_kind == "uniform":
            return rng.uniform(-w, w, n_rev)
        step = self.speed_walk_step_rpm / 60.0
        x = rng.uniform(-w, w) + np.cumsum(rng.normal(0.0, step, n_rev))
        # reflect the free walk into [-w, w] (fold with period 4 w)
        y = np.mod(x + w, 4 * w)
        return np.where(y > 2 * w, 4 * w - y, y) - w


@dataclass(frozen=True)
class MeasurementNoise:
    """The solver's noise model, per transmitter (network order).

    Attributes
    ----------
    angle_sigma_rad : ndarray, shape (N,)
        1-sigma head-angle noise of one plane hit, rad.
    sync_jitter_s : ndarray, shape (N,)
        1-sigma time jitter of one recorded sync event, s.
    """

    angle_sigma_rad: np.ndarray
    sync_jitter_s: np.ndarray

    def __post_init__(self):
        a = np.asarray(self.angle_sigma_rad, dtype=float).reshape(-1)
        j = np.asarray(self.sync_jitter_s, dtype=float).reshape(-1)
        if a.shape != j.shape:
            raise ValueError(
                "MeasurementNoise: one angle sigma and one sync jitter per transmitter"
            )
        if not (np.all(a > 0) and np.all(j >= 0)):
            raise ValueError("MeasurementNoise: angle sigmas must be > 0 and jitters >= 0")
        object.__setattr__(self, "angle_sigma_rad", a)
        object.__setattr__(self, "sync_jitter_s", j)

    @classmethod
    def from_network(
        cls, network, angle_sigma_rad: float | None = None, sync_jitter_s: float | None = None
    ) -> MeasurementNoise:
        """The network's per-transmitter values; a given number overrides every transmitter.

        Parameters
        ----------
        network : Network
            Transmitters whose ``angle_sigma_rad`` / ``sync_jitter_s`` (None:
            the defaults :data:`DEFAULT_ANGLE_SIGMA_RAD`, :data:`DEFAULT_SYNC_JITTER_S`).
        angle_sigma_rad, sync_jitter_s : float, optional
            Overrides (the command line's ``--angle-sigma-arcsec`` / ``--sync-jitter-ns``).
        """

        def pick(override, attr, default):
            if override is not None:
                return np.full(len(network), float(override))
            vals = [getattr(tx, attr, None) for tx in network]
            return np.array([default if v is None else float(v) for v in vals], dtype=float)

        return cls(
            pick(angle_sigma_rad, "angle_sigma_rad", DEFAULT_ANGLE_SIGMA_RAD),
            pick(sync_jitter_s, "sync_jitter_s", DEFAULT_SYNC_JITTER_S),
        )

    def head_angle_sigma_rad(self, transmitter_index, theta_rad, period_s) -> np.ndarray:
        """Standard deviation of head angles measured by the spec's rule, rad, shape (C,).

        ``var = sigma_angle^2 + (2 pi sigma_sync / T)^2 ((1 - f)^2 + f^2)`` with
        ``f = theta / 2 pi`` the hit's phase in its revolution of period ``T``:
        the hit's own timing noise is the angle noise, the two syncs that
        bound the revolution add theirs.

        Parameters
        ----------
        transmitter_index : array_like of int, shape (C,)
        theta_rad : array_like, shape (C,)
            Head angles (any branch; reduced mod 2 pi).
        period_s : array_like, shape (C,)
            Revolution periods, s.
        """
        ti = np.asarray(transmitter_index, dtype=np.int64)
        f = np.mod(np.asarray(theta_rad, dtype=float), 2.0 * np.pi) / (2.0 * np.pi)
        sync_rad = 2.0 * np.pi * self.sync_jitter_s[ti] / np.asarray(period_s, dtype=float)
        var = self.angle_sigma_rad[ti] ** 2 + sync_rad**2 * ((1.0 - f) ** 2 + f**2)
        return np.sqrt(var)
