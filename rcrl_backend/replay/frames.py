"""A replay of pixel transitions that keeps every rendered frame once.

A pixel observation is a stack of the S newest frames of an episode (oldest first along the
channels, the first frame repeated at the start, see `rcrl_backend.envs.pixels`), so consecutive
observations of one env share S - 1 frames and storing stacks would keep every frame 2S times.
Here each frame is written once into a frame ring (uint8, H x W x 3), and a transition keeps the
ring indices of its obs and next_obs stacks (2S int64); `sample` gathers the stacks from them.
`add` takes the stacks the envs produce and recognizes what is new: per env, the reset frame
when an episode starts (the env's previous transition ended one, or there was none) and the
newest frame of `next_obs`. That relies on what `VecEnv` guarantees: an env's obs is the next_obs
of its previous transition unless that one ended the episode.

Memory: a transition costs one frame, 3 H W bytes (21,168 at 84 x 84), plus 2S * 8 bytes of
indices and the state replay's action and stored values; the ring holds 2% more frames than
transitions (the reset frames: dm_control episodes are 500 agent steps at action repeat 2) plus
S per env. The default pixel capacity (`TrainConfig.buffer_capacity`: 100,000 transitions)
takes about 2.2 GB; 1e6 transitions, DrQ-v2's own size, would need about 22 GB. A transition
whose oldest frame was overwritten (possible only with many very short episodes) is no longer
sampled. Checkpoints keep the filled part only: the frames from the oldest one a kept
transition refers to.
"""

from __future__ import annotations

import numpy as np

from rcrl_backend.replay import ReplayBuffer


class FrameReplay(ReplayBuffer):
    """`ReplayBuffer` with pixel observations (H, W, 3 S) uint8 stored as frame indices."""

    forgets = True

    def __init__(self, capacity: int, frame_shape: tuple[int, int, int], stack: int, action_dim: int,
                 repeat: int, stored_dim: int, *, num_envs: int = 1, nstep: int = 1):
        self.stack = int(stack)
        super().__init__(capacity, None, action_dim, repeat, stored_dim, num_envs=num_envs, nstep=nstep)
        self.frame_shape = tuple(frame_shape)
        self.frame_capacity = self.capacity + self.capacity // 50 + self.stack * self.num_envs
        self.frames = np.zeros((self.frame_capacity, *self.frame_shape), np.uint8)
        self.written = 0  # frames written so far (a frame's ring slot is its number % frame_capacity)
        self.oldest = 0  # the oldest frame still in the ring
        self.live = np.full((self.num_envs, self.stack), -1, np.int64)  # each env's current obs stack

    def _obs_fields(self, obs_dim) -> dict[str, np.ndarray]:
        return {"obs_idx": np.zeros((self.capacity, self.stack), np.int64),
                "next_idx": np.zeros((self.capacity, self.stack), np.int64)}

    def _append(self, frame: np.ndarray) -> int:
        number = self.written
        self.frames[number % self.frame_capacity] = frame
        self.written += 1
        self.oldest = max(self.oldest, self.written - self.frame_capacity)
        return number

    def _write_obs(self, idx, obs, next_obs, done) -> None:
        if len(idx) != self.num_envs:
            raise ValueError(f"a frame replay of {self.num_envs} envs adds {self.num_envs} transitions at "
                             f"a time, got {len(idx)}")
        channels = self.frame_shape[-1]
        for e, slot in enumerate(idx):
            current = self.live[e]
            if current[0] < self.oldest:  # an episode starts: its first frame, repeated
                current = np.full(self.stack, self._append(obs[e][..., -channels:]))
            following = np.append(current[1:], self._append(next_obs[e][..., -channels:]))
            self.data["obs_idx"][slot] = current
            self.data["next_idx"][slot] = following
            self.live[e] = -1 if done[e] else following

    def _stacks(self, numbers: np.ndarray) -> np.ndarray:
        """(B, S) frame numbers -> (B, H, W, 3 S) stacks, oldest frame first along the channels."""
        frames = self.frames[numbers % self.frame_capacity]  # (B, S, H, W, 3)
        b, s, h, w, c = frames.shape
        return np.moveaxis(frames, 1, 3).reshape(b, h, w, s * c)

    def _obs(self, idx) -> np.ndarray:
        return self._stacks(self.data["obs_idx"][idx])

    def _next_obs(self, idx) -> np.ndarray:
        return self._stacks(self.data["next_idx"][idx])

    def _kept(self, idx) -> np.ndarray:
        return self.data["obs_idx"][idx, 0] >= self.oldest

    def state_dict(self) -> dict[str, np.ndarray]:
        state = super().state_dict()
        refs = [state["obs_idx"][:, 0], self.live[self.live >= 0]]
        first = max(min([self.written, *(int(r.min()) for r in refs if len(r))]), self.oldest)
        state["frames"] = self.frames[np.arange(first, self.written) % self.frame_capacity]
        state["frames_end"] = np.asarray(self.written)
        state["live"] = self.live.copy()
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        if state["live"].shape != self.live.shape or state["frames"].shape[1:] != self.frames.shape[1:]:
            raise ValueError(f"the checkpoint's frame replay holds {state['live'].shape[0]} envs of frames "
                             f"{state['frames'].shape[1:]}, here {self.num_envs} of {self.frames.shape[1:]}")
        super().load_state_dict({k: v for k, v in state.items() if k not in ("frames", "frames_end", "live")})
        end, frames = int(state["frames_end"]), state["frames"]
        keep = min(len(frames), self.frame_capacity)
        self.frames[np.arange(end - keep, end) % self.frame_capacity] = frames[len(frames) - keep:]
        self.written, self.oldest = end, end - keep
        self.live = np.asarray(state["live"], np.int64).copy()
