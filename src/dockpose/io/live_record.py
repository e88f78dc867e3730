"""Recording of a live run (Parquet): the raw input in arrival order and every published message.

A recording folder holds

``input.parquet``
    One row per event received, in arrival order: ``input_index`` (the
    datagram's position in the feed, from 0), ``arrival_s`` (wall clock),
    ``sender``, ``session``, ``seq``, ``tag`` (``new``, ``reordered``,
    ``restart``), then the events file's own columns ``time_s, receiver,
    transmitter, kind`` (spec names and values).
``messages.parquet``
    One row per published message: ``stream, seq, kind, t_valid_s,
    t_published_s, status``, the pose columns of the poses file
    (``x_mm .. rz_deg``) and ``qw qx qy qz``, ``cov`` (36 floats, row-major,
    ``x y z mm, rx ry rz deg``), ``n_used, n_rejected, residual,
    n_input_gaps, latency_s`` and ``input_index`` (datagrams fed when the
    message was made).
``session.yaml`` with the network and body files beside it
    What is needed to solve the input again (:func:`read_recording`).

Files are written in row groups while the run goes on, so a recording is
usable up to its last flush even if the process is killed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dockpose.errors import InputError
from dockpose.io.common import dump_yaml, load_yaml

INPUT_FILE = "input.parquet"
MESSAGES_FILE = "messages.parquet"
SESSION_FILE = "session.yaml"
POSE_COLUMNS = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg", "qw", "qx", "qy", "qz")


class _TableWriter:
    """Rows kept as the items they come from and turned into columns once per row group
    (``build(items) -> {column: values}``): per datagram or message only an append."""

    def __init__(self, path: Path, schema, build, flush_rows: int = 20000, flush_s: float = 1.0):
        import pyarrow.parquet as pq

        self.schema = schema
        self.writer = pq.ParquetWriter(path, schema)
        self.build = build
        self.items: list = []
        self.n = 0
        self.flush_rows, self.flush_s = flush_rows, flush_s
        self.last_flush = time.monotonic()

    def add(self, item, n_rows: int) -> None:
        self.items.append(item)
        self.n += n_rows
        if self.n >= self.flush_rows or time.monotonic() - self.last_flush > self.flush_s:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa

        if self.n:
            cols = self.build(self.items)
            self.writer.write_table(pa.Table.from_pydict(cols, schema=self.schema))
            self.items = []
            self.n = 0
        self.last_flush = time.monotonic()

    def close(self) -> None:
        self.flush()
        self.writer.close()


def _input_columns(items) -> dict:
    """Columns of ``input.parquet`` from ``(index, arrival_s, tag, datagram)`` items."""
    from dockpose.wmps.observations import KIND_NAMES

    counts = [len(dg) for *_, dg in items]
    dgs = [dg for *_, dg in items]
    kinds = np.concatenate([dg.kind for dg in dgs]).astype(np.int64)
    return {
        "input_index": np.repeat(np.array([it[0] for it in items], np.int64), counts),
        "arrival_s": np.repeat(np.array([it[1] for it in items], float), counts),
        "sender": np.repeat(np.array([dg.sender_id for dg in dgs], np.int64), counts),
        "session": np.repeat(np.array([dg.session for dg in dgs], np.int64), counts),
        "seq": np.repeat(np.array([dg.seq for dg in dgs], np.int64), counts),
        "tag": np.repeat(np.array([it[2] for it in items], object), counts),
        "time_s": np.concatenate([dg.times_s for dg in dgs]),
        "receiver": np.concatenate([_ids(dg)[dg.receiver_code] for dg in dgs]),
        "transmitter": np.concatenate([_ids(dg)[dg.transmitter_code] for dg in dgs]),
        "kind": np.array(KIND_NAMES, object)[kinds],
    }


def _ids(dg) -> np.ndarray:
    out = np.empty(len(dg.ids), object)
    out[:] = dg.ids
    return out


def _message_columns(items) -> dict:
    """Columns of ``messages.parquet`` from ``(message, input_index)`` items."""
    msgs = [m for m, _ in items]
    pose = np.full((len(msgs), len(POSE_COLUMNS)), np.nan)
    for k, m in enumerate(msgs):
        if m.t_mm is not None:
            pose[k] = [*m.t_mm, *m.euler_deg, *m.quat_wxyz]
    cols = {
        "stream": [m.stream for m in msgs],
        "seq": [m.seq for m in msgs],
        "kind": [m.kind for m in msgs],
        "t_valid_s": [m.t_valid_s for m in msgs],
        "t_published_s": [m.t_published_s for m in msgs],
        "status": [str(m.status) for m in msgs],
    }
    cols.update({c: pose[:, j] for j, c in enumerate(POSE_COLUMNS)})
    cols["cov"] = [list(m.cov) if m.cov is not None else None for m in msgs]
    cols["n_used"] = [m.quality.n_used for m in msgs]
    cols["n_rejected"] = [m.quality.n_rejected for m in msgs]
    cols["residual"] = [m.quality.residual for m in msgs]
    cols["n_input_gaps"] = [m.quality.n_input_gaps for m in msgs]
    cols["latency_s"] = [m.latency_s for m in msgs]
    cols["input_index"] = [i for _, i in items]
    return cols


class LiveRecorder:
    """Writes a recording folder (module docstring) while a live run goes on.

    Parameters
    ----------
    folder : path
    network_path : path
    body_paths : dict of str -> path
        Stream id -> body file.
    settings : dict
        ``rate_hz, mode, latency_s, guard_s`` (plain values).
    """

    def __init__(self, folder, network_path, body_paths: dict, settings: dict):
        import shutil

        import pyarrow as pa

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(network_path, self.folder / "network.yaml")
        bodies = {}
        for name, p in body_paths.items():
            shutil.copyfile(p, self.folder / f"body_{name}.yaml")
            bodies[name] = f"body_{name}.yaml"
        doc = {"version": 1, "network": "network.yaml", "bodies": bodies}
        doc.update(
            {k: (float(v) if isinstance(v, int | float) else v) for k, v in settings.items()}
        )
        dump_yaml(self.folder / SESSION_FILE, doc)
        s, f8, i8 = pa.string(), pa.float64(), pa.int64()
        self.inputs = _TableWriter(
            self.folder / INPUT_FILE,
            pa.schema(
                [
                    ("input_index", i8),
                    ("arrival_s", f8),
                    ("sender", i8),
                    ("session", i8),
                    ("seq", i8),
                    ("tag", s),
                    ("time_s", f8),
                    ("receiver", s),
                    ("transmitter", s),
                    ("kind", s),
                ]
            ),
            _input_columns,
        )
        fields = [("stream", s), ("seq", i8), ("kind", s), ("t_valid_s", f8)]
        fields += [("t_published_s", f8), ("status", s)]
        fields += [(c, f8) for c in POSE_COLUMNS] + [("cov", pa.list_(f8))]
        fields += [("n_used", i8), ("n_rejected", i8), ("residual", f8), ("n_input_gaps", i8)]
        fields += [("latency_s", f8), ("input_index", i8)]
        self.messages = _TableWriter(
            self.folder / MESSAGES_FILE, pa.schema(fields), _message_columns
        )

    def datagram(self, index: int, arrival_s: float, dg, tag: str) -> None:
        """Record one accepted datagram (:class:`~dockpose.stream.datagrams.EventDatagram`)."""
        if len(dg):
            self.inputs.add((index, float(arrival_s), tag, dg), len(dg))

    def message(self, msg, input_index: int) -> None:
        """Record one published :class:`~dockpose.stream.messages.PoseMessage`."""
        self.messages.add((msg, input_index), 1)

    def close(self) -> None:
        self.inputs.close()
        self.messages.close()


@dataclass
class Recording:
    """A recording folder read back.

    Attributes
    ----------
    network_path : Path
    body_paths : dict of str -> Path
    settings : dict
    inputs : pyarrow.Table
        ``input.parquet``.
    messages : pyarrow.Table
        ``messages.parquet``.
    """

    network_path: Path
    body_paths: dict
    settings: dict
    inputs: object
    messages: object


def read_recording(folder) -> Recording:
    """Read a recording folder written by :class:`LiveRecorder`."""
    import pyarrow.parquet as pq

    folder = Path(folder)
    path = folder / SESSION_FILE
    if not path.is_file():
        raise InputError("not a live recording (no session.yaml)", source=str(folder))
    doc = load_yaml(path)
    try:
        net = folder / doc["network"]
        bodies = {name: folder / p for name, p in doc["bodies"].items()}
        settings = {k: doc[k] for k in ("rate_hz", "mode", "latency_s", "guard_s")}
    except (KeyError, TypeError) as exc:
        raise InputError(f"missing key {exc}", source=str(path)) from None
    return Recording(
        net,
        bodies,
        settings,
        pq.read_table(folder / INPUT_FILE),
        pq.read_table(folder / MESSAGES_FILE),
    )
