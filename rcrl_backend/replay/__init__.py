"""Uniform replay of agent-step transitions with the spec's stored values per repeated env step.

A transition keeps `stored` of shape (R, k): one row of the compiled spec's stored layout for each of
the R env steps one agent step repeated its action over, so the reward of ANY family member is exact
on replayed data, even for nonlinear rewards. An episode can end inside an action repeat; the rows
after its end are padding. `n_valid` (one byte per transition) says how many rows are real, and a
sampled batch carries `mask` (B, R) float32 = 1 on real rows, 0 on padding:

    r = sum_j where(mask[:, j] > 0, compiled.reward(psi, stored[:, j]), 0)

Padding rows are copies of the last real row (finite, reward-valid values), so a reward evaluated on
them is finite and `where`/multiplication by the mask both give exactly zero contribution.

n-step batches (`nstep` = n > 1, for n-step TD targets): a sampled agent step t comes with the
stored rows of the agent steps t .. t+n-1 of the same env's episode, `stored` (B, n, R, k) and
`mask` (B, n, R), where the steps after the episode ended inside the window (terminated or
truncated) are fully masked; `steps` (B,) int32 counts the real ones, `next_obs` is the observation
after the last real step (the true final one where the episode ended) and `terminated` says whether
the episode terminated inside the window. The target is then

    sum_{i < steps} discount^i * r_i + (1 - terminated) * discount^steps * V(next_obs)

with r_i = sum_j mask[:, i, j] * r(psi, stored[:, i, j]). Every `add` takes one transition per env
(N of them, env order), so the next agent step of the env in slot s lies in slot s + N; a t whose
window is not collected yet (the newest steps of an episode in flight) is never sampled, so no
target is cut short. With nstep = 1 a batch is (obs, action, next_obs, terminated, stored (B, R, k),
mask (B, R)).

Observations are stored raw; the trainer normalizes a batch with the current running statistics.
The memory RCRL adds over a scalar-reward buffer is the stored values only: R * k float32 per
transition (plus the one-byte row count when R > 1). Pixel observations keep each frame once
(`rcrl_backend.replay.frames`).
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np


class ReplayBuffer:
    """A NumPy ring buffer; `add` takes a batch of transitions from N envs at once."""

    forgets = False  # True where the oldest transitions can lose what they refer to (`_kept`)

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, repeat: int, stored_dim: int, *,
                 num_envs: int = 1, nstep: int = 1):
        self.capacity = int(capacity)
        self.repeat = int(repeat)
        self.num_envs = int(num_envs)
        self.nstep = int(nstep)
        self.data = {
            **self._obs_fields(obs_dim),
            "action": np.zeros((self.capacity, action_dim), np.float32),
            "terminated": np.zeros((self.capacity,), np.float32),
            "done": np.zeros((self.capacity,), bool),  # the episode ended (terminated or truncated)
            "stored": np.zeros((self.capacity, self.repeat, stored_dim), np.float32),
            "n_valid": np.zeros((self.capacity,), np.uint8),
        }
        self.pos = 0  # next slot to write
        self.size = 0  # filled slots

    def _obs_fields(self, obs_dim) -> dict[str, np.ndarray]:
        return {"obs": np.zeros((self.capacity, obs_dim), np.float32),
                "next_obs": np.zeros((self.capacity, obs_dim), np.float32)}

    def add(self, obs, action, next_obs, terminated, stored, n_valid, truncated=None) -> None:
        """Append a batch of n transitions (leading dim n on every array); with nstep > 1, one per
        env in env order (n = num_envs). `truncated` (n,) marks time-limit ends (default none)."""
        n = len(action)
        if self.nstep > 1 and n != self.num_envs:
            raise ValueError(f"an n-step replay of {self.num_envs} envs adds {self.num_envs} transitions "
                             f"at a time, got {n}")
        idx = (self.pos + np.arange(n)) % self.capacity
        done = np.asarray(terminated, bool) | (False if truncated is None else np.asarray(truncated, bool))
        self._write_obs(idx, obs, next_obs, done)
        for name, value in (("action", action), ("terminated", terminated), ("done", done),
                            ("stored", stored), ("n_valid", n_valid)):
            self.data[name][idx] = value
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def _write_obs(self, idx, obs, next_obs, done) -> None:
        self.data["obs"][idx] = obs
        self.data["next_obs"][idx] = next_obs

    def _obs(self, idx) -> np.ndarray:
        return self.data["obs"][idx]

    def _next_obs(self, idx) -> np.ndarray:
        return self.data["next_obs"][idx]

    def _kept(self, idx) -> np.ndarray:
        """Which slots still hold everything they refer to (all, here)."""
        return np.ones(len(idx), bool)

    def windows(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The n-step windows of slots `idx`: (slots (B, n), real (B, n), complete (B,)). A window
        step is real if it is collected and the episode had not ended before it; a window is
        complete when it has n real steps or its last real step ends the episode."""
        j = np.arange(self.nstep)
        slots = (idx[:, None] + j * self.num_envs) % self.capacity
        age = (self.pos - 1 - idx) % self.capacity  # transitions written after slot idx
        collected = j * self.num_envs <= age[:, None]
        done = self.data["done"][slots] & collected
        real = collected & (np.cumsum(done, axis=1) - done == 0)
        steps = real.sum(axis=1)
        last_done = done[np.arange(len(idx)), steps - 1]
        return slots, real, (steps == self.nstep) | last_done

    def _sampleable(self, idx: np.ndarray) -> np.ndarray:
        ok = self._kept(idx)
        if self.nstep > 1:
            ok &= self.windows(idx)[2]
        return ok

    def _draw(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """Uniform over the sampleable slots: redraw the others (few: the newest windows and, for
        frames, the oldest transitions), exactly from the whole buffer if that keeps failing."""
        idx = rng.integers(0, self.size, size=batch_size)
        if self.nstep == 1 and not self.forgets:
            return idx
        for _ in range(32):
            bad = ~self._sampleable(idx)
            if not bad.any():
                return idx
            idx[bad] = rng.integers(0, self.size, size=int(bad.sum()))
        ok = np.flatnonzero(self._sampleable(np.arange(self.size)))
        if not len(ok):
            raise ValueError(f"no transition has a complete {self.nstep}-step window yet")
        bad = ~self._sampleable(idx)
        idx[bad] = rng.choice(ok, size=int(bad.sum()))
        return idx

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        """Uniform sample with replacement: obs, action, next_obs, terminated, stored, mask (and
        steps with nstep > 1; see `Batch` and the module docstring)."""
        idx = self._draw(rng, batch_size)
        d = self.data
        if self.nstep == 1:
            return {"obs": self._obs(idx), "action": d["action"][idx], "next_obs": self._next_obs(idx),
                    "terminated": d["terminated"][idx], "stored": d["stored"][idx],
                    "mask": row_mask(d["n_valid"][idx], self.repeat)}
        slots, real, _ = self.windows(idx)
        steps = real.sum(axis=1)
        last = slots[np.arange(batch_size), steps - 1]
        mask = row_mask(d["n_valid"][slots].reshape(-1), self.repeat).reshape(*slots.shape, self.repeat)
        return {"obs": self._obs(idx), "action": d["action"][idx], "next_obs": self._next_obs(last),
                "terminated": d["terminated"][last], "stored": d["stored"][slots],
                "mask": mask * real[..., None], "steps": steps.astype(np.int32)}

    def all(self) -> dict[str, np.ndarray]:
        """Every stored transition's `stored` (n, R, k) and `mask` (n, R)."""
        return {"stored": self.data["stored"][: self.size],
                "mask": row_mask(self.data["n_valid"][: self.size], self.repeat)}

    def _order(self) -> np.ndarray:
        """The filled slots, oldest first."""
        if self.size < self.capacity:
            return np.arange(self.size)
        return (self.pos + np.arange(self.capacity)) % self.capacity

    def state_dict(self) -> dict[str, np.ndarray]:
        """The filled part only, oldest first, so a checkpoint costs what was collected."""
        order = self._order()
        state = {name: value[order] for name, value in self.data.items()}
        state["size"], state["pos"] = np.asarray(self.size), np.asarray(self.pos)
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore from `state_dict` (the capacity may differ; the newest transitions are kept). A
        full ring of the same capacity gets every transition back into its slot, so it samples
        exactly what the saved one would have."""
        size = int(state["size"])
        keep = min(size, self.capacity)
        state = dict(state)
        state.setdefault("done", np.asarray(state["terminated"], bool))  # written before n-step replay
        same_ring = size == self.capacity and "pos" in state
        pos = int(state["pos"]) if same_ring else keep % self.capacity
        slots = (pos + np.arange(keep)) % self.capacity if same_ring else np.arange(keep)
        for name in self.data:
            if state[name].shape[1:] != self.data[name].shape[1:]:
                raise ValueError(
                    f"replay field {name!r} has shape {state[name].shape[1:]} in the checkpoint, "
                    f"{self.data[name].shape[1:]} here"
                )
            self.data[name][slots] = state[name][size - keep :]
        self.size = keep
        self.pos = pos


class Batch(TypedDict, total=False):
    """What `sample` gives and every backbone's update receives (the loop adds `member_rep`).

    B transitions, R env steps per agent step (the action repeat), k stored values per env step,
    n agent steps per n-step window (`nstep` > 1 only)."""

    obs: np.ndarray  # (B, obs_dim) float32, normalized by the loop; pixels: (B, H, W, 3 S) uint8
    action: np.ndarray  # (B, A) in [-1, 1]
    next_obs: np.ndarray  # like obs: after the agent step (n > 1: after the window's last step)
    terminated: np.ndarray  # (B,) float32: the episode ended by termination (no bootstrap)
    stored: np.ndarray  # (B, R, k) float32; n > 1: (B, n, R, k)
    mask: np.ndarray  # (B, R) float32, 1 on the real env steps of a repeat; n > 1: (B, n, R)
    steps: np.ndarray  # n > 1: (B,) int, the real agent steps of each window (1..n)
    task: np.ndarray  # multi-task (`TaskReplay`): (B,) int32, the family row each was collected under
    member_rep: np.ndarray  # ARC: (M,) int32, each family row's representative (`tasks.merge_identical`)


def row_mask(n_valid: np.ndarray, repeat: int) -> np.ndarray:
    """(n,) row counts -> (n, R) float32 mask of the real rows."""
    return (np.arange(repeat)[None, :] < np.asarray(n_valid)[:, None]).astype(np.float32)


def agent_step_reward(rows, mask=None, xp=None):
    """The reward of an agent step: its rows' rewards (..., R), one per repeated env step, summed
    over the real ones (`mask` (..., R) > 0; None: all real), exact for any nonlinear reward.
    Relabelling (JAX, the default `xp`) and evaluation (`xp=np`, in float64) both call it."""
    if xp is None:
        import jax.numpy as xp
    return (rows if mask is None else xp.where(mask > 0, rows, 0.0)).sum(-1)


class TaskReplay:
    """One buffer per task for multi-task training (env i collects task i), as BRC keeps them:
    every task holds as many transitions, and `sample` draws equally many from each (the remainder
    of the batch from the first tasks), with `task` (B,) int32: each one's family row.
    `make(capacity)` builds one task's buffer (of one env)."""

    def __init__(self, capacity: int, rows, make):
        self.rows = np.asarray(rows, np.int32)
        per_task = max(int(capacity) // len(self.rows), 1)
        self.buffers = [make(per_task) for _ in self.rows]

    @property
    def size(self) -> int:
        return sum(b.size for b in self.buffers)

    def add(self, obs, action, next_obs, terminated, stored, n_valid, truncated=None) -> None:
        """One transition per env, env i of task i."""
        for i, buffer in enumerate(self.buffers):
            part = slice(i, i + 1)
            buffer.add(obs[part], action[part], next_obs[part], terminated[part], stored[part], n_valid[part],
                       None if truncated is None else truncated[part])

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        """A task-balanced batch (`ReplayBuffer.sample` of every task's buffer), with `task`."""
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
