"""What a training run tells the outside as it goes, and how the outside can end it early.

A `Callback` sees every record the run writes (`rcrl_backend.metrics`: a `train` record at each
log point, an `episode` record per finished training episode, an `eval` record per evaluation),
with the env step and the values under the names the run's files and TensorBoard use
(`eval/return`, `episode/term/<name>`, `train/critic_loss`, ...). Loggers (`rcrl_backend.loggers`:
TensorBoard, W&B, MLflow) are callbacks that forward the records; `EarlyStopping` is one that
ends the run.

A hook that returns True asks the run to stop: it then ends as a finished run does, at that env
step (an evaluation unless it just had one, a log record, the final checkpoint), and
`--resume` can still take it to its `steps`. Of several seeds trained together (`--seeds`), the
group stops once every seed has asked; each seed gets its own copy of each callback.

    class Print(Callback):
        def on_eval(self, step, values):
            print(step, values["return"])

    rcrl_backend.train("specs/dmc/cheetah_run.rew", callbacks=[Print(), EarlyStopping(patience=5)])
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RunInfo:
    """The run a callback is started for."""

    path: Path  # its directory
    run_id: str  # run.json's, the same across resumes
    config: dict  # its TrainConfig as JSON values
    resume_step: int | None  # the env step it resumes from; None for a new run
    history: tuple = ()  # a resumed run's records up to resume_step, as metrics.jsonl holds them

    @property
    def name(self) -> str:
        return self.path.name


class Callback:
    """Hooks into a training run (module docstring); override the ones you need."""

    def start(self, run: RunInfo) -> None:
        """Before the first record (also of a resumed run)."""

    def record(self, kind: str, step: int, values: dict) -> bool | None:
        """Every record; the default hands `train`, `episode` and `eval` records to `on_log`,
        `on_episode` and `on_eval`. True asks the run to stop."""
        hook = {"train": self.on_log, "episode": self.on_episode, "eval": self.on_eval}.get(kind)
        return hook(step, values) if hook else None

    def on_log(self, step: int, values: dict) -> bool | None:
        """A `train` record: update statistics, counters and rates since the last one."""

    def on_episode(self, step: int, values: dict) -> bool | None:
        """A training episode ended: its return, length and each term's sum (`term/<name>`)."""

    def on_eval(self, step: int, values: dict) -> bool | None:
        """An evaluation: `return` (the mean), its spread and each term's sum."""

    def finish(self, status: str) -> None:
        """After the last record: `status` is "finished", "stopped" (a callback asked),
        "interrupted" (Ctrl-C, with a checkpoint saved) or "failed" (an error, divergence
        included)."""


class EarlyStopping(Callback):
    """Stop once `patience` evaluations in a row have not raised the best `metric` of an eval
    record (default the mean return) by more than `min_delta`. A resumed run counts its earlier
    evaluations too."""

    def __init__(self, patience: int, metric: str = "return", min_delta: float = 0.0):
        if patience < 1:
            raise ValueError(f"patience is a number of evaluations >= 1; got {patience}")
        self.patience, self.metric, self.min_delta = patience, metric, min_delta
        self.best, self.waited = -math.inf, 0

    def start(self, run: RunInfo) -> None:
        self.best, self.waited = -math.inf, 0
        for r in run.history:
            if r["kind"] == "eval":
                self.on_eval(r["step"], r)

    def on_eval(self, step: int, values: dict) -> bool:
        value = values[self.metric]
        if value > self.best + self.min_delta:
            self.best, self.waited = value, 0
        else:
            self.waited += 1
        return self.waited >= self.patience

    def __repr__(self) -> str:
        return f"EarlyStopping(patience={self.patience}, metric={self.metric!r}, min_delta={self.min_delta})"
