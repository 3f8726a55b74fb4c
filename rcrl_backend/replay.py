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

    def all(self) -> dict[str, np.ndarray]:
        """Every stored transition's `stored` (n, R, k) and `mask` (n, R)."""
        return {"stored": self.data["stored"][: self.size],
                "mask": row_mask(self.data["n_valid"][: self.size], self.repeat)}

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


class TaskReplay:
    """One `ReplayBuffer` per task for multi-task training (env i collects task i), as BRC keeps
    them: every task holds as many transitions, and `sample` draws equally many from each (the
    remainder of the batch from the first tasks), with `task` (B,) int32: each one's family row."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, repeat: int, stored_dim: int,
                 rows):
        self.rows = np.asarray(rows, np.int32)
        per_task = max(int(capacity) // len(self.rows), 1)
        self.buffers = [ReplayBuffer(per_task, obs_dim, action_dim, repeat, stored_dim) for _ in self.rows]

    @property
    def size(self) -> int:
        return sum(b.size for b in self.buffers)

    def add(self, obs, action, next_obs, terminated, stored, n_valid) -> None:
        """One transition per env, env i of task i."""
        for i, buffer in enumerate(self.buffers):
            buffer.add(obs[i:i + 1], action[i:i + 1], next_obs[i:i + 1], terminated[i:i + 1],
                       stored[i:i + 1], n_valid[i:i + 1])

    def sample(self, rng: np.random.Generator, batch_size: int) -> dict[str, np.ndarray]:
        counts = np.full(len(self.buffers), batch_size // len(self.buffers))
        counts[: batch_size % len(self.buffers)] += 1
        parts = [b.sample(rng, int(n)) for b, n in zip(self.buffers, counts)]
        # interleaved task by task, so that any leading part of the batch (a split batch's
        # nominal part) is as balanced as the whole
        order = np.argsort(np.concatenate([np.arange(n) for n in counts]), kind="stable")
        batch = {name: np.concatenate([p[name] for p in parts])[order] for name in parts[0]}
        batch["task"] = np.repeat(self.rows, counts)[order]
        return batch

    def all(self) -> dict[str, np.ndarray]:
        """Every stored transition's `stored` and `mask`, task after task."""
        parts = [b.all() for b in self.buffers]
        return {name: np.concatenate([p[name] for p in parts]) for name in ("stored", "mask")}

    def state_dict(self) -> dict[str, np.ndarray]:
        return {f"task{i}/{k}": v for i, b in enumerate(self.buffers) for k, v in b.state_dict().items()}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for i, b in enumerate(self.buffers):
            prefix = f"task{i}/"
            b.load_state_dict({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})
