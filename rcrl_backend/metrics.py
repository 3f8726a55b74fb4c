"""Run metrics: `metrics.jsonl` (every record), one CSV per record kind, and every record handed to the
run's callbacks (`rcrl_backend.callbacks`; TensorBoard and any other logger are callbacks).

A record is `{"kind": ..., "step": env_steps, name: value, ...}` with kinds `train` (update
statistics), `episode` (a finished training episode: return, length, every term's raw episode sum
`term/<name>` and its contribution to the nominal reward `contrib/<name>`) and `eval`. Every key of
every record is kept: a CSV whose set of columns grows is rewritten with the wider header rather
than dropping a column. Keys under `perf/` are wall-clock rates, the only non-deterministic values.

On resume, records newer than the checkpoint are dropped so that the files read as one run.
"""

from __future__ import annotations

import csv
import json
from contextlib import contextmanager
from pathlib import Path

from rcrl_backend.errors import Interrupted

KINDS = ("train", "episode", "eval")


class MetricsWriter:
    """The run's metrics files, and every record handed on to `callbacks` (`rcrl_backend.callbacks`;
    TensorBoard first unless `tensorboard=False`), started with the run's `config` and `run_id`.
    `stop_requested` names the callback that asked the run to stop, once one has."""

    def __init__(self, run_dir: Path, resume_step: int | None = None, tensorboard: bool = True,
                 config: dict | None = None, callbacks=(), run_id: str = ""):
        from rcrl_backend.callbacks import RunInfo
        from rcrl_backend.loggers import TensorBoard

        self.dir = Path(run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.jsonl = self.dir / "metrics.jsonl"
        self.records: dict[str, list[dict]] = {k: [] for k in KINDS}
        if resume_step is not None and self.jsonl.exists():
            kept = [r for r in read_jsonl(self.jsonl) if r["step"] <= resume_step]
            self.jsonl.write_text("".join(json.dumps(r) + "\n" for r in kept))
            for r in kept:
                self.records.setdefault(r["kind"], []).append(r)
        else:
            self.jsonl.write_text("")
        self.columns = {k: _columns(rs) for k, rs in self.records.items()}
        for kind in self.records:
            self._rewrite_csv(kind)
        self._file = open(self.jsonl, "a")
        self.callbacks = ([TensorBoard()] if tensorboard else []) + list(callbacks)
        self.stop_requested: str | None = None
        history = tuple(sorted((r for rs in self.records.values() for r in rs), key=lambda r: r["step"]))
        info = RunInfo(self.dir, run_id, config or {}, resume_step, history)
        for i, callback in enumerate(self.callbacks):
            try:
                callback.start(info)
            except BaseException:
                self._file.close()
                for started in self.callbacks[:i]:
                    started.finish("failed")
                raise

    def write(self, kind: str, step: int, values: dict) -> dict:
        record = {"kind": kind, "step": int(step), **{k: _plain(v) for k, v in values.items()}}
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        rows = self.records.setdefault(kind, [])
        rows.append(record)
        new = [k for k in record if k not in self.columns.setdefault(kind, [])]
        if new:
            self.columns[kind] += new
            self._rewrite_csv(kind)
        else:
            with open(self._csv(kind), "a", newline="") as f:
                csv.DictWriter(f, self.columns[kind]).writerow(record)
        plain = {k: v for k, v in record.items() if k not in ("kind", "step")}
        for callback in self.callbacks:
            if callback.record(kind, record["step"], plain) and self.stop_requested is None:
                self.stop_requested = repr(callback)
        return record

    def close(self, status: str = "finished") -> None:
        """Close the files and finish every callback with the run's `status` (`Callback.finish`)."""
        self._file.close()
        for callback in self.callbacks:
            callback.finish("stopped" if status == "finished" and self.stop_requested else status)

    def _csv(self, kind: str) -> Path:
        return self.dir / f"{kind}.csv"

    def _rewrite_csv(self, kind: str) -> None:
        if not self.records.get(kind):
            self._csv(kind).unlink(missing_ok=True)
            return
        with open(self._csv(kind), "w", newline="") as f:
            writer = csv.DictWriter(f, self.columns[kind])
            writer.writeheader()
            writer.writerows(self.records[kind])


@contextmanager
def closing_with_status(writers: list[MetricsWriter]):
    """Close `writers` when the block ends, telling their callbacks how it ended: finished,
    interrupted (`Interrupted`, a checkpoint saved) or failed (any other exception)."""
    status = "failed"
    try:
        yield
        status = "finished"
    except Interrupted:
        status = "interrupted"
        raise
    finally:
        for writer in writers:
            writer.close(status)


def read_jsonl(path: Path) -> list[dict]:
    """All well-formed records (a line cut short by a kill, or damaged, is skipped)."""
    return read_records(path)[0]


def read_records(path: Path) -> tuple[list[dict], int]:
    """(the well-formed records, how many nonblank lines were not one). A record is a JSON object
    with a string `kind` and an integer `step`; whatever else a line holds is counted, not read."""
    records, skipped = [], 0
    for line in Path(path).read_bytes().splitlines():
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except ValueError:  # not JSON, or not UTF-8
            record = None
        if isinstance(record, dict) and isinstance(record.get("kind"), str) \
                and type(record.get("step")) is int:
            records.append(record)
        else:
            skipped += 1
    return records, skipped


def _columns(records: list[dict]) -> list[str]:
    cols: list[str] = []
    for r in records:
        cols += [k for k in r if k not in cols]
    return cols


def _plain(value):
    """NumPy / JAX scalars -> Python numbers so that JSON and CSV see plain values."""
    if hasattr(value, "item"):
        return value.item()
    return value
