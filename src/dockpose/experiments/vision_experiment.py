"""Paper 001, section 5: 8 groups x 243 poses (Table 3), rendered and measured.

Set-up, as in the paper: the passive mechanism is fixed (at
:data:`dockpose.vision.grid.P_FIXED2A_HOME`) and the active mechanism, on the
motion platform, is commanded to ``A2A_home_cmd = P_fixed2A_home @ inv(P2A_cmd)``
for every Table 3 pose ``P2A_cmd`` (:mod:`dockpose.vision.grid`).  The platform
does not reach the commanded pose exactly: its true pose is
``A2A_home_true = A2A_home_cmd @ D`` with ``D`` a random rigid error,
translation ``N(0, platform_sigma_mm)`` and Euler angles
``N(0, platform_sigma_deg)`` per axis (seeded), so the true relative pose is
``P2A_true = inv(A2A_home_true) @ P_fixed2A_home``.

Each frame is rendered from the *true* poses (:func:`dockpose.vision.render.render_frame`,
default sensor: 8 bit, PSF 0.8 px, shot + read noise) and measured from the
image, the camera, the two mechanism models and the *commanded* poses only (the
frames-file contents: ``a* = A2A_home_cmd``, ``p* = P2A_cmd``); the error is
``measured - true`` of ``(x, y, z mm, rx, ry, rz deg)`` of ``P2A``, as paper fig. 11
(there: vision minus laser tracker).

The noise sweep repeats a subset of the frames with more sensor noise (read
noise and a smaller full well) and with more blur, and reports how the error
spread grows.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.grid import P_FIXED2A_HOME, A2A_home_from_P2A, table3_grid
from dockpose.vision.measure import FrameMeasurement, MeasureParams, measure_frame
from dockpose.vision.mechanism import default_active, default_passive
from dockpose.vision.render import RenderParams, render_frame

AXES = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")

#: Paper 001 section 5 / fig. 11: error ranges over all groups (mm, deg).
PAPER_RANGES = {
    "x_mm": (-2.1, 3.3),
    "y_mm": (-2.5, 3.4),
    "z_mm": (-3.7, 0.1),
    "rx_deg": (-1.6, 1.3),
    "ry_deg": (-1.4, 1.2),
    "rz_deg": (-0.15, 0.16),
}
PAPER_RATE_HZ = 13.5

#: Noise sweep levels: (label, read_noise_e, full_well_e, blur_sigma_px).
NOISE_LEVELS = (
    ("default", 10.0, 10000.0, 0.8),
    ("read 50 e-", 50.0, 10000.0, 0.8),
    ("read 150 e-", 150.0, 10000.0, 0.8),
    ("read 400 e-", 400.0, 10000.0, 0.8),
    ("read 800 e-", 800.0, 10000.0, 0.8),
)
BLUR_LEVELS = (
    ("blur 1.5 px", 10.0, 10000.0, 1.5),
    ("blur 2.5 px", 10.0, 10000.0, 2.5),
    ("blur 3.5 px", 10.0, 10000.0, 3.5),
)


@dataclass(frozen=True)
class VisionExperimentConfig:
    """What to run.

    Attributes
    ----------
    groups : tuple of int
        Table 3 groups (1..8).
    limit : int or None
        At most this many poses per group, evenly spread over its 243 (None: all).
    seed : int
        Seeds the platform errors and the sensor noise.
    platform_sigma_mm, platform_sigma_deg : float
        Error of the platform's pose against its command (per axis, 1 sigma).
    render : RenderParams
    measure : MeasureParams
    """

    groups: tuple = (1, 2, 3, 4, 5, 6, 7, 8)
    limit: int | None = None
    seed: int = 1
    platform_sigma_mm: float = 1.0
    platform_sigma_deg: float = 0.2
    render: RenderParams = field(default_factory=RenderParams)
    measure: MeasureParams = field(default_factory=MeasureParams)


@dataclass(frozen=True)
class GridFrame:
    """One experiment frame: commanded and true poses."""

    frame: int
    group: int
    index: int
    A2A_home_cmd: Pose
    P2A_cmd: Pose
    A2A_home_true: Pose
    P2A_true: Pose


@dataclass
class VisionExperimentResult:
    """Per-frame outcome of the experiment.

    Attributes
    ----------
    frames : list of GridFrame
    measurements : list of FrameMeasurement
    errors : ndarray, shape (N, 6)
        ``measured - true`` (x, y, z mm, rx, ry, rz deg); NaN rows where not measured.
    measure_time_s : float
        Wall time spent in the measurement (not the rendering), s.
    render_time_s : float
    """

    frames: list
    measurements: list
    errors: np.ndarray
    measure_time_s: float
    render_time_s: float

    @property
    def groups(self) -> np.ndarray:
        return np.array([f.group for f in self.frames], dtype=int)

    @property
    def ok(self) -> np.ndarray:
        return np.array([m.status == "ok" for m in self.measurements], dtype=bool)

    def group_table(self) -> list[dict]:
        """Per group (and ``"all"``): frames, measured share, min/max/mean/std per axis."""
        rows = []
        g_all = self.groups
        for g in [*sorted(set(g_all.tolist())), "all"]:
            sel = np.ones(len(g_all), bool) if g == "all" else g_all == g
            e = self.errors[sel & self.ok]
            row = {"group": g, "frames": int(sel.sum()), "measured": int((sel & self.ok).sum())}
            for j, ax in enumerate(AXES):
                if len(e):
                    row[ax] = {
                        "min": float(e[:, j].min()),
                        "max": float(e[:, j].max()),
                        "mean": float(e[:, j].mean()),
                        "std": float(e[:, j].std()),
                    }
                else:
                    row[ax] = {"min": np.nan, "max": np.nan, "mean": np.nan, "std": np.nan}
            rows.append(row)
        return rows


def _platform_error(rng: np.random.Generator, sigma_mm: float, sigma_deg: float) -> Pose:
    return Pose.from_euler_deg(rng.normal(0.0, sigma_mm, 3), rng.normal(0.0, sigma_deg, 3))


def experiment_frames(config: VisionExperimentConfig) -> list[GridFrame]:
    """The experiment's frames: Table 3 poses (limited per group) with platform errors."""
    rng = np.random.default_rng([config.seed, 0])
    out = []
    for g in config.groups:
        grid = table3_grid([g])
        idx = np.arange(len(grid))
        if config.limit is not None and config.limit < len(grid):
            idx = np.unique(np.round(np.linspace(0, len(grid) - 1, config.limit)).astype(int))
        for i in idx:
            _, P2A_cmd = grid[i]
            A_cmd = A2A_home_from_P2A(P2A_cmd)
            A_true = A_cmd @ _platform_error(
                rng, config.platform_sigma_mm, config.platform_sigma_deg
            )
            P2A_true = A_true.inverse() @ P_FIXED2A_HOME
            out.append(GridFrame(len(out), int(g), int(i), A_cmd, P2A_cmd, A_true, P2A_true))
    return out


def pose_errors(measured: Pose | None, truth: Pose) -> np.ndarray:
    """``measured - truth`` as (x, y, z mm, rx, ry, rz deg); NaN without a measurement.

    The angle differences are wrapped into (-180, 180] deg.
    """
    if measured is None:
        return np.full(6, np.nan)
    d = measured.xyz_euler_deg() - truth.xyz_euler_deg()
    d[3:] = (d[3:] + 180.0) % 360.0 - 180.0
    return d


def run_frames(
    frames: list[GridFrame],
    camera: Camera,
    active,
    passive,
    render: RenderParams,
    measure: MeasureParams,
    rng: np.random.Generator,
    progress: Callable[[int], None] | None = None,
) -> VisionExperimentResult:
    """Render every frame from its true poses and measure it from its commanded ones."""
    meas: list[FrameMeasurement] = []
    errs = []
    t_meas = t_render = 0.0
    for fr in frames:
        t0 = time.perf_counter()
        img = render_frame(camera, active, passive, fr.A2A_home_true, fr.P2A_true, render, rng)
        t1 = time.perf_counter()
        m = measure_frame(img, camera, active, passive, fr.A2A_home_cmd, fr.P2A_cmd, measure)
        t2 = time.perf_counter()
        t_render += t1 - t0
        t_meas += t2 - t1
        meas.append(m)
        errs.append(pose_errors(m.P2A, fr.P2A_true))
        if progress is not None:
            progress(1)
    return VisionExperimentResult(frames, meas, np.array(errs).reshape(-1, 6), t_meas, t_render)


def run_vision_experiment(
    config: VisionExperimentConfig | None = None,
    camera: Camera | None = None,
    active=None,
    passive=None,
    progress: Callable[[int], None] | None = None,
) -> VisionExperimentResult:
    """Run the Table 3 experiment (paper 001, section 5) on rendered images.

    Parameters
    ----------
    config : VisionExperimentConfig, optional
    camera : Camera, optional
        Defaults to the paper camera (:meth:`Camera.paper_default`).
    active, passive : Mechanism, optional
        Default designs of :mod:`dockpose.vision.mechanism`.
    progress : callable, optional
        Called with 1 after each frame.

    Returns
    -------
    VisionExperimentResult
    """
    config = config or VisionExperimentConfig()
    camera = camera or Camera.paper_default()
    active = active or default_active()
    passive = passive or default_passive()
    frames = experiment_frames(config)
    rng = np.random.default_rng([config.seed, 1])
    return run_frames(frames, camera, active, passive, config.render, config.measure, rng, progress)


@dataclass
class SweepRow:
    """One noise-sweep level: error spread (std), RMS and extremes per axis (mm, deg)."""

    label: str
    read_noise_e: float
    full_well_e: float
    blur_sigma_px: float
    frames: int
    measured: int
    std: np.ndarray  # (6,)
    max_abs: np.ndarray  # (6,)
    rms: np.ndarray  # (6,)


def noise_sweep(
    config: VisionExperimentConfig | None = None,
    n_frames: int = 16,
    levels=NOISE_LEVELS + BLUR_LEVELS,
    camera: Camera | None = None,
    active=None,
    passive=None,
    progress: Callable[[int], None] | None = None,
) -> list[SweepRow]:
    """Error spread against image noise and blur on a fixed subset of frames.

    Parameters
    ----------
    config : VisionExperimentConfig, optional
        Its groups, seed and platform errors pick the frames; its render
        parameters are varied per level.
    n_frames : int
        Frames per level, spread evenly over the configured groups' frames.
    levels : sequence of (label, read_noise_e, full_well_e, blur_sigma_px)

    Returns
    -------
    list of SweepRow
    """
    config = config or VisionExperimentConfig()
    camera = camera or Camera.paper_default()
    active = active or default_active()
    passive = passive or default_passive()
    base = replace(config, limit=None)
    frames = experiment_frames(base)
    pick = np.unique(np.round(np.linspace(0, len(frames) - 1, n_frames)).astype(int))
    frames = [frames[i] for i in pick]
    rows = []
    for li, (label, read_e, well_e, blur) in enumerate(levels):
        rp = replace(config.render, read_noise_e=read_e, full_well_e=well_e, blur_sigma_px=blur)
        rng = np.random.default_rng([config.seed, 2, li])
        res = run_frames(frames, camera, active, passive, rp, config.measure, rng, progress)
        e = res.errors[res.ok]
        std = e.std(axis=0) if len(e) else np.full(6, np.nan)
        mx = np.abs(e).max(axis=0) if len(e) else np.full(6, np.nan)
        rms = np.sqrt((e**2).mean(axis=0)) if len(e) else np.full(6, np.nan)
        rows.append(
            SweepRow(label, read_e, well_e, blur, len(frames), int(res.ok.sum()), std, mx, rms)
        )
    return rows
