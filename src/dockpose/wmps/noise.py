"""Noise model of the wMPS simulator (defaults: paper 000, section 2)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ARCSEC_RAD = np.pi / (180.0 * 3600.0)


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
