"""Uniform replay of agent-step transitions with the spec's stored values per repeated env step.

A transition keeps `stored` of shape (R, k): one row of the compiled spec's stored layout for each of
the R env steps one agent step repeated its action over, so the reward of ANY family member is exact
on replayed data, even for nonlinear rewards. An episode can end inside an action repeat; the rows
after its end are padding. `n_valid` (one byte per transition) says how many rows are real, and a
sampled batch carries `mask` (B, R) float32 = 1 on real rows, 0 on padding:

    r = sum_j where(mask[:, j] > 0, compiled.reward(psi, stored[:, j]), 0)

Padding rows are copies of the last real row (finite, reward-valid values), so a reward evaluated on
them is finite and `where`/multiplication by the mask both give exactly zero contribution.

Observations are stored raw; the trainer normalizes a batch with the current running statistics.
The memory RCRL adds over a scalar-reward buffer is the stored values only: R * k float32 per
transition (plus the one-byte row count when R > 1).
"""

from __future__ import annotations

import numpy as np

FIELDS = ("obs", "action", "next_obs", "terminated", "stored", "n_valid")


class ReplayBuffer:
    """A NumPy ring buffer; `add` takes a batch of transitions from N envs at once."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, repeat: int, stored_dim: int):
        self.capacity = int(capacity)
        self.repeat = int(repeat)
        self.data = {
            "obs": np.zeros((self.capacity, obs_dim), np.float32),
            "action": np.zeros((self.capacity, action_dim), np.float32),
            "next_obs": np.zeros((self.capacity, obs_dim), np.float32),
            "terminated": np.zeros((self.capacity,), np.float32),
            "stored": np.zeros((self.capacity, self.repeat, stored_dim), np.float32),
            "n_valid": np.zeros((self.capacity,), np.uint8),
        }
        self.pos = 0  # next slot to write
        self.size = 0  # filled slots

    def add(self, obs, action, next_obs, terminated, stored, n_valid) -> None:
        """Append a batch of n transitions (leading dim n on every array)."""
        n = len(obs)
        idx = (self.pos + np.arange(n)) % self.capacity
        for name, value in zip(FIELDS, (obs, action, next_obs, terminated, stored, n_valid)):
            self.data[name][idx] = value
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, rng: np.random.Generator, batch_size: int) -> dict[str, np.ndarray]:
        """Uniform sample with replacement; returns obs, action, next_obs, terminated, stored, mask."""
        idx = rng.integers(0, self.size, size=batch_size)
        batch = {name: self.data[name][idx] for name in FIELDS if name != "n_valid"}
        batch["mask"] = row_mask(self.data["n_valid"][idx], self.repeat)
        return batch

    def state_dict(self) -> dict[str, np.ndarray]:
        """The filled part only, oldest first, so a checkpoint costs what was collected."""
        if self.size < self.capacity:
            order = np.arange(self.size)
        else:
            order = (self.pos + np.arange(self.capacity)) % self.capacity
        state = {name: self.data[name][order] for name in FIELDS}
        state["size"] = np.asarray(self.size)
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore from `state_dict` (the capacity may differ; the newest transitions are kept)."""
        size = int(state["size"])
        keep = min(size, self.capacity)
        for name in FIELDS:
            if state[name].shape[1:] != self.data[name].shape[1:]:
                raise ValueError(
                    f"replay field {name!r} has shape {state[name].shape[1:]} in the checkpoint, "
                    f"{self.data[name].shape[1:]} here"
                )
            self.data[name][:keep] = state[name][size - keep :]
        self.size = keep
        self.pos = keep % self.capacity


def row_mask(n_valid: np.ndarray, repeat: int) -> np.ndarray:
    """(n,) row counts -> (n, R) float32 mask of the real rows."""
    return (np.arange(repeat)[None, :] < np.asarray(n_valid)[:, None]).astype(np.float32)
