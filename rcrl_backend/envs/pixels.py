"""Pixel observations of dm_control envs: the offscreen OpenGL backend, rendering, frame stacks.

As DrQ-v2 renders them (facebookresearch/drqv2, `dmc.py`): an RGB frame of the task's camera
(camera 0; quadruped's camera 2) rendered by `physics.render` once per agent step, after the last
repeated env step, and the S newest frames of the episode stacked along the channels, oldest
first, (H, W, 3 S) uint8; at the start of an episode the first frame is repeated. Frames are
observations only: rewards still come from the spec's signals at every repeated env step.

dm_control reads `MUJOCO_GL` once, when its rendering module loads. `select_gl` picks the backend
for this process: a user's own `MUJOCO_GL` as it is, otherwise the first of EGL and OSMesa that
can create a context, each tried in a child process (a failed try can leave PyOpenGL bound to
the wrong platform in this one). If dm_control was loaded without a renderer (the bindings load
it so on a headless machine when only rewards are needed), its rendering module is reloaded with
the chosen backend. When nothing renders, a UsageError names the system library to install.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from rcrl_backend.errors import UsageError

BACKENDS = {"egl": "libegl1 with Mesa's EGL driver (Debian/Ubuntu: libegl1 libegl-mesa0)",
            "osmesa": "libosmesa6 (OSMesa)"}
DISABLED = ("disable", "disabled", "off", "false", "0")
DEFAULT_CAMERAS = {"quadruped": 2}  # DrQ-v2's choice; every other domain renders camera 0
_PROBE = "from dm_control._render import Renderer; Renderer(max_width=16, max_height=16).free()"


@dataclass(frozen=True)
class Pixels:
    """What the agent sees: size x size RGB frames of `camera`, `stack` of them."""

    size: int = 84
    camera: int = 0
    stack: int = 3

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.size, self.size, 3 * self.stack)

    def render(self, bound_env) -> np.ndarray:
        """One (size, size, 3) uint8 frame of a bound dm_control env's current state."""
        return bound_env.raw.physics.render(height=self.size, width=self.size, camera_id=self.camera)

    def check(self, bound_env) -> None:
        """A camera the model lacks is a UsageError (dm_control's own error would be a traceback)."""
        cameras = bound_env.raw.physics.model.ncam
        if not 0 <= self.camera < cameras:
            raise UsageError(f"pixels_camera {self.camera}: this task's model has cameras 0..{cameras - 1}")

    def first(self, frame: np.ndarray) -> np.ndarray:
        """The stack at an episode's start: its first frame, repeated."""
        return np.concatenate([frame] * self.stack, axis=-1)

    def push(self, stack: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """The stack with its oldest frame dropped and `frame` appended."""
        return np.concatenate([stack[..., 3:], frame], axis=-1)


def default_camera(domain: str) -> int:
    return DEFAULT_CAMERAS.get(domain, 0)


def probe(backend: str) -> str | None:
    """None if dm_control creates an offscreen context with `backend` (tried in a child process),
    else the last line of the error it gave."""
    env = {**os.environ, "MUJOCO_GL": backend}
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                              timeout=120)
    except subprocess.TimeoutExpired:
        return "creating a context did not finish in 120 s"
    if done.returncode == 0:
        return None
    lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {done.returncode}"


def no_gl_message(failures: dict[str, str]) -> str:
    tried = "; ".join(f"{name}: {why}" for name, why in failures.items())
    return (f"pixel observations need offscreen OpenGL, and no backend works ({tried}); install "
            f"{' or '.join(BACKENDS[name] for name in failures)}, or set MUJOCO_GL to a backend that works")


def select_gl() -> str:
    """Make dm_control render offscreen in this process; -> the backend (see the module docstring)."""
    loaded = sys.modules.get("dm_control._render")
    if loaded is not None and loaded.BACKEND in ("egl", "osmesa", "glfw"):
        return loaded.BACKEND
    chosen = os.environ.get("MUJOCO_GL")
    if chosen is not None and chosen.strip().lower() in DISABLED:
        raise UsageError(f"MUJOCO_GL={chosen} turns rendering off, and pixel observations need it: unset "
                         f"MUJOCO_GL (EGL, then OSMesa, is picked) or set MUJOCO_GL=egl")
    if chosen is None:
        failures = {}
        for name in BACKENDS:
            failures[name] = probe(name)
            if failures[name] is None:
                chosen = name
                break
        else:
            raise UsageError(no_gl_message(failures))
        os.environ["MUJOCO_GL"] = chosen
    try:
        if loaded is None:
            loaded = importlib.import_module("dm_control._render")
        else:
            loaded = importlib.reload(loaded)
        loaded.Renderer(max_width=16, max_height=16).free()
    except Exception as err:  # noqa: BLE001 - whatever the GL stack raises, the advice is the same
        raise UsageError(f"MUJOCO_GL={chosen}: dm_control cannot render offscreen ({err}); install "
                         f"{BACKENDS.get(chosen, 'what that backend needs')}, or unset MUJOCO_GL to let EGL, "
                         f"then OSMesa, be picked") from None
    return loaded.BACKEND
