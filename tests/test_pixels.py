"""Pixel observations of dm_control specs: rendered frame stacks, the frame replay that keeps each
frame once, resume with the same frames, and the offscreen OpenGL backend (chosen automatically,
or a usage error naming what to install)."""

import ctypes.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rewardlang
from rcrl_backend import config
from rcrl_backend.envs import pixels
from rcrl_backend.envs import VecEnv
from rcrl_backend.errors import UsageError
from rcrl_backend.replay.frames import FrameReplay
from rcrl_backend.loop import Trainer
from rcrl_backend.metrics import MetricsWriter
from rcrl_backend.run import RunDir, make_setup
from rewardlang.bindings import bind
from rewardlang.bindings import gl as opengl

CARTPOLE = "specs/dmc/cartpole_swingup.rew"
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def gl():
    try:
        return opengl.select()
    except UsageError as err:
        pytest.skip(f"no offscreen OpenGL here: {err}")


@pytest.fixture(scope="module")
def cartpole():
    return rewardlang.compile(rewardlang.load(CARTPOLE), seed=0)


def _env(compiled, n=1, size=84, max_episode_steps=1000, seed=0):
    return VecEnv(bind(compiled.spec.env), compiled, n, seed, 2, max_episode_steps, pixels.Pixels(size, 0, 3))


def test_the_agent_sees_stacked_84x84_frames_of_camera_0(gl, cartpole):
    env = _env(cartpole)
    physics = env.envs[0].raw.physics
    obs = env.reset()
    assert obs.shape == (1, 84, 84, 9) and obs.dtype == np.uint8
    first = physics.render(84, 84, camera_id=0)
    for k in range(3):  # a reset repeats the first frame
        np.testing.assert_array_equal(obs[0, ..., 3 * k:3 * k + 3], first)
    step = env.step(np.full((1, 1), 0.8))
    np.testing.assert_array_equal(step.next_obs[0, ..., 6:], physics.render(84, 84, camera_id=0))
    np.testing.assert_array_equal(step.next_obs[0, ..., :6], obs[0, ..., 3:])
    assert not np.array_equal(step.next_obs[0, ..., 6:], first)  # the cart moved


def test_pixel_envs_store_the_rewards_of_state_envs(gl, cartpole):
    """Frames are observations only: the stored values (and so every relabelled reward) are the
    state env's, step for step."""
    a, b = _env(cartpole, 2, size=16), VecEnv(bind(cartpole.spec.env), cartpole, 2, 0, 2)
    a.reset(), b.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-1, 1, (2, 1))
        x, y = a.step(action), b.step(action)
        np.testing.assert_array_equal(x.stored, y.stored)
        np.testing.assert_array_equal(x.reward, y.reward)


def test_frame_replay_rebuilds_the_stacks_the_envs_produced(gl, cartpole):
    """Two envs, 5-agent-step episodes, a ring of 10 transitions: after 23 agent steps (episode
    starts and both rings wrapped) every transition the replay still samples has the obs and
    next_obs stacks the envs gave, each frame was written once, and a 3-step window's next_obs is
    the stack after its last real step (the final one where its episode ended)."""
    env = _env(cartpole, 2, size=12, max_episode_steps=10)
    replay = FrameReplay(10, (12, 12, 3), 3, 1, 2, cartpole.stored.size, num_envs=2)
    windows = FrameReplay(10, (12, 12, 3), 3, 1, 2, cartpole.stored.size, num_envs=2, nstep=3)
    obs, rng, seen, history = env.reset(), np.random.default_rng(0), {}, ([], [])
    starts = 2
    for _ in range(23):
        action = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        step = env.step(action)
        for buffer in (replay, windows):
            buffer.add(obs, action, step.next_obs, step.terminated, step.stored, step.n_valid, step.truncated)
        for i in range(2):
            seen[float(action[i, 0])] = (obs[i], step.next_obs[i], i, len(history[i]))
            history[i].append((step.next_obs[i], bool(step.terminated[i] or step.truncated[i])))
        starts += len(step.episodes)
        obs = step.obs
    assert starts > 2 and replay.written == 46 + starts  # a new frame per transition, one per episode start
    batch = replay.sample(np.random.default_rng(1), 400)
    assert len(set(batch["action"][:, 0])) >= 8
    for b in range(len(batch["action"])):
        want_obs, want_next, _, _ = seen[float(batch["action"][b, 0])]
        np.testing.assert_array_equal(batch["obs"][b], want_obs)
        np.testing.assert_array_equal(batch["next_obs"][b], want_next)
    batch = windows.sample(np.random.default_rng(2), 400)
    for b in range(len(batch["action"])):
        want_obs, _, i, t = seen[float(batch["action"][b, 0])]
        window = history[i][t:t + 3]
        steps = next((k + 1 for k, (_, done) in enumerate(window) if done), 3)
        assert batch["steps"][b] == steps and len(window) >= steps
        np.testing.assert_array_equal(batch["obs"][b], want_obs)
        np.testing.assert_array_equal(batch["next_obs"][b], window[steps - 1][0])


def test_a_restored_pixel_env_renders_the_frames_of_an_uninterrupted_one(gl, cartpole):
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (9, 2, 1))
    env = _env(cartpole, 2, size=16, max_episode_steps=10)
    env.reset()
    for a in actions[:7]:
        env.step(a)
    restored = _env(cartpole, 2, size=16, max_episode_steps=10)
    np.testing.assert_array_equal(restored.load_state_dict(env.state_dict()), env.obs)
    for a in actions[7:]:
        x, y = env.step(a), restored.step(a)
        np.testing.assert_array_equal(x.next_obs, y.next_obs)
        np.testing.assert_array_equal(x.obs, y.obs)


def test_a_pixel_run_resumes_from_its_checkpoint_with_the_same_frames(gl, cartpole, tmp_path):
    """A trainer on pixels (random actions of the warm-up, 3-step replay) saves, a fresh one
    restores, and both go on identically: the same observations, replay frames and counters."""
    cfg = config.build("drqv2", "drqv2-cpu", {
        "obs": "pixels", "pixels_size": 16, "num_envs": 2, "max_episode_steps": 20, "buffer_capacity": 40,
        "eval_episodes": 1,
        "steps": 10_000, "agent": {"warmup_steps": 10**6, "hidden_dim": 16, "feature_dim": 8, "nstep": 3}})
    setup = make_setup(cartpole, cfg)
    assert setup.cfg.normalize_obs is False and setup.spaces.obs_shape == (16, 16, 9)
    run = RunDir(tmp_path / "run")
    a = Trainer(setup, run)
    writer = MetricsWriter(run.path, tensorboard=False)
    for _ in range(13):
        a.collect(writer)
    path = a.save()
    b = Trainer(setup, run)
    b.restore(path)
    np.testing.assert_array_equal(b.obs, a.obs)
    for _ in range(12):
        a.collect(writer)
        b.collect(writer)
    x, y = a.state_arrays(), b.state_arrays()
    assert sorted(x) == sorted(y) and x["replay/frames"].shape[1:] == (16, 16, 3)
    for name in x:
        np.testing.assert_array_equal(x[name], y[name], err_msg=name)
    assert json.dumps(a.meta()) == json.dumps(b.meta())  # counters and the sampling RNG
    batch = b.replay.sample(np.random.default_rng(0), 8)
    assert batch["obs"].shape == (8, 16, 16, 9) and batch["obs"].dtype == np.uint8
    assert batch["stored"].shape[:2] == (8, 3)


def test_no_offscreen_gl_is_a_usage_error_naming_the_libraries(monkeypatch):
    monkeypatch.delitem(sys.modules, "dm_control._render", raising=False)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(opengl, "probe", lambda backend: f"cannot load lib{backend}")
    with pytest.raises(UsageError) as err:
        opengl.select()
    assert "libegl1" in str(err.value) and "libosmesa6" in str(err.value)
    assert "MUJOCO_GL" not in os.environ


def test_rendering_turned_off_by_the_user_is_a_usage_error(monkeypatch):
    monkeypatch.delitem(sys.modules, "dm_control._render", raising=False)
    monkeypatch.setenv("MUJOCO_GL", "disable")
    with pytest.raises(UsageError, match="MUJOCO_GL=disable turns rendering off"):
        opengl.select()


def test_pixels_for_an_agent_that_reads_state_vectors_are_a_usage_error(gl, cartpole):
    with pytest.raises(UsageError, match="agent 'simbav2' reads state vectors"):
        make_setup(cartpole, config.build("simbav2", None, {"obs": "pixels"}))


def test_a_camera_the_task_lacks_is_a_usage_error(cartpole):
    with pytest.raises(UsageError, match="pixels_camera 7: this task's model has cameras 0..1"):
        VecEnv(bind(cartpole.spec.env), cartpole, 1, 0, 2, pixels=pixels.Pixels(16, 7, 3))


def test_pixels_of_a_gym_spec_are_a_usage_error():
    compiled = rewardlang.compile(rewardlang.load("specs/gym/hopper.rew"), seed=0)
    with pytest.raises(UsageError, match="renders dm_control tasks"):
        make_setup(compiled, config.build("simbav2", None, {"obs": "pixels"}))


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is not None, reason="OSMesa is installed here")
def test_train_with_pixels_and_no_working_gl_exits_2_naming_what_to_install(tmp_path):
    """EGL's driver hidden (glvnd finds no vendor) and no OSMesa: `train --obs pixels` tries both
    and stops with exit 2 and the libraries to install, before anything is written."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env |= {"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent", "PYTHONPATH": str(ROOT)}
    out = tmp_path / "run"
    done = subprocess.run([str(Path(sys.executable).parent / "rewardlang"), "train", CARTPOLE, "--obs", "pixels",
                           "--steps", "10", "--out", str(out)], env=env, cwd=ROOT, capture_output=True,
                          text=True, timeout=240)
    assert done.returncode == 2, done.stderr
    assert "no backend works" in done.stderr and "libegl1" in done.stderr and "libosmesa6" in done.stderr
    assert "Traceback" not in done.stderr and not out.exists()
