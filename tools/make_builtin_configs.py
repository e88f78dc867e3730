"""Regenerate the built-in wMPS configuration files (deterministic).

    .venv/bin/python tools/make_builtin_configs.py

Writes ``src/dockpose/configs/wmps/{table1_roof_network,accuracy_8x8_network,
table3_body}.yaml``.

Plane design of every transmitter (LCS, head angle 0):

* plane 1 contains the LCS X axis (the paper's LCS definition); its fan points
  along +X and its top leans *forward* (towards the turning direction) by the
  tilt ``b`` from the axis;
* plane 2's fan trails plane 1's by 90 deg of head angle and its top leans
  *backward* by the same tilt: the two planes form a V, so the time between
  the two hits of one revolution measures the receiver's elevation (the
  receiver's azimuth comes from the hit times themselves).  With both planes
  leaning the same way the second hit would repeat the first one's
  information and a receiver would need three transmitters instead of two.

``b`` is 15 deg for the roof transmitters (which is what makes the paper's 15
deg blind cone: a plane tilted ``b`` from the axis never passes closer than
``b`` to it) and 30 deg for the floor transmitters.  Each transmitter gets
small calibration offsets and its own nominal speed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

OUT = Path(__file__).resolve().parents[1] / "src" / "dockpose" / "configs" / "wmps"
PLANE2_TRAIL_DEG = 90.0


def v_planes(tilt1_deg, tilt2_deg, trail_deg, d2_mm):
    """Plane 1 and plane 2 (unit normals) of a V-shaped head, shape (2, 4)."""
    b1, b2 = np.deg2rad(tilt1_deg), np.deg2rad(tilt2_deg)
    p1 = [0.0, -np.cos(b1), np.sin(b1), 0.0]
    n2 = Rotation.from_euler("z", -trail_deg, degrees=True).apply([0.0, -np.cos(b2), -np.sin(b2)])
    return [p1, [*n2, d2_mm]]


def fmt(values):
    return [float(f"{x:.9f}") for x in values]


def dump(path: Path, header: str, data) -> None:
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120)
    path.write_text(header + text)


def transmitter(rng, i, pos, R, kind, speed, tilt_deg):
    tilt = tilt_deg + rng.normal(0, 0.05)
    p1, p2 = v_planes(tilt, tilt, PLANE2_TRAIL_DEG + rng.normal(0, 0.2), float(rng.normal(0, 0.2)))
    return {
        "id": f"T{i}",
        "speed_rev_s": speed,
        "planes": [fmt(p1), fmt(p2)],
        "rotation": [fmt(r) for r in R],
        "position": fmt(pos),
        "kind": kind,
    }


def main() -> None:
    rng = np.random.default_rng(7)
    # Paper 000 Table 1: ten roof transmitters at 9000 mm, heads looking down.
    table1 = [
        (9000, 13000), (15000, 7000), (27000, 7000), (33000, 13000), (9000, 19000),
        (15000, 25000), (27000, 25000), (33000, 19000), (21000, 13000), (21000, 19000),
    ]  # fmt: skip
    speeds = [25.0, 27.0, 29.0, 31.0, 33.0, 35.0, 37.0, 39.0, 41.0, 43.0]
    txs = []
    for i, (x, y) in enumerate(table1, 1):
        yaw = rng.uniform(-180, 180)
        R = Rotation.from_euler("z", yaw, degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
        txs.append(transmitter(rng, i, [x, y, 9000.0], R, "roof", speeds[i - 1], 15.0))
    dump(
        OUT / "table1_roof_network.yaml",
        "# Paper 000 Table 1: ten roof transmitters over the 40 m x 30 m platform\n"
        "# (GCS east-north-up, mm).  Heads look down (LCS +Z = GCS -Z); V-shaped plane\n"
        "# pair tilted 15 deg from the axis (the 15 deg blind cone).\n"
        "# Made by tools/make_builtin_configs.py.\n",
        {"transmitters": txs},
    )
    # Paper 000 5.1: 8 m x 8 m field, four floor transmitters on tripods outside the corners.
    txs = []
    corners = [(-1500, -1500), (9500, -1500), (9500, 9500), (-1500, 9500)]
    for i, (x, y) in enumerate(corners, 1):
        yaw = np.degrees(np.arctan2(4000 - y, 4000 - x)) + rng.uniform(-20, 20)
        R = Rotation.from_euler(
            "ZYX", [yaw, rng.normal(0, 0.3), rng.normal(0, 0.3)], degrees=True
        ).as_matrix()
        speed = [30.0, 32.0, 34.0, 36.0][i - 1]
        txs.append(transmitter(rng, i, [x, y, 1200.0 + 200 * i], R, "floor", speed, 30.0))
    dump(
        OUT / "accuracy_8x8_network.yaml",
        "# Paper 000 5.1: accuracy field, 8 m x 8 m, four floor transmitters on tripods\n"
        "# (GCS, mm).  V-shaped plane pair tilted 30 deg from the axis.\n"
        "# Made by tools/make_builtin_configs.py.\n",
        {"transmitters": txs},
    )
    # Paper 000 Table 3: receivers on the tracker (tracker frame: Y up).
    t3 = [
        (26.50574, 90.78495, -717.903), (-1341.47, -107.701, -347.504),
        (-672.933, -132.863, 1127.775), (203.7144, -133.301, 888.5487),
        (703.7625, 147.1231, -874.912), (1080.416, 135.9563, -76.005),
    ]  # fmt: skip
    body = {"receivers": [{"id": f"R{i}", "position": list(p)} for i, p in enumerate(t3, 1)]}
    dump(
        OUT / "table3_body.yaml",
        "# Paper 000 Table 3: the six receivers on the tracker, in the tracker (body) frame, mm.\n",
        body,
    )


if __name__ == "__main__":
    main()
