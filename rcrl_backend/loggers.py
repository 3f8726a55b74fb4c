"""Where a run's records go besides its own files: TensorBoard (every run), W&B, MLflow.

Each is a `Callback` (`rcrl_backend.callbacks`) that forwards every record's numbers under
`<kind>/<name>` at its env step, the names the run's CSV columns and TensorBoard tags carry
(`eval/return`, `episode/term/<name>`, `episode/contrib/<name>`, `train/critic_loss`), and the
run's config beside them. A resumed run continues the same W&B and MLflow run (found by the run's
id in run.json) and skips the records those already hold, since a resume rewrites, bit for bit,
the steps between its checkpoint and the kill.

    rewardlang train SPEC --wandb my-project           # the `wandb` extra; WANDB_MODE=offline works
    rewardlang train SPEC --mlflow http://host:5000     # the `mlflow` extra: MLflow's client, which
                                                        # writes to a tracking server (or, with
                                                        # MLFLOW_ALLOW_FILE_STORE=true, to file:./mlruns);
                                                        # a database URI needs the full `mlflow` package
"""

from __future__ import annotations

import json
import math
import re
import time

from rcrl_backend.callbacks import Callback, RunInfo
from rcrl_backend.errors import UsageError


def scalars(kind: str, values: dict) -> dict[str, float]:
    """A record's finite numbers, named `<kind>/<name>`."""
    return {f"{kind}/{k}": float(v) for k, v in values.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}


def hparams(config: dict, prefix: str = "") -> dict:
    """A config's settings by dotted name (`agent.lr`): scalars as they are, lists as JSON text,
    None left out. TensorBoard's HPARAMS tab and MLflow's params compare runs by them."""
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


def _extra(module: str, extra: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise UsageError(f"logging to {extra} needs its package: pip install 'rewardlang[{extra}]'") from None


class TensorBoard(Callback):
    """`RUN/tb/`: every number as a scalar, the config as text, and at the end the config's
    settings as hparams beside the last evaluation's return (in `tb/hparams/`)."""

    def start(self, run: RunInfo) -> None:
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(str(run.path / "tb"), purge_step=run.resume_step, flush_secs=10)
        self.config, self.last_eval = run.config, None
        self.writer.add_text("config", "```json\n" + json.dumps(run.config, indent=2) + "\n```",
                             run.resume_step or 0)

    def record(self, kind: str, step: int, values: dict) -> None:
        for name, value in scalars(kind, values).items():
            self.writer.add_scalar(name, value, step)
        if kind == "eval":
            self.last_eval = values["return"]

    def finish(self, status: str) -> None:
        if self.last_eval is not None:
            self.writer.add_hparams(hparams(self.config), {"hparam/last_eval": self.last_eval}, name="hparams")
        self.writer.close()


class WandB(Callback):
    """One W&B run per run directory (id: the run's id, so that a resume continues it), named
    after the directory, with the run's config; `init` goes to `wandb.init` as it is (entity,
    group, tags, mode, dir, ...)."""

    def __init__(self, project: str, **init):
        _extra("wandb", "wandb")  # before the run writes anything
        self.project, self.init = project, init

    def start(self, run: RunInfo) -> None:
        import wandb

        try:
            self.run = wandb.init(project=self.project, id=run.run_id, name=run.name, config=run.config,
                                  resume="allow", reinit="create_new", **self.init)
        except Exception as err:  # noqa: BLE001 - W&B's own errors (no login, no network) vary by version
            raise UsageError(f"W&B could not start the run: {type(err).__name__}: {err} (`wandb login`, or "
                             f"WANDB_MODE=offline to log locally)") from None
        self.after = self.run.step - 1 if run.resume_step is not None else -1  # the steps it holds

    def record(self, kind: str, step: int, values: dict) -> None:
        if step > self.after:
            self.run.log(scalars(kind, values), step=step)

    def finish(self, status: str) -> None:
        self.run.finish(exit_code=0 if status in ("finished", "stopped") else 1)

    def __repr__(self) -> str:
        return f"WandB({self.project!r})"


_MLFLOW_KEY = re.compile(r"[^\w\-. :/]")  # what MLflow accepts in a metric or param name
_MLFLOW_STATUS = {"finished": "FINISHED", "stopped": "FINISHED", "interrupted": "KILLED", "failed": "FAILED"}


class MLflow(Callback):
    """One MLflow run per run directory, in `experiment` at `tracking_uri` (None: MLflow's own
    default or `MLFLOW_TRACKING_URI`), tagged with the run's id so that a resume continues it.
    The config's settings are its params and `config.json` an artifact; names with characters
    MLflow refuses (a task label's parentheses) get `_` for them."""

    TAG = "rewardlang.run_id"

    def __init__(self, tracking_uri: str | None = None, experiment: str = "rewardlang"):
        _extra("mlflow.tracking", "mlflow")  # before the run writes anything
        self.tracking_uri, self.experiment = tracking_uri, experiment

    def start(self, run: RunInfo) -> None:
        try:
            self._open(run)
        except Exception as err:  # noqa: BLE001 - MLflow's errors (a refused store, no server) vary
            raise UsageError(f"MLflow could not start the run at {self.tracking_uri}: {type(err).__name__}: "
                             f"{str(err).splitlines()[0]}") from None

    def _open(self, run: RunInfo) -> None:
        from mlflow.entities import Param
        from mlflow.tracking import MlflowClient

        self.client = client = MlflowClient(self.tracking_uri)
        found = client.get_experiment_by_name(self.experiment)
        experiment = found.experiment_id if found else client.create_experiment(self.experiment)
        runs = client.search_runs([experiment], filter_string=f"tags.`{self.TAG}` = '{run.run_id}'", max_results=1)
        self.after = -1
        if runs:
            self.id = runs[0].info.run_id
            client.update_run(self.id, status="RUNNING")
            self.after = max((m.step for key in ("train/updates", "eval/return", "episode/return")
                              for m in client.get_metric_history(self.id, key)), default=-1)
            return
        self.id = client.create_run(experiment, run_name=run.name,
                                    tags={self.TAG: run.run_id, "rewardlang.path": str(run.path)}).info.run_id
        params = [Param(_MLFLOW_KEY.sub("_", k), str(v)[:6000]) for k, v in hparams(run.config).items()]
        for i in range(0, len(params), 100):  # MLflow takes at most 100 params per call
            client.log_batch(self.id, params=params[i:i + 100])
        client.log_text(self.id, json.dumps(run.config, indent=2), "config.json")

    def record(self, kind: str, step: int, values: dict) -> None:
        if step <= self.after:
            return
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        metrics = [Metric(_MLFLOW_KEY.sub("_", k), v, now, step) for k, v in scalars(kind, values).items()]
        if metrics:
            self.client.log_batch(self.id, metrics=metrics)

    def finish(self, status: str) -> None:
        self.client.set_terminated(self.id, _MLFLOW_STATUS[status])

    def __repr__(self) -> str:
        return f"MLflow({self.tracking_uri!r}, experiment={self.experiment!r})"
