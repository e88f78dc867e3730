"""Events reader: rows out of time order by less than the window are restored and counted."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.errors import InputError
from dockpose.io.wmps_files import read_events, write_events
from dockpose.wmps import faults
from dockpose.wmps.observations import KIND_NAMES
from dockpose.wmps.synthetic import random_body, random_network, random_pose, static_events


@pytest.fixture
def case(rng):
    net = random_network(rng, n_transmitters=3)
    body = random_body(rng, n_receivers=4)
    events, _ = static_events(net, body, random_pose(rng), 0.3, rng)
    return net, body, events


def write_rows(path, ev, order=None):
    """Events CSV in the given row order, as a logger writes it (no sorting)."""
    idx = np.arange(len(ev)) if order is None else order
    rid = np.asarray(ev.receiver_ids)[ev.receiver_index[idx]]
    tid = np.asarray(ev.transmitter_ids)[ev.transmitter_index[idx]]
    kind = np.asarray(KIND_NAMES)[ev.kind[idx]]
    rows = zip(ev.times_s[idx], rid, tid, kind, strict=True)
    lines = [f"{t:.12f},{r},{k},{c}" for t, r, k, c in rows]
    path.write_text("time_s,receiver,transmitter,kind\n" + "\n".join(lines) + "\n")
    return path


def write_parquet(path, ev):
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table(
        {
            "time_s": ev.times_s,
            "receiver": np.asarray(ev.receiver_ids)[ev.receiver_index],
            "transmitter": np.asarray(ev.transmitter_ids)[ev.transmitter_index],
            "kind": np.asarray(KIND_NAMES)[ev.kind],
        }
    )
    pq.write_table(table, path)
    return path


def _same_rows(a, b):
    key_a = np.lexsort((a.kind, a.transmitter_index, a.receiver_index, a.times_s))
    key_b = np.lexsort((b.kind, b.transmitter_index, b.receiver_index, b.times_s))
    np.testing.assert_allclose(a.times_s[key_a], b.times_s[key_b], atol=1e-12)
    np.testing.assert_array_equal(a.receiver_index[key_a], b.receiver_index[key_b])
    np.testing.assert_array_equal(a.kind[key_a], b.kind[key_b])


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
@pytest.mark.parametrize("skip", [False, True])
def test_sub_window_disorder_is_restored_and_counted(tmp_path, case, fmt, skip):
    net, body, ev = case
    bad = faults.disorder_rows(ev, 1e-3, 0.2, np.random.default_rng(4))
    assert bad.n_changed > 10
    path = tmp_path / f"e.{fmt}"
    write_rows(path, bad.events) if fmt == "csv" else write_parquet(path, bad.events)
    out, report = read_events(path, net, body, skip_bad_rows=skip)
    assert report.n_skipped == 0 and report.n_reordered == bad.n_changed
    assert np.all(np.diff(out.times_s) >= 0)
    _same_rows(out, ev)


def test_in_order_file_reports_nothing_moved(tmp_path, case):
    net, body, ev = case
    path = tmp_path / "e.csv"
    write_events(path, ev)
    out, report = read_events(path, net, body)
    assert report.n_reordered == 0 and len(out) == len(ev)
    np.testing.assert_allclose(out.times_s, ev.times_s, atol=1e-12)


def test_disorder_beyond_the_window_names_the_line(tmp_path, case):
    net, body, ev = case
    order = np.arange(len(ev))
    # move row 200 to line 300's place: it is now earlier than the rows before it
    gap = ev.times_s[300] - ev.times_s[200]
    assert gap > 2e-3
    order = np.concatenate([order[:200], order[201:300], [200], order[300:]])
    path = write_rows(tmp_path / "e.csv", ev, order)
    with pytest.raises(InputError) as e:
        read_events(path, net, body)
    msg = str(e.value)
    assert "line 301" in msg and "time goes backwards" in msg and str(path) in msg
    assert "\n" not in msg
    # a window wide enough restores it
    out, report = read_events(path, net, body, reorder_window_s=gap + 1e-3)
    assert report.n_reordered == 1
    _same_rows(out, ev)
    # and 0 refuses any disorder
    sub = faults.disorder_rows(ev, 1e-4, 0.1, np.random.default_rng(1)).events
    with pytest.raises(InputError, match="time goes backwards"):
        read_events(write_rows(tmp_path / "f.csv", sub), net, body, reorder_window_s=0.0)


def test_skip_drops_only_the_rows_far_out_of_place(tmp_path, case):
    net, body, ev = case
    sub = faults.disorder_rows(ev, 1.5e-3, 0.3, np.random.default_rng(2)).events
    lines = write_rows(tmp_path / "e.csv", sub).read_text().splitlines()
    spike = lines[50].split(",")
    spike[0] = f"{float(spike[0]) + 5.0:.12f}"  # a row 5 s ahead of its neighbours
    lines[50] = ",".join(spike)
    back = lines[250].split(",")
    back[0] = f"{float(back[0]) - 0.05:.12f}"  # a row 50 ms behind
    lines[250] = ",".join(back)
    path = tmp_path / "g.csv"
    path.write_text("\n".join(lines) + "\n")
    out, report = read_events(path, net, body, skip_bad_rows=True)
    assert report.n_skipped == 2 and len(out) == len(ev) - 2
    assert "line 51" in report.first_problems[0] and "line 251" in report.first_problems[1]
    assert np.all(np.diff(out.times_s) >= 0)
    with pytest.raises(InputError, match="line 52: time goes backwards"):  # after the spike
        read_events(path, net, body)


def test_solve_command_restores_sub_ms_disorder(tmp_path, capsys):
    """A logger's sub-millisecond disorder: the real command solves it as the ordered file."""
    from dockpose.io.poses_csv import read_poses
    from tests.conftest import run_cli

    code, _, err = run_cli(
        ["wmps", "simulate", "--duration", "1", "--pose", "1200,-800,600,2,-3,40", "--seed", "3",
         "--out", str(tmp_path)],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    lines = (tmp_path / "events.csv").read_text().splitlines()
    rows = lines[1:]
    t = np.array([float(r.split(",")[0]) for r in rows])
    rng = np.random.default_rng(8)
    key = t + np.where(rng.random(len(t)) < 0.1, rng.uniform(0, 0.8e-3, len(t)), 0.0)
    order = np.argsort(key, kind="stable")
    assert np.any(np.diff(t[order]) < 0)
    (tmp_path / "late.csv").write_text("\n".join([lines[0]] + [rows[i] for i in order]) + "\n")
    base = ["wmps", "solve", "--network", str(tmp_path / "network.yaml"), "--body",
            str(tmp_path / "body.yaml"), "--sync", "none"]  # fmt: skip
    outs = []
    for events, extra in (("events.csv", []), ("late.csv", []), ("late.csv", ["--skip-bad-rows"])):
        out = tmp_path / f"poses_{len(outs)}.csv"
        code, text, err = run_cli(
            base + ["--events", str(tmp_path / events), "--out", str(out)] + extra, capsys
        )
        assert code == 0, err
        outs.append(read_poses(out))
    assert outs[0].ok.sum() > 10
    for other in outs[1:]:
        assert other.status == outs[0].status
        np.testing.assert_allclose(other.xyz_euler_deg, outs[0].xyz_euler_deg, atol=1e-9)
