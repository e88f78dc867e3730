"""wMPS under faults (issue 10): reflections, a biased pair, outages, sparse revolutions, speed.

Every case is simulated (paper noise model unless stated), the fault injected
on the raw events (:mod:`dockpose.wmps.faults`), and the case written through
the documented files only -- events CSV (written here row by row, as a
stranger's logger would, so rows may be out of order), network and body YAML,
truth CSV -- then solved by the real command, ``dockpose wmps solve`` in a
subprocess (each sync mode; ``motion`` is the default), and the poses file
read back and compared with the truth.

Per case and mode it prints: share of nodes solved, total position RMSE and
worst position error (mm), the ratio of the position RMSE to the static case
(same mode), the sd ratio (RMS error / RMS reported sd) and the 95 % coverage
(share of ok poses with ``|error| <= 1.96 sd``) per axis x y z rx ry rz, hits
rejected (when the poses file has a ``*reject*`` column) and removed by the hit
filter (from the command's summary line, which also names suspect pairs), CPU time per node
(the subprocess's, minus the command's start-up), and the number of confident
wrong poses (status ok and more than 5 sd off on any axis).

    PYTHONPATH=src .venv/bin/python benchmarks/bench_wmps_faults.py            # all cases
    PYTHONPATH=src .venv/bin/python benchmarks/bench_wmps_faults.py --quick    # motion only, 1 s
    ... --cases spurious-5,bias-5mrad --modes motion,none --seconds 2 --timeout 300

Field: the built-in 8 m x 8 m accuracy network (4 floor transmitters) and the
AGV body (6 receivers); the body drives a 2.5 m radius circle about the field
centre (0.3 m/s for the fault cases).  Nodes at 20 Hz over ``--seconds``
(default 1.5 s), with 0.5 s of recording either side for the windows.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from dockpose.configs import config_path
from dockpose.evaluate import pose_errors
from dockpose.geometry.series import PoseSeries
from dockpose.geometry.transforms import Pose
from dockpose.io.poses_csv import read_poses, read_reference
from dockpose.io.wmps_files import read_body, read_network, write_body, write_network
from dockpose.wmps import faults
from dockpose.wmps.body import Body
from dockpose.wmps.noise import NoiseModel
from dockpose.wmps.observations import KIND_NAMES, EventTable
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.trajectory import CircularTrajectory, ManoeuvreTrajectory, StaticTrajectory

MODES = ("motion", "none", "lagrange1", "lagrange2")
SD_COLUMNS = ("sd_x_mm", "sd_y_mm", "sd_z_mm", "sd_rx_deg", "sd_ry_deg", "sd_rz_deg")
AXES = ("x", "y", "z", "rx", "ry", "rz")
MARGIN_S = 0.5
CENTRE_XY = (4000.0, 4000.0)
RADIUS_MM = 2500.0
MRAD_ARCSEC = 1e-3 * 180.0 * 3600.0 / np.pi


@dataclass
class Case:
    """One benchmark case: a trajectory, a fault on the events, solver options."""

    name: str
    trajectory: object
    fault: object = None  # callable(events, network, rng, t0, t1) -> FaultedEvents
    noise: NoiseModel = field(default_factory=NoiseModel.paper)
    body: Body | None = None
    angle_sigma_arcsec: float | None = None
    note: str = ""


def circle(speed_mm_s: float) -> CircularTrajectory:
    return CircularTrajectory(CENTRE_XY, RADIUS_MM, speed_mm_s)


def small_body() -> Body:
    """Four receivers on a 200 mm body, slightly out of plane (a lighthouse-style deck)."""
    pos = [[100.0, 0.0, 1500.0], [0.0, 100.0, 1530.0], [-100.0, 0.0, 1510.0], [0.0, -100.0, 1540.0]]
    return Body([f"R{i + 1}" for i in range(4)], np.array(pos))


def _mid(t0, t1, frac=1 / 3):
    """The middle ``frac`` of ``[t0, t1]``."""
    c, h = 0.5 * (t0 + t1), 0.5 * frac * (t1 - t0)
    return c - h, c + h


def build_cases() -> list[Case]:
    slow = circle(300.0)
    parked = StaticTrajectory(Pose(*[a[0] for a in slow.pose_at([0.0])]))
    cases = [
        Case("static", parked, note="body parked on the circle"),
        Case("clean-0.3", slow, note="0.3 m/s, no fault"),
    ]
    for pct in (1, 5, 10, 20):
        cases.append(
            Case(
                f"spurious-{pct}",
                slow,
                lambda ev, net, rng, t0, t1, f=pct / 100: faults.add_spurious_hits(ev, net, f, rng),
                note=f"{pct} % extra plane hits (reflections)",
            )
        )
    cases += [
        Case(
            "bias-5mrad",
            slow,
            lambda ev, net, rng, t0, t1: faults.bias_pair(ev, net, 0, 0, 5e-3),
            note="R1-T1 head angles +5 mrad",
        ),
        Case(
            "tx-silent",
            slow,
            lambda ev, net, rng, t0, t1: faults.silence_transmitter(ev, 1, *_mid(t0, t1)),
            note="T2 silent for the middle third",
        ),
        Case(
            "sync-loss",
            slow,
            lambda ev, net, rng, t0, t1: faults.drop_syncs(ev, *_mid(t0, t1), transmitter_index=0),
            note="no T1 syncs for the middle third",
        ),
        Case(
            "rx-blocked",
            slow,
            lambda ev, net, rng, t0, t1: faults.block_receiver(ev, 2, *_mid(t0, t1)),
            note="R3 blocked for the middle third",
        ),
        Case(
            "sparse-40",
            slow,
            lambda ev, net, rng, t0, t1: faults.sparse_revolutions(ev, net, 0.4, rng),
            note="40 % of revolutions logged",
        ),
        Case(
            "disorder-2ms",
            slow,
            lambda ev, net, rng, t0, t1: faults.disorder_rows(ev, 2e-3, 0.05, rng),
            note="5 % of rows written up to 2 ms late",
        ),
    ]
    for v in (0.5, 1.0, 2.0, 3.0):
        cases.append(Case(f"speed-{v:g}", circle(1000.0 * v), note=f"{v:g} m/s on r = 2.5 m"))
    cases.append(
        Case(
            "accel-turn",
            ManoeuvreTrajectory(duration_s=10.0, turn_start_s=0.3, turn_duration_s=2.0),
            note="3 m/s +-2 m/s^2, 90 deg turn",
        )
    )
    cases.append(
        Case(
            "noisy-device",
            circle(1000.0),
            lambda ev, net, rng, t0, t1: faults.sparse_revolutions(ev, net, 0.4, rng),
            noise=NoiseModel(angle_sigma_arcsec=MRAD_ARCSEC),
            body=small_body(),
            angle_sigma_arcsec=MRAD_ARCSEC,
            note="1 mrad, 4 rx on 200 mm, 40 % revolutions, 1 m/s",
        )
    )
    cases.append(  # last, so that the cases before keep their seeds
        Case(
            "tx-biased",
            slow,
            lambda ev, net, rng, t0, t1: faults.bias_transmitter(ev, net, 1, 5e-3),
            note="T2 head angles +5 mrad at every receiver (a misaligned head)",
        )
    )
    return cases


def write_events_csv(path: Path, ev: EventTable) -> None:
    """The events file as a plain logger writes it: rows in the table's order, 10 decimals."""
    rid = np.asarray(ev.receiver_ids, dtype=object)[ev.receiver_index]
    tid = np.asarray(ev.transmitter_ids, dtype=object)[ev.transmitter_index]
    kind = np.asarray(KIND_NAMES, dtype=object)[ev.kind]
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("time_s,receiver,transmitter,kind\n")
        fh.writelines(
            f"{t:.10f},{r},{k},{c}\n" for t, r, k, c in zip(ev.times_s, rid, tid, kind, strict=True)
        )


def write_truth_csv(path: Path, truth: PoseSeries) -> None:
    """The truth file of the spec, as a simulator of someone else's would write it."""
    rows = np.column_stack([truth.times_s, truth.xyz_euler_deg()])
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\n")
        fh.writelines(
            f"{r[0]:.9f},{r[1]:.9f},{r[2]:.9f},{r[3]:.9f},{r[4]:.12f},{r[5]:.12f},{r[6]:.12f}\n"
            for r in rows
        )


def write_case(case: Case, network, body, seconds: float, rng, folder: Path):
    """Simulate, inject, write the four files; returns (paths, node window, fault)."""
    t1 = seconds + 2 * MARGIN_S
    if case.trajectory is not None and hasattr(case.trajectory, "time_range_s"):
        lo, hi = case.trajectory.time_range_s
        t1 = min(t1, hi)
    sim = simulate_events(network, body, case.trajectory, 0.0, t1, case.noise, rng)
    injected = None
    events = sim.events
    if case.fault is not None:
        injected = case.fault(events, network, rng, 0.0, t1)
        events = injected.events
    paths = {k: folder / f"{case.name}_{k}" for k in ("events.csv", "network.yaml", "body.yaml")}
    paths["truth.csv"] = folder / f"{case.name}_truth.csv"
    write_events_csv(paths["events.csv"], events)
    write_network(paths["network.yaml"], network)
    if case.angle_sigma_arcsec is not None:  # the noise model as data (spec key)
        doc = yaml.safe_load(paths["network.yaml"].read_text())
        for tx in doc["transmitters"]:
            tx["angle_sigma_arcsec"] = float(case.angle_sigma_arcsec)
        paths["network.yaml"].write_text(yaml.safe_dump(doc, sort_keys=False))
    write_body(paths["body.yaml"], body)
    write_truth_csv(paths["truth.csv"], sim.truth)
    return paths, (MARGIN_S, t1 - MARGIN_S), injected


def child_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_solve(paths, mode, window, sigma_arcsec, out: Path, timeout_s: float, env):
    cmd = [sys.executable, "-m", "dockpose", "wmps", "solve"]
    cmd += ["--network", str(paths["network.yaml"]), "--body", str(paths["body.yaml"])]
    cmd += ["--events", str(paths["events.csv"]), "--out", str(out), "--sync", mode]
    cmd += ["--start", f"{window[0]:.6f}", "--end", f"{window[1]:.6f}"]
    if sigma_arcsec is not None:
        cmd += ["--angle-sigma-arcsec", f"{sigma_arcsec:.6f}"]
    c0, w0 = child_cpu(), time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        return None, f"timeout (> {timeout_s:g} s)", child_cpu() - c0
    cpu = child_cpu() - c0
    del w0
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["?"])[-1].removeprefix("error: ")
        return None, "refused: " + last.replace(str(out.parent) + os.sep, "")[:160], cpu
    return out, proc.stdout.strip(), cpu


def startup_cpu(env) -> float:
    c0 = child_cpu()
    subprocess.run(
        [sys.executable, "-m", "dockpose", "wmps", "solve", "--help"],
        capture_output=True,
        env=env,
        check=True,
    )
    return child_cpu() - c0


@dataclass
class Row:
    case: str
    mode: str
    n_nodes: int = 0
    n_ok: int = 0
    pos_rmse: float = np.nan
    pos_worst: float = np.nan
    ang_rmse: float = np.nan
    sd_ratio: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    cover95: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    rejected: float = np.nan
    filtered: str = "-"
    suspects: str = ""
    ms_node: float = np.nan
    confident_wrong: int = 0
    message: str = ""
    statuses: str = ""


def score(case, mode, paths, out, msg, cpu, start_cpu) -> Row:
    row = Row(case.name, mode, message=msg)
    if out is None:
        return row
    m = re.search(r"hits removed by the filter (\d+)/(\d+)", msg)
    if m:
        row.filtered = f"{m.group(1)}/{m.group(2)}"
    m = re.search(r"suspect pairs: ([^;]*)", msg)
    if m:
        row.suspects = m.group(1).strip()
    poses = read_poses(out)
    ref_t, ref_xyz, ref_euler = read_reference(paths["truth.csv"])
    truth = PoseSeries.from_xyz_euler_deg(ref_t, np.column_stack([ref_xyz, ref_euler]))
    ok = poses.ok
    row.n_nodes, row.n_ok = len(poses), int(ok.sum())
    row.ms_node = 1e3 * max(cpu - start_cpu, 0.0) / max(len(poses), 1)
    vals, counts = np.unique(np.asarray(poses.status, dtype=object), return_counts=True)
    row.statuses = ", ".join(f"{v} {c}" for v, c in zip(vals, counts, strict=True))
    rej = [k for k in poses.extra if "reject" in k]
    if rej:
        row.rejected = float(np.nansum(np.asarray(poses.extra[rej[0]], dtype=float)))
    if not ok.any():
        return row
    err = pose_errors(poses.times_s, poses.xyz_euler_deg, ok, truth)
    e = np.concatenate([err.d_xyz_mm, err.d_rxryrz_deg], axis=1)
    d = np.linalg.norm(err.d_xyz_mm, axis=1)
    row.pos_rmse = float(np.sqrt(np.mean(d**2)))
    row.pos_worst = float(d.max())
    row.ang_rmse = float(np.sqrt(np.mean(np.sum(err.d_rxryrz_deg**2, axis=1))))
    if all(c in poses.extra for c in SD_COLUMNS):
        sd = np.column_stack([np.asarray(poses.extra[c], float) for c in SD_COLUMNS])[err.index]
        with np.errstate(invalid="ignore", divide="ignore"):
            row.sd_ratio = np.sqrt(np.mean(e**2, axis=0)) / np.sqrt(np.nanmean(sd**2, axis=0))
            z = np.abs(e) / sd
            row.cover95 = np.mean(z <= 1.96, axis=0)
            row.confident_wrong = int(np.sum(np.any(~(z <= 5.0), axis=1)))
    return row


def fmt6(a, digits=2) -> str:
    return "/".join("-" if not np.isfinite(v) else f"{v:.{digits}f}" for v in a)


def print_table(rows: list[Row], static: dict[str, float]) -> str:
    head = (
        "| case | mode | solved | pos RMSE mm | worst mm | x static | ang RMSE deg "
        "| sd ratio x/y/z/rx/ry/rz | 95 % cover x/y/z/rx/ry/rz | rejected | hits filtered "
        "| ms/node | conf. wrong |"
    )
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        if r.n_nodes == 0:
            lines.append(f"| {r.case} | {r.mode} | {r.message} |" + " |" * 10)
            continue
        ratio = r.pos_rmse / static.get(r.mode, np.nan)
        rej = "-" if not np.isfinite(r.rejected) else f"{r.rejected:.0f}"
        lines.append(
            f"| {r.case} | {r.mode} | {100 * r.n_ok / r.n_nodes:.0f} % | {r.pos_rmse:.3f} "
            f"| {r.pos_worst:.3f} | {ratio:.2f} | {r.ang_rmse:.4f} | {fmt6(r.sd_ratio)} "
            f"| {fmt6(r.cover95)} | {rej} | {r.filtered} | {r.ms_node:.0f} | {r.confident_wrong} |"
        )
    text = "\n".join(lines)
    print(text)
    return text


COST_CASES = ("clean-0.3", "spurious-20", "bias-5mrad", "tx-biased")
COST_MODES = ("none", "lagrange2", "motion")


def rejection_cost(network, agv, seconds: float, seed: int, modes=COST_MODES) -> None:
    """In process: CPU time per node with gross-error rejection on and off, and on / clean.

    The same hits through :func:`~dockpose.wmps.pipeline.measure_poses` with
    ``GateSettings()`` and ``GateSettings(reject=False)`` (best of 2), on the
    clean 0.3 m/s case and the faulty ones, so the cost of rejection (and of
    the consensus start where the cold start fails) is a ratio in one process.
    """
    from dockpose.wmps.angles import hits_from_events
    from dockpose.wmps.pipeline import MeasureSettings, measure_poses
    from dockpose.wmps.robust import GateSettings
    from dockpose.wmps.sync import node_times

    cases = {c.name: (i, c) for i, c in enumerate(build_cases())}
    print(f"# rejection cost: {seconds:g} s of 20 Hz nodes per case, in process, CPU ms per node")
    print("| case | mode | ok | ms/node rejection on | off | on / off | on / clean on |")
    print("|---|---|---|---|---|---|---|")
    clean = {}
    for name in COST_CASES:
        i, case = cases[name]
        rng = np.random.default_rng([seed, i])
        t1 = seconds + 2 * MARGIN_S
        sim = simulate_events(network, agv, case.trajectory, 0.0, t1, case.noise, rng)
        events = (
            sim.events if case.fault is None else case.fault(sim.events, network, rng, 0, t1).events
        )
        hits = hits_from_events(events, network)
        nodes = node_times(MARGIN_S, t1 - MARGIN_S, 20.0)
        for mode in modes:
            ms = {}
            for label, gate in (("on", GateSettings()), ("off", GateSettings(reject=False))):
                st = MeasureSettings(mode=mode, gate=gate)
                best = np.inf
                for _ in range(2):
                    t0 = time.process_time()
                    est = measure_poses(hits, network, agv, nodes, st)
                    best = min(best, time.process_time() - t0)
                ms[label] = 1e3 * best / len(nodes)
                if label == "on":
                    share = est.ok.mean()
            if name == "clean-0.3":
                clean[mode] = ms["on"]
            print(
                f"| {name} | {mode} | {100 * share:.0f} % | {ms['on']:.2f} | {ms['off']:.2f} | "
                f"{ms['on'] / ms['off']:.2f} | {ms['on'] / clean[mode]:.2f} |",
                flush=True,
            )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="motion mode only, 1 s of nodes")
    ap.add_argument("--cases", default=None, help="comma-separated case names (default all)")
    ap.add_argument("--modes", default=None, help=f"comma-separated, of {','.join(MODES)}")
    ap.add_argument("--seconds", type=float, default=None, help="node span per case, s")
    ap.add_argument("--timeout", type=float, default=240.0, help="per solve, s")
    ap.add_argument("--seed", type=int, default=10)
    ap.add_argument("--keep", default=None, help="write the case files into this folder")
    ap.add_argument(
        "--src",
        default=None,
        help="source tree the solver command runs from (default: this checkout's src), "
        "e.g. an exported older revision for a before/after table",
    )
    ap.add_argument(
        "--cost",
        action="store_true",
        help="only the in-process rejection cost (on / off, on / clean) of a few cases",
    )
    args = ap.parse_args(argv)
    if args.cost:
        network = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
        agv = read_body(config_path("wmps/agv_accuracy_body.yaml"))
        rejection_cost(network, agv, args.seconds or 2.0, args.seed)
        return
    modes = args.modes.split(",") if args.modes else (["motion"] if args.quick else list(MODES))
    seconds = args.seconds or (1.0 if args.quick else 1.5)
    cases = build_cases()
    if args.cases:
        wanted = args.cases.split(",")
        unknown = set(wanted) - {c.name for c in cases}
        if unknown:
            raise SystemExit(f"unknown cases {sorted(unknown)}; known {[c.name for c in cases]}")
        keep = {c.name for c in cases if c.name in wanted or c.name == "static"}
    else:
        keep = {c.name for c in cases}
    network = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    agv = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    env = dict(os.environ)
    src = args.src or str(Path(__file__).resolve().parents[1] / "src")
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    start = startup_cpu(env)
    print(
        f"# bench_wmps_faults: seed {args.seed}, {seconds:g} s of 20 Hz nodes per case, "
        f"modes {','.join(modes)}; solver from {src}; command start-up {start:.2f} s CPU "
        "(subtracted)"
    )
    rows, static = [], {}
    tmp = tempfile.TemporaryDirectory()
    folder = Path(args.keep) if args.keep else Path(tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    warmed = False
    for i, case in enumerate(cases):  # seeds by position in the full list: a subset reproduces
        if case.name not in keep:
            continue
        rng = np.random.default_rng([args.seed, i])
        body = case.body or agv
        paths, window, injected = write_case(case, network, body, seconds, rng, folder)
        if not warmed:  # the first solve in a fresh tree compiles the kernels: not timed
            for mode in modes:
                run_solve(paths, mode, window, None, folder / "warm.csv", 3600.0, env)
            warmed = True
        extra = ""
        if injected is not None:
            extra = f" (+{injected.n_added} / -{injected.n_removed} / ~{injected.n_changed} rows)"
        print(f"## {case.name}: {case.note}{extra}", flush=True)
        for mode in modes:
            out = folder / f"{case.name}_{mode}_poses.csv"
            res, msg, cpu = run_solve(
                paths, mode, window, case.angle_sigma_arcsec, out, args.timeout, env
            )
            row = score(case, mode, paths, res, msg, cpu, start)
            sus = f"; suspect pairs: {row.suspects}" if row.suspects else ""
            print(f"   {mode}: {row.statuses or msg}{sus}", flush=True)
            rows.append(row)
            if case.name == "static":
                static[mode] = row.pos_rmse
    print()
    print_table(rows, static)
    tmp.cleanup()


if __name__ == "__main__":
    main()
