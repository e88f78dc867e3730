"""Fitted bar-edge lines against the true ones, per petal and edge, on a family case folder.

Usage::

    PYTHONPATH=$PWD/src .venv/bin/python tools/vision_edge_errors.py CASE_DIR \
        [--mechanism passive] [--frames 0,1]

``CASE_DIR`` is a folder written by ``benchmarks/bench_vision_family.py --keep``
(camera, mechanism, frames and truth files of the independent renderer,
:mod:`dockpose.testing.stranger_vision`).  Each frame's edges are found and
refined by the chain (:func:`dockpose.vision.measure.measure_vertices`) from
the *true* mechanism pose, so only the edge measurement is looked at; each
fitted edge line is compared with the renderer's own bar outline
(:func:`~dockpose.testing.stranger_vision.petal_region_mm`, a flat strip cut
along the base line, mitred at the tips) projected without distortion.
Printed per petal: for each fitted edge its side, ``o``/``i`` (outer / inner
edge of the bar) and the signed distance of the fitted line from the true
edge's two end points (ideal px; the start is the base end for side 0's outer
edge and side 2's inner one, as the renderer orders its outline); then, with
``--points``, every edge point's distance from the true line against its
position along it.

A systematic error of one edge (the same sign in every frame of a design)
looks like a pose change to the PnP; this is how the end-range error of the
inner side edges (session 6) was found.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import dockpose.vision.measure as measure
from dockpose.geometry.transforms import Pose
from dockpose.io.poses_csv import read_truth
from dockpose.io.vision_files import read_camera, read_frames, read_image, read_mechanism
from dockpose.testing.stranger_vision import petal_region_mm

# the renderer's region polygon (8 points): outer edges 0-1, 1-2, 2-3, inner 4-5, 5-6, 6-7
SEGMENTS = {
    (0, "o"): (0, 1),
    (1, "o"): (1, 2),
    (2, "o"): (2, 3),
    (2, "i"): (4, 5),
    (1, "i"): (5, 6),
    (0, "i"): (6, 7),
}


def edge_errors(folder: Path, mech_key: str, frames=None, points=False) -> list[str]:
    """One line per (frame, petal): each fitted edge's distance from its true end points, px."""
    cam = read_camera(folder / "camera.yaml")
    mech = read_mechanism(folder / f"{mech_key}.yaml")
    table = read_frames(folder / "frames.csv")
    truth = read_truth(folder / "truth.csv")
    col = "p2c_" if mech_key == "passive" else "a2c_"
    seen: dict = {}
    orig_frame, orig_lines = measure.refine_frame_edges, measure.refine_edge_lines

    def frame_spy(image, camera, petal_edges, params, line_covs=None, stacked=None, **kwargs):
        # the per-petal results are what this tool reads, whatever the caller asked for
        kwargs["per_petal"] = True
        out = orig_frame(
            image, camera, petal_edges, params, line_covs=line_covs, stacked=stacked, **kwargs
        )
        seen.setdefault("calls", []).append((petal_edges, out, seen.pop("fit", None)))
        return out

    def lines_spy(*args, **kwargs):
        fit = orig_lines(*args, **kwargs)
        seen["fit"] = fit
        return fit

    measure.refine_frame_edges, measure.refine_edge_lines = frame_spy, lines_spy
    lines = []
    try:
        for k in frames if frames is not None else range(len(table.images)):
            T = Pose.from_xyz_euler_deg(truth.columns6(col)[k])
            seen.clear()
            measure.measure_vertices(
                read_image(table.images[k]), cam, [mech], [T], measure.MeasureParams()
            )
            pes, outs, fit = seen["calls"][0]
            first = 0
            for pi, (pe, (nrm, off, _, _)) in enumerate(zip(pes, outs, strict=True)):
                petal = mech.petals[pi]
                reg = T.apply(petal_region_mm(petal.outline_mm, petal.bar_width_mm))
                uv = (reg[:, :2] / reg[:, 2:]) @ cam.K[:2, :2].T + cam.K[:2, 2]
                row, detail = [], []
                for e in range(len(pe.offset_px)):
                    s = pe.sides[e // 2]
                    n, c = nrm[e], off[e]
                    best = None
                    for tag in "oi":
                        a, b = SEGMENTS[(s, tag)]
                        dP, dQ = n @ uv[a] - c, n @ uv[b] - c
                        if best is None or abs(dP + dQ) < abs(best[1] + best[2]):
                            best = (tag, dP, dQ, a, b)
                    tag, dP, dQ, a, b = best
                    row.append(f"s{s}{tag} {dP:+.3f} {dQ:+.3f}")
                    if points and fit is not None:
                        pts = fit.points_px[first + e]
                        okp = np.isfinite(pts).all(axis=1)
                        ideal = measure._ideal_from_pixels(cam, pts[okp])
                        P, Q = uv[a], uv[b]
                        d = (Q - P) / np.linalg.norm(Q - P)
                        nn = np.array([-d[1], d[0]])
                        t = (ideal - P) @ d
                        r = (ideal - P) @ nn
                        length = float(np.linalg.norm(Q - P))
                        detail.append(
                            f"    s{s}{tag} length {length:.1f} px, t "
                            + " ".join(f"{x:.1f}" for x in t)
                            + "\n      r "
                            + " ".join(f"{x:+.3f}" for x in r)
                        )
                first += len(pe.offset_px)
                lines.append(f"f{k} p{pi} " + " | ".join(row))
                lines.extend(detail)
    finally:
        measure.refine_frame_edges, measure.refine_edge_lines = orig_frame, orig_lines
    return lines


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--mechanism", default="passive", choices=["active", "passive"])
    ap.add_argument("--frames", default=None, help="comma-separated frame indices (default all)")
    ap.add_argument("--points", action="store_true", help="also each edge point's residual")
    args = ap.parse_args(argv)
    frames = [int(x) for x in args.frames.split(",")] if args.frames else None
    print("\n".join(edge_errors(args.folder, args.mechanism, frames, args.points)))


if __name__ == "__main__":
    main()
