"""``dockpose layout map|optimise`` run for real on small grids."""

import csv

import numpy as np

from dockpose.configs import config_path
from tests.conftest import run_cli

NET = str(config_path("wmps/table1_roof_network.yaml"))
BODY = str(config_path("wmps/table3_body.yaml"))


def test_map_writes_grid_csv_figures_and_summary(tmp_path, capsys):
    out = tmp_path / "map"
    code, text, err = run_cli(
        [
            "layout",
            "map",
            "--network",
            NET,
            "--height",
            "1500",
            "--area",
            "9000,21000,7000,16000",
            "--spacing",
            "1500",
            "--body",
            BODY,
            "--body-rotation",
            "90,0,0",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    assert "share of area reached by N transmitters" in text
    assert "body pose: determined" in text
    for name in ("coverage", "point_sigma", "pose_position_sigma", "pose_orientation_sigma"):
        assert (out / f"{name}.png").stat().st_size > 1000
    with open(out / "map.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 9 * 7
    assert set(rows[0]) >= {"x_mm", "y_mm", "z_mm", "n_tx", "point_sigma_mm", "pose_pos_sigma_mm"}
    sig = [float(r["point_sigma_mm"]) for r in rows if r["point_sigma_mm"]]
    assert sig and np.median(sig) < 1.0
    # undetermined points are empty fields, never NaN
    assert all(r["point_sigma_mm"] != "nan" for r in rows)
    # a point with no transmitter has no sigma
    assert all(r["point_sigma_mm"] == "" for r in rows if r["n_tx"] in ("0", "1"))


def test_map_box_grid(tmp_path, capsys):
    code, text, err = run_cli(
        [
            "layout",
            "map",
            "--network",
            NET,
            "--box",
            "12000,18000,10000,14000,0,2000",
            "--spacing",
            "2000",
            "--z-spacing",
            "1000",
            "--out",
            str(tmp_path),
        ],
        capsys,
    )
    assert code == 0, err
    with open(tmp_path / "map.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 3 * 3
    assert {r["z_mm"] for r in rows} == {"0.0", "1000.0", "2000.0"}


def test_map_bad_network_file_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "net.yaml"
    bad.write_text("transmitters:\n- id: T1\n  speed_rev_s: 30\n")
    code, _, err = run_cli(
        ["layout", "map", "--network", str(bad), "--height", "1500", "--out", str(tmp_path)],
        capsys,
    )
    assert code == 1
    assert err.startswith("error: ") and str(bad) in err and len(err.strip().splitlines()) == 1


def test_map_needs_exactly_one_of_height_and_box(tmp_path, capsys):
    code, _, _ = run_cli(["layout", "map", "--network", NET, "--out", str(tmp_path)], capsys)
    assert code != 0
    code, _, _ = run_cli(
        ["layout", "map", "--network", NET, "--height", "1", "--box", "0,1,0,1,0,1", "--out", "x"],
        capsys,
    )
    assert code != 0


def test_optimise_writes_a_readable_network(tmp_path, capsys):
    from dockpose.io.wmps_files import read_network

    out = tmp_path / "opt.yaml"
    code, text, err = run_cli(
        [
            "layout",
            "optimise",
            "--area",
            "0,12000,0,8000",
            "--height-band",
            "1000,2000",
            "--n",
            "4",
            "--point",
            "--objective",
            "p90",
            "--coarse-spacing",
            "3000",
            "--fine-spacing",
            "2000",
            "--maxiter",
            "1",
            "--popsize",
            "2",
            "--keep-out",
            "4000,8000,3000,5000",
            "--compare",
            NET,
            "--figures",
            str(tmp_path),
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    net = read_network(out)
    assert len(net) == 4 and all(t.kind == "roof" for t in net)
    assert "reference: objective" in text and "optimised: objective" in text
    assert (tmp_path / "layout.png").exists()


def test_optimise_rejects_bad_objective(tmp_path, capsys):
    code, _, err = run_cli(
        ["layout", "optimise", "--area", "0,1,0,1", "--objective", "best", "--out", "x.yaml"],
        capsys,
    )
    assert code != 0 and "objective" in err
