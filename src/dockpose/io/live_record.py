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
    def __init__(self, path: Path, schema, flush_rows: int = 20000, flush_s: float = 1.0):
        import pyarrow.parquet as pq

        self.schema = schema
        self.writer = pq.ParquetWriter(path, schema)
        self.rows: dict[str, list] = {f.name: [] for f in schema}
        self.n = 0
        self.flush_rows, self.flush_s = flush_rows, flush_s
        self.last_flush = time.monotonic()

    def extend(self, **cols) -> None:
        for k, v in cols.items():
            self.rows[k].extend(v)
        self.n += len(next(iter(cols.values())))
        if self.n >= self.flush_rows or time.monotonic() - self.last_flush > self.flush_s:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa

        if self.n:
            self.writer.write_table(pa.Table.from_pydict(self.rows, schema=self.schema))
            self.rows = {k: [] for k in self.rows}
            self.n = 0
        self.last_flush = time.monotonic()

    def close(self) -> None:
        self.flush()
        self.writer.close()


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
        )
        fields = [("stream", s), ("seq", i8), ("kind", s), ("t_valid_s", f8)]
        fields += [("t_published_s", f8), ("status", s)]
        fields += [(c, f8) for c in POSE_COLUMNS] + [("cov", pa.list_(f8))]
        fields += [("n_used", i8), ("n_rejected", i8), ("residual", f8), ("n_input_gaps", i8)]
        fields += [("latency_s", f8), ("input_index", i8)]
        self.messages = _TableWriter(self.folder / MESSAGES_FILE, pa.schema(fields))

    def datagram(self, index: int, arrival_s: float, dg, tag: str) -> None:
        """Record one accepted datagram (:class:`~dockpose.stream.datagrams.EventDatagram`)."""
        from dockpose.wmps.observations import KIND_NAMES

        n = len(dg)
        if n == 0:
            return
        self.inputs.extend(
            input_index=[index] * n,
            arrival_s=[arrival_s] * n,
            sender=[dg.sender_id] * n,
            session=[dg.session] * n,
            seq=[dg.seq] * n,
            tag=[tag] * n,
            time_s=dg.times_s.tolist(),
            receiver=list(dg.receiver),
            transmitter=list(dg.transmitter),
            kind=[KIND_NAMES[k] for k in dg.kind],
        )

    def message(self, msg, input_index: int) -> None:
        """Record one published :class:`~dockpose.stream.messages.PoseMessage`."""
        vals = [np.nan] * 10
        if msg.t_mm is not None:
            vals = [*msg.t_mm, *msg.euler_deg, *msg.quat_wxyz]
        q = msg.quality
        self.messages.extend(
            stream=[msg.stream],
            seq=[msg.seq],
            kind=[msg.kind],
            t_valid_s=[msg.t_valid_s],
            t_published_s=[msg.t_published_s],
            status=[str(msg.status)],
            **{c: [float(v)] for c, v in zip(POSE_COLUMNS, vals, strict=True)},
            cov=[list(msg.cov) if msg.cov is not None else None],
            n_used=[q.n_used],
            n_rejected=[q.n_rejected],
            residual=[q.residual],
            n_input_gaps=[q.n_input_gaps],
            latency_s=[msg.latency_s],
            input_index=[input_index],
        )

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
