"""wMPS files (the wMPS data spec; see docs/formats.md): network and body YAML, events.

The truth and poses CSV files are shared by both chains and live in
:mod:`dockpose.io.poses_csv`.

Every reader checks its input completely and raises a one-line
:class:`dockpose.errors.InputError` naming the file and the line (CSV, header is
line 1; Parquet: data row, first is row 1) or the key (YAML path, e.g.
``transmitters[2].position``).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

import numpy as np

from dockpose.errors import InputError
from dockpose.io.common import (
    MAX_ABS_MM,
    MAX_ABS_TIME_S,
    as_float,
    as_float_array,
    as_id,
    as_rotation,
    check_utf8,
    dump_yaml,
    get_key,
    load_yaml,
    read_yaml_with,
    require_list,
    require_mapping,
    short_text,
    writing,
)
from dockpose.wmps.body import Body
from dockpose.wmps.network import Network
from dockpose.wmps.noise import ARCSEC_RAD
from dockpose.wmps.observations import KIND_NAMES, EventTable
from dockpose.wmps.transmitter import CoverageModel, MountKind, Transmitter

__all__ = [
    "EVENT_COLUMNS",
    "ReadReport",
    "read_body",
    "read_events",
    "read_network",
    "read_network_sigmas",
    "write_body",
    "write_events",
    "write_network",
]

EVENT_COLUMNS = ("time_s", "receiver", "transmitter", "kind")
# coverage keys in the file (degrees, mm) -> CoverageModel fields (radians, mm)
_COVERAGE_DEG = {
    "cone_half_angle_deg": "cone_half_angle_rad",
    "blind_half_angle_deg": "blind_half_angle_rad",
    "elev_min_deg": "elev_min_rad",
    "elev_max_deg": "elev_max_rad",
}
_COVERAGE_PLAIN = ("range_min_mm", "range_max_mm", "axis_sign")


# --------------------------------------------------------------------------- network


_MOUNT_KINDS = tuple(m.value for m in MountKind)


def _position_mm(entry, source, prefix, who) -> np.ndarray:
    """The entry's ``position`` key: 3 numbers, mm, within the lab's range."""
    raw = get_key(entry, "position", source, prefix, who)
    return as_float_array(raw, (3,), source, f"{prefix}.position", who, max_abs=MAX_ABS_MM)


def _read_coverage(raw, kind, source, key, who) -> CoverageModel:
    cov = require_mapping(raw, source, key, f"{who}: coverage")
    cov_kind = cov.get("kind", kind)
    if cov_kind is not None and cov_kind not in _MOUNT_KINDS:
        raise InputError(
            f"{who}: coverage kind must be 'roof' or 'floor', got {short_text(cov_kind)}",
            source=source,
            key=f"{key}.kind",
        )
    model = CoverageModel.default_for(kind)
    changes = {"kind": cov_kind or model.kind}
    for name, attr in _COVERAGE_DEG.items():
        if name in cov:
            deg = as_float(cov[name], source, f"{key}.{name}", who)
            changes[attr] = math.radians(deg)
    for name in _COVERAGE_PLAIN:
        if name in cov:
            changes[name] = as_float(
                cov[name], source, f"{key}.{name}", who, allow_inf=(name == "range_max_mm")
            )
    if "axis_sign" in changes and changes["axis_sign"] not in (1.0, -1.0):
        raise InputError(f"{who}: axis_sign must be 1 or -1", source=source, key=f"{key}.axis_sign")
    return dataclasses.replace(model, **changes)


def _read_transmitter(raw, k: int, source: str) -> tuple[Transmitter, np.ndarray | None]:
    prefix = f"transmitters[{k}]"
    raw = require_mapping(raw, source, prefix, f"transmitter #{k + 1}")
    who = f"transmitter #{k + 1}"
    tid = as_id(get_key(raw, "id", source, prefix, who), source, f"{prefix}.id", who)
    who = f"transmitter '{tid}'"
    speed = as_float(
        get_key(raw, "speed_rev_s", source, prefix, who), source, f"{prefix}.speed_rev_s", who
    )
    if speed <= 0:
        raise InputError(
            f"{who}: speed_rev_s must be > 0, got {speed}",
            source=source,
            key=f"{prefix}.speed_rev_s",
        )
    # (a, b, c) any scale, d in mm: both within a lab's range
    raw_planes = get_key(raw, "planes", source, prefix, who)
    planes = as_float_array(raw_planes, (2, 4), source, f"{prefix}.planes", who, max_abs=MAX_ABS_MM)
    norms = np.linalg.norm(planes[:, :3], axis=1)
    for i in range(2):
        if norms[i] < 1e-12:
            raise InputError(
                f"{who}: plane {i + 1} has a zero normal",
                source=source,
                key=f"{prefix}.planes[{i}]",
            )
    R = as_rotation(
        get_key(raw, "rotation", source, prefix, who), source, f"{prefix}.rotation", who
    )
    p = _position_mm(raw, source, prefix, who)
    kind = raw.get("kind")
    if kind is not None and kind not in _MOUNT_KINDS:
        raise InputError(
            f"{who}: kind must be 'roof' or 'floor', got {short_text(kind)}",
            source=source,
            key=f"{prefix}.kind",
        )
    if raw.get("coverage") is not None:
        coverage = _read_coverage(raw["coverage"], kind, source, f"{prefix}.coverage", who)
    else:
        coverage = None
    sigma = raw.get("sigma")
    t = Transmitter(
        id=tid,
        speed_rev_s=speed,
        planes_lcs=planes / norms[:, None],
        R_lcs2gcs=R,
        p_lcs_in_gcs_mm=p,
        kind=kind,
        coverage=coverage,
        angle_sigma_rad=_noise_key(
            raw, "angle_sigma_arcsec", ARCSEC_RAD, True, source, prefix, who
        ),
        sync_jitter_s=_noise_key(raw, "sync_jitter_ns", 1e-9, False, source, prefix, who),
    )
    return t, sigma


def _noise_key(raw, key, to_si, positive, source, prefix, who) -> float | None:
    """An optional noise-model key of a transmitter, in SI units (None when absent)."""
    if raw.get(key) is None:
        return None
    v = as_float(raw[key], source, f"{prefix}.{key}", who)
    if not (v > 0 if positive else v >= 0) or not math.isfinite(v):
        rule = "> 0" if positive else ">= 0"
        raise InputError(
            f"{who}: {key} must be {rule}, got {v}", source=source, key=f"{prefix}.{key}"
        )
    return v * to_si


def read_network(path) -> Network:
    """Read a network file (YAML, spec "network file").

    Plane normals are normalised on read; rotations follow the one rule of
    :func:`dockpose.io.common.as_rotation`; positions are within a lab's range;
    ``kind`` (roof|floor) and ``coverage`` are optional, and so is the noise
    model of a transmitter (``angle_sigma_arcsec`` > 0, ``sync_jitter_ns`` >= 0:
    :class:`dockpose.wmps.noise.MeasurementNoise`); unknown keys (e.g. the
    ``sigma`` block of :func:`write_network`) are ignored.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Network
        Transmitters in file order; ``R_lcs2gcs`` maps LCS into GCS, positions mm.

    Raises
    ------
    InputError
        Naming the file, the line and the key (the line of the key, or of its
        nearest parent when the key is missing; the line for YAML syntax errors).
    """
    return read_yaml_with(path, _network_from_doc)


def _network_from_doc(doc, source: str) -> Network:
    doc = require_mapping(doc, source, "transmitters", "network file")
    raw = require_list(
        get_key(doc, "transmitters", source, "", "network file"),
        source,
        "transmitters",
        "transmitters",
    )
    transmitters = []
    seen: dict[str, int] = {}
    for k, entry in enumerate(raw):
        t, _ = _read_transmitter(entry, k, source)
        if t.id in seen:
            raise InputError(
                f"duplicate transmitter id '{t.id}' (also transmitters[{seen[t.id]}])",
                source=source,
                key=f"transmitters[{k}].id",
            )
        seen[t.id] = k
        transmitters.append(t)
    return Network(transmitters)


def read_network_sigmas(path) -> dict:
    """The optional ``sigma`` blocks of a network file, ``{transmitter_id: mapping}``.

    :func:`read_network` ignores them; this returns what :func:`write_network`
    stored (lists of numbers stay lists).  Transmitters without one are absent.
    """
    network = read_network(path)  # full validation first
    doc = load_yaml(path)
    out = {}
    for t, entry in zip(network, doc["transmitters"], strict=True):
        if entry.get("sigma") is not None:
            out[t.id] = entry["sigma"]
    return out


def _floats(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def write_network(path, network: Network, sigmas: dict | None = None) -> None:
    """Write a network file (YAML) that :func:`read_network` reads back exactly.

    Parameters
    ----------
    path : str or Path
    network : Network
    sigmas : dict, optional
        ``{transmitter_id: mapping}`` of uncertainty figures (e.g.
        ``{"position_mm": [..], "rotation_deg": [..]}``), written under an extra
        key ``sigma`` that readers ignore.  Numpy values are turned into lists.
    """
    out = []
    for t in network:
        entry = {
            "id": t.id,
            "speed_rev_s": float(t.speed_rev_s),
            "planes": _floats(t.planes_lcs),
            "rotation": _floats(t.R_lcs2gcs),
            "position": _floats(t.p_lcs_in_gcs_mm),
        }
        if t.kind is not None:
            entry["kind"] = t.kind
        if t.angle_sigma_rad is not None:
            entry["angle_sigma_arcsec"] = float(t.angle_sigma_rad / ARCSEC_RAD)
        if t.sync_jitter_s is not None:
            entry["sync_jitter_ns"] = float(t.sync_jitter_s * 1e9)
        if t.coverage != CoverageModel.default_for(t.kind):
            c = t.coverage
            cov = {name: math.degrees(getattr(c, attr)) for name, attr in _COVERAGE_DEG.items()}
            cov.update({name: float(getattr(c, name)) for name in _COVERAGE_PLAIN})
            if c.kind != CoverageModel.default_for(t.kind).kind:
                cov["kind"] = c.kind
            entry["coverage"] = cov
        if sigmas and t.id in sigmas:
            entry["sigma"] = _plain(sigmas[t.id])
        out.append(entry)
    dump_yaml(path, {"transmitters": out})


def _plain(value):
    """YAML-safe copy of a value (numpy arrays/scalars -> lists/floats)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


# --------------------------------------------------------------------------- body


def read_body(path) -> Body:
    """Read a body file (YAML, spec "body file").

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Body
        Receivers in file order, positions in the BCS, mm; ``sigma_bcs_mm``
        (shape (M, 3), mm) when every receiver has a ``sigma`` entry, else None.

    Raises
    ------
    InputError
        Naming the file and the key.
    """
    return read_yaml_with(path, _body_from_doc)


def _body_from_doc(doc, source: str) -> Body:
    doc = require_mapping(doc, source, "receivers", "body file")
    raw = require_list(
        get_key(doc, "receivers", source, "", "body file"), source, "receivers", "receivers"
    )
    ids, pos, sig = [], [], []
    seen: dict[str, int] = {}
    for k, entry in enumerate(raw):
        prefix = f"receivers[{k}]"
        who = f"receiver #{k + 1}"
        entry = require_mapping(entry, source, prefix, who)
        rid = as_id(get_key(entry, "id", source, prefix, who), source, f"{prefix}.id", who)
        who = f"receiver '{rid}'"
        if rid in seen:
            raise InputError(
                f"duplicate receiver id '{rid}' (also receivers[{seen[rid]}])",
                source=source,
                key=f"{prefix}.id",
            )
        seen[rid] = k
        p = _position_mm(entry, source, prefix, who)
        s = entry.get("sigma")
        if s is not None:
            s = as_float_array(s, (3,), source, f"{prefix}.sigma", who)
            if np.any(s < 0):
                raise InputError(f"{who}: sigma must be >= 0", source=source, key=f"{prefix}.sigma")
        ids.append(rid)
        pos.append(p)
        sig.append(s)
    have = [s is not None for s in sig]
    if any(have) and not all(have):
        k = have.index(False)
        raise InputError(
            f"receiver '{ids[k]}': missing key 'sigma' (other receivers have one)",
            source=source,
            key=f"receivers[{k}].sigma",
        )
    sigma = np.array(sig) if all(have) else None
    return Body(ids, np.array(pos), sigma)


def write_body(path, body: Body) -> None:
    """Write a body file (YAML) that :func:`read_body` reads back exactly.

    ``sigma`` (3 numbers, mm) is written per receiver when ``body.sigma_bcs_mm``
    is set.
    """
    out = []
    for k, rid in enumerate(body.receiver_ids):
        entry = {"id": rid, "position": _floats(body.positions_bcs_mm[k])}
        if body.sigma_bcs_mm is not None:
            entry["sigma"] = _floats(body.sigma_bcs_mm[k])
        out.append(entry)
    dump_yaml(path, {"receivers": out})


# --------------------------------------------------------------------------- events


@dataclass
class ReadReport:
    """What :func:`read_events` read.

    Attributes
    ----------
    n_rows : int
        Data rows in the file (blank lines not counted).
    n_skipped : int
        Bad rows dropped (only with ``skip_bad_rows=True``; else 0).
    first_problems : list of str
        One-line messages for the first few skipped rows (file, line, reason).
    n_reordered : int
        Rows that were earlier than a row before them (within the reorder
        window) and were moved back into time order.
    """

    n_rows: int = 0
    n_skipped: int = 0
    first_problems: list[str] = field(default_factory=list)
    n_reordered: int = 0


MAX_PROBLEMS = 20
#: Largest row disorder (s) the events reader restores instead of refusing (spec: a
#: logger may write rows out of order by up to a couple of milliseconds).
REORDER_WINDOW_S = 2e-3


class RowProblem(IntEnum):
    """Why a row of an events file is bad (stored per row as an int8 code)."""

    NONE = 0  #: a good row
    TIME = 1  #: time_s missing, not a number, or beyond MAX_ABS_TIME_S
    RECEIVER = 2  #: receiver id not in the body file
    TRANSMITTER = 3  #: transmitter id not in the network file
    KIND = 4  #: kind other than sync, plane1, plane2
    BACKWARDS = 5  #: time earlier than the row before (the first such row stops the reader)
    OUT_OF_ORDER = 6  #: dropped to restore time order (with skip_bad_rows)


def _codes_of(column, ids: tuple[str, ...]) -> np.ndarray:
    """Index in ``ids`` of each value of an arrow string/dictionary column; -1 if absent."""
    import pyarrow as pa
    import pyarrow.compute as pc

    value_set = pa.array(list(ids), type=pa.string())
    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    out = []
    for chunk in chunks:
        if pa.types.is_dictionary(chunk.type):
            dictionary = chunk.dictionary
            if not pa.types.is_string(dictionary.type):
                dictionary = pc.cast(dictionary, pa.string())
            dict_codes = pc.index_in(pc.utf8_trim_whitespace(dictionary), value_set=value_set)
            dict_codes = dict_codes.fill_null(-1).to_numpy(zero_copy_only=False)
            dict_codes = np.asarray(dict_codes, dtype=np.int64)
            if chunk.indices.null_count == 0 and len(dict_codes):
                codes = dict_codes[chunk.indices.to_numpy()]
            else:
                idx = chunk.indices.fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int64)
                codes = np.where(
                    idx >= 0, dict_codes[np.maximum(idx, 0)] if len(dict_codes) else -1, -1
                )
        else:
            if not pa.types.is_string(chunk.type) and not pa.types.is_large_string(chunk.type):
                chunk = pc.cast(chunk, pa.string())
            codes = pc.index_in(pc.utf8_trim_whitespace(chunk), value_set=value_set)
            codes = codes.fill_null(-1).to_numpy(zero_copy_only=False)
        out.append(np.asarray(codes, dtype=np.int64))
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


_FLOAT_RE = r"^[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?$"


def _to_float(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _strings_of(column) -> list[str]:
    return [("" if v is None else str(v)) for v in column.to_pylist()]


def _times_of(column) -> tuple[np.ndarray, np.ndarray]:
    """Float times and a bool mask of the rows whose time is missing/non-numeric/non-finite."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if pa.types.is_floating(column.type) or pa.types.is_integer(column.type):
        t = pc.cast(column, pa.float64()).fill_null(np.nan).to_numpy()
        t = np.asarray(t, dtype=np.float64)
        return t, ~(np.abs(t) <= MAX_ABS_TIME_S)
    column = pc.utf8_trim_whitespace(column)
    try:
        t = pc.cast(column, pa.float64())
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        # only when something is bad: blank out the values that are not plain decimal
        # numbers (vectorised regex), then convert the rest
        looks_numeric = pc.match_substring_regex(column, _FLOAT_RE)
        column = pc.if_else(looks_numeric, column, pa.scalar(None, type=pa.string()))
        try:
            t = pc.cast(column, pa.float64())
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):  # e.g. out of range
            t = pa.array([_to_float(v) for v in column.to_pylist()], type=pa.float64())
    t = np.asarray(t.fill_null(np.nan).to_numpy(), dtype=np.float64)
    return t, ~(np.abs(t) <= MAX_ABS_TIME_S)


def _longest_in_order(values: list[float]) -> list[int]:
    """Indices of a longest non-decreasing subsequence of ``values`` (patience sort)."""
    tails: list[float] = []  # smallest tail value of an in-order run of each length
    tail_idx: list[int] = []
    parent = [-1] * len(values)
    for i, v in enumerate(values):
        k = bisect.bisect_right(tails, v)
        if k == len(tails):
            tails.append(v)
            tail_idx.append(i)
        else:
            tails[k] = v
            tail_idx[k] = i
        parent[i] = tail_idx[k - 1] if k > 0 else -1
    out = []
    i = tail_idx[-1] if tail_idx else -1
    while i >= 0:
        out.append(i)
        i = parent[i]
    return out[::-1]


def _order_bad(t: np.ndarray) -> np.ndarray:
    """Fewest rows to drop so that the rest are in time order, as a bool mask.

    A row not earlier than any row before it and not later than any row after it
    (an "anchor") is in every such choice; between anchors the rows within the
    anchors' times are reduced to a longest non-decreasing run, the others dropped.
    """
    n = len(t)
    bad = np.zeros(n, dtype=bool)
    if n < 2 or np.all(np.diff(t) >= 0):
        return bad
    pre = np.concatenate([[-np.inf], np.maximum.accumulate(t)[:-1]])
    suf = np.concatenate([np.minimum.accumulate(t[::-1])[::-1][1:], [np.inf]])
    anchor = (t >= pre) & (t <= suf)
    loose = np.flatnonzero(~anchor)
    # runs of consecutive non-anchor rows
    starts = loose[np.concatenate([[True], np.diff(loose) > 1])]
    ends = loose[np.concatenate([np.diff(loose) > 1, [True]])]
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        lo = t[a - 1] if a > 0 else -np.inf
        hi = t[b + 1] if b + 1 < n else np.inf
        idx = np.arange(a, b + 1)
        seg = t[idx]
        inside = (seg >= lo) & (seg <= hi)
        bad[idx[~inside]] = True
        cand = idx[inside]
        # run backwards on the negated times: among equally long choices this keeps
        # the earlier rows, so a row that goes back in time is the one dropped
        m = len(cand)
        keep = {m - 1 - k for k in _longest_in_order((-t[cand][::-1]).tolist())}
        bad[cand[[k for k in range(len(cand)) if k not in keep]]] = True
    return bad


def _behind(t: np.ndarray, window_s: float) -> np.ndarray:
    """Rows earlier than a row before them by more than ``window_s`` (bool, shape (n,))."""
    if len(t) < 2:
        return np.zeros(len(t), dtype=bool)
    prev_max = np.concatenate([[-np.inf], np.maximum.accumulate(t)[:-1]])
    return t < prev_max - window_s


def _first_order_break(t: np.ndarray, window_s: float = 0.0) -> int | None:
    idx = np.flatnonzero(_behind(t, window_s))
    return int(idx[0]) if len(idx) else None


def _disorder_bad(t: np.ndarray, window_s: float) -> np.ndarray:
    """Rows to drop so that the rest are in time order up to ``window_s``, as a bool mask.

    Sorting by time restores rows out of order by at most ``window_s``; a row
    whose time is more than ``window_s`` from the time its file position holds
    in that order (a spike forward, a row gone back in time) is dropped, the
    worst first (on a tie the row behind the rows before it), until none is
    left.  With ``window_s = 0`` this is :func:`_order_bad` (the fewest rows).
    """
    if window_s <= 0.0:
        return _order_bad(t)
    bad = np.zeros(len(t), dtype=bool)
    if not _behind(t, window_s).any():
        return bad
    for _ in range(10_000):
        idx = np.flatnonzero(~bad)
        tk = t[idx]
        d = np.abs(tk - np.sort(tk, kind="stable"))
        worst = float(d.max()) if len(d) else 0.0
        if worst <= window_s:
            break
        cand = np.flatnonzero(d == worst)
        late = cand[_behind(tk, window_s)[cand]]
        bad[idx[late[0] if len(late) else cand[0]]] = True
    idx = np.flatnonzero(~bad)
    bad[idx[_behind(t[idx], window_s)]] = True  # whatever is still out of place
    return bad


def _read_events_table(path: Path, source: str):
    """Arrow table of the four columns and the wrong-field-count rows ``[(line, msg)]``."""
    if not path.is_file():
        raise InputError("file not found", source=source)
    if path.suffix.lower() in (".parquet", ".pq"):
        return _read_parquet_events(path, source), [], None
    return _read_csv_events(path, source)


def _read_parquet_events(path: Path, source: str):
    """The four event columns of a Parquet file, with their types checked."""
    import pyarrow as pa
    import pyarrow.compute  # noqa: F401 (pa.compute)
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
        table.column_names  # noqa: B018 (decodes the names: may fail on a corrupt file)
        for name in EVENT_COLUMNS[1:]:
            if name in table.column_names:  # text must be valid UTF-8 (full check)
                table.column(name).validate(full=True)
    except (pa.ArrowException, OSError, UnicodeDecodeError, ValueError) as exc:
        first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(
            f"cannot read Parquet file: {short_text(first_line, 120)}", source=source
        ) from None
    missing = [c for c in EVENT_COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(f"missing column '{missing[0]}'", source=source, key=missing[0])
    table = table.select(list(EVENT_COLUMNS))
    for name in EVENT_COLUMNS:
        typ = table.schema.field(name).type
        if pa.types.is_dictionary(typ):
            typ = typ.value_type
        textual = pa.types.is_string(typ) or pa.types.is_large_string(typ)
        numeric = pa.types.is_floating(typ) or pa.types.is_integer(typ)
        if not (textual or (name == "time_s" and numeric)):
            want = "numbers or text" if name == "time_s" else "text"
            raise InputError(
                f"column '{name}' has type {typ}, expected {want}", source=source, key=name
            )
    return table


def _read_csv_events(path: Path, source: str):
    """The four event columns of a CSV file and the rows its parser dropped."""
    import pyarrow as pa

    check_utf8(path)
    with open(path, "rb") as fh:
        head = fh.read(65536)
    if not head.strip():
        raise InputError("empty events file (no header)", source=source, line=1)
    try:
        first = head.splitlines()[0].decode("utf-8").lstrip("\ufeff")
    except UnicodeDecodeError:
        raise InputError(
            "not a UTF-8 text file (bad bytes in the header)", source, line=1
        ) from None
    raw_names = first.split(",")
    names = [c.strip().strip('"') for c in raw_names]
    missing = [c for c in EVENT_COLUMNS if c not in names]
    if missing:
        raise InputError(
            f"missing column '{missing[0]}' in header {short_text(first.strip(), 80)}",
            source=source,
            line=1,
            key=missing[0],
        )
    # the parser keys columns by their raw header text (spaces, quotes kept)
    raw_of = {n: r.strip("\r\n").lstrip("\ufeff") for n, r in zip(names, raw_names, strict=True)}
    raw_of = {n: (r[1:-1] if len(r) > 1 and r[0] == r[-1] == '"' else r) for n, r in raw_of.items()}
    column_types = {raw_of[c]: pa.string() for c in names}
    for c in EVENT_COLUMNS[1:]:
        column_types[raw_of[c]] = pa.dictionary(pa.int32(), pa.string())

    try:
        table, dropped = _parse_csv_events(path, column_types, raw_of, use_threads=True)
        if dropped:  # line numbers are only known without threads: parse again
            table, dropped = _parse_csv_events(path, column_types, raw_of, use_threads=False)
    except (pa.ArrowInvalid, pa.ArrowKeyError, UnicodeDecodeError) as exc:
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(
            f"cannot parse CSV: {short_text(first_line, 120)}", source=source
        ) from None
    table = table.rename_columns(list(EVENT_COLUMNS))
    return table, dropped, names


def _parse_csv_events(path, column_types, raw_of, use_threads: bool):
    """Parse the CSV with pyarrow; returns the table and the dropped rows ``[(line, msg)]``.

    A row with the wrong number of fields is dropped with a message; a
    whitespace-only line with None.
    """
    import pyarrow.csv as pcsv

    # rows the parser drops: (line, message); message None for whitespace-only lines
    dropped: list[tuple[int | None, str | None]] = []

    def on_invalid(row):
        text = row.text or ""
        msg = None
        if text.strip():
            msg = (
                f"wrong number of fields: {row.actual_columns} instead of "
                f"{row.expected_columns}: {text[:60]!r}"
            )
        dropped.append((row.number, msg))
        return "skip"

    table = pcsv.read_csv(
        path,
        read_options=pcsv.ReadOptions(use_threads=use_threads, block_size=1 << 24),
        parse_options=pcsv.ParseOptions(invalid_row_handler=on_invalid, ignore_empty_lines=False),
        convert_options=pcsv.ConvertOptions(
            column_types=column_types,
            include_columns=[raw_of[c] for c in EVENT_COLUMNS],
            strings_can_be_null=False,
            quoted_strings_can_be_null=False,
        ),
    )
    return table, dropped


class _RowLines:
    """Where a row of the parsed events table stands in the file, for messages.

    CSV: the 1-based physical line (header = line 1); rows are consecutive lines
    after the header except the wrong-field-count lines the parser dropped
    (``dropped_lines``).  Parquet: the 1-based data row number.
    """

    def __init__(self, is_parquet: bool, dropped_lines):
        self.is_parquet = is_parquet
        self.dropped = np.array(sorted(dropped_lines), dtype=np.int64)

    def csv_lines(self, rows) -> np.ndarray:
        """The CSV line of each table row, shape like ``rows``."""
        rows = np.asarray(rows, dtype=np.int64)
        line = rows + 2
        # shift by the number of dropped lines at or before each line (fixed point)
        for _ in range(len(self.dropped)):
            shifted = rows + 2 + np.searchsorted(self.dropped, line, side="right")
            if np.array_equal(shifted, line):
                break
            line = shifted
        return line

    def of(self, rows) -> list[int]:
        """The line (CSV) or row number (Parquet) of each table row."""
        rows = np.asarray(rows, dtype=np.int64)
        return (rows + 1 if self.is_parquet else self.csv_lines(rows)).tolist()

    def error(self, where: int, msg: str, source: str) -> InputError:
        """The one-line error for a problem at ``where``."""
        if self.is_parquet:
            return InputError(f"row {where}: {msg}", source=source)
        return InputError(msg, source=source, line=where)


def _blank_lines(path, table, candidates, lines: _RowLines) -> np.ndarray:
    """Which of the CSV rows ``candidates`` (no field parsed) are blank lines, not data.

    The parser keeps blank lines as all-empty rows (``ignore_empty_lines=False``);
    a row of empty fields such as ``,,,`` is a bad row, so the file is looked at.
    Returns a bool mask over the whole table.
    """
    blank = np.zeros(table.num_rows, dtype=bool)
    cand = np.asarray(candidates)
    if len(cand):
        tc = table.take(cand)
        allempty = np.ones(len(cand), dtype=bool)
        for c in EVENT_COLUMNS:
            vals = _strings_of(tc.column(c))
            allempty &= np.array([v.strip() == "" for v in vals], dtype=bool)
        cand = cand[allempty]
    if len(cand):
        wanted = dict(zip(lines.csv_lines(cand).tolist(), cand.tolist(), strict=True))
        last = max(wanted)
        with open(path, "rb") as fh:
            for line_no, raw in enumerate(fh, start=1):
                if line_no in wanted and not raw.strip():
                    blank[wanted[line_no]] = True
                if line_no >= last:
                    break
    return blank


class _RowCheck:
    """The :class:`RowProblem` of every row of a parsed events table, and its message."""

    def __init__(self, table, t, codes, bad_time, blank, skip_bad_rows, reorder_window_s):
        rcv, trm, knd = codes
        self.table, self.t, self.window_s = table, t, reorder_window_s
        reasons = np.zeros(table.num_rows, dtype=np.int8)
        reasons[(knd < 0)] = RowProblem.KIND
        reasons[(trm < 0)] = RowProblem.TRANSMITTER
        reasons[(rcv < 0)] = RowProblem.RECEIVER
        reasons[bad_time] = RowProblem.TIME
        reasons[blank] = RowProblem.NONE
        self.valid = (reasons == RowProblem.NONE) & ~blank
        vidx = np.flatnonzero(self.valid)
        if skip_bad_rows:
            reasons[vidx[_disorder_bad(t[vidx], reorder_window_s)]] = RowProblem.OUT_OF_ORDER
        else:
            k = _first_order_break(t[vidx], reorder_window_s)
            if k is not None:
                reasons[vidx[k]] = RowProblem.BACKWARDS
        self.reasons, self.vidx = reasons, vidx

    def bad_rows(self) -> np.ndarray:
        return np.flatnonzero(self.reasons != RowProblem.NONE)

    def kept_rows(self) -> np.ndarray:
        return np.flatnonzero(self.valid & (self.reasons == RowProblem.NONE))

    def _raw(self, column: str, row: int) -> str:
        return short_text(self.table.column(column).slice(row, 1).to_pylist()[0], 40)

    def message(self, row: int) -> str:
        """Why ``row`` is bad, in one line."""
        code, t = self.reasons[row], self.t
        if code == RowProblem.TIME:
            raw = self._raw("time_s", row)
            return f"time_s is not a finite number within {MAX_ABS_TIME_S:g} s: {raw}"
        if code == RowProblem.RECEIVER:
            return f"unknown receiver id {self._raw('receiver', row)} (not in the body file)"
        if code == RowProblem.TRANSMITTER:
            raw = self._raw("transmitter", row)
            return f"unknown transmitter id {raw} (not in the network file)"
        if code == RowProblem.KIND:
            raw = self._raw("kind", row)
            return f"unknown kind {raw} (expected sync, plane1 or plane2)"
        vidx = self.vidx
        earlier = vidx[(vidx < row) & (self.reasons[vidx] == RowProblem.NONE)]
        later = vidx[(vidx > row) & (self.reasons[vidx] == RowProblem.NONE)]
        if code == RowProblem.OUT_OF_ORDER:
            around = [f"{float(t[r[0]])!r} s" for r in (earlier[-1:], later[:1]) if len(r)]
            return (
                f"time {float(t[row])!r} s out of order between the rows kept around it "
                f"({' and '.join(around)}); rows must be in time order"
            )
        latest = float(np.max(t[earlier])) if len(earlier) else float("nan")
        return (
            f"time goes backwards: {float(t[row])!r} s after {latest!r} s, by "
            f"{latest - float(t[row]):.6g} s (rows must be in time order; disorder up to "
            f"{self.window_s:g} s is restored)"
        )


def read_events(
    path,
    network: Network,
    body: Body,
    skip_bad_rows: bool = False,
    reorder_window_s: float = REORDER_WINDOW_S,
) -> tuple[EventTable, ReadReport]:
    """Read an events file (``.csv`` with header, or ``.parquet``), spec "events file".

    Columns ``time_s, receiver, transmitter, kind`` (others ignored).  Bad rows
    are: non-numeric or non-finite time, a receiver id not in ``body``, a
    transmitter id not in ``network``, a kind other than sync/plane1/plane2, a
    wrong number of fields, a time earlier than a row before it by more than
    ``reorder_window_s``.  Rows out of order by less (a logger artefact the
    spec allows) are put back in time order and counted
    (``ReadReport.n_reordered``).  Blank lines are not data and are ignored.

    Parameters
    ----------
    path : str or Path
    network : Network
        Transmitter ids; ``EventTable.transmitter_index`` indexes ``network``.
    body : Body
        Receiver ids; ``EventTable.receiver_index`` indexes ``body``.
    skip_bad_rows : bool
        False (default): the first bad row raises an InputError naming the file
        and the 1-based line (header = line 1; Parquet: data row number).
        True: bad rows are dropped and counted in the report.
    reorder_window_s : float
        Largest disorder restored, s (default 2 ms; 0 refuses any row earlier
        than the one before it).

    Returns
    -------
    events : EventTable
        Times in s, in time order (ties in file order).
    report : ReadReport

    Raises
    ------
    InputError
        Bad row (unless skipped), missing column, empty file (no header or no rows).
    """
    path = Path(path)
    source = str(path)
    if not reorder_window_s >= 0:
        raise ValueError("read_events: reorder_window_s must be >= 0")
    table, dropped, _ = _read_events_table(path, source)
    is_parquet = path.suffix.lower() in (".parquet", ".pq")
    n = table.num_rows

    t, bad_time = _times_of(table.column("time_s"))
    rcv = _codes_of(table.column("receiver"), body.receiver_ids)
    trm = _codes_of(table.column("transmitter"), tuple(network.ids))
    knd = _codes_of(table.column("kind"), KIND_NAMES)
    lines = _RowLines(is_parquet, [ln for ln, _ in dropped])
    invalid = [(ln, msg) for ln, msg in dropped if msg is not None]
    blank = np.zeros(n, dtype=bool)
    if not is_parquet and np.any(bad_time):
        blank = _blank_lines(
            path, table, np.flatnonzero(bad_time & (rcv < 0) & (trm < 0) & (knd < 0)), lines
        )
    check = _RowCheck(table, t, (rcv, trm, knd), bad_time, blank, skip_bad_rows, reorder_window_s)
    bad_rows = check.bad_rows()
    n_rows = n - int(blank.sum()) + len(invalid)
    if n_rows == 0:
        what = "no rows" if is_parquet else "a header but no rows"
        raise InputError(f"events file has {what}", source=source)

    problems = list(invalid)
    if len(bad_rows):
        first_rows = bad_rows[: MAX_PROBLEMS + 1]
        problems += list(zip(lines.of(first_rows), map(check.message, first_rows), strict=True))
    problems.sort(key=lambda p: p[0])
    if problems and not skip_bad_rows:
        raise lines.error(*problems[0], source)

    keep = check.kept_rows()
    n_reordered = int(np.count_nonzero(_behind(t[keep], 0.0)))
    if n_reordered:
        keep = keep[np.argsort(t[keep], kind="stable")]
    report = ReadReport(
        n_rows=n_rows,
        n_skipped=int(len(bad_rows) + len(invalid)),
        first_problems=[str(lines.error(ln, msg, source)) for ln, msg in problems[:MAX_PROBLEMS]],
        n_reordered=n_reordered,
    )
    events = EventTable(
        t[keep],
        rcv[keep],
        trm[keep],
        knd[keep].astype(np.int8),
        body.receiver_ids,
        tuple(network.ids),
    )
    return events, report


def _time_strings(times_s: np.ndarray, decimals: int):
    """Arrow strings of ``times_s`` with exactly ``decimals`` decimals (vectorised)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    t = np.asarray(times_s, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise ValueError("write_events: times must be finite")
    neg = t < 0
    a = np.abs(t)
    ip = np.floor(a)
    scale = 10.0**decimals
    frac = np.rint((a - ip) * scale).astype(np.int64)
    ipi = ip.astype(np.int64)
    carry = frac >= int(scale)
    ipi[carry] += 1
    frac[carry] -= int(scale)
    whole = pc.cast(pa.array(ipi), pa.string())
    if np.any(neg):
        sign = pa.array(np.where(neg, "-", ""), type=pa.string())
        whole = pc.binary_join_element_wise(sign, whole, "")
    fr = pc.utf8_lpad(pc.cast(pa.array(frac), pa.string()), decimals, "0")
    return pc.binary_join_element_wise(whole, fr, ".")


def write_events(path, events: EventTable, decimals: int = 12) -> None:
    """Write an events file: CSV (``.csv``) or Parquet (``.parquet``) by extension.

    Parameters
    ----------
    path : str or Path
    events : EventTable
        Ids are written from ``events.receiver_ids`` / ``transmitter_ids``.
    decimals : int
        Decimals of ``time_s`` in CSV (>= 9, spec; default 12, i.e. 1 ps, so
        that noise-free data survive the file).  Parquet stores float64 exactly.
    """
    import pyarrow as pa

    path = Path(path)
    if decimals < 9:
        raise ValueError("write_events: the spec asks for at least 9 decimals of time")
    if len(events) > 1 and np.any(np.diff(events.times_s) < 0):
        raise ValueError("write_events: events must be in time order")
    for name, index, ids in (
        ("receiver", events.receiver_index, events.receiver_ids),
        ("transmitter", events.transmitter_index, events.transmitter_ids),
        ("kind", events.kind, KIND_NAMES),
    ):
        if len(index) and (index.min() < 0 or index.max() >= len(ids)):
            raise ValueError(f"write_events: {name} index outside 0..{len(ids) - 1}")
        bad = [i for i in ids if not i or any(ch in i for ch in ',"\n\r')]
        if bad:
            raise ValueError(f"write_events: {name} id {bad[0]!r} is empty or needs CSV quoting")

    def dict_col(index, names):
        return pa.DictionaryArray.from_arrays(
            pa.array(np.asarray(index, dtype=np.int32)), pa.array(list(names), type=pa.string())
        )

    columns = {
        "receiver": dict_col(events.receiver_index, events.receiver_ids),
        "transmitter": dict_col(events.transmitter_index, events.transmitter_ids),
        "kind": dict_col(events.kind, KIND_NAMES),
    }
    if path.suffix.lower() in (".parquet", ".pq"):
        import pyarrow.parquet as pq

        table = pa.table({"time_s": pa.array(events.times_s, type=pa.float64()), **columns})
        with writing(path):
            pq.write_table(table, path)
        return
    import pyarrow.csv as pcsv

    table = pa.table({"time_s": _time_strings(events.times_s, decimals), **columns})
    with writing(path), open(path, "wb") as fh:
        fh.write((",".join(EVENT_COLUMNS) + "\n").encode())
        if len(events):
            pcsv.write_csv(table, fh, pcsv.WriteOptions(include_header=False, quoting_style="none"))
