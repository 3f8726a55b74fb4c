"""The steerable policy as a product, on real tiny runs: `load_policy` from a run or an exported
file, `predict` in the env's own spaces steered by a reward's name, instance or psi, the actor-only
export (and ONNX, matched in onnxruntime), side-by-side videos, and nominal evaluation."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import rcrl_backend
from rcrl_backend import deploy
from rcrl_backend.cli import configure_jax
from rcrl_backend.errors import UsageError
from rcrl_backend.normalize import ObsNormalizer
from rcrl_backend.run import RunDir
from rewardlang.cli import app

configure_jax()

ROOT = Path(__file__).resolve().parent.parent
CHEETAH = ROOT / "specs" / "dmc" / "cheetah_run.rew"
CARTPOLE = ROOT / "specs" / "dmc" / "cartpole_swingup.rew"
RUN = {"eval_every": 10**6, "eval_episodes": 1, "log_every": 100, "checkpoint_every": 10**6,
       "buffer_capacity": 2000, "max_episode_steps": 100, "progress": False}
AGENTS = {  # tiny versions of every backbone
    "sac": {"preset": "sac-cpu", "warmup_steps": 60, "hidden": 16, "batch_size": 16, "embed_dim": 4},
    "simbav2": {"preset": "cpu-small", "warmup_steps": 60, "critic_width": 16, "actor_width": 16,
                "batch_size": 16, "embed_dim": 4},
    "brc": {"preset": "brc-cpu", "warmup_steps": 60, "critic_width": 16, "actor_width": 16,
            "nominal_batch": 8, "conditioned_batch": 8, "embed_dim": 4},
    "drqv2": {"preset": "drqv2-cpu", "warmup_steps": 60, "hidden_dim": 16, "nominal_batch": 8,
              "conditioned_batch": 8, "embed_dim": 4},
}


def train(tmp_path, agent="sac", family="target_speed", spec=CHEETAH, steps=140, name=None, **over):
    options = {**RUN, **AGENTS[agent], **over}
    return rcrl_backend.train(spec, agent=agent, family=family, steps=steps,
                              out=tmp_path / (name or f"{agent}-{family}"), **options)


@pytest.fixture(scope="module")
def steered(tmp_path_factory):
    return train(tmp_path_factory.mktemp("deploy"))


def own_actions(run, obs, cond):
    """The run's deterministic actions from its whole checkpoint, as evaluation takes them."""
    d = RunDir(run.path)
    setup = d.setup()
    agent, parts, _ = d.load(setup)
    norm = ObsNormalizer(setup.spaces.obs_dim, setup.cfg.normalize_obs)
    norm.load_state_dict(parts["obs_norm"])
    unit = np.asarray(setup.backbone.act(agent, norm(obs), cond, jax.random.key(0), True))
    env = setup.make_env(1, 0)
    return env.to_native(unit)


def test_predict_takes_the_envs_observations_and_gives_its_actions(steered):
    policy = steered.policy()
    obs = np.random.default_rng(0).normal(size=(4, 17))
    single, batch = policy.predict(obs[0]), policy.predict(obs)
    assert single.shape == (6,) and batch.shape == (4, 6)
    assert np.all(batch >= policy.action_low) and np.all(batch <= policy.action_high)
    np.testing.assert_allclose(batch, own_actions(steered, obs, np.int32(0)), rtol=1e-6, atol=1e-6)
    with pytest.raises(UsageError, match="observations of shape"):
        policy.predict(np.zeros(5))


def test_a_reward_is_named_by_its_label_its_instance_or_its_psi(steered):
    policy = steered.policy()
    assert policy.rewards()[:3] == ["nominal", "run_at(v=0)", "run_at(v=1)"]
    row = policy.condition("run_at(v=3)")
    assert row == policy.labels.index("run_at(v=3)") and policy.condition(policy.members[row]) == row
    assert policy.condition("run_at(v = 3.0)") == row  # parsed by the language, not matched as text
    obs = np.random.default_rng(1).normal(size=(3, 17))
    np.testing.assert_allclose(policy.predict(obs, reward="run_at(v=3)"), own_actions(steered, obs, np.int32(row)), atol=1e-6)
    each = policy.predict(obs, reward=["run_at(v=1)", None, "run_at(v=3)"])
    np.testing.assert_allclose(each[2], policy.predict(obs[2], reward="run_at(v=3)"), atol=1e-6)
    with pytest.raises(UsageError, match="not a reward the policy was trained on"):
        policy.predict(obs, reward="run_at(v=2.5)")


def test_the_exported_file_is_small_and_acts_like_the_run(steered, tmp_path):
    policy = steered.policy()
    path = policy.export(tmp_path / "policy.npz")
    with np.load(path) as saved:  # what acting reads, and nothing of the critics, optimizers or replay
        agent = {n.removeprefix("agent/") for n in saved.files if n.startswith("agent/")}
    assert agent and all(n.startswith(("actor/", "critic/embed", "step")) for n in agent), sorted(agent)
    loaded = rcrl_backend.load_policy(path)
    obs = np.random.default_rng(2).normal(size=(5, 17))
    for reward in (None, "run_at(v=5)"):
        np.testing.assert_array_equal(loaded.predict(obs, reward=reward), policy.predict(obs, reward=reward))
    assert loaded.meta["run_id"] == RunDir(steered.path).run_id and loaded.rewards() == policy.rewards()
    script = ("import sys, numpy as np, rcrl_backend; p = rcrl_backend.load_policy(sys.argv[1]); "
              "print(p.predict(np.zeros(17), reward='run_at(v=5)').tolist())")
    fresh = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True, text=True, timeout=120,
                           env={"JAX_PLATFORMS": "cpu", "PATH": ""})
    assert fresh.returncode == 0, fresh.stderr
    np.testing.assert_allclose(json.loads(fresh.stdout), policy.predict(np.zeros(17), reward="run_at(v=5)"),
                               atol=1e-6)


def test_a_file_that_is_not_an_exported_policy_is_a_usage_error(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(UsageError, match="is not an exported policy"):
        rcrl_backend.load_policy(bad)
    with pytest.raises(UsageError, match="no such run directory"):
        rcrl_backend.load_policy(tmp_path / "missing")


def test_an_unconditioned_policy_acts_under_its_nominal_only(tmp_path):
    run = train(tmp_path, family=None, steps=100)
    policy = rcrl_backend.load_policy(run.path)
    assert policy.rewards() == ["nominal"] and policy.predict(np.zeros(17)).shape == (6,)
    with pytest.raises(UsageError, match="without reward conditioning"):
        policy.predict(np.zeros(17), reward="run_at(v=3)")
    doc = run.evaluate(episodes=2)  # a run without a family: the nominal return over N episodes
    assert len(doc["returns"]) == 2 and doc["return"] == pytest.approx(np.mean(doc["returns"]))
    assert doc["return_std"] == pytest.approx(np.std(doc["returns"])) and Path(doc["files"][0]).is_file()


def test_a_continuous_family_is_steered_inside_its_support(tmp_path):
    spec = tmp_path / "cheetah.rew"
    spec.write_text(CHEETAH.read_text() + "family speeds = sample(run_at, v ~ uniform(0.0, 8.0))\n")
    run = train(tmp_path, family="speeds", spec=spec, steps=100)
    policy = run.policy()
    assert policy.cond.kind == "vector" and "run_at(v in [0, 12])" in policy.rewards()
    a, b = policy.condition("run_at(v=1.5)"), policy.condition("run_at(v=6)")
    assert a.shape == (policy.cond.dim,) and not np.allclose(a, b)
    with pytest.raises(UsageError, match="support"):
        policy.condition("run_at(v=10)")
    exported = rcrl_backend.load_policy(policy.export(tmp_path / "p.npz"))
    np.testing.assert_array_equal(exported.predict(np.zeros(17), reward="run_at(v=1.5)"),
                                  policy.predict(np.zeros(17), reward="run_at(v=1.5)"))


@pytest.mark.parametrize("agent", list(AGENTS))
def test_every_backbone_deploys_and_exports_to_onnx(tmp_path, agent):
    import onnxruntime

    run = train(tmp_path, agent=agent, steps=100)
    policy = run.policy()
    assert "target_critic" not in {p[0].name for p, _ in jax.tree_util.tree_flatten_with_path(policy.state)[0]}
    obs = np.random.default_rng(3).normal(size=(4, 17)).astype(np.float32)
    labels = [policy.labels[r] for r in (0, 1, 3, 5)]
    conds = np.array([policy.condition(label) for label in labels])  # rows merged for identical rewards mapped
    want = policy.predict(obs, reward=labels)
    np.testing.assert_allclose(want[1], own_actions(run, obs[1:2], conds[1])[0], atol=1e-6)
    path = deploy.export_onnx(policy, tmp_path / "actor.onnx")
    session = onnxruntime.InferenceSession(str(path))
    got = session.run(None, {"obs": obs, "cond": conds})[0]
    np.testing.assert_allclose(got, want, atol=1e-5)
    meta = session.get_modelmeta().custom_metadata_map
    assert json.loads(meta["labels"]) == policy.labels and json.loads(meta["cond"]) == "embedding"


def pixel_run(tmp_path):
    from rewardlang.bindings import gl

    try:
        gl.select()
    except UsageError as err:
        pytest.skip(f"no offscreen OpenGL here: {err}")
    return train(tmp_path, agent="drqv2", family="prc", spec=CARTPOLE, steps=80, obs="pixels", pixels_size=32,
                 frame_stack=2, name="pixels", feature_dim=8)


def test_a_pixel_policy_stacks_its_frames_and_exports_its_encoder_to_onnx(tmp_path):
    import onnxruntime

    policy = pixel_run(tmp_path).policy()
    assert policy.obs_shape == (32, 32, 6)
    frames = np.random.default_rng(4).integers(0, 255, (3, 32, 32, 3), np.uint8)
    policy.reset()
    first = policy.predict(frames[0])
    np.testing.assert_array_equal(first, policy.predict(np.concatenate([frames[0]] * 2, -1)))  # a reset stack repeats
    second = policy.predict(frames[1])
    np.testing.assert_array_equal(second, policy.predict(np.concatenate([frames[0], frames[1]], -1)))
    stacks = np.stack([np.concatenate([frames[i], frames[i + 1]], -1) for i in range(2)])
    session = onnxruntime.InferenceSession(str(deploy.export_onnx(policy, tmp_path / "pixels.onnx")))
    got = session.run(None, {"obs": stacks, "cond": np.zeros(2, np.int32)})[0]
    np.testing.assert_allclose(got, policy.predict(stacks), atol=1e-5)


@pytest.mark.filterwarnings("ignore:os.fork")  # imageio-ffmpeg's encoder is a child process
@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_play_writes_the_rollouts_side_by_side(steered, tmp_path, suffix):
    import imageio.v3 as imageio

    out = tmp_path / f"steer{suffix}"
    result = CliRunner().invoke(app, ["play", str(steered.path), "--reward", "run_at(v=1)", "--reward", "run_at(v=5)",
                                      "--show", "speed", "--size", "64", "--max-steps", "20", "-o", str(out)])
    assert result.exit_code == 0, result.output
    frames = imageio.imread(out, index=None)
    agent_steps = 20 // RunDir(steered.path).setup().repeat
    assert frames.shape[0] == agent_steps + 1 and frames.shape[2] == 128 and frames.shape[1] >= 64  # + the first
    bad = CliRunner().invoke(app, ["play", str(steered.path), "--reward", "run_at(v=2.5)", "-o", str(out)])
    assert bad.exit_code == 2 and "not a reward the policy was trained on" in bad.output


@pytest.mark.filterwarnings("ignore:os.fork")
def test_export_nominal_eval_and_clips_from_the_command_line(steered, tmp_path):
    out = tmp_path / "p.npz"
    result = CliRunner().invoke(app, ["export", str(steered.path), "-o", str(out)])
    assert result.exit_code == 0 and out.is_file() and "wrote" in result.output, result.output
    result = CliRunner().invoke(app, ["eval", str(steered.path), "--nominal", "--episodes", "1", "--out", str(tmp_path)])
    assert result.exit_code == 0 and "nominal return" in result.output, result.output
    assert json.loads((tmp_path / "nominal.json").read_text())["episodes"] == 1
    clips = tmp_path / "clips"
    result = CliRunner().invoke(app, ["eval", str(steered.path), "--members", "2", "--episodes", "1", "--out",
                                      str(tmp_path), "--video", str(clips)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in clips.iterdir()) == ["000.mp4", "013.mp4"]  # the nominal and run_at(v=12)


@pytest.mark.filterwarnings("ignore:os.fork")
def test_the_readme_deploy_example_runs(steered, tmp_path):
    text = (ROOT / "README.md").read_text()
    code = text.split("## Deploy a steerable policy", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    assert len(code.strip().splitlines()) <= 10
    exec(compile(code.replace("runs/steer", str(steered.path)).replace("steer.mp4", str(tmp_path / "s.gif")),
                 "README", "exec"), {})
    assert (tmp_path / "s.gif").is_file()


def test_a_multi_task_policy_is_steered_by_its_task_names(tmp_path):
    run = train(tmp_path, agent="brc", family=None, spec=ROOT / "specs/dmc/walker_walk.rew", steps=120,
                tasks="tasks", num_envs=3)
    policy = run.policy()
    tasks = policy.rewards()
    assert tasks[1:] == ["stand_only", "walk", "run"]
    obs = np.zeros((3, 24))
    actions = policy.predict(obs, reward=tasks[1:])
    for i, task in enumerate(tasks[1:]):
        np.testing.assert_allclose(actions[i], policy.predict(obs[i], reward=task), atol=1e-6)
    other = policy.members[2].copy()
    other[-1] += 0.5  # a coefficient no task has
    with pytest.raises(UsageError, match="not a reward the policy was trained on"):
        policy.predict(obs[0], reward=list(other))


def test_a_gymnasium_mujoco_policy_plays_through_the_envs_own_camera(tmp_path):
    import imageio.v3 as imageio

    run = train(tmp_path, family=None, spec=ROOT / "specs/gym/half_cheetah.rew", steps=80)
    from rcrl_backend.video import play

    doc = play(run.path, [None], tmp_path / "gym.gif", size=32, max_steps=5)
    assert doc["frames"] == 6 and imageio.imread(tmp_path / "gym.gif", index=None).shape[:3] == (6, 64, 32)  # the caption rounds the height up to 16s
    assert play(run.path, [None], tmp_path / "every.gif", size=32, max_steps=5, every=2)["frames"] == 3  # 0, 2, 4


@pytest.mark.parametrize("args", [["export", "{run}", "-o", "{run}/policy.npz"],
                                  ["play", "{run}", "-o", "{run}/eval/steer.gif"],
                                  ["eval", "{run}", "--episodes", "1", "--members", "1", "--video", "{run}/clips"]])
def test_no_command_writes_what_it_makes_into_the_run_it_reads(steered, args):
    before = sorted(p.relative_to(steered.path) for p in steered.path.rglob("*"))
    result = CliRunner().invoke(app, [a.format(run=steered.path) for a in args])
    assert result.exit_code == 2 and "a command never writes into its source" in result.output, result.output
    assert sorted(p.relative_to(steered.path) for p in steered.path.rglob("*")) == before
