"""Videos of a steerable policy: one episode per reward, side by side, each panel captioned with
its reward and a running behaviour figure (`rewardlang play`), and one clip per member of an
evaluation sweep (`rewardlang eval --video`).

Every panel is an env of its own, stepped together under one policy, each conditioned on its
reward (`Policy.predict` with one reward per row). Frames come from the env's own renderer:
dm_control's `physics.render` with the run's camera, a gymnasium MuJoCo env's `MujocoRenderer`;
the offscreen OpenGL backend is chosen as for pixel observations (`rewardlang.bindings.gl`). A panel whose
episode ended keeps its last frame. imageio writes the file (.mp4 through imageio-ffmpeg, .gif
through Pillow: the `video` extra); Pillow draws the captions.
"""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import numpy as np

from rcrl_backend.errors import UsageError

CAPTION = 28  # pixels of the caption strip above each panel (two lines), at least


def play(run_path: Path, rewards: list[str | None], out: Path, *, show: str | None = None, seed: int = 0,
         size: int = 240, fps: int | None = None, max_steps: int | None = None, every: int = 1) -> dict:
    """Roll the run's deterministic policy once under each of `rewards` (None: the nominal) and
    write the panels side by side to `out` (.mp4 or .gif), a frame every `every` agent steps (a
    whole episode in a short file); -> what was written."""
    from rcrl_backend.deploy import load_policy
    from rcrl_backend.envs import pixels
    from rewardlang.bindings import gl
    from rcrl_backend.run import RunDir, outside_source

    outside_source(run_path, out, "video", "-o")
    imageio, draw = _writers(out)
    if not rewards:
        raise UsageError("play needs at least one --reward")
    run = RunDir(run_path)
    setup = run.setup(run.config)
    policy = load_policy(run.path)
    for reward in rewards:  # a reward the policy was not trained for fails here, before any rollout
        policy.condition(reward)
    if show is not None and show not in setup.compiled.spec.signals:
        raise UsageError(f"--show {show}: the spec has no signal '{show}' (signals: "
                         f"{', '.join(setup.compiled.spec.signals)})")
    gl.select()  # before any renderer: MuJoCo reads MUJOCO_GL once
    env = setup.make_env(len(rewards), seed)
    camera = setup.cfg.pixels_camera if setup.cfg.obs == "pixels" else pixels.default_camera(
        setup.binding.id.split("-", 1)[0])
    renderers = [_renderer(bound, size, camera) for bound in env.envs]
    try:
        frames, shown = _roll(policy, env, setup, [r for r, _ in renderers], rewards, show, draw, max_steps, every)
    finally:  # free the GL contexts here, on this thread, not at interpreter exit
        for _, close in renderers:
            close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rate = fps or 30
    video = np.stack(frames)
    video = np.pad(video, ((0, 0), (0, 0), (0, -video.shape[2] % 16), (0, 0)), constant_values=255)
    with warnings.catch_warnings():  # the encoder runs in a child process; JAX warns of any fork
        warnings.filterwarnings("ignore", message="os.fork")
        timing = {"duration": 1000.0 / rate, "loop": 0} if out.suffix == ".gif" else {"fps": rate}
        imageio.imwrite(out, video, **timing)
    return {"file": str(out), "frames": len(frames), "size": frames[0].shape[:2], "fps": rate,
            "rewards": [r or "nominal" for r in rewards],
            "shown": {r or "nominal": (float(np.mean(v)) if v else None) for r, v in zip(rewards, shown)}}


def _roll(policy, env, setup, render, rewards, show, draw, max_steps, every) -> tuple[list, list]:
    """One episode per panel, stepped together; -> (the frames, each panel's `--show` values)."""
    obs = env.reset(np.arange(len(rewards)) + env.seed)
    done = np.zeros(len(rewards), bool)
    shown = [[] for _ in rewards]
    frames = [_panels(render, None, rewards, shown, show, draw)]
    limit, steps = max_steps or setup.cfg.max_episode_steps, 0
    while not done.all() and steps * setup.repeat < limit:
        action = policy.predict(obs, reward=list(rewards)) if len(rewards) > 1 else \
            policy.predict(obs, reward=rewards[0])
        step = env.step(_unit(action, policy))
        steps += 1
        ended = step.terminated | step.truncated  # those envs have started their next episode
        for i, bound in enumerate(env.envs):
            if show is not None and not (done[i] or ended[i]):
                shown[i].append(float(np.mean(bound.read_signals()[show])))
        done |= ended
        if steps % every == 0 or done.all():
            frames.append(_panels(render, done, rewards, shown, show, draw, frames[-1]))
        obs = step.obs
    return frames, shown


def clips(run_path: Path, doc: dict, out: Path, **options) -> list[dict]:
    """One clip per member an evaluation (`evaluate.sweep` or `evaluate.nominal`) steered to, into
    directory `out`: each member under its own conditioning, or the nominal alone when the sweep
    judged one set of rollouts under every member's reward."""
    from rcrl_backend.run import outside_source

    out = Path(out)
    outside_source(run_path, out, "video directory", "--video")
    steered = doc.get("conditioning") == "member"
    if steered and doc["continuous"] and any(e["label"].startswith("delta=") for e in doc["members"]):
        raise UsageError("--video: the members of a continuous perturb family have no name to steer by; "
                         "roll them from Python (`Policy.predict` takes psi vectors)")
    rewards = [(e["label"], f"{e['member']:03d}") for e in doc["members"]] if steered else [(None, "nominal")]
    return [play(run_path, [reward], out / f"{stem}.mp4", **options) for reward, stem in rewards]


def _unit(action: np.ndarray, policy) -> np.ndarray:
    """Env-space actions back to [-1, 1], what `VecEnv.step` takes."""
    span = policy.action_high - policy.action_low
    return 2.0 * (np.asarray(action, np.float64) - policy.action_low) / np.where(span == 0, 1.0, span) - 1.0


def _writers(out: Path):
    if Path(out).suffix not in (".mp4", ".gif"):
        raise UsageError(f"{out}: a video is written as .mp4 or .gif")
    try:
        import imageio.v3 as imageio
        from PIL import Image, ImageDraw
    except ImportError:
        raise UsageError("videos need imageio and Pillow: pip install 'rewardlang[video]'") from None
    if Path(out).suffix == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise UsageError("an .mp4 needs imageio-ffmpeg: pip install 'rewardlang[video]' (or write a .gif)")

    def caption(frame: np.ndarray, lines: list[str]) -> np.ndarray:
        """The frame under a white strip with `lines`; its height rounds the panel up to a multiple
        of 16, the macro block video codecs want."""
        height = CAPTION + (-(frame.shape[0] + CAPTION) % 16)
        strip = Image.new("RGB", (frame.shape[1], height), (255, 255, 255))
        pen = ImageDraw.Draw(strip)
        for k, line in enumerate(lines):
            pen.text((4, 2 + 12 * k), line, fill=(0, 0, 0))
        return np.concatenate([np.asarray(strip), frame], axis=0)

    return imageio, caption


def _renderer(bound, size: int, camera: int):
    """(`render() -> (size, size, 3) uint8` of one bound env's current state, `close()`)."""
    raw = bound.raw
    physics = getattr(raw, "physics", None)
    if physics is not None:  # dm_control
        return (lambda: physics.render(height=size, width=size, camera_id=camera)), physics.free
    model, data = getattr(raw.unwrapped, "model", None), getattr(raw.unwrapped, "data", None)
    if model is None or data is None:
        raise UsageError(f"{type(raw.unwrapped).__name__} does not render offscreen here: videos need a "
                         f"dm_control task or a gymnasium MuJoCo env")
    from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

    own = getattr(raw.unwrapped, "mujoco_renderer", None)  # the env's camera: its distance, elevation, tracking
    renderer = MujocoRenderer(model, data, getattr(own, "default_cam_config", None), width=size, height=size,
                              camera_id=getattr(own, "camera_id", None))
    return (lambda: renderer.render("rgb_array")), renderer.close


def _panels(render, done, rewards, shown, show, caption, previous=None) -> np.ndarray:
    """One video frame: every env's panel, captioned; an ended episode's panel is kept as it was."""
    panels = []
    width = None if previous is None else previous.shape[1] // len(rewards)
    for i, reward in enumerate(rewards):
        if done is not None and done[i] and previous is not None:
            panels.append(previous[:, i * width:(i + 1) * width])
            continue
        frame = np.asarray(render[i](), np.uint8)
        lines = [reward or "nominal"]
        if show is not None and shown[i]:
            lines.append(f"{show} {shown[i][-1]:.2f}, mean {np.mean(shown[i]):.2f}")
        panels.append(caption(frame, lines))
    return np.concatenate(panels, axis=1)
