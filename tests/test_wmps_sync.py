"""Synchronisation: Lagrange re-timing (paper 000 eq. 4.1-4.7), node builders, latency."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.configs import config_path
from dockpose.wmps.observations import Hits
from dockpose.wmps.sync import (
    MAX_EXTRAPOLATION_REV,
    constraints_lagrange,
    constraints_latest,
    constraints_window,
    lagrange_at,
    node_times,
    planes_gcs_from_angles,
)
from dockpose.wmps.transmitter import Transmitter

TWO_PI = 2 * np.pi


def _network():
    import yaml

    from dockpose.wmps.network import Network

    doc = yaml.safe_load(config_path("wmps/accuracy_8x8_network.yaml").read_text())
    txs = [
        Transmitter(
            id=t["id"],
            speed_rev_s=t["speed_rev_s"],
            planes_lcs=t["planes"],
            R_lcs2gcs=t["rotation"],
            p_lcs_in_gcs_mm=t["position"],
            kind=t.get("kind"),
        )
        for t in doc["transmitters"]
    ]
    return Network(txs)


def make_hits(
    network, body_xb_mm, pose_at, t0_s, t1_s, phase_s=None, theta_noise_rad=0.0, rng=None
):
    """Exact plane-hit times and head angles of moving receivers (test data).

    Revolution ``j`` of transmitter ``k`` starts at ``phase_k + j / speed_k``
    with exactly nominal speed; within it the hit time of plane ``i`` solves
    ``plane_i(omega (t - s_j)) . x_lcs(t) = 0`` by fixed-point iteration.
    ``pose_at(t) -> (R (N,3,3), t (N,3))``.
    """
    M = len(body_xb_mm)
    rows = []
    for k, tx in enumerate(network.transmitters):
        P = tx.period_s
        ph = (0.0037 * (k + 1)) if phase_s is None else phase_s[k]
        starts = np.arange(t0_s + ph, t1_s, P)
        for m in range(M):
            for i in (0, 1):
                t = starts.copy()
                R, p = pose_at(t)
                x = np.einsum("kij,j->ki", R, body_xb_mm[m]) + p
                th = tx.head_angle_of_point_lcs(i, tx.lcs_from_gcs(x))
                for _ in range(6):
                    t = starts + th / tx.omega_rad_s
                    R, p = pose_at(t)
                    x = np.einsum("kij,j->ki", R, body_xb_mm[m]) + p
                    th = tx.head_angle_of_point_lcs(i, tx.lcs_from_gcs(x))
                t = starts + th / tx.omega_rad_s
                R, p = pose_at(t)
                x = np.einsum("kij,j->ki", R, body_xb_mm[m]) + p
                th2 = tx.head_angle_of_point_lcs(i, tx.lcs_from_gcs(x))
                ok = np.isfinite(th) & (np.abs(th2 - th) < 1e-12)  # converged, no seam jump
                ok &= t <= t1_s
                for s, tt, a in zip(starts[ok], t[ok], th[ok], strict=True):
                    rows.append((tt, m, k, i, a, s, P))
    rows.sort()
    a = np.array(rows)
    theta = a[:, 4]
    if theta_noise_rad and rng is not None:
        theta = np.mod(theta + rng.normal(0, theta_noise_rad, len(theta)), TWO_PI)
    return Hits(
        times_s=a[:, 0],
        receiver_index=a[:, 1].astype(int),
        transmitter_index=a[:, 2].astype(int),
        plane_index=a[:, 3].astype(int),
        theta_rad=theta,
        sync_s=a[:, 5],
        period_s=a[:, 6],
        receiver_ids=tuple(f"R{i + 1}" for i in range(M)),
        transmitter_ids=tuple(network.ids),
    )


def _synthetic_hits(times, thetas, rx=0, tx=0, pl=0):
    n = len(times)
    return Hits(
        times_s=np.asarray(times, float),
        receiver_index=np.full(n, rx),
        transmitter_index=np.full(n, tx),
        plane_index=np.full(n, pl),
        theta_rad=np.mod(np.asarray(thetas, float), TWO_PI),
        sync_s=np.asarray(times, float) - 0.01,
        period_s=np.full(n, 1 / 30),
        receiver_ids=("R1",),
        transmitter_ids=("T1", "T2", "T3", "T4"),
    )


def test_node_times():
    t = node_times(1.0, 2.0, 20.0)
    assert len(t) == 21 and t[0] == 1.0 and abs(t[-1] - 2.0) < 1e-12
    with pytest.raises(ValueError):
        node_times(0, 1, 0)


@given(
    c=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    t=st.floats(0.0, 1.0),
)
@settings(max_examples=50, deadline=None)
def test_lagrange_exact_for_polynomials(c, t):
    ts = np.array([0.1, 0.37, 0.8])
    f = lambda x: c[0] + c[1] * x + c[2] * x * x  # noqa: E731
    assert lagrange_at(t, ts, f(ts)) == pytest.approx(f(t), abs=1e-9)
    g = lambda x: c[0] + c[1] * x  # noqa: E731
    assert lagrange_at(t, ts[:2], g(ts[:2])) == pytest.approx(g(t), abs=1e-9)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("latency", [np.inf, 0.0])
def test_lagrange_retiming_exact_across_wrap(order, latency):
    # angle sequence crossing the 0 / 2pi seam: linear (order 1) or quadratic (order 2)
    net = _network()
    times = np.arange(0.0, 1.0, 1 / 30) + 0.004
    if order == 1:
        f = lambda t: 6.2 + 0.5 * t  # noqa: E731
    else:
        f = lambda t: 6.2 + 0.5 * t - 0.7 * t * t  # noqa: E731
    hits = _synthetic_hits(times, f(times), tx=1, pl=1)
    nodes = node_times(0.1, 0.9, 20.0)
    c = constraints_lagrange(hits, net, nodes, order=order, latency_s=latency)
    assert len(c) == len(nodes)
    np.testing.assert_allclose(np.unwrap(c.theta_rad), f(nodes), atol=1e-9)
    # planes are the transmitter's plane at that exact angle
    expect = np.stack([net[1].plane_gcs_at(1, f(tn)) for tn in nodes])
    np.testing.assert_allclose(c.plane_gcs, expect, atol=1e-9)
    assert np.all(c.dt_s == 0)
    if latency == 0.0:
        assert c.max_lookahead_s() <= 1e-12
    else:  # smoothing brackets the node
        assert c.max_lookahead_s() > 0


def test_lagrange_order2_beats_order1_on_quadratic():
    net = _network()
    times = np.arange(0.0, 1.0, 1 / 30)
    f = lambda t: 1.0 + 0.5 * t + 3.0 * t * t  # noqa: E731
    hits = _synthetic_hits(times, f(times))
    nodes = node_times(0.2, 0.8, 20.0) + 0.01
    e1 = constraints_lagrange(hits, net, nodes, order=1).theta_rad - f(nodes)
    e2 = constraints_lagrange(hits, net, nodes, order=2).theta_rad - f(nodes)
    assert np.max(np.abs(e2)) < 1e-9 < np.max(np.abs(e1))


@pytest.mark.parametrize("order", [1, 2])
def test_lagrange_does_not_extrapolate_far_past_a_series_end(order):
    # a series that starts after the node (a receiver entering coverage): the stencil
    # would reach back several revolutions, its remainder the same for every receiver
    # of the transmitter; a node within MAX_EXTRAPOLATION_REV of the end is still served
    net = _network()
    period = 1 / 30
    times = 0.5 + np.arange(12) * period
    hits = _synthetic_hits(times, 1.0 + 2.0 * times)
    reach = np.array([0.5, 2.0, 2.4, 2.6, 4.0, 6.0])
    nodes = np.concatenate([times[0] - reach[::-1] * period, times[-1] + reach * period])
    c = constraints_lagrange(hits, net, nodes, order=order)
    served = np.zeros(len(nodes), bool)
    served[c.node_index] = True
    near = np.abs(np.concatenate([reach[::-1], reach])) <= MAX_EXTRAPOLATION_REV
    np.testing.assert_array_equal(served, near)
    assert near.any() and not near.all()


@pytest.mark.parametrize("latency", [0.0, 0.01, 0.03])
def test_causal_builders_never_look_past_latency(latency, rng):
    net = _network()
    times = np.sort(rng.uniform(0, 2, 400))
    hits = _synthetic_hits(times, rng.uniform(0, TWO_PI, 400))
    nodes = node_times(0.2, 1.8, 20.0) + 0.0011
    for c in (
        constraints_latest(hits, net, nodes, latency_s=latency),
        constraints_lagrange(hits, net, nodes, order=1, latency_s=latency),
        constraints_lagrange(hits, net, nodes, order=2, latency_s=latency),
        constraints_window(hits, net, nodes, before_s=0.2, after_s=latency, latency_s=latency),
    ):
        assert len(c) > 0
        assert c.max_lookahead_s() <= latency + 1e-12
        lookahead = c.latest_used_s - c.node_times_s[c.node_index]
        assert np.all(lookahead <= latency + 1e-12)


def test_window_builder_keeps_hit_times():
    net = _network()
    times = np.arange(0, 1, 0.01)
    hits = _synthetic_hits(times, np.full(len(times), 1.0))
    c = constraints_window(hits, net, [0.5], before_s=0.1, after_s=0.05)
    t_used = c.node_times_s[c.node_index] + c.dt_s
    np.testing.assert_allclose(np.sort(t_used), times[(times >= 0.4 - 1e-12) & (times <= 0.55)])


def test_planes_gcs_match_transmitter_model(rng):
    net = _network()
    ti = rng.integers(0, 4, 20)
    pi = rng.integers(0, 2, 20)
    th = rng.uniform(0, TWO_PI, 20)
    got = planes_gcs_from_angles(net, ti, pi, th)
    for r in range(20):
        np.testing.assert_allclose(got[r], net[ti[r]].plane_gcs_at(pi[r], th[r]), atol=1e-12)


def test_make_hits_points_lie_on_planes():
    # the test data generator itself: every hit puts its receiver on its plane
    net = _network()
    xb = np.array([[0, 0, 1200.0], [300, 0, 1500.0]])
    v = np.array([200.0, 50.0, 0.0])

    def pose_at(t):
        t = np.atleast_1d(t)
        return np.tile(np.eye(3), (len(t), 1, 1)), np.array([4000, 4000, 0.0]) + t[:, None] * v

    hits = make_hits(net, xb, pose_at, 0.0, 0.3)
    assert len(hits) > 40
    planes = planes_gcs_from_angles(net, hits.transmitter_index, hits.plane_index, hits.theta_rad)
    R, p = pose_at(hits.times_s)
    x = xb[hits.receiver_index] + p
    np.testing.assert_allclose(np.einsum("ci,ci->c", planes[:, :3], x) + planes[:, 3], 0, atol=1e-6)
    del R
