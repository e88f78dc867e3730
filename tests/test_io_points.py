"""Points files of ``dockpose wmps locate`` (dockpose.io.points_csv)."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.errors import InputError
from dockpose.io.points_csv import POINT_COLUMNS, read_points_csv, write_points_csv


def _table(rng, T=3, M=2):
    x = rng.normal(0.0, 5000.0, (T, M, 3))
    sd = rng.uniform(0.01, 0.2, (T, M, 3))
    rms = rng.uniform(0.0, 0.1, (T, M))
    npl = rng.integers(2, 9, (T, M))
    ntx = rng.integers(1, 5, (T, M))
    status = np.full((T, M), "ok", dtype=object)
    status[1, 0] = "too_few_transmitters"
    return np.arange(T) * 0.1, ["R1", "R7"], x, sd, rms, npl, ntx, status


def test_round_trip_keeps_every_row_and_blanks_unlocated(tmp_path, rng):
    times, ids, x, sd, rms, npl, ntx, status = _table(rng)
    path = tmp_path / "points.csv"
    n = write_points_csv(path, times, ids, x, sd, rms, npl, ntx, status)
    assert n == 6
    assert path.read_text().splitlines()[0].split(",") == list(POINT_COLUMNS)
    table = read_points_csv(path)
    assert table.status == list(status.reshape(-1))
    assert table.receiver_ids == ["R1", "R7"] * 3
    np.testing.assert_allclose(table.times_s, np.repeat(times, 2), atol=1e-12)
    ok = np.array(table.status) == "ok"
    np.testing.assert_allclose(table.x_gcs_mm[ok], x.reshape(-1, 3)[ok], atol=1e-9)
    np.testing.assert_allclose(table.std_mm[ok], sd.reshape(-1, 3)[ok], atol=1e-9)
    np.testing.assert_array_equal(table.n_planes, npl.reshape(-1))
    # the unlocated row keeps time, receiver and status, with no stale numbers
    assert np.isnan(table.x_gcs_mm[~ok]).all() and np.isnan(table.rms_mm[~ok]).all()


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda ls: [ls[0].replace("x_mm", "xx")] + ls[1:], "missing column 'x_mm'"),
        (lambda ls: ls[:1] + [ls[1] + ",extra"] + ls[2:], "wrong number of fields"),
        (lambda ls: ls[:1] + [ls[1].replace(",ok", ",ok").replace("R1,", "R1,abc", 1)] + ls[2:],
         "not a number"),
        (lambda ls: [ls[0]], "header but no rows"),  # the rule of every table
    ],
)  # fmt: skip
def test_bad_points_file_names_file_and_line(tmp_path, rng, edit, needle):
    path = tmp_path / "points.csv"
    write_points_csv(path, *_table(rng))
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")
    table_or_error = None
    try:
        table_or_error = read_points_csv(path)
    except InputError as exc:
        table_or_error = exc
    assert isinstance(table_or_error, InputError)
    assert needle in str(table_or_error) and "points.csv" in str(table_or_error)


def test_ok_row_without_coordinates_is_an_error(tmp_path, rng):
    path = tmp_path / "points.csv"
    write_points_csv(path, *_table(rng))
    lines = path.read_text().splitlines()
    f = lines[1].split(",")
    f[2] = ""
    lines[1] = ",".join(f)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="x_mm"):
        read_points_csv(path)
