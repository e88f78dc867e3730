"""Speed-ups inside the vision chain give the values of the code they replace, to the bit."""

from __future__ import annotations

import numpy as np
from numba import njit

from dockpose.vision.lines import (
    _alpha_bracket_kernel,
    _window_alpha_kernel,
    ramp_gain_kernel,
    window_response_kernel,
)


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
    from dockpose.geometry.transforms import Pose
    from dockpose.vision.camera import Camera
    from dockpose.vision.correspond import mechanism_geometry
    from dockpose.vision.measure import _normalised, _side_observations_kernel
    from dockpose.vision.mechanism import default_passive
    from dockpose.vision.vertices import centre_line_biases_px

    rng = np.random.default_rng(5)
    camera = Camera.paper_default()
    geom = mechanism_geometry(default_passive())
    n = geom.n_petals
    m = 2 * n
    for trial in range(50):
        M2C = Pose.from_xyz_euler_deg(
            np.concatenate([rng.normal(0, 30, 2), [rng.uniform(600, 1200)], rng.normal(0, 8, 3)])
        )
        origins = rng.uniform(0, 2048, (n, 2))
        verts = rng.uniform(0, 2048, (m, 2))
        base_px = rng.uniform(0, 2048, (m, 2))
        lines = np.column_stack([rng.uniform(-np.pi, np.pi, m), rng.uniform(-3000, 3000, m)])
        lines[rng.random(m) < 0.15] = np.nan  # sides not found
        if trial % 5 == 0:
            base_px[trial % m, 0] = np.inf  # a base end at infinity (nan_to_num's other branch)
        found = rng.random(m) < 0.8
        vb, bb = centre_line_biases_px(camera.K, geom, M2C, origins)
        want = _side_observations_numpy(vb, bb, base_px, lines, verts)
        got = (np.empty((m, 2)), np.empty((m, 2)), np.empty((m, 2)), np.empty(m, bool))
        P_used, xy_used = np.empty((found.sum(), 3)), np.empty((found.sum(), 2))
        K, P_all = camera.K, geom.vertices_mm
        _side_observations_kernel(
            verts, vb, base_px, lines, bb, found, K, P_all, *got, P_used, xy_used
        )
        for w, g in zip(want, got, strict=True):
            assert np.array_equal(w, g)
        # solve_pnp's inputs: the used rows' object points and normalised image points
        assert np.array_equal(P_used, geom.vertices_mm[found])
        assert np.array_equal(xy_used, _normalised(camera, want[0][found]))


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


@njit(cache=False)
def _ramp_gain_every_step(L, S, alpha):
    """The form ``lines.ramp_gain_kernel`` replaced: the model evaluated at every bisection step."""
    lo, hi = 0.05, 0.05 + 4.0 * L
    if _window_alpha_kernel(L, S, lo) < alpha:
        for _ in range(24):
            mid = 0.5 * (lo + hi)
            if _window_alpha_kernel(L, S, mid) < alpha:
                lo = mid
            else:
                hi = mid
    e1, _ = window_response_kernel(L, S, lo, 1e-3)
    return e1 / 1e-3 / (1.0 - min(max(alpha, 0.0), 0.9))


@njit(cache=False)
def _n_gains_differ(Ls, Ss, alphas):
    n = 0
    for i in range(Ls.shape[0]):
        a = ramp_gain_kernel(Ls[i], Ss[i], alphas[i])
        b = _ramp_gain_every_step(Ls[i], Ss[i], alphas[i])
        if not (a == b or (a != a and b != b)):
            n += 1
    return n


def test_ramp_gain_with_a_certified_bracket_equals_the_plain_bisection():
    rng = np.random.default_rng(13)
    n = 20000
    Ls = rng.uniform(0.5, 20.0, n)
    Ss = rng.integers(1, 60, n)
    # truncation factors over the model's whole range, and beyond it at both ends
    alphas = np.concatenate([rng.uniform(-0.05, 1.05, n - 200), rng.uniform(0.0, 1e-6, 200)])
    alphas[::97] = np.nan
    assert _n_gains_differ(Ls, Ss, alphas) == 0
    # the certified bracket is found (the shortcut is taken) in nearly every case
    assert _n_bracketed(Ls[:500], Ss[:500], alphas[:500]) >= 400


@njit(cache=False)
def _n_bracketed(Ls, Ss, alphas):
    n = 0
    for i in range(Ls.shape[0]):
        if _window_alpha_kernel(Ls[i], Ss[i], 0.05) < alphas[i]:
            lo, hi = _alpha_bracket_kernel(Ls[i], Ss[i], alphas[i], 0.05, 0.05 + 4.0 * Ls[i])
            n += np.isfinite(lo) or np.isfinite(hi)
    return n


@njit(cache=False)
def _alphas(L, S, sigmas):
    out = np.empty(sigmas.shape[0])
    for i in range(sigmas.shape[0]):
        out[i] = _window_alpha_kernel(L, S, sigmas[i])
    return out


def test_truncation_factor_rises_with_the_blur():
    """The bracket's certificate rests on the model's factor rising monotonically with blur."""
    for L in (0.6, 1.5, 2.0, 4.0, 11.0):
        for S in (1, 3, 4, 8, 30):
            sig = np.exp(np.linspace(np.log(0.05), np.log(0.05 + 4.0 * L), 4000))
            assert np.all(np.diff(_alphas(L, S, sig)) >= -1e-14)


def test_edge_sigmas_kernel_equals_the_array_form():
    from dockpose.vision.measure import _edge_sigmas_kernel

    rng = np.random.default_rng(8)
    E = 5000
    n_points = rng.integers(0, 40, E)
    n_profiles = n_points + rng.integers(0, 30, E)
    rms = rng.exponential(0.05, E)
    rms[n_points == 0] = np.inf
    rms[::13] *= 1e-4  # below the floor
    good = (n_points >= 3) & (n_points >= 0.6 * n_profiles)
    sigma = np.where(good, rms / np.sqrt(np.maximum(n_points, 1)), np.nan)
    want = np.maximum(sigma, 1e-3)
    g, s = np.empty(E, dtype=bool), np.empty(E)
    _edge_sigmas_kernel(n_points, n_profiles, rms, 0.6, g, s)
    assert np.array_equal(g, good)
    assert np.array_equal(s, want, equal_nan=True)
