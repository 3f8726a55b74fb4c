"""Trainer behaviours a user relies on, through the Python API and the command line: a killed run
resumes bit for bit, an eval sweep's returns are the rewards of its rollouts, finetuning transfers
what it says, and --force / --resume do what they say."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import rcrl_backend
from rcrl_backend.cli import configure_jax

configure_jax()  # as the command line does: the runs here reuse compiled updates

CHEETAH = "specs/dmc/cheetah_run.rew"
ROOT = Path(__file__).resolve().parent.parent
TINY = {"warmup_steps": 100, "critic_width": 32, "actor_width": 16, "batch_size": 16, "embed_dim": 8,
        "eval_every": 200, "eval_episodes": 1, "log_every": 100, "checkpoint_every": 100,
        "buffer_capacity": 5000, "max_episode_steps": 130}  # episodes are in flight at every checkpoint
CONFIG = {"agent": {k: v for k, v in TINY.items() if k in ("warmup_steps", "critic_width", "actor_width",
                                                          "batch_size", "embed_dim")},
          **{k: v for k, v in TINY.items() if k not in ("warmup_steps", "critic_width", "actor_width",
                                                        "batch_size", "embed_dim")}}


def _final_state(run: Path) -> dict:
    """Every array and counter of a run's newest checkpoint."""
    last = run / "checkpoints" / (run / "checkpoints" / "latest").read_text()
    out = {}
    for name in ("agent", "state"):
        with np.load(last / f"{name}.npz") as f:
            out |= {f"{name}:{k}": f[k] for k in f.files}
    out["meta"] = json.dumps(json.loads((last / "meta.json").read_text()), sort_keys=True)
    return out


def _assert_same_state(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    differ = [k for k in a if not np.array_equal(a[k], b[k])]
    assert not differ, f"differ: {differ[:8]}"


def _cli(*args) -> list[str]:
    return [str(Path(sys.executable).parent / "rewardlang"), *map(str, args)]


KILL_INSIDE_SAVE = """
import os, signal, sys
from pathlib import Path
from rcrl_backend import checkpoint
rename, seen = os.rename, []
def dying_rename(src, dst):  # SIGKILL while checkpoint {n} is written: files done, not in place yet
    if Path(src).name.startswith(".tmp-"):
        seen.append(src)
        if len(seen) == {n}:
            os.kill(os.getpid(), signal.SIGKILL)
    rename(src, dst)
checkpoint.os.rename = dying_rename
from rewardlang.cli import main
sys.argv = ["rewardlang", *sys.argv[1:]]
main()
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """RCRL-PRC on cheetah-run, 300 env steps, trained in this process through the Python API."""
    out = tmp_path_factory.mktemp("ref") / "run"
    before = _process_state()
    run = rcrl_backend.train(CHEETAH, family="prc", preset="cpu-small", steps=300, out=out, progress=False,
                             **TINY)
    PROCESS_STATE.update(before=before, after=_process_state())
    return run


PROCESS_STATE = {}


def _process_state():
    return signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)


def test_training_from_python_installs_no_signal_handler(trained):
    assert PROCESS_STATE["after"] == PROCESS_STATE["before"]


@pytest.fixture(scope="module")
def uninterrupted(trained):
    return _final_state(trained.path)


@pytest.mark.parametrize("where", ["at a random moment", "while a checkpoint is written"])
def test_a_killed_run_resumes_to_the_state_of_an_uninterrupted_one(uninterrupted, tmp_path, where):
    cfg = _config_file(tmp_path)
    run = tmp_path / "run"
    args = ["train", CHEETAH, "--family", "prc", "--preset", "cpu-small", "--config", cfg, "--steps", 300,
            "--out", run]
    if where == "at a random moment":
        proc = subprocess.Popen(_cli(*args), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while not (run / "checkpoints" / "latest").exists():
            assert proc.poll() is None
            time.sleep(0.05)
        deadline = time.time() + np.random.default_rng().uniform(0.0, 2.0)
        while time.time() < deadline and (run / "checkpoints" / "latest").read_text() < "step_000000000200":
            time.sleep(0.01)  # a random moment, at the latest when the second checkpoint lands
        proc.send_signal(signal.SIGKILL)
    else:
        proc = subprocess.Popen([sys.executable, "-c", KILL_INSIDE_SAVE.replace("{n}", "2"), *map(str, args)],
                                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert proc.wait() == -signal.SIGKILL
    saved = json.loads((run / "checkpoints" / (run / "checkpoints" / "latest").read_text() / "meta.json").read_text())
    assert saved["env_steps"] < 300
    if where != "at a random moment":
        assert saved["env_steps"] == 100 and [p.name for p in (run / "checkpoints").glob(".tmp-*")]
    done = subprocess.run(_cli("train", CHEETAH, "--resume", "--out", run), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    _assert_same_state(_final_state(run), uninterrupted)


def test_an_eval_sweep_returns_each_members_reward_summed_over_its_rollout(trained, tmp_path):
    """The sweep's return of a member is recomputed here from a rollout of its own: the same policy
    under the member's conditioning in a fresh env, the member's reward summed over every env step."""
    import rewardlang
    from rewardlang.bindings import bind
    from rcrl_backend.run import EVAL_SEED

    doc = trained.evaluate(episodes=1, members=3, out=tmp_path)
    assert doc["conditioning"] == "member" and [m["member"] for m in doc["members"]] == [0, 512, 1024]
    setup = trained.dir.setup()
    agent, parts, _ = trained.dir.load(setup)
    mean, var = parts["obs_norm"]["mean"], parts["obs_norm"]["var"]
    compiled = rewardlang.compile(rewardlang.load(CHEETAH), seed=0)
    family = compiled.family("prc")
    binding = bind(compiled.spec.env)
    env = binding.make({n: s.expr for n, s in compiled.spec.signals.items()}, 0)
    low, high = np.asarray(binding.action_low), np.asarray(binding.action_high)
    for entry in doc["members"]:
        obs, total, steps, done = env.reset(EVAL_SEED), 0.0, 0, False
        while not done:
            norm = ((obs - mean) / np.sqrt(var + 1e-8)).astype(np.float32)
            action = np.asarray(setup.backbone.act(agent, norm, np.int32(entry["member"]), jax.random.key(0), True))
            for _ in range(2):  # cheetah's action repeat
                step = env.step(low + (np.clip(action, -1, 1) + 1) * 0.5 * (high - low))
                total += float(compiled.reward_np(family.members[entry["member"]], compiled.store(step.signals)))
                steps += 1
                obs, done = step.obs, step.terminated or step.truncated or steps >= TINY["max_episode_steps"]
                if done:
                    break
        assert entry["length"] == steps
        np.testing.assert_allclose(entry["return"], total, rtol=1e-6)
    assert len({round(e["return"], 6) for e in doc["members"]}) == 3  # members really differ


def test_finetune_transfers_the_weights_starts_a_fresh_optimizer_and_keeps_the_obs_normalizer(trained, tmp_path):
    """100 env steps of finetuning stay inside the warm-up (no update yet), so its checkpoint shows
    exactly what was carried over and what started fresh."""
    ft = trained.finetune("run_at(v=3)", steps=100, out=tmp_path / "ft", progress=False)
    src, got = _final_state(trained.path), _final_state(ft.path)
    assert json.loads(got["meta"])["updates"] == 0
    for name in [k for k in got if k.startswith(("agent:actor/", "agent:critic/", "agent:target_critic/"))]:
        np.testing.assert_array_equal(got[name], src[name], err_msg=name)
    opt = [k for k in got if k.startswith(("agent:actor_opt/", "agent:critic_opt/", "agent:temp_opt/"))]
    assert opt and all(not got[k].any() for k in opt)  # Adam starts at count 0 with zero moments
    assert any(src[k].any() for k in opt)
    assert float(np.exp(got["agent:log_temp"])) == pytest.approx(ft.config.agent.temp_init)
    assert got["state:obs_norm/count"] == src["state:obs_norm/count"] + 50  # kept, then 50 more observations
    info = json.loads((ft.path / "run.json").read_text())
    assert info["finetune_of"] == str(trained.path) and info["retarget"]["cond"] == 0


def test_a_finetuned_run_resumes_and_force_starts_a_directory_over(trained, tmp_path):
    from typer.testing import CliRunner

    from rewardlang.cli import app

    ft = trained.finetune("run_at(v=3)", steps=100, out=tmp_path / "ft", progress=False)
    result = CliRunner().invoke(app, ["train", CHEETAH, "--resume", "--steps", "300", "--out", str(ft.path)])
    assert result.exit_code == 0, result.output
    assert ft.state["env_steps"] == 300 and ft.state["updates"] > 0
    evals = ft.metrics("eval")
    assert evals[-1]["return"] != evals[-1]["env_return"]  # still judged under the target, not the env's reward
    ft.evaluate(episodes=1, members=2)
    (ft.path / "notes.txt").write_text("mine")
    again = ["train", CHEETAH, "--preset", "cpu-small", "--steps", "100", "--config", str(_config_file(tmp_path)),
             "--force", "--out", str(ft.path)]
    result = CliRunner().invoke(app, again)  # the user's file: --force removes nothing
    assert result.exit_code == 2 and "notes.txt" in result.output and "nothing was removed" in result.output
    assert ft.state["env_steps"] == 300 and (ft.path / "eval").is_dir()
    (ft.path / "notes.txt").unlink()
    result = CliRunner().invoke(app, again)
    assert result.exit_code == 0, result.output
    assert "removed the previous run's checkpoints/" in result.output
    assert sorted(p.name for p in (ft.path / "checkpoints").glob("step_*")) == ["step_000000000100"]
    assert max(r["step"] for r in ft.metrics()) == 100
    assert "finetune_of" not in json.loads((ft.path / "run.json").read_text())
    assert not (ft.path / "eval").exists()


def _config_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(CONFIG))
    return path
