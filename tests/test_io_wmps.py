"""wMPS files (spec wmps-data.md): round trips, the spec's own example, bad input."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.configs import config_path
from dockpose.errors import InputError
from dockpose.geometry.series import PoseSeries
from dockpose.io.poses_csv import read_poses, read_truth, write_poses, write_truth
from dockpose.io.tum import read_tum, write_tum
from dockpose.io.wmps_files import (
    read_body,
    read_events,
    read_network,
    read_network_sigmas,
    write_body,
    write_events,
    write_network,
)
from dockpose.wmps.body import Body
from dockpose.wmps.network import Network
from dockpose.wmps.observations import KIND_PLANE1, KIND_PLANE2, KIND_SYNC, EventTable
from dockpose.wmps.transmitter import CoverageModel, Transmitter

SPEC_NETWORK = """\
transmitters:
  - id: T1                  # unique string
    speed_rev_s: 30.0       # nominal rotation speed, rev/s
    planes:                 # plane 1 then plane 2, at head angle 0, in the LCS
      - [0.0, -0.866025, 0.5, 0.0]
      - [0.433013, 0.75, 0.5, 0.12]
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]   # R_k, row by row
    position: [9000.0, 13000.0, 9000.0]           # p_k, mm
    # optional, used for coverage simulation only:
    kind: roof              # roof | floor
"""

SPEC_BODY = """\
receivers:
  - id: R1
    position: [26.50574, 90.78495, -717.903]   # mm, in the BCS
"""


def write_text(path, text):
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def net():
    return read_network(config_path("wmps/accuracy_8x8_network.yaml"))


@pytest.fixture
def body():
    return read_body(config_path("wmps/table3_body.yaml"))


def assert_error(exc_info, path, line=None, key=None, text=None):
    msg = str(exc_info.value)
    assert str(path) in msg, msg
    assert "\n" not in msg
    if line is not None:
        assert f"line {line}" in msg, msg
        assert exc_info.value.line == line
    if key is not None:
        assert key in msg, msg
    if text is not None:
        assert re.search(text, msg), msg


# ---------------------------------------------------------------- network


def test_spec_network_example_parses(tmp_path):
    net = read_network(write_text(tmp_path / "n.yaml", SPEC_NETWORK))
    assert net.ids == ["T1"]
    t = net["T1"]
    assert t.speed_rev_s == 30.0
    assert t.kind == "roof"
    np.testing.assert_allclose(np.linalg.norm(t.planes_lcs[:, :3], axis=1), 1.0, atol=1e-15)
    # normalising keeps the plane: d scales with the normal
    n2 = np.linalg.norm([0.433013, 0.75, 0.5])
    np.testing.assert_allclose(t.planes_lcs[1], np.array([0.433013, 0.75, 0.5, 0.12]) / n2)
    np.testing.assert_array_equal(t.R_lcs2gcs, np.eye(3))
    np.testing.assert_array_equal(t.p_lcs_in_gcs_mm, [9000.0, 13000.0, 9000.0])
    assert t.coverage == CoverageModel.default_for("roof")


def test_spec_body_example_parses(tmp_path):
    body = read_body(write_text(tmp_path / "b.yaml", SPEC_BODY))
    assert body.receiver_ids == ("R1",)
    np.testing.assert_array_equal(body.positions_bcs_mm, [[26.50574, 90.78495, -717.903]])
    assert body.sigma_bcs_mm is None


def test_builtin_configs_parse():
    assert len(read_network(config_path("wmps/table1_roof_network.yaml"))) == 10
    assert len(read_network(config_path("wmps/accuracy_8x8_network.yaml"))) == 4
    assert len(read_body(config_path("wmps/table3_body.yaml"))) == 6


def test_network_round_trip_with_coverage_and_sigma(tmp_path, net):
    cov = CoverageModel(
        kind="floor",
        elev_min_rad=math.radians(-10.0),
        elev_max_rad=math.radians(20.0),
        range_min_mm=100.0,
        range_max_mm=15000.0,
    )
    t0 = net[0]
    custom = Transmitter(
        t0.id, t0.speed_rev_s, t0.planes_lcs, t0.R_lcs2gcs, t0.p_lcs_in_gcs_mm, "floor", cov
    )
    network = Network([custom, *net.transmitters[1:]])
    path = tmp_path / "net.yaml"
    write_network(path, network, sigmas={"T2": {"position_mm": np.array([0.1, 0.2, 0.3])}})
    assert "sigma" in path.read_text()
    assert read_network_sigmas(path) == {"T2": {"position_mm": [0.1, 0.2, 0.3]}}
    back = read_network(path)
    assert back.ids == network.ids
    for a, b in zip(network, back, strict=True):
        assert a.speed_rev_s == b.speed_rev_s and a.kind == b.kind
        np.testing.assert_allclose(b.planes_lcs, a.planes_lcs, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(b.R_lcs2gcs, a.R_lcs2gcs)
        np.testing.assert_array_equal(b.p_lcs_in_gcs_mm, a.p_lcs_in_gcs_mm)
    c = back[0].coverage
    assert c.kind == "floor" and c.range_min_mm == 100.0 and c.range_max_mm == 15000.0
    assert c.elev_min_rad == pytest.approx(cov.elev_min_rad, abs=1e-15)
    assert c.elev_max_rad == pytest.approx(cov.elev_max_rad, abs=1e-15)
    assert back[1].coverage == CoverageModel.default_for("floor")


def test_network_coverage_kind_without_transmitter_kind(tmp_path, net):
    t0 = net[0]
    cov = CoverageModel(kind="roof", cone_half_angle_rad=0.5, axis_sign=-1.0)
    t = Transmitter(t0.id, 30.0, t0.planes_lcs, t0.R_lcs2gcs, t0.p_lcs_in_gcs_mm, None, cov)
    write_network(tmp_path / "n.yaml", Network([t]))
    back = read_network(tmp_path / "n.yaml")[0]
    assert back.kind is None
    assert back.coverage.kind == "roof" and back.coverage.axis_sign == -1.0
    assert back.coverage.cone_half_angle_rad == pytest.approx(0.5, abs=1e-15)


def test_network_coverage_keys(tmp_path):
    text = SPEC_NETWORK + (
        "    coverage: {cone_half_angle_deg: 50, blind_half_angle_deg: 10,\n"
        "               range_min_mm: 1000, range_max_mm: .inf, axis_sign: -1}\n"
        "    colour: blue\n"
    )
    t = read_network(write_text(tmp_path / "n.yaml", text))["T1"]
    assert t.coverage.cone_half_angle_rad == pytest.approx(math.radians(50))
    assert t.coverage.blind_half_angle_rad == pytest.approx(math.radians(10))
    assert t.coverage.range_min_mm == 1000 and t.coverage.range_max_mm == math.inf
    assert t.coverage.axis_sign == -1.0


NETWORK_TWO = """\
transmitters:
  - id: T1
    speed_rev_s: 30.0
    planes: [[0.0, -0.866025, 0.5, 0.0], [0.433013, 0.75, 0.5, 0.12]]
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    position: [0, 0, 0]
  - id: T2
    speed_rev_s: 30.0
    planes: [[0.0, -0.866025, 0.5, 0.0], [0.433013, 0.75, 0.5, 0.12]]
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    position: [1, 2, 3]
"""


@pytest.mark.parametrize(
    ("old", "new", "key", "text"),
    [
        (
            "    position: [1, 2, 3]\n",
            "",
            "transmitters[1].position",
            "'T2': missing key 'position'",
        ),
        ("  - id: T2\n", "  - id: T1\n", "transmitters[1].id", "duplicate transmitter id 'T1'"),
        (
            "rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n    position: [1",
            "rotation: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]\n    position: [1",
            "transmitters[1].rotation",
            "'T2'.*not a rotation matrix",
        ),
        (
            "rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n    position: [1",
            "rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1.00001]]\n    position: [1",
            "transmitters[1].rotation",
            "not a rotation matrix",
        ),
        (
            "planes: [[0.0, -0.866025, 0.5, 0.0], [0.433013, 0.75, 0.5, 0.12]]\n"
            "    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n    position: [1",
            "planes: [[0.0, 0.0, 0.0, 1.0], [0.433013, 0.75, 0.5, 0.12]]\n"
            "    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n    position: [1",
            "transmitters[1].planes[0]",
            "plane 1 has a zero normal",
        ),
        ("position: [1, 2, 3]", "position: [1, 2]", "transmitters[1].position", "shape"),
        ("position: [1, 2, 3]", "position: [1, x, 3]", "transmitters[1].position", "numbers"),
        ("position: [1, 2, 3]", "position: [1, 2, 3]\n    kind: wall", "transmitters[1].kind", ""),
        ("    speed_rev_s: 30.0\n    planes", "    planes", "transmitters[0].speed_rev_s", ""),
        ("  - id: T2\n", "  - idx: T2\n", "transmitters[1].id", "missing key 'id'"),
    ],
)
def test_network_bad_input(tmp_path, old, new, key, text):
    assert old in NETWORK_TWO
    path = write_text(tmp_path / "net.yaml", NETWORK_TWO.replace(old, new, 1))
    with pytest.raises(InputError) as e:
        read_network(path)
    assert_error(e, path, key=key, text=text)
    assert e.value.key == key


def test_network_missing_key_message_is_the_documented_one(tmp_path):
    text = NETWORK_TWO.replace("    position: [1, 2, 3]\n", "")
    path = write_text(tmp_path / "net.yaml", text)
    with pytest.raises(InputError) as e:
        read_network(path)
    assert e.value.bare_message == "transmitter 'T2': missing key 'position'"
    assert e.value.source == str(path) and e.value.key == "transmitters[1].position"
    assert e.value.line == 7  # the missing key's transmitter starts there


def test_network_key_errors_carry_the_line(tmp_path):
    text = NETWORK_TWO.replace(
        "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n    position: [1",
        "[[1, 0, 0], [0, 1, 0], [0, 0, 2]]\n    position: [1",
    )
    path = write_text(tmp_path / "net.yaml", text)
    with pytest.raises(InputError) as e:
        read_network(path)
    assert_error(e, path, line=10, key="transmitters[1].rotation")
    body = write_text(
        tmp_path / "b.yaml",
        "receivers:\n- id: R1\n  position: [1, 2, 3]\n- id: R2\n  position: [1, 2]\n",
    )
    with pytest.raises(InputError) as e:
        read_body(body)
    assert_error(e, body, line=5, key="receivers[1].position")


def test_yaml_syntax_error_names_the_line(tmp_path):
    text = NETWORK_TWO.replace("    position: [1, 2, 3]", "    position: [1, 2, 3")
    path = write_text(tmp_path / "net.yaml", text)
    with pytest.raises(InputError) as e:
        read_network(path)
    assert_error(e, path, text="YAML syntax error")
    assert e.value.line is not None and 10 <= e.value.line <= 13


@pytest.mark.parametrize("text", ["", "transmitters: []\n", "transmitters: 3\n", "- a\n"])
def test_network_empty_or_wrong_type(tmp_path, text):
    path = write_text(tmp_path / "net.yaml", text)
    with pytest.raises(InputError) as e:
        read_network(path)
    assert_error(e, path)


def test_missing_file_is_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_network(tmp_path / "nope.yaml")


# ---------------------------------------------------------------- body


def test_body_round_trip_with_sigma(tmp_path, rng):
    pos = rng.normal(0, 500, (5, 3))
    sig = np.abs(rng.normal(0, 0.02, (5, 3)))
    body = Body([f"R{i}" for i in range(5)], pos, sig)
    write_body(tmp_path / "b.yaml", body)
    back = read_body(tmp_path / "b.yaml")
    assert back.receiver_ids == body.receiver_ids
    np.testing.assert_array_equal(back.positions_bcs_mm, pos)
    np.testing.assert_array_equal(back.sigma_bcs_mm, sig)
    write_body(tmp_path / "b2.yaml", Body(["A"], [[1, 2, 3]]))
    assert read_body(tmp_path / "b2.yaml").sigma_bcs_mm is None


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (
            "receivers:\n- id: R1\n  position: [1, 2, 3]\n- id: R1\n  position: [1, 2, 3]\n",
            "[1].id",
        ),
        ("receivers:\n- id: R1\n", "receivers[0].position"),
        ("receivers:\n- id: R1\n  position: [1, 2, 3]\n  sigma: [1, 2]\n", "receivers[0].sigma"),
        ("receivers: []\n", "receivers"),
        ("bodies: []\n", "receivers"),
    ],
)
def test_body_bad_input(tmp_path, text, key):
    path = write_text(tmp_path / "b.yaml", text)
    with pytest.raises(InputError) as e:
        read_body(path)
    assert_error(e, path, key=key)


# ---------------------------------------------------------------- events


def make_events(rng, net, body, n=200):
    times = np.sort(rng.uniform(0.0, 3.0, n))
    times[5] = times[4]  # equal times are allowed
    return EventTable(
        times,
        rng.integers(0, len(body), n),
        rng.integers(0, len(net), n),
        rng.integers(0, 3, n),
        body.receiver_ids,
        net.ids,
    )


def assert_events_equal(a, b, atol=0.0):
    np.testing.assert_allclose(a.times_s, b.times_s, rtol=0, atol=atol)
    np.testing.assert_array_equal(a.receiver_index, b.receiver_index)
    np.testing.assert_array_equal(a.transmitter_index, b.transmitter_index)
    np.testing.assert_array_equal(a.kind, b.kind)
    assert a.receiver_ids == b.receiver_ids and a.transmitter_ids == b.transmitter_ids


def test_events_csv_round_trip(tmp_path, rng, net, body):
    ev = make_events(rng, net, body)
    write_events(tmp_path / "e.csv", ev)
    lines = (tmp_path / "e.csv").read_text().splitlines()
    assert lines[0] == "time_s,receiver,transmitter,kind"
    assert len(lines[1].split(",")[0].split(".")[1]) >= 9
    back, report = read_events(tmp_path / "e.csv", net, body)
    assert report.n_rows == len(ev) and report.n_skipped == 0 and report.first_problems == []
    # exact to the printed decimals (12): the difference is below half a unit of 1e-12 s
    assert_events_equal(back, ev, atol=0.5e-12 + 1e-15)
    # the text read back is exactly the text written
    write_events(tmp_path / "e2.csv", back)
    assert (tmp_path / "e2.csv").read_text() == (tmp_path / "e.csv").read_text()


def test_events_csv_nine_decimals(tmp_path, rng, net, body):
    ev = make_events(rng, net, body, 50)
    write_events(tmp_path / "e.csv", ev, decimals=9)
    first = (tmp_path / "e.csv").read_text().splitlines()[1].split(",")[0]
    assert first == f"{ev.times_s[0]:.9f}"
    back, _ = read_events(tmp_path / "e.csv", net, body)
    assert_events_equal(back, ev, atol=0.5e-9 + 1e-15)
    with pytest.raises(ValueError):
        write_events(tmp_path / "x.csv", ev, decimals=6)


@given(st.lists(st.floats(0.0, 1e5, allow_nan=False), min_size=1, max_size=30))
@settings(max_examples=40, deadline=None)
def test_events_time_text_matches_printf(tmp_path_factory, values):
    times = np.sort(np.array(values))
    ev = EventTable(times, np.zeros(len(times)), np.zeros(len(times)), np.zeros(len(times)),
                    ("R1",), ("T1",))  # fmt: skip
    path = tmp_path_factory.mktemp("ev") / "e.csv"
    write_events(path, ev, decimals=9)
    written = [ln.split(",")[0] for ln in path.read_text().splitlines()[1:]]
    # identical to printf except possibly in the last digit at an exact .5 tie
    for w, t in zip(written, times, strict=True):
        assert abs(float(w) - t) <= 0.5e-9 * (1 + 1e-6) + abs(t) * 2.3e-16


def test_events_parquet_round_trip(tmp_path, rng, net, body):
    ev = make_events(rng, net, body)
    write_events(tmp_path / "e.parquet", ev)
    back, report = read_events(tmp_path / "e.parquet", net, body)
    assert report.n_rows == len(ev) and report.n_skipped == 0
    assert_events_equal(back, ev)  # float64 stored exactly


def test_events_ids_by_name_not_by_file_order(tmp_path, net, body):
    text = "time_s,receiver,transmitter,kind\n0.1,R6,T4,sync\n0.2,R1,T2,plane1\n0.3,R3,T1,plane2\n"
    ev, _ = read_events(write_text(tmp_path / "e.csv", text), net, body)
    np.testing.assert_array_equal(ev.receiver_index, [5, 0, 2])
    np.testing.assert_array_equal(ev.transmitter_index, [3, 1, 0])
    np.testing.assert_array_equal(ev.kind, [KIND_SYNC, KIND_PLANE1, KIND_PLANE2])
    np.testing.assert_array_equal(ev.times_s, [0.1, 0.2, 0.3])


def test_events_extra_column_and_column_order(tmp_path, net, body):
    text = "kind,note,transmitter,receiver,time_s\nsync,a,T1,R1,0.5\nplane1,b,T1,R1,0.6\n"
    ev, report = read_events(write_text(tmp_path / "e.csv", text), net, body)
    np.testing.assert_array_equal(ev.times_s, [0.5, 0.6])
    assert report.n_rows == 2


GOOD = [
    "0.100000000,R1,T1,sync",
    "0.110000000,R1,T1,plane1",
    "0.120000000,R2,T2,plane2",
    "0.130000000,R2,T2,sync",
    "0.140000000,R3,T3,plane1",
]
BAD_CASES = [
    ("abc,R1,T1,sync", "not a finite number"),
    (",R1,T1,sync", "not a finite number"),
    ("nan,R1,T1,sync", "not a finite number"),
    ("inf,R1,T1,sync", "not a finite number"),
    ("0.125,R9,T1,sync", "unknown receiver id 'R9'"),
    ("0.125,R1,T9,sync", "unknown transmitter id 'T9'"),
    ("0.125,R1,T1,plane3", "unknown kind 'plane3'"),
    ("0.125,R1,T1", "wrong number of fields"),
    ("0.125,R1,T1,sync,extra", "wrong number of fields"),
    ("0.05,R1,T1,sync", "time goes backwards|out of order"),
]


@pytest.mark.parametrize(("row", "text"), BAD_CASES)
def test_events_bad_row_names_the_line(tmp_path, net, body, row, text):
    # the bad row is line 5 (header = line 1); a blank line before it is not data
    rows = GOOD[:2] + [""] + [GOOD[2], row] + GOOD[3:]
    path = write_text(tmp_path / "e.csv", "time_s,receiver,transmitter,kind\n" + "\n".join(rows))
    with pytest.raises(InputError) as e:
        read_events(path, net, body)
    assert_error(e, path, line=6, text=text)


@pytest.mark.parametrize(("row", "text"), BAD_CASES)
def test_events_skip_bad_rows_counts(tmp_path, net, body, row, text):
    rows = GOOD[:3] + [row] + GOOD[3:]
    path = write_text(
        tmp_path / "e.csv", "time_s,receiver,transmitter,kind\n" + "\n".join(rows) + "\n"
    )
    ev, report = read_events(path, net, body, skip_bad_rows=True)
    assert report.n_rows == 6 and report.n_skipped == 1 and len(ev) == 5
    assert len(report.first_problems) == 1
    assert "line 5" in report.first_problems[0] and re.search(text, report.first_problems[0])
    assert str(path) in report.first_problems[0]
    np.testing.assert_allclose(ev.times_s, [0.10, 0.11, 0.12, 0.13, 0.14])


def test_events_many_bad_rows_later_lines_and_order(tmp_path, net, body):
    rows = [
        "0.1,R1,T1,sync",  # 2
        "0.1,R1,T1,plane1",  # 3 equal time: fine
        "0.2,R1,T1,x",  # 4 bad kind
        "0.3,R1,T1",  # 5 wrong fields
        "0.4,R1,T1,sync",  # 6
        "9.0,R1,T1,sync",  # 7 isolated spike forward: bad
        "0.5,R1,T1,plane2",  # 8
        "0.45,R1,T1,plane2",  # 9 backwards: bad
        "0.6,R2,T2,sync",  # 10
    ]
    path = write_text(
        tmp_path / "e.csv", "time_s,receiver,transmitter,kind\n" + "\n".join(rows) + "\n"
    )
    with pytest.raises(InputError) as e:
        read_events(path, net, body)
    assert_error(e, path, line=4, text="unknown kind")
    ev, report = read_events(path, net, body, skip_bad_rows=True)
    assert report.n_rows == 9 and report.n_skipped == 4
    lines = [int(re.search(r"line (\d+)", p).group(1)) for p in report.first_problems]
    assert lines == [4, 5, 7, 9]
    np.testing.assert_allclose(ev.times_s, [0.1, 0.1, 0.4, 0.5, 0.6])


def test_events_parquet_bad_rows(tmp_path, net, body):
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table(
        {
            "time_s": [0.1, 0.2, float("nan"), 0.4],
            "receiver": ["R1", "R1", "R1", "Rx"],
            "transmitter": ["T1", "T1", "T1", "T1"],
            "kind": ["sync", "plane1", "plane2", "sync"],
        }
    )
    pq.write_table(table, tmp_path / "e.parquet")
    with pytest.raises(InputError) as e:
        read_events(tmp_path / "e.parquet", net, body)
    assert_error(e, tmp_path / "e.parquet", text="row 3: time_s is not a finite number")
    ev, report = read_events(tmp_path / "e.parquet", net, body, skip_bad_rows=True)
    assert report.n_skipped == 2 and len(ev) == 2
    pq.write_table(table.set_column(3, "kind", pa.array([1, 2, 3, 4])), tmp_path / "k.parquet")
    with pytest.raises(InputError, match="column 'kind' has type int64"):
        read_events(tmp_path / "k.parquet", net, body)
    pq.write_table(table.drop_columns(["kind"]), tmp_path / "m.parquet")
    with pytest.raises(InputError, match="missing column 'kind'"):
        read_events(tmp_path / "m.parquet", net, body)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        ("\n\n", "empty"),
        ("time_s,receiver,transmitter,kind\n", "no rows"),
        ("time_s,receiver,transmitter,kind\n\n", "no rows"),
        ("time_s,receiver,kind\n0.1,R1,sync\n", "missing column 'transmitter'"),
    ],
)
def test_events_empty_or_missing_column(tmp_path, net, body, text, match):
    path = write_text(tmp_path / "e.csv", text)
    with pytest.raises(InputError, match=match) as e:
        read_events(path, net, body)
    assert_error(e, path)


def test_events_write_refuses_unordered(tmp_path, net, body):
    ev = EventTable([0.2, 0.1], [0, 0], [0, 0], [0, 0], body.receiver_ids, net.ids)
    with pytest.raises(ValueError):
        write_events(tmp_path / "e.csv", ev)


@pytest.mark.parametrize(
    ("rec", "kind", "rids"),
    [([0, 6], [0, 0], None), ([0, 0], [0, 3], None), ([0, 0], [0, 0], ("R,1",))],
)
def test_events_write_refuses_bad_indices_and_ids(tmp_path, net, body, rec, kind, rids):
    ev = EventTable([0.1, 0.2], rec, [0, 0], kind, rids or body.receiver_ids, net.ids)
    with pytest.raises(ValueError):
        write_events(tmp_path / "e.csv", ev)


# ---------------------------------------------------------------- truth and poses


def random_series(rng, n=20):
    times = np.cumsum(rng.uniform(0.01, 0.1, n))
    rows = np.column_stack(
        [rng.uniform(-5000, 5000, (n, 3)), rng.uniform(-170, 170, (n, 1)),
         rng.uniform(-80, 80, (n, 1)), rng.uniform(-170, 170, (n, 1))]
    )  # fmt: skip
    return PoseSeries.from_xyz_euler_deg(times, rows), rows


def test_truth_round_trip(tmp_path, rng):
    series, rows = random_series(rng)
    write_truth(tmp_path / "t.csv", series.times_s, series)
    assert (tmp_path / "t.csv").read_text().splitlines()[0] == (
        "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg"
    )
    back = read_truth(tmp_path / "t.csv").series()
    np.testing.assert_allclose(back.times_s, series.times_s, rtol=0, atol=0.5e-12)
    np.testing.assert_allclose(back.t_mm, series.t_mm, rtol=0, atol=0.5e-9)
    np.testing.assert_allclose(back.xyz_euler_deg()[:, 3:], rows[:, 3:], rtol=0, atol=1e-9)


def test_truth_vision_style_frame_column(tmp_path):
    text = (
        "frame,time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,extra\n"
        "0,0.0,1,2,3,0,0,0,x\n1,0.1,1,2,4,0,0,1,y\n"
    )
    s = read_truth(write_text(tmp_path / "t.csv", text))
    np.testing.assert_array_equal(s.xyz_euler_deg[1, :3], [1, 2, 4])
    assert list(s.frames) == [0, 1] and list(s.extra["extra"]) == ["x", "y"]


@pytest.mark.parametrize(
    ("rows", "line", "match"),
    [
        (["0.0,1,2,3,0,0,0", "0.0,1,2,3,0,0,0"], 3, "strictly increasing"),
        (["0.0,1,2,3,0,0,0", "0.1,1,,3,0,0,0"], 3, "key 'y_mm': empty value"),
        (["0.0,1,2,3,0,0,0", "0.1,1,2,3,0,zero,0"], 3, "ry_deg"),
        (["0.0,1,2,3,0,0,0", "0.1,1,2,3,0,0"], 3, "wrong number of fields"),
    ],
)
def test_truth_bad_input(tmp_path, rows, line, match):
    path = write_text(
        tmp_path / "t.csv", "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\n" + "\n".join(rows)
    )
    with pytest.raises(InputError, match=match) as e:
        read_truth(path)
    assert_error(e, path, line=line)


def test_truth_missing_column_and_empty(tmp_path):
    path = write_text(tmp_path / "t.csv", "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg\n0,1,2,3,4,5\n")
    with pytest.raises(InputError, match="missing column 'rz_deg'"):
        read_truth(path)
    path = write_text(tmp_path / "t.csv", "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\n")
    with pytest.raises(InputError, match="no rows"):
        read_truth(path)
    with pytest.raises(InputError, match="empty"):
        read_truth(write_text(tmp_path / "e.csv", ""))


def test_poses_round_trip_with_unsolved_rows_and_extra(tmp_path, rng):
    n = 6
    times = np.arange(n) * 0.05
    rows = rng.normal(0, 100, (n, 6))
    rows[2] = np.nan
    rows[4] = np.nan
    status = ["ok", "ok", "too_few_constraints", "ok", "no_events", "ok"]
    extra = {
        "qw": rng.normal(size=n),
        "rms_mm": np.where(np.isnan(rows[:, 0]), np.nan, 0.01),
        "n_constraints": np.array([12, 12, 3, 12, 0, 11]),
    }
    path = tmp_path / "p.csv"
    write_poses(path, times, rows, status, extra)
    lines = path.read_text().splitlines()
    assert lines[0] == "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,status,qw,rms_mm,n_constraints"
    assert "nan" not in path.read_text().lower()
    assert lines[3].startswith("0.100000000000,,,,,,,too_few_constraints,")
    back = read_poses(path)
    assert back.status == status
    np.testing.assert_array_equal(back.ok, [s == "ok" for s in status])
    np.testing.assert_allclose(back.times_s, times, atol=0.5e-12)
    np.testing.assert_allclose(back.xyz_euler_deg, rows, atol=0.5e-9, equal_nan=True)
    assert list(back.extra) == ["qw", "rms_mm", "n_constraints"]
    np.testing.assert_array_equal(back.extra["qw"], extra["qw"])  # full precision
    np.testing.assert_array_equal(back.extra["rms_mm"], extra["rms_mm"])
    np.testing.assert_array_equal(back.extra["n_constraints"], extra["n_constraints"])
    assert back.frames is None


def test_poses_with_frames(tmp_path):
    write_poses(tmp_path / "p.csv", [0.0, 0.1], np.zeros((2, 6)), "ok", frames=[7, 8])
    assert (tmp_path / "p.csv").read_text().startswith("frame,time_s,x_mm")
    back = read_poses(tmp_path / "p.csv")
    np.testing.assert_array_equal(back.frames, [7, 8])


def test_poses_refuses_nan_in_ok_rows(tmp_path):
    rows = np.zeros((2, 6))
    rows[1, 3] = np.nan
    with pytest.raises(ValueError, match="status 'ok'"):
        write_poses(tmp_path / "p.csv", [0, 1], rows, ["ok", "ok"])
    with pytest.raises(ValueError):
        write_poses(tmp_path / "p.csv", [0, 1], rows, ["ok", "bad,status"])


def test_poses_from_other_tool_seven_columns(tmp_path):
    text = "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\n0.0,1,2,3,0.1,0.2,0.3\n0.05,,,,,,\n"
    p = read_poses(write_text(tmp_path / "p.csv", text))
    assert p.status == ["ok", "no_data"]
    assert np.all(np.isnan(p.xyz_euler_deg[1]))
    assert p.extra == {}


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        (["0.0,1,2,3,0,0,0,ok", "0.1,,,,,,,ok"], "status 'ok' but pose fields are empty"),
        (["0.0,1,2,3,0,0,0,ok", "0.1,1,2,3,0,0,0,"], "empty status"),
        (["0.1,1,2,3,0,0,0,ok", "0.0,1,2,3,0,0,0,ok"], "in time order"),
        (["0.0,1,2,3,0,0,0,ok", "0.1,1,2,x,0,0,0,ok"], "z_mm"),
    ],
)
def test_poses_bad_input(tmp_path, rows, match):
    header = "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,status\n"
    path = write_text(tmp_path / "p.csv", header + "\n".join(rows) + "\n")
    with pytest.raises(InputError, match=match) as e:
        read_poses(path)
    assert_error(e, path, line=3)


# ---------------------------------------------------------------- TUM


def test_tum_units_and_quaternion_order(tmp_path):
    from dockpose.geometry import R_from_euler_zyx, quat_wxyz_from_R

    times = np.array([0.0, 0.05, 0.1])
    t_mm = np.array([[1000.0, -2000.0, 3500.5], [np.nan] * 3, [1.0, 2.0, 3.0]])
    R = R_from_euler_zyx(np.deg2rad(10.0), np.deg2rad(-20.0), np.deg2rad(30.0))
    q = np.tile(quat_wxyz_from_R(R), (3, 1))
    n = write_tum(tmp_path / "p.tum", times, t_mm, q, ok=[True, False, True])
    assert n == 2
    data = [ln for ln in (tmp_path / "p.tum").read_text().splitlines() if not ln.startswith("#")]
    assert len(data) == 2
    f = [float(v) for v in data[0].split()]
    assert f[:4] == [0.0, 1.0, -2.0, 3.5005]  # metres
    np.testing.assert_allclose(f[4:], [q[0, 1], q[0, 2], q[0, 3], q[0, 0]], atol=1e-12)
    back_t, back_mm, back_q = read_tum(tmp_path / "p.tum")
    np.testing.assert_array_equal(back_t, [0.0, 0.1])
    np.testing.assert_allclose(back_mm, t_mm[[0, 2]], atol=1e-7)
    np.testing.assert_allclose(back_q, q[[0, 2]], atol=1e-12)


def test_tum_skips_nan_rows_without_mask(tmp_path):
    q = np.array([[1.0, 0, 0, 0], [np.nan, 0, 0, 0]])
    assert write_tum(tmp_path / "p.tum", [0, 1], np.zeros((2, 3)), q) == 1


def test_tum_bad_line(tmp_path):
    path = write_text(tmp_path / "p.tum", "# c\n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n")
    with pytest.raises(InputError) as e:
        read_tum(path)
    assert_error(e, path, line=3, text="8 values")


# ---------------------------------------------------------------- events: text details


def test_events_crlf_bom_spaces_and_quoted_header(tmp_path, net, body):
    text = (
        '\ufeff"time_s","receiver","transmitter","kind"\r\n'
        "0.1, R1 ,T1,sync\r\n 0.2,R2,T1 ,plane1\r\n"
    )
    path = tmp_path / "e.csv"
    path.write_bytes(text.encode("utf-8"))
    ev, report = read_events(path, net, body)
    np.testing.assert_array_equal(ev.times_s, [0.1, 0.2])
    np.testing.assert_array_equal(ev.receiver_index, [0, 1])
    assert report.n_rows == 2


@pytest.mark.parametrize("bad", ["1e999", "-", "0x10", "1,5"])
def test_events_odd_time_texts(tmp_path, net, body, bad):
    rows = ["0.1,R1,T1,sync", f"{bad},R1,T1,sync", "0.3,R1,T1,sync"]
    path = write_text(tmp_path / "e.csv", "time_s,receiver,transmitter,kind\n" + "\n".join(rows))
    with pytest.raises(InputError) as e:
        read_events(path, net, body)
    assert_error(e, path, line=3)
    ev, report = read_events(path, net, body, skip_bad_rows=True)
    assert report.n_skipped == 1 and len(ev) == 2


def test_events_accepts_exponent_and_sign(tmp_path, net, body):
    rows = ["-1.5e-3,R1,T1,sync", "+2.,R1,T1,sync", ".5e1,R1,T1,sync"]
    path = write_text(tmp_path / "e.csv", "time_s,receiver,transmitter,kind\n" + "\n".join(rows))
    ev, _ = read_events(path, net, body)
    np.testing.assert_array_equal(ev.times_s, [-1.5e-3, 2.0, 5.0])


def test_events_bad_row_far_into_a_large_file(tmp_path, rng, net, body):
    n = 200_000
    ev = EventTable(
        np.sort(rng.uniform(0, 100, n)),
        rng.integers(0, len(body), n),
        rng.integers(0, len(net), n),
        rng.integers(0, 3, n),
        body.receiver_ids,
        net.ids,
    )
    path = tmp_path / "e.csv"
    write_events(path, ev)
    lines = path.read_text().splitlines()
    lines[150_001] = lines[150_001].replace(",plane1", ",plane9").replace(",sync", ",plane9")
    lines[150_001] = lines[150_001].replace(",plane2", ",plane9")
    lines.insert(170_000, "1,2,3,4,5")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_events(path, net, body)
    assert_error(e, path, line=150_002, text="unknown kind 'plane9'")
    back, report = read_events(path, net, body, skip_bad_rows=True)
    assert report.n_rows == n + 1 and report.n_skipped == 2 and len(back) == n - 1
    assert "line 150002" in report.first_problems[0]
    assert "line 170001" in report.first_problems[1]
    keep = np.ones(n, bool)
    keep[150_000] = False
    assert_events_equal(back, ev.select(keep), atol=0.5e-12 + 1e-13)


def test_events_empty_write_and_read(tmp_path, net, body):
    ev = EventTable([], [], [], [], body.receiver_ids, net.ids)
    write_events(tmp_path / "e.csv", ev)
    assert (tmp_path / "e.csv").read_text() == "time_s,receiver,transmitter,kind\n"
    with pytest.raises(InputError, match="no rows"):
        read_events(tmp_path / "e.csv", net, body)


@given(st.lists(st.integers(0, 6), min_size=1, max_size=9))
@settings(max_examples=150, deadline=None)
def test_skip_drops_the_fewest_rows_to_restore_time_order(values):
    from itertools import combinations

    from dockpose.io.wmps_files import _order_bad

    t = np.array(values, dtype=float)
    bad = _order_bad(t)
    kept = t[~bad]
    assert np.all(np.diff(kept) >= 0)
    # brute force: the longest in-order subsequence
    n = len(t)
    best = max(
        k
        for k in range(1, n + 1)
        for c in combinations(range(n), k)
        if np.all(np.diff(t[list(c)]) >= 0)
    )
    assert len(kept) == best


def test_events_row_of_empty_fields_is_bad_but_blank_line_is_not(tmp_path, net, body):
    text = "time_s,receiver,transmitter,kind\r\n0.1,R1,T1,sync\r\n\r\n,,,\r\n0.3,R1,T1,sync\r\n\r\n"
    path = write_text(tmp_path / "e.csv", text)
    with pytest.raises(InputError) as e:
        read_events(path, net, body)
    assert_error(e, path, line=4, text="not a finite number")
    ev, report = read_events(path, net, body, skip_bad_rows=True)
    assert report.n_rows == 3 and report.n_skipped == 1
    np.testing.assert_array_equal(ev.times_s, [0.1, 0.3])


@given(
    st.lists(
        st.tuples(
            st.floats(-1e5, 1e5, allow_nan=False),
            st.floats(-179.0, 179.0, allow_nan=False),
            st.booleans(),
        ),
        min_size=1,
        max_size=12,
    )
)
@settings(max_examples=40, deadline=None)
def test_poses_round_trip_property(tmp_path_factory, items):
    n = len(items)
    times = np.arange(n) * 0.05 + 1000.0
    rows = np.array([[v, -v, v / 3, a, a / 2, -a] for v, a, _ in items])
    status = ["ok" if ok else "no_solution" for _, _, ok in items]
    rows[[not ok for _, _, ok in items]] = np.nan
    path = tmp_path_factory.mktemp("poses") / "p.csv"
    write_poses(path, times, rows, status, {"n_constraints": np.arange(n)})
    back = read_poses(path)
    assert back.status == status
    np.testing.assert_allclose(back.times_s, times, rtol=0, atol=0.5e-12 + 1e-12)
    np.testing.assert_allclose(back.xyz_euler_deg[:, :3], rows[:, :3], rtol=0, atol=0.5e-9 + 1e-11)
    np.testing.assert_allclose(back.xyz_euler_deg[:, 3:], rows[:, 3:], rtol=0, atol=0.5e-12 + 1e-13)
    np.testing.assert_array_equal(np.isnan(back.xyz_euler_deg), np.isnan(rows))
    np.testing.assert_array_equal(back.extra["n_constraints"], np.arange(n))
