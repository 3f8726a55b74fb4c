"""Run metrics written three ways: `metrics.jsonl` (every record), one CSV per record kind, TensorBoard.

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
import math
from pathlib import Path

KINDS = ("train", "episode", "eval")


class MetricsWriter:
    """The run's metrics files. With `config` (the run's `TrainConfig` as a dict), TensorBoard also
    gets the config as text, and at `close` its scalar settings as hparams beside the last
    evaluation's return (TensorBoard's HPARAMS tab compares runs by them)."""

    def __init__(self, run_dir: Path, resume_step: int | None = None, tensorboard: bool = True,
                 config: dict | None = None):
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
        self.tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(self.dir / "tb"), purge_step=resume_step, flush_secs=10)
        self.config = config
        if self.tb is not None and config is not None:
            self.tb.add_text("config", "```json\n" + json.dumps(config, indent=2) + "\n```", resume_step or 0)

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
        if self.tb is not None:
            for name, value in values.items():
                if isinstance(value, (int, float)) and math.isfinite(value):
                    self.tb.add_scalar(f"{kind}/{name}", value, int(step))
        return record

    def close(self) -> None:
        self._file.close()
        if self.tb is not None:
            evals = self.records.get("eval") or []
            if self.config is not None and evals:
                self.tb.add_hparams(hparams(self.config), {"hparam/last_eval": evals[-1]["return"]}, name="hparams")
            self.tb.close()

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


def hparams(config: dict, prefix: str = "") -> dict:
    """A config's settings as TensorBoard hparams: scalars by dotted name (`agent.alpha`), lists
    as text, None left out."""
    out = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out |= hparams(value, f"{name}.")
        elif isinstance(value, (list, tuple)):
            out[name] = json.dumps(value)
        elif value is not None:
            out[name] = value
    return out
