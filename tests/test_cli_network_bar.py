"""Scale bars ship with dockpose: ``network bar-template`` and the built-in 2 m bar."""

from __future__ import annotations

import numpy as np

from dockpose.configs import config_path
from dockpose.io.wmps_files import read_body, read_network
from tests.conftest import run_cli


def test_bar_template_writes_a_bar_of_the_length(tmp_path, capsys):
    code, out, err = run_cli(
        ["network", "bar-template", "--length-mm", "1500", "--out", str(tmp_path / "b.yaml")],
        capsys,
    )
    assert code == 0, err
    bar = read_body(tmp_path / "b.yaml")
    assert bar.receiver_ids == ("B1", "B2") or list(bar.receiver_ids) == ["B1", "B2"]
    d = np.linalg.norm(bar.positions_bcs_mm[1] - bar.positions_bcs_mm[0])
    assert d == 1500.0
    code, _, err = run_cli(["network", "bar-template", "--length-mm", "0", "--out", "x"], capsys)
    assert code != 0 and "--length-mm" in err


def test_calibrate_with_the_builtin_bar(tmp_path, capsys):
    builtin = read_body(config_path("wmps/scale_bar_2m.yaml"))
    assert np.linalg.norm(np.diff(builtin.positions_bcs_mm, axis=0)) == 2000.0
    net = str(config_path("wmps/table1_roof_network.yaml"))
    ev, truth, out = tmp_path / "ev.csv", tmp_path / "true.yaml", tmp_path / "cal.yaml"
    code, _, err = run_cli(
        ["network", "simulate", "--network", net, "--stations", "70",
         "--area", "8000,34000,6000,26000", "--seed", "4", "--truth-out", str(truth),
         "--out", str(ev)],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    code, text, err = run_cli(
        ["network", "calibrate", "--events", str(ev), "--network", net, "--anchor", "T1",
         "--out", str(out)],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    assert "bar stations" in text
    cal, true = read_network(out), read_network(truth)
    err_mm = [
        np.linalg.norm(a.p_lcs_in_gcs_mm - b.p_lcs_in_gcs_mm)
        for a, b in zip(cal, true, strict=True)
    ]
    assert max(err_mm) < 10.0
