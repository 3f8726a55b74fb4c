"""Real short training runs through the CLI: outputs, replayed rewards, per-member statistics,
determinism, Ctrl-C, run-directory protection and bad input (resume after SIGKILL: test_run.py)."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import rewardlang
from rewardlang.cli import app
from rcrl_backend.evaluate import masked_reward_np
from rcrl_backend.metrics import read_jsonl
from rcrl_backend.normalize import RewardNormalizer

CHEETAH = "specs/dmc/cheetah_run.rew"
HOPPER = "specs/gym/hopper.rew"
TINY = {"agent": {"warmup_steps": 100, "critic_width": 64, "actor_width": 32, "batch_size": 32},
        "eval_every": 400, "eval_episodes": 2, "log_every": 100, "checkpoint_every": 400,
        "buffer_capacity": 5000, "max_episode_steps": 100}


def _config(tmp_path: Path, **over) -> Path:
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps({**TINY, **over}))
    return path


def _train(*args) -> "object":
    result = CliRunner().invoke(app, ["train", *map(str, args)])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def _deterministic(records):
    return [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in records]


@pytest.fixture(scope="module")
def rcrl_run(tmp_path_factory):
    """RCRL-PRC on dm_control cheetah-run, 800 env steps (400 agent steps, 600 updates)."""
    tmp = tmp_path_factory.mktemp("rcrl")
    result = _train(CHEETAH, "--family", "prc", "--preset", "cpu-small", "--config", _config(tmp),
                    "--steps", 800, "--out", tmp / "run")
    assert result.exit_code == 0, result.output
    return tmp / "run"


def _tensorboard_tags(root: Path) -> dict[str, list]:
    """{tag: [summary values]} of every TensorBoard event file under `root` (TFRecords of Event
    protos: an 8-byte length, its CRC, the record, its CRC)."""
    from tensorboardX.proto.event_pb2 import Event

    tags: dict[str, list] = {}
    for path in root.rglob("events.out.tfevents.*"):
        data, at = path.read_bytes(), 0
        while at + 12 <= len(data):
            length = int.from_bytes(data[at:at + 8], "little")
            event = Event.FromString(data[at + 12:at + 12 + length])
            at += 12 + length + 4
            for value in event.summary.value:
                tags.setdefault(value.tag, []).append(value)
    return tags


def test_tensorboard_gets_the_config_as_text_and_the_settings_as_hparams(rcrl_run):
    tags = _tensorboard_tags(rcrl_run / "tb")
    text = tags["config/text_summary"][0].tensor.string_val[0].decode()
    assert json.loads(text.removeprefix("```json\n").removesuffix("\n```"))["family"] == "prc"
    assert "_hparams_/session_start_info" in tags and "hparam/last_eval" in tags
    start = tags["_hparams_/session_start_info"][0].metadata.plugin_data.content
    assert b"agent.alpha" in start and b"family" in start


def _replay(run: Path):
    with np.load(sorted((run / "checkpoints").glob("step_*"))[-1] / "state.npz") as f:
        return {k: f[k] for k in f.files}


def test_rcrl_run_writes_metrics_events_and_checkpoints(rcrl_run):
    records = read_jsonl(rcrl_run / "metrics.jsonl")
    kinds = {r["kind"] for r in records}
    assert kinds == {"train", "episode", "eval"}
    episodes = [r for r in records if r["kind"] == "episode"]
    assert len(episodes) == 8 and all(r["length"] == 100 for r in episodes)
    assert {"term/running", "contrib/running"} <= set(episodes[0])
    evals = [r for r in records if r["kind"] == "eval"]
    assert [r["step"] for r in evals] == [400, 800]
    assert abs(evals[-1]["return"] - evals[-1]["env_return"]) < 1e-4
    train = [r for r in records if r["kind"] == "train" and "critic_loss" in r]
    assert train[-1]["updates"] == 602  # from the step the buffer holds 100 transitions
    fractions = [r["nominal_fraction"] for r in train]
    assert abs(np.mean(fractions) - 0.5) < 0.05  # alpha = 0.5 of every batch under the nominal
    header = (rcrl_run / "episode.csv").read_text().splitlines()[0].split(",")
    assert "term/running" in header and "contrib/running" in header
    assert list((rcrl_run / "tb").glob("events.out.tfevents.*"))
    assert (rcrl_run / "checkpoints" / "latest").read_text() == "step_000000000800"


def test_replayed_nominal_reward_equals_the_env_reward(rcrl_run):
    """From the buffer of the finished run: the nominal reward recomputed from the stored values of
    each repeated env step sums, per episode, to the env's own episode return."""
    state = _replay(rcrl_run)
    compiled = rewardlang.compile(rewardlang.load(CHEETAH), seed=0)
    r = masked_reward_np(compiled, compiled.nominal_psi, state["replay/stored"], state["replay/n_valid"])
    per_episode = r.reshape(-1, 50).sum(1)  # 100 env steps = 50 agent steps per episode
    env_returns = [e["return"] for e in read_jsonl(rcrl_run / "metrics.jsonl") if e["kind"] == "episode"]
    np.testing.assert_allclose(per_episode, env_returns, atol=1e-4)


def test_per_member_reward_statistics_match_a_replay_of_the_buffer(rcrl_run):
    """Every one of the 1025 prc members has its own return statistics, updated at collection time
    with that member's reward; replaying the buffer through a fresh normalizer gives them back."""
    state = _replay(rcrl_run)
    compiled = rewardlang.compile(rewardlang.load(CHEETAH), seed=0)
    members = compiled.family("prc").members
    rewards = masked_reward_np(compiled, members[:, None, :], state["replay/stored"][None],
                               state["replay/n_valid"][None])  # (M, T)
    cfg = json.loads((rcrl_run / "config.json").read_text())
    norm = RewardNormalizer(len(members), 1, cfg["agent"]["discount"], cfg["agent"]["g_max"])
    for t in range(rewards.shape[1]):
        norm.update(rewards[:, t : t + 1], np.array([(t + 1) % 50 == 0]))
    np.testing.assert_allclose(norm.rms.var, state["reward_norm/rms_var"], rtol=1e-4)
    np.testing.assert_allclose(norm.ret_max, state["reward_norm/ret_max"], rtol=1e-5)
    scale = np.maximum(np.sqrt(norm.rms.var + 1e-8), norm.ret_max / cfg["agent"]["g_max"])
    assert len(np.unique(scale.astype(np.float32))) > 1000  # members really differ


def test_same_seed_same_metrics(rcrl_run, tmp_path):
    again = _train(CHEETAH, "--family", "prc", "--preset", "cpu-small", "--config", _config(tmp_path),
                   "--steps", 800, "--out", tmp_path / "again")
    assert again.exit_code == 0, again.output
    assert _deterministic(read_jsonl(tmp_path / "again" / "metrics.jsonl")) == \
        _deterministic(read_jsonl(rcrl_run / "metrics.jsonl"))


@pytest.mark.parametrize("family", [None, "prc"])
def test_gym_runs(tmp_path, family):
    """gymnasium Hopper-v5 (episodic: two critics): the baseline (alpha = 1, one reward statistic,
    every update under the nominal) and RCRL-PRC (1025 statistics, half the batch relabelled)."""
    extra = ["--family", family] if family else []
    result = _train(HOPPER, *extra, "--preset", "cpu-small", "--config", _config(tmp_path), "--steps", 400,
                    "--out", tmp_path / "hop")
    assert result.exit_code == 0, result.output
    cfg = json.loads((tmp_path / "hop" / "config.json").read_text())
    assert cfg["family"] == family and cfg["agent"]["num_critics"] == 2
    state = _replay(tmp_path / "hop")
    assert state["reward_norm/ret_max"].shape == ((1025,) if family else (1,))
    assert state["replay/stored"].shape[1:] == (1, 3)
    train = [r for r in read_jsonl(tmp_path / "hop" / "metrics.jsonl") if "nominal_fraction" in r]
    fraction = np.mean([r["nominal_fraction"] for r in train])
    assert fraction == 1.0 if family is None else abs(fraction - 0.5) < 0.05


def test_explore_family_acts_under_sampled_members(tmp_path):
    """RCRL (Explore): each episode acts under a member drawn from the family."""
    result = _train(CHEETAH, "--family", "prc", "--explore-family", "--num-envs", 2, "--preset", "cpu-small",
                    "--config", _config(tmp_path), "--steps", 400, "--out", tmp_path / "ex")
    assert result.exit_code == 0, result.output
    conds = _replay(tmp_path / "ex")["act_cond"]
    assert conds.shape == (2,) and (conds >= 1).all() and conds[0] != conds[1]
    result = _train(CHEETAH, "--family", "prc", "--explore-family", "--no-condition", "--out", tmp_path / "nc")
    assert result.exit_code == 2 and "conditioned" in result.output


def test_existing_run_dir_is_protected_and_bad_input_is_a_usage_error(rcrl_run, tmp_path):
    before = (rcrl_run / "metrics.jsonl").read_text()
    result = _train(CHEETAH, "--out", rcrl_run, "--steps", 100)
    assert result.exit_code == 2 and "--resume" in result.output
    assert (rcrl_run / "metrics.jsonl").read_text() == before
    result = _train(CHEETAH, "--family", "nope", "--out", tmp_path / "x")
    assert result.exit_code == 2 and "prc" in result.output and not (tmp_path / "x").exists()
    result = _train(CHEETAH, "--resume", "--out", rcrl_run)  # finished: nothing to do, not an error
    assert result.exit_code == 0 and "already at 800 env steps" in result.output
    assert (rcrl_run / "metrics.jsonl").read_text() == before
    result = _train(CHEETAH, "--resume", "--out", tmp_path / "missing")
    assert result.exit_code == 2 and "nothing to resume" in result.output
    result = _train(CHEETAH, "--preset", "huge", "--out", tmp_path / "y")
    assert result.exit_code == 2 and "cpu-small" in result.output
    assert CliRunner().invoke(app, ["eval", str(tmp_path / "none")]).exit_code == 2
    result = CliRunner().invoke(app, ["finetune", str(rcrl_run), "--reward", "run_att(v=3)", "--steps", "10"])
    assert result.exit_code == 1 and "run_att" in result.output


def test_eval_sweeps_a_family_and_finetune_retargets(rcrl_run, tmp_path):
    result = CliRunner().invoke(app, ["eval", str(rcrl_run), "--family", "target_speed", "--episodes", "1",
                                      "--out", str(tmp_path / "ev")])
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "ev" / "sweep-target_speed.json").read_text())
    assert doc["conditioning"] == "nominal" and len(doc["members"]) == 14
    assert (tmp_path / "ev" / "sweep-target_speed.png").stat().st_size > 0
    result = CliRunner().invoke(app, ["eval", str(rcrl_run), "--episodes", "1", "--members", "3",
                                      "--out", str(tmp_path / "ev")])
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "ev" / "sweep-prc.json").read_text())
    assert doc["conditioning"] == "member" and [m["member"] for m in doc["members"]] == [0, 512, 1024]
    result = CliRunner().invoke(app, ["finetune", str(rcrl_run), "--reward", "run_at(v=3)", "--steps", "400",
                                      "--out", str(tmp_path / "ft")])
    assert result.exit_code == 0, result.output
    info = json.loads((tmp_path / "ft" / "run.json").read_text())
    compiled = rewardlang.compile(rewardlang.load(CHEETAH), seed=0)
    target = compiled.psi_of(rewardlang.loads(
        Path(CHEETAH).read_text().replace("nominal run", "nominal run_at(v=3)"), CHEETAH).nominal)
    np.testing.assert_allclose(info["retarget"]["psi"], target)
    evals = [r for r in read_jsonl(tmp_path / "ft" / "metrics.jsonl") if r["kind"] == "eval"]
    assert evals and evals[-1]["return"] != evals[-1]["env_return"]  # judged under the target reward
    contributions = lambda run: {k for r in read_jsonl(run / "metrics.jsonl") for k in r if k.startswith("contrib/")}  # noqa: E731
    assert contributions(rcrl_run) == {"contrib/running"}  # prod(running ^ 1.0)
    assert contributions(tmp_path / "ft") == set()  # run_at is a plain tolerance: no per-term split


def _cli(*args) -> list[str]:
    return [str(Path(sys.executable).parent / "rewardlang"), *map(str, args)]


def _wait_for_checkpoint(run: Path, proc, timeout=240.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if (run / "checkpoints" / "latest").exists():
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    raise AssertionError("no checkpoint appeared")


def test_ctrl_c_saves_and_exits_cleanly(tmp_path):
    cfg = _config(tmp_path, checkpoint_every=200)
    run = tmp_path / "run"
    proc = subprocess.Popen(_cli("train", CHEETAH, "--preset", "cpu-small", "--config", cfg, "--steps", 100_000,
                                 "--out", run), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_checkpoint(run, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    meta = json.loads((run / "checkpoints" / (run / "checkpoints" / "latest").read_text() / "meta.json").read_text())
    assert meta["env_steps"] >= max(r["step"] for r in read_jsonl(run / "metrics.jsonl"))
    assert meta["env_steps"] >= 200  # at or after the first periodic checkpoint, saved on the signal


def test_divergence_stops_with_exit_3_and_keeps_the_last_good_checkpoint(tmp_path):
    """An absurd learning rate overflows the temperature within a few updates."""
    cfg = _config(tmp_path, checkpoint_every=100, eval_every=10_000,
                  agent={**TINY["agent"], "lr_init": 1e12, "lr_end": 1e12})
    result = _train(CHEETAH, "--preset", "cpu-small", "--config", cfg, "--steps", 2000, "--out", tmp_path / "run")
    assert result.exit_code == 3 and "diverged" in result.output and "step_000000000100" in result.output
    kept = [p.name for p in (tmp_path / "run" / "checkpoints").glob("step_*")]
    assert kept == ["step_000000000100"]


def test_update_rewards_skip_the_padding_rows_of_a_cut_repeat():
    """A transition whose episode ended after 1 of 2 repeated env steps: the agent's reward is the
    real row's alone, as the collection-time normalizer computes it."""
    import jax
    import jax.numpy as jnp

    from rcrl_backend.agents.simbav2 import SimbaV2Config
    from rcrl_backend.relabel import relabeller
    from rcrl_backend.replay import row_mask

    compiled = rewardlang.compile(rewardlang.load(HOPPER), seed=0)
    stored = np.random.default_rng(0).uniform(0.5, 1.5, (4, 2, compiled.stored.size)).astype(np.float32)
    n_valid = np.array([2, 1, 2, 1], np.uint8)
    cfg = SimbaV2Config(discount=0.99)
    zeros = jnp.zeros((4, 1))
    batch = {"stored": jnp.asarray(stored), "mask": jnp.asarray(row_mask(n_valid, 2)), "obs": zeros, "action": zeros,
             "next_obs": zeros, "terminated": jnp.zeros(4)}
    reward = relabeller(compiled, None, cfg.layout, cfg.discount)(jax.random.key(0), batch)["reward"]
    expected = masked_reward_np(compiled, compiled.nominal_psi, stored, n_valid)
    np.testing.assert_allclose(reward, expected, rtol=1e-5)
    assert not np.allclose(expected, compiled.reward_np(compiled.nominal_psi[None, None], stored).sum(-1))


def test_training_on_a_discrete_action_env_is_a_usage_error_that_writes_nothing(tmp_path):
    spec = tmp_path / "frozen.rew"
    spec.write_text('env gym("FrozenLake-v1")\nsignal o = obs\nsignal a = action\nreward r = (o == 15) - 0.01 * (a == 0)\n')
    result = _train(spec, "--steps", 50, "--out", tmp_path / "run")
    assert result.exit_code == 2 and "continuous action space" in result.output and "Discrete(4)" in result.output
    assert not (tmp_path / "run").exists()
