"""Pixel observations of dm_control envs: the offscreen OpenGL backend, rendering, frame stacks.

As DrQ-v2 renders them (facebookresearch/drqv2, `dmc.py`): an RGB frame of the task's camera
(camera 0; quadruped's camera 2) rendered by `physics.render` once per agent step, after the last
repeated env step, and the S newest frames of the episode stacked along the channels, oldest
first, (H, W, 3 S) uint8; at the start of an episode the first frame is repeated. Frames are
observations only: rewards still come from the spec's signals at every repeated env step.

The OpenGL backend they render with is chosen by `rewardlang.bindings.gl.select`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rcrl_backend.errors import UsageError

DEFAULT_CAMERAS = {"quadruped": 2}  # DrQ-v2's choice; every other domain renders camera 0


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
