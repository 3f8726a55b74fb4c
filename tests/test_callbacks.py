"""Callbacks and loggers on real short runs: every record reaches them as the run's files hold it;
W&B (offline) and MLflow (a local store) get the same numbers under the same names and the
config; a resume continues the same W&B and MLflow run without repeating a step; a callback ends
a run early as a finished run, which `--resume` continues; EarlyStopping's rule."""

import json
import struct
import sys
import threading
from pathlib import Path

import pytest
from typer.testing import CliRunner

import rcrl_backend
from rcrl_backend.callbacks import Callback, EarlyStopping, RunInfo
from rcrl_backend.errors import Interrupted, UsageError
from rcrl_backend.loggers import MLflow, WandB
from rcrl_backend.metrics import read_jsonl
from rewardlang.cli import app

SPEC = "specs/dmc/cartpole_swingup.rew"
TINY = dict(preset="cpu-small", warmup_steps=100, critic_width=64, actor_width=32, batch_size=32, eval_every=200,
            eval_episodes=1, log_every=100, checkpoint_every=200, buffer_capacity=5000, max_episode_steps=100)


class Recorder(Callback):
    def __init__(self, stop_at: int | None = None):
        self.stop_at, self.events = stop_at, []

    def start(self, run):
        self.events.append(("start", run))

    def record(self, kind, step, values):
        self.events.append((kind, step, values))
        return super().record(kind, step, values)

    def on_eval(self, step, values):
        return self.stop_at is not None and step >= self.stop_at

    def finish(self, status):
        self.events.append(("finish", status))


def _records(run: Path) -> list[tuple]:
    return [(r["kind"], r["step"], {k: v for k, v in r.items() if k not in ("kind", "step")})
            for r in read_jsonl(run / "metrics.jsonl")]


def _mlflow_store(tmp_path: Path, monkeypatch) -> str:
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # MLflow's local file store, for the test
    return (tmp_path / "mlruns").as_uri()


def _wandb_history(root: Path) -> tuple[list[dict], dict]:
    """(history rows with their `_step`, the config) of the offline W&B runs under `root`. The
    `.wandb` file is a LevelDB-style log of `Record` protos: a 7-byte file header, then 32 KiB
    blocks of chunks, each a 7-byte header (CRC, little-endian length, type) and its bytes."""
    from wandb.proto.wandb_internal_pb2 import Record

    rows, config = [], {}
    for path in sorted(root.rglob("*.wandb")):
        data, pos, pending = path.read_bytes(), 7, b""
        while pos + 7 <= len(data):
            if 32768 - pos % 32768 < 7:  # a block's tail too short for a header is padding
                pos += 32768 - pos % 32768
                continue
            length, kind = struct.unpack("<HB", data[pos + 4:pos + 7])
            pending += data[pos + 7:pos + 7 + length]
            pos += 7 + length
            if kind in (1, 4):  # a FULL record, or the LAST chunk of one
                record = Record()
                record.ParseFromString(pending)
                pending = b""
                which = record.WhichOneof("record_type")
                if which == "history":
                    rows.append({item.key or "/".join(item.nested_key): json.loads(item.value_json)
                                 for item in record.history.item})
                elif which in ("config", "run"):  # the config comes with the run, and in updates
                    update = record.config.update if which == "config" else record.run.config.update
                    config |= {item.key: json.loads(item.value_json) for item in update}
            elif kind == 0:
                break
    return rows, config


def test_every_record_reaches_the_loggers_and_a_resume_continues_their_runs(tmp_path, monkeypatch):
    """A run stopped by Ctrl-C at its first evaluation past 200 steps, then resumed to 600: the
    recorder, W&B and MLflow see the records the run's files hold, each step once."""
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    uri, out = _mlflow_store(tmp_path, monkeypatch), tmp_path / "run"
    stop = threading.Event()

    class CtrlC(Callback):
        def on_eval(self, step, values):
            if step >= 200:
                stop.set()

    first, second = Recorder(), Recorder()
    wandb_dir = tmp_path / "wandb"
    wandb_dir.mkdir()
    with pytest.raises(Interrupted):
        rcrl_backend.train(SPEC, family="prc", steps=600, out=out, progress=False, stop=stop, **TINY,
                           callbacks=[first, CtrlC(), WandB("rl-test", dir=str(wandb_dir)), MLflow(uri, "tests")])
    assert first.events[-1] == ("finish", "interrupted")
    info = first.events[0][1]
    assert isinstance(info, RunInfo) and info.resume_step is None and info.path == out
    assert info.run_id == json.loads((out / "run.json").read_text())["run_id"]
    assert info.config["family"] == "prc"
    stopped_at = rcrl_backend.Run(out).state["env_steps"]
    rcrl_backend.Run(out).resume(progress=False, callbacks=[second, WandB("rl-test", dir=str(wandb_dir)),
                                                            MLflow(uri, "tests")])
    assert second.events[0][1].resume_step == stopped_at and second.events[-1] == ("finish", "finished")

    records = _records(out)
    seen = [e for e in first.events[1:-1] if e[1] <= stopped_at] + second.events[1:-1]
    assert seen == records  # every record, in order, with the values the files hold
    assert {r[0] for r in records} == {"train", "episode", "eval"}
    evals = {step: values["return"] for kind, step, values in records if kind == "eval"}
    terms = sorted(k for k in records[[r[0] for r in records].index("episode")][2] if k.startswith("term/"))
    assert terms

    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    (run,) = client.search_runs([client.get_experiment_by_name("tests").experiment_id])
    assert run.info.status == "FINISHED" and run.info.run_name == "run"
    assert {m.step: m.value for m in client.get_metric_history(run.info.run_id, "eval/return")} == \
        pytest.approx(evals)
    history = client.get_metric_history(run.info.run_id, f"episode/{terms[0]}")
    assert sorted(m.step for m in history) == [s for k, s, _ in records if k == "episode"]
    assert run.data.params["family"] == "prc" and "agent.batch_size" in run.data.params
    config = json.loads(Path(client.download_artifacts(run.info.run_id, "config.json", str(tmp_path))).read_text())
    assert config == json.loads((out / "config.json").read_text())

    rows, wandb_config = _wandb_history(wandb_dir)
    logged = {row["_step"]: row["eval/return"] for row in rows if "eval/return" in row}
    assert logged == pytest.approx(evals)
    steps = [row["_step"] for row in rows]
    assert steps == sorted(steps)  # nothing logged twice across the resume, nothing out of order
    assert wandb_config["family"] == "prc" and wandb_config["agent"]["batch_size"] == 32


def test_a_callback_ends_a_run_early_as_finished_and_resume_continues_it(tmp_path):
    out, recorder = tmp_path / "run", Recorder(stop_at=200)
    run = rcrl_backend.train(SPEC, steps=800, out=out, progress=False, callbacks=[recorder], **TINY)
    assert run.state["env_steps"] == 200 and recorder.events[-1] == ("finish", "stopped")
    assert (out / "checkpoints" / "latest").read_text().strip().endswith("200")
    run.resume(progress=False)
    assert run.state["env_steps"] == 800


def test_the_command_line_logs_to_mlflow_and_stops_early(tmp_path, monkeypatch):
    uri = _mlflow_store(tmp_path, monkeypatch)
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({"agent": {k: TINY[k] for k in ("warmup_steps", "critic_width", "actor_width",
                                                                  "batch_size")},
                                  **{k: TINY[k] for k in ("eval_every", "eval_episodes", "log_every",
                                                          "checkpoint_every", "buffer_capacity",
                                                          "max_episode_steps")}}))
    result = CliRunner().invoke(app, ["train", SPEC, "--preset", "cpu-small", "--config", str(config), "--steps",
                                      "2000", "--out", str(tmp_path / "run"), "--mlflow", uri, "--early-stop", "1"])
    assert result.exit_code == 0, result.output
    evals = [r for r in read_jsonl(tmp_path / "run" / "metrics.jsonl") if r["kind"] == "eval"]
    best = max(e["return"] for e in evals[:-1])
    assert evals[-1]["return"] <= best and evals[-1]["step"] < 2000  # stopped at the first eval without a gain
    assert "stopped early" in result.output
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    (run,) = client.search_runs([client.get_experiment_by_name("rewardlang").experiment_id])
    assert run.info.status == "FINISHED"
    assert len(client.get_metric_history(run.info.run_id, "eval/return")) == len(evals)


def test_early_stopping_counts_evaluations_without_a_gain(tmp_path):
    stopping = EarlyStopping(patience=2, min_delta=0.5)
    stopping.start(RunInfo(tmp_path, "id", {}, None))
    said = [stopping.on_eval(i, {"return": r}) for i, r in enumerate([1.0, 3.0, 3.2, 3.4, 3.1])]
    assert said == [False, False, False, True, True]  # 3.2 and 3.4 are within 0.5 of 3.0
    history = tuple({"kind": "eval", "step": s, "return": r} for s, r in [(10, 5.0), (20, 4.0)])
    stopping.start(RunInfo(tmp_path, "id", {}, 20, history))  # a resume from step 20 counts its evaluations
    assert stopping.best == 5.0 and stopping.waited == 1
    assert stopping.on_eval(30, {"return": 4.5})
    with pytest.raises(ValueError):
        EarlyStopping(patience=0)


def test_a_logger_without_its_package_is_a_usage_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if not installed: importing it fails
    monkeypatch.setitem(sys.modules, "mlflow.tracking", None)
    with pytest.raises(UsageError, match=r"rewardlang\[wandb\]"):
        WandB("project")
    with pytest.raises(UsageError, match=r"rewardlang\[mlflow\]"):
        MLflow("sqlite:///x.db")


def test_a_logger_that_cannot_start_is_a_usage_error(tmp_path, monkeypatch):
    """MLflow 3 refuses a plain directory as its store unless told otherwise: a UsageError that
    says so, not MLflow's traceback."""
    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)
    with pytest.raises(UsageError, match="MLflow could not start the run"):
        MLflow((tmp_path / "mlruns").as_uri()).start(RunInfo(tmp_path, "id", {}, None))
