"""Speed-ups inside the vision chain give the values of the code they replace, to the bit."""

from __future__ import annotations

import numpy as np
from numba import njit

from dockpose.vision.lines import _window_alpha_kernel, window_response_kernel


@njit(cache=False)
def _n_differ(Ls, Ss, sigmas):
    n = 0
    for i in range(Ls.shape[0]):
        a = window_response_kernel(Ls[i], Ss[i], sigmas[i], 0.0)[1]
        b = _window_alpha_kernel(Ls[i], Ss[i], sigmas[i])
        if not (a == b or (a != a and b != b)):
            n += 1
    return n


def test_truncation_factor_from_four_samples_equals_the_full_profile_model():
    rng = np.random.default_rng(12)
    n = 20000
    Ls = rng.uniform(0.5, 20.0, n)  # profile half lengths, px
    Ss = rng.integers(1, 60, n)  # samples per half profile
    sigmas = np.exp(rng.uniform(np.log(0.05), np.log(100.0), n))  # the bisection's range
    assert _n_differ(Ls, Ss, sigmas) == 0


def _side_observations_numpy(vb, bb, base_px, base_lines, verts):
    """The array form that ``measure._side_observations_kernel`` replaced."""
    th, rho = base_lines[:, 0], base_lines[:, 1]
    n = np.stack([np.cos(th), np.sin(th)], axis=1)
    with np.errstate(invalid="ignore"):  # (the infinite base ends)
        foot = base_px - ((n * base_px).sum(axis=1) - rho - (n * bb).sum(axis=1))[:, None] * n
    ok = np.isfinite(foot).all(axis=1)
    return verts - vb, np.nan_to_num(foot), np.nan_to_num(n), ok


def test_side_observations_kernel_equals_the_array_form():
    from dockpose.vision.measure import _side_observations_kernel

    rng = np.random.default_rng(5)
    m = 400
    verts = rng.uniform(0, 2048, (m, 2))
    vb = rng.normal(0, 0.3, (m, 2))
    base_px = rng.uniform(0, 2048, (m, 2))
    bb = rng.normal(0, 0.3, (m, 2))
    lines = np.column_stack([rng.uniform(-np.pi, np.pi, m), rng.uniform(-3000, 3000, m)])
    lines[::7] = np.nan  # sides not found
    base_px[3::11, 0] = np.inf  # and a base end at infinity (nan_to_num's other branch)
    want = _side_observations_numpy(vb, bb, base_px, lines, verts)
    got = (np.empty((m, 2)), np.empty((m, 2)), np.empty((m, 2)), np.empty(m, bool))
    _side_observations_kernel(verts, vb, base_px, lines, bb, *got)
    for w, g in zip(want, got, strict=True):
        assert np.array_equal(w, g)


def test_median_sigma_and_docking_test_equal_their_array_forms():
    from dockpose.geometry.transforms import Pose
    from dockpose.vision.acquire import DockingConditions
    from dockpose.vision.measure import MeasureParams, _median_sigma

    rng = np.random.default_rng(6)
    prm = MeasureParams()
    for _ in range(200):
        sig = rng.exponential(0.01, 12)
        sig[rng.random(12) < 0.2] = np.nan
        ok = rng.random(12) < 0.8
        s = np.sort(sig[ok])
        s = s[np.isfinite(s)]
        n = len(s)
        want = 0.5 * float(s[(n - 1) // 2] + s[n // 2]) if n else float("nan")
        want = max(want * prm.vertex_sigma_scale, prm.min_sigma_px) if n else prm.min_sigma_px
        assert _median_sigma(sig, ok, prm) == want
    cond = DockingConditions()
    nominal = Pose.from_xyz_euler_deg([1.0, -2.0, 90.0, 0.5, -0.3, 10.0])
    for _ in range(500):
        # around the range's edges: lateral 25 mm, axial 10 mm, 5 deg per angle
        off = Pose.from_euler_deg(
            rng.uniform(-1.1, 1.1, 3) * [25.0, 25.0, 10.0], rng.uniform(-5.5, 5.5, 3)
        )
        P2A = nominal @ off
        R = nominal.R.T @ P2A.R
        t = nominal.R.T @ (P2A.t_mm - nominal.t_mm)
        lim_t = np.array([25.0, 25.0, 10.0]) + 1e-9
        if np.any(np.abs(t) > lim_t):
            want = False
        else:
            angle = np.degrees(np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)))
            row = Pose(R, t).xyz_euler_deg()
            want = bool(angle <= 0.9 * (5.0 + 1e-9) or np.all(np.abs(row[3:]) <= 5.0 + 1e-9))
        assert cond.contains(P2A, nominal) is want
