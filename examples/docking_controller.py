"""A docking controller that steers by the live pose stream (paper 000, 5.2).

It subscribes to a dockpose pose stream (``dockpose wmps live``), follows the
tracker's measured distance to the target, and issues the docking command at
the first fresh, valid pose at or below 0.45 m.  It holds (issues nothing)
while the stream is invalid (a status other than ``ok``: no data, too few
constraints, a late epoch ...) or stale (no new ok pose within ``--stale``
seconds of wall time).  It never acts on a pose it did not just receive.

The target's docking frame defaults to experiment 2's: the static target at
(40000, 16000, 1000) mm in the GCS with the tracker's docked attitude, so the
relative pose ``target^-1 o tracker`` is the tracker in the target's frame.

Usage::

    python examples/docking_controller.py tcp://127.0.0.1:5601

Output: a line per change of state (``FOLLOW`` with the distance, ``HOLD
<why>``; at most one a second) and
``DOCK t_valid_s=<t> distance_mm=<d>`` when the command is issued (exit 0);
exit 1 if the stream ends or times out first.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from dockpose.geometry.transforms import Pose
from dockpose.stream import Gap, PoseMessage
from dockpose.stream.client import Subscription


def experiment2_target() -> Pose:
    """The target's docking frame in the GCS (experiment 2 of paper 000)."""
    from dockpose.experiments.docking import R_MOUNT, TARGET_XYZ_MM

    return Pose(R_MOUNT, TARGET_XYZ_MM)


def relative_distance_mm(msg: PoseMessage, target: Pose) -> float:
    """Distance of the tracker's body origin from the target's, mm (``|target^-1 o tracker|``)."""
    rel = target.inverse() @ Pose.from_quat_wxyz(np.asarray(msg.t_mm), np.asarray(msg.quat_wxyz))
    return float(np.linalg.norm(rel.t_mm))


def run(address: str, dock_mm: float, stale_s: float, timeout_s: float, stream: str | None):
    target = experiment2_target()
    last_fresh = time.monotonic()
    t_start = time.monotonic()
    printed = {"state": None, "at": -np.inf}

    def say(state: str, text: str) -> None:
        """A line on a change of state, at most one a second while it alternates."""
        now = time.monotonic()
        if state != printed["state"] and now - printed["at"] >= 1.0:
            print(text, flush=True)
            printed.update(state=state, at=now)
        elif state == "FOLLOW" and now - printed["at"] >= 1.0:
            print(text, flush=True)
            printed["at"] = now

    with Subscription(address, streams=[stream] if stream else ()) as sub:
        while time.monotonic() - t_start < timeout_s:
            item = sub.receive(timeout_s=stale_s)
            now = time.monotonic()
            if item is None or now - last_fresh > stale_s:
                say("HOLD stale", f"HOLD stale: no valid pose for {now - last_fresh:.2f} s")
                if item is None:
                    continue
            if isinstance(item, Gap):
                print(f"gap: {item.n_missing} message(s) of {item.stream} lost", flush=True)
                continue
            if item.kind == "end":
                print("end of stream before the docking distance", flush=True)
                return 1
            if not item.ok:
                say(f"HOLD {item.status}", f"HOLD {item.status} ({item.kind})")
                continue
            last_fresh = now
            d = relative_distance_mm(item, target)
            if d <= dock_mm:
                print(
                    f"DOCK t_valid_s={item.t_valid_s:.3f} distance_mm={d:.2f} "
                    f"latency_ms={item.latency_s * 1e3:.1f}",
                    flush=True,
                )
                return 0
            say("FOLLOW", f"FOLLOW t_valid_s={item.t_valid_s:.3f} distance_mm={d:.1f}")
    print("timeout before the docking distance", flush=True)
    return 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("address", help="pose stream endpoint, e.g. tcp://127.0.0.1:5601")
    ap.add_argument("--dock-distance", type=float, default=0.45, help="m (paper: 0.45)")
    ap.add_argument("--stale", type=float, default=0.5, help="s without a valid pose: hold")
    ap.add_argument("--timeout", type=float, default=600.0, help="give up after this, s")
    ap.add_argument("--stream", default=None, help="stream id (default: any)")
    a = ap.parse_args(argv)
    try:
        return run(a.address, a.dock_distance * 1000.0, a.stale, a.timeout, a.stream)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        return 130


if __name__ == "__main__":
    sys.exit(main())
