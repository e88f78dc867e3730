"""Renderer speed: 2048 x 2048 petal frames of the Table 3 grid.

Run: ``.venv/bin/python benchmarks/bench_vision_render.py [n_frames]``

Prints seconds per frame and frames per second for the full frame (noise,
8 bit), its two stages (noise-free irradiance; sensor noise + quantisation),
the same with lens distortion, and the ratio to a baseline measured in the same
process (one 2048 x 2048 float32 standard-normal draw), so the figures can be
compared between machines.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from dockpose.vision.camera import Camera
from dockpose.vision.grid import A2A_home_from_P2A, table3_grid
from dockpose.vision.mechanism import default_active, default_passive
from dockpose.vision.render import (
    RenderParams,
    ideal_pixel_map,
    render_frame,
    render_irradiance,
    sensor_image,
)


def _time(fn, n):
    t0 = time.perf_counter()
    for i in range(n):
        fn(i)
    return (time.perf_counter() - t0) / n


def main(n: int = 8) -> None:
    cam = Camera.paper_default()
    dcam = Camera(cam.width, cam.height, cam.K, [-0.1, 0.02, 0.0, 0.0, 0.0], cam.A_home2C)
    a, p = default_active(), default_passive()
    grid = table3_grid()
    picks = [grid[k * (len(grid) // n)][1] for k in range(n)]
    params = RenderParams()
    rng = np.random.default_rng(1)

    def frame(i, camera=cam):
        P2A = picks[i]
        return render_frame(camera, a, p, A2A_home_from_P2A(P2A), P2A, params, rng)

    base = _time(lambda i: rng.standard_normal((2048, 2048), dtype=np.float32), 5)
    frame(0)  # warm-up
    t_full = _time(frame, n)
    t_irr = _time(
        lambda i: render_irradiance(cam, a, p, A2A_home_from_P2A(picks[i]), picks[i], params), n
    )
    irr = render_irradiance(cam, a, p, A2A_home_from_P2A(picks[0]), picks[0], params)
    t_sensor = _time(lambda i: sensor_image(irr, params, rng), n)
    t0 = time.perf_counter()
    ideal_pixel_map(dcam)
    t_map = time.perf_counter() - t0
    t_dist = _time(lambda i: frame(i, dcam), n)

    print(f"baseline (2048^2 float32 normal draw): {base * 1e3:.1f} ms")
    print(
        f"full frame, noise, 8 bit:     {t_full:.3f} s/frame  {1 / t_full:.1f} frames/s  "
        f"({t_full / base:.1f} x baseline)"
    )
    print(f"  irradiance (geometry+blur): {t_irr:.3f} s/frame")
    print(f"  sensor (noise+quantise):    {t_sensor:.3f} s/frame")
    print(
        f"with distortion (k1=-0.1):    {t_dist:.3f} s/frame  {1 / t_dist:.1f} frames/s  "
        f"(+ {t_map:.2f} s once for the undistortion map)"
    )
    print(f"Table 3 grid, 1944 frames:    about {1944 * t_full / 60:.1f} min")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 8)
