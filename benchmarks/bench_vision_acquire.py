"""Cost of an acquisition frame against a tracking frame (issue 9 items 2 and 6).

Usage::

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_vision_acquire.py [--frames 6]

On 2048 x 2048 renders (project renderer, default noise) of two designs (3 and 6
petals per mechanism, passive flared 30 deg, a k1 = -0.05 lens with tangential
terms, principal point off centre, mounting rotated), with the true ``P2A``
uniform within the default docking conditions around the nominal state:

* tracking: ``measure_frame`` with ``p*`` = the true ``P2A`` (the tracking path);
* acquisition: ``p*`` = the nominal state (the passive petals are searched for
  over the docking conditions: ``dockpose.vision.acquire``).

CPU time per frame on one OpenCV thread, and as a ratio to the same baseline
as ``bench_vision_measure.py`` (a full-frame 3x3 median + Canny) in this process.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.grid import A2A_home_from_P2A
from dockpose.vision.measure import measure_frame
from dockpose.vision.mechanism import Mechanism, Petal, petal_outline_mm
from dockpose.vision.render import RenderParams, render_frame

NOMINAL = Pose.from_xyz_euler_deg([0.0, 0.0, 90.0, 0.0, 0.0, 0.0])


def _mechanism(name, n, direction, lean_deg, az0_deg, width_mm):
    lean = np.deg2rad(lean_deg)
    petals = [
        Petal(
            f"{name[0].upper()}{k}",
            petal_outline_mm(
                np.deg2rad(az0_deg + 360.0 / n * k),
                direction,
                170.0,
                width_mm,
                width_mm / 3,
                70.0 / np.cos(lean),
                lean,
            ),
            8.0,
        )  # fmt: skip
        for k in range(n)
    ]
    return Mechanism(name, petals)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    K = np.array([[1454.5, 0.0, 1032.8], [0.0, 1454.5, 1018.4], [0.0, 0.0, 1.0]])
    R = Rotation.from_euler("xyz", [0.4, -0.3, 0.5], degrees=True).as_matrix()
    cam = Camera(2048, 2048, K, [-0.05, 0.015, 5e-4, -5e-4, 0.0], Pose(R, [1.0, -1.5, 420.0]))
    rng = np.random.default_rng(args.seed)
    for n in (3, 6):
        w = min(110.0, 330.0 / n)
        act = _mechanism("active", n, 1.0, 30.0, -30.0, w)
        pas = _mechanism("passive", n, -1.0, -30.0, -30.0 + 180.0 / n, w)
        cases = []
        for _ in range(args.frames):
            truth = NOMINAL @ Pose.from_xyz_euler_deg(rng.uniform(-1, 1, 6) * [25, 25, 10, 5, 5, 5])
            A = A2A_home_from_P2A(truth)
            cases.append((render_frame(cam, act, pas, A, truth, RenderParams(), rng), A, truth))
        for label, nominal in (
            ("tracking (p* = truth)", False),
            ("acquisition (p* nominal)", True),
        ):
            img, A, truth = cases[0]
            measure_frame(img, cam, act, pas, A, NOMINAL if nominal else truth)  # warm-up
            t0 = time.process_time()
            ok = 0
            for img, A, truth in cases:
                m = measure_frame(img, cam, act, pas, A, NOMINAL if nominal else truth)
                ok += m.status == "ok"
            dt = (time.process_time() - t0) / len(cases)
            b0 = time.process_time()
            for img, _, _ in cases:
                cv2.Canny(cv2.medianBlur(img, 3), 40, 100)
            base = (time.process_time() - b0) / len(cases)
            print(
                f"{n} petals, {label}: {dt * 1e3:.1f} ms CPU/frame ({ok}/{len(cases)} ok); "
                f"baseline {base * 1e3:.2f} ms; ratio {dt / base:.2f}"
            )


if __name__ == "__main__":
    main()
