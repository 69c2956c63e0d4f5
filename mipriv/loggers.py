"""Run logs written outside jit: tidy metrics CSV, MCAP (Foxglove) and rerun recordings.

Training metrics come back from the compiled scan one chunk at a time; each logger takes a
chunk as numpy arrays and appends it, flushing so that a killed run keeps what was written.
Readers (:func:`read_mcap`, :func:`read_rrd`) are used by the tests and tolerate files
without a summary section (a run killed before it closed them).
"""

from __future__ import annotations

import csv
import gzip
import json
import re
import warnings
from pathlib import Path
from typing import Iterable

import numpy as np

from mipriv.errors import warn

# ----------------------------------------------------------------------------- rows


def metric_rows(label: str, seed: int, metrics: dict, summary: dict | None) -> list[dict]:
    """Tidy rows (one per iteration) from one member's chunk of metrics (numpy arrays).

    Per-timestep vectors become columns ``NAME_t{t}`` plus their mean ``NAME``; the exact
    evaluation of the chunk's final policy (tabular envs) goes on the chunk's last row.
    """
    active = np.asarray(metrics["active"], bool)
    n = int(active.sum())
    rows = []
    for i in range(n):
        row = {"arm": label, "seed": seed, "iteration": int(metrics["iteration"][i])}
        for key, value in metrics.items():
            if key in ("iteration", "active"):
                continue
            v = np.asarray(value[i])
            if v.ndim == 0:
                row[key] = float(v)
            else:
                row[key] = float(v.mean())
                for t, vt in enumerate(v):
                    row[f"{key}_t{t}"] = float(vt)
        rows.append(row)
    if summary and rows:
        rows[-1]["exact_return"] = float(summary["return"])
        rows[-1]["exact_mi"] = float(np.mean(summary["mi_per_t"]))
        for t, vt in enumerate(np.asarray(summary["mi_per_t"])):
            rows[-1][f"exact_mi_t{t}"] = float(vt)
    return rows


def grad_cos_readings(rows: list[dict]) -> list[float]:
    """``mi.grad_halves``' ``mi_grad_cos`` of metrics rows (:func:`read_metric_rows`, in order) that logged
    one, leaving out the iterations whose unroll was dropped as non-finite (``mi_dropped`` > 0): they log 0,
    which is no reading."""
    return [float(r["mi_grad_cos"]) for r in rows
            if np.isfinite(r.get("mi_grad_cos", np.nan)) and not r.get("mi_dropped", 0) > 0]


def read_metric_rows(path: Path) -> list[dict]:
    """Rows of a metrics.csv as written by :class:`MetricsCSV` (empty cells dropped); where it is
    missing, of its gzip ``metrics.csv.gz`` (how the run records under benchmarks/ are kept)."""
    path = Path(path)
    gz = path.with_name(path.name + ".gz")
    if not path.exists() and not gz.exists():
        return []
    rows = []
    with (open(path, newline="") if path.exists() else gzip.open(gz, "rt", newline="")) as f:
        try:
            for raw in csv.DictReader(f):
                try:
                    row = {"arm": raw["arm"], "seed": int(raw["seed"]), "iteration": int(raw["iteration"])}
                    row.update({k: float(v) for k, v in raw.items() if k not in row and v not in ("", None)})
                except (KeyError, TypeError, ValueError):
                    break  # a torn last line of a killed run
                rows.append(row)
        except (EOFError, gzip.BadGzipFile):  # a truncated gzip: the rows before its end
            pass
    return rows


class MetricsCSV:
    """``metrics.csv``: one row per (arm, seed, iteration); readable with ``pandas.read_csv``.

    Columns come from the first rows; rows with new columns (e.g. a baseline's own metrics)
    widen the header, rewriting the file once.
    """

    def __init__(self, path: Path, horizon: int):
        self.path = Path(path)
        self.horizon = horizon
        self._fields: list[str] | None = None
        self._file = None
        self._writer = None

    def _columns(self, row: dict) -> list[str]:
        cols = list(row)
        extra = ["exact_return", "exact_mi"] + [f"exact_mi_t{t}" for t in range(self.horizon)]
        return cols + [c for c in extra if c not in cols]

    def _open(self, fields: list[str], rows_before: list[dict]) -> None:
        if self._file is not None:
            self._file.close()
        self._fields = fields
        self._file = open(self.path, "w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=fields, restval="", extrasaction="ignore")
        self._writer.writeheader()
        self._writer.writerows(rows_before)

    def write(self, rows: Iterable[dict]) -> None:
        rows = list(rows)
        if not rows:
            return
        if self._writer is None:
            self._open(self._columns(rows[0]), [])
        new = [k for r in rows for k in r if k not in self._fields]
        if new:
            self._file.flush()
            self._open(self._fields + list(dict.fromkeys(new)), read_metric_rows(self.path))
        self._writer.writerows(rows)
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


# ----------------------------------------------------------------------------- MCAP

_METRIC_SCHEMA = {
    "type": "object",
    "title": "mipriv.TrainMetrics",
    "description": "Training metrics of one policy at one iteration",
    "properties": {
        "arm": {"type": "string"},
        "seed": {"type": "integer"},
        "iteration": {"type": "integer"},
        "metrics": {"type": "object", "additionalProperties": {"type": "number"}},
    },
}
_STEP_SCHEMA = {
    "type": "object",
    "title": "mipriv.EvalStep",
    "description": "One step of an evaluation rollout: time t, sensitive u, public x, action a, reward r",
    "properties": {
        "arm": {"type": "string"},
        "seed": {"type": "integer"},
        "episode": {"type": "integer"},
        "t": {"type": "integer"},
        "u": {"type": ["number", "array"]},
        "x": {"type": ["number", "array"]},
        "a": {"type": ["number", "array"]},
        "r": {"type": "number"},
    },
}
NS_PER_ITERATION = 1_000_000  # message times: iteration i at i ms (evaluation after training)


def _json_value(v):
    v = np.asarray(v)
    return v.item() if v.ndim == 0 else v.tolist()


class McapLogger:
    """``trajectories.mcap``: JSON-schema channels ``/train/metrics`` and ``/eval/step``."""

    def __init__(self, path: Path):
        from mcap.writer import CompressionType, Writer

        self._file = open(path, "wb")
        # Unchunked: every message is on disk as soon as the file is flushed, so a killed run
        # keeps all it logged (readers then find no summary section; read_mcap copes). Chunks are
        # what mcap compresses, so compression is NONE: asking for mcap's default (zstd) makes the
        # writer require the optional `zstandard` package even though nothing would be compressed.
        self._writer = Writer(self._file, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(profile="", library="mipriv")
        self._channels = {}
        for topic, schema in (("/train/metrics", _METRIC_SCHEMA), ("/eval/step", _STEP_SCHEMA)):
            sid = self._writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._seq = 0

    def _add(self, topic: str, payload: dict, time_ns: int) -> None:
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=time_ns,
            publish_time=time_ns,
            sequence=self._seq,
            data=json.dumps(payload).encode(),
        )
        self._seq += 1

    def log_metrics(self, rows: Iterable[dict]) -> None:
        for row in rows:
            values = {k: v for k, v in row.items() if k not in ("arm", "seed", "iteration")}
            payload = {"arm": row["arm"], "seed": row["seed"], "iteration": row["iteration"], "metrics": values}
            self._add("/train/metrics", payload, row["iteration"] * NS_PER_ITERATION)
        self._file.flush()

    def log_trajectories(self, label: str, seed: int, traj: dict, start_iteration: int) -> None:
        """traj: arrays u, x, a, r of shape [E, T, ...]."""
        episodes, horizon = np.asarray(traj["r"]).shape[:2]
        for e in range(episodes):
            for t in range(horizon):
                payload = {"arm": label, "seed": seed, "episode": e, "t": t}
                for k in ("u", "x", "a", "r"):
                    payload[k] = _json_value(traj[k][e, t])
                step = start_iteration + e * horizon + t
                self._add("/eval/step", payload, step * NS_PER_ITERATION)
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._writer.finish()
            self._file.close()
            self._file = None


def read_mcap(path: Path) -> dict[str, list[dict]]:
    """All messages by topic, decoded from JSON; works on a file a killed run left unfinished."""
    from mcap.stream_reader import StreamReader
    from mcap.records import Channel, Message

    out: dict[str, list[dict]] = {}
    channels = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    out.setdefault(channels[record.channel_id], []).append(json.loads(record.data))
        except Exception:  # a truncated final record: keep everything before it
            pass
    return out


# ----------------------------------------------------------------------------- rerun


_PER_T = re.compile(r"_t\d+$")


def _entity(label: str, seed: int) -> str:
    safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in label)
    return f"{safe}/seed{seed}"


class RerunLogger:
    """``recording.rrd``: metrics as scalar time series on the ``iteration`` timeline and the
    evaluation rollouts as series of u, x, a, r on the ``eval_step`` timeline."""

    def __init__(self, path: Path, run_name: str):
        try:
            import rerun as rr
        except ImportError:  # rerun-sdk is a dependency; a machine without it still trains
            warn(f"rerun-sdk is not installed; {path.name} is not written")
            self.rec = None
            return
        self.rr = rr
        self.rec = rr.RecordingStream(application_id="mipriv", recording_id=run_name)
        self.rec.save(str(path))

    def log_metrics(self, rows: list[dict]) -> None:
        if self.rec is None or not rows:
            return
        rr = self.rr
        groups: dict[tuple, list[dict]] = {}
        for row in rows:
            groups.setdefault((row["arm"], row["seed"]), []).append(row)
        for (label, seed), group in groups.items():
            its = np.array([r["iteration"] for r in group])
            keys = [k for k in group[0] if k not in ("arm", "seed", "iteration") and not _PER_T.search(k)]
            for key in keys:
                vals = np.array([r.get(key, np.nan) for r in group], dtype=np.float64)
                self.rec.send_columns(
                    f"train/{key}/{_entity(label, seed)}",
                    indexes=[rr.TimeColumn("iteration", sequence=its)],
                    columns=rr.Scalars.columns(scalars=vals),
                )
            exact = [(r["iteration"], r["exact_mi"], r["exact_return"]) for r in group if "exact_mi" in r]
            for name, idx in (("exact_mi", 1), ("exact_return", 2)):
                if exact:
                    self.rec.send_columns(
                        f"train/{name}/{_entity(label, seed)}",
                        indexes=[rr.TimeColumn("iteration", sequence=np.array([e[0] for e in exact]))],
                        columns=rr.Scalars.columns(scalars=np.array([e[idx] for e in exact], dtype=np.float64)),
                    )
        self.rec.flush()

    def log_trajectories(self, label: str, seed: int, traj: dict) -> None:
        if self.rec is None:
            return
        rr = self.rr
        r = np.asarray(traj["r"])
        episodes, horizon = r.shape[:2]
        steps = np.arange(episodes * horizon)
        for key in ("u", "x", "a", "r"):
            v = np.asarray(traj[key], dtype=np.float64).reshape(episodes * horizon, -1)
            self.rec.send_columns(
                f"eval/{_entity(label, seed)}/{key}",
                indexes=[
                    rr.TimeColumn("eval_step", sequence=steps),
                    rr.TimeColumn("t", sequence=np.tile(np.arange(horizon), episodes)),
                ],
                columns=rr.Scalars.columns(scalars=v),
            )
        self.rec.flush()

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None


def read_rrd(path: Path) -> dict[str, int]:
    """Entity path -> number of logged rows, from a recording (tests, sanity checks)."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    with warnings.catch_warnings():  # an unfinished recording has no footer: scanned instead
        warnings.simplefilter("ignore")
        reader = RrdReader(str(path))
    for chunk in reader.stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts
