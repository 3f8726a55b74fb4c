"""Running observation and reward normalization, as in SimbaV2, with one reward statistic per member.

Observations: a running mean/variance over every observation the agent acts on (warm-up included);
the agent sees (obs - mean) / sqrt(var + eps).

Rewards: SimbaV2 divides rewards by the running standard deviation of the discounted return G,
but never by less than max|G| / G_max, so that normalized returns stay inside the categorical
critic's support [-G_max, G_max]. RCRL keeps these statistics separately for every member of a
finite family (paper appendix D.1): each new transition updates every member's return estimate with
that member's reward, giving one divisor per member, `reward_scale` (M,), indexed like the members.

Both are plain NumPy state updated at collection time, saved with checkpoints via `state_dict`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

EPS = 1e-8


class RunningMeanStd:
    """Mean and variance of a stream of batches (parallel-moments update), over axis 0."""

    def __init__(self, shape: tuple[int, ...], count: float = 1e-4):
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = float(count)

    def update(self, batch: np.ndarray) -> None:
        batch = np.asarray(batch, np.float64)
        n = batch.shape[0]
        b_mean, b_var = batch.mean(axis=0), batch.var(axis=0)
        delta = b_mean - self.mean
        total = self.count + n
        self.mean = self.mean + delta * (n / total)
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / total
        self.var = m2 / total
        self.count = total

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "var": self.var, "count": np.asarray(self.count)}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.mean = np.asarray(state["mean"], np.float64)
        self.var = np.asarray(state["var"], np.float64)
        self.count = float(state["count"])


class ObsNormalizer:
    def __init__(self, obs_dim: int, enabled: bool = True):
        self.enabled = enabled
        self.rms = RunningMeanStd((obs_dim,))

    def update(self, obs: np.ndarray) -> None:
        if self.enabled:
            self.rms.update(obs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if not self.enabled:  # rendered frames stay uint8: the agent scales them itself
            return obs if np.asarray(obs).dtype == np.uint8 else np.asarray(obs, np.float32)
        return ((obs - self.rms.mean) / np.sqrt(self.rms.var + EPS)).astype(np.float32)

    def state_dict(self) -> dict[str, np.ndarray]:
        return self.rms.state_dict()

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.rms.load_state_dict(state)


class RewardStatistics(Protocol):
    """What the loop reads of a run's reward statistics, whichever keeps them: each agent step's
    stored values go in (`observe`, which returns the members' rewards it computed), divisors come
    out (`scale`), and the state goes into checkpoints."""

    def observe(self, stored: np.ndarray, mask: np.ndarray, done: np.ndarray,
                truncated: np.ndarray | None = None) -> np.ndarray:
        """One agent step of N envs: stored (N, R, k), mask (N, R), done (N,) terminated or
        truncated, truncated (N,); -> the (M, T) member rewards it computed (T columns)."""

    def scale(self) -> np.ndarray: ...

    def state_dict(self) -> dict[str, np.ndarray]: ...

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None: ...


class RewardNormalizer:
    """Per-member return-based reward scales for M members and N parallel envs. `observe` computes
    the members' rewards of every step (`rewards_of`: stored (N, R, k), mask (N, R) -> (M, N))."""

    def __init__(self, num_members: int, num_envs: int, gamma: float, g_max: float, enabled: bool = True,
                 *, rewards_of=None):
        self.rewards_of = rewards_of
        self.enabled = enabled
        self.gamma = float(gamma)
        self.g_max = float(g_max)
        self.ret = np.zeros((num_members, num_envs), np.float64)  # running discounted return G
        self.rms = RunningMeanStd((num_members,))
        self.ret_max = np.zeros((num_members,), np.float64)  # running max |G|

    def observe(self, stored: np.ndarray, mask: np.ndarray, done: np.ndarray,
                truncated: np.ndarray | None = None) -> np.ndarray:
        rewards = np.asarray(self.rewards_of(stored, mask), np.float64)
        self.update(rewards, done, truncated)
        return rewards

    def update(self, rewards: np.ndarray, done: np.ndarray, truncated: np.ndarray | None = None) -> None:
        """rewards (M, N): every member's agent-step reward; done (N,): terminated or truncated
        (`truncated` is not needed: a return restarts at either)."""
        keep = 1.0 - np.asarray(done, np.float64)[None, :]
        self.ret = self.gamma * keep * self.ret + rewards
        self.rms.update(self.ret.T)
        self.ret_max = np.maximum(self.ret_max, np.abs(self.ret).max(axis=1))

    def restart(self) -> None:
        """Forget the returns of the episodes in flight (a resumed run restarts them)."""
        self.ret[:] = 0.0

    def scale(self) -> np.ndarray:
        """(M,) float32 divisors: max(std(G), max|G| / G_max); ones when disabled."""
        if not self.enabled:
            return np.ones_like(self.ret_max, np.float32)
        return np.maximum(np.sqrt(self.rms.var + EPS), self.ret_max / self.g_max).astype(np.float32)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"ret": self.ret, "ret_max": self.ret_max, **{f"rms_{k}": v for k, v in self.rms.state_dict().items()}}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        if np.shape(state["ret_max"]) != self.ret_max.shape:
            raise ValueError(
                f"reward normalizer has {np.shape(state['ret_max'])[0]} members in the checkpoint, "
                f"{self.ret_max.shape[0]} here"
            )
        self.ret = np.asarray(state["ret"], np.float64)
        self.ret_max = np.asarray(state["ret_max"], np.float64)
        self.rms.load_state_dict({k[4:]: v for k, v in state.items() if k.startswith("rms_")})


class ReturnRangeNormalizer:
    """BRC's reward statistics, one per member: the largest |discounted return| seen at any step
    of a finished episode (a truncated one bootstraps with its mean reward times 1 / (1 - gamma)).
    `pairs` (M, N) bool says which envs' episodes count for which member (default all): in
    multi-task training without relabelling a task's scale comes from its own env only, as BRC
    keeps one normalizer per task. `scale()` is (M,) max|G|, 0 until a member has a finished
    episode, and -1 everywhere when disabled; the agent turns it into its divisor (it adds its
    current temperature's entropy bonus, see `agents.brc`).

    The scale changes only when an episode ends, so the members' rewards are computed then, in one
    call over the whole episode (`rewards_of`: stored (T, R, k), mask (T, R) -> (M, T)), not at every
    env step: `observe` keeps each env's stored rows of the episode in flight, which checkpoints
    save, so a resumed run finishes its episodes with the same statistics.
    """

    def __init__(self, num_members: int, num_envs: int, gamma: float, rewards_of, enabled: bool = True,
                 pairs: np.ndarray | None = None):
        self.enabled = enabled
        self.gamma = float(gamma)
        self.rewards_of = rewards_of
        self.pairs = np.ones((num_members, num_envs), bool) if pairs is None else np.asarray(pairs, bool)
        self.low = np.full(num_members, np.inf)
        self.high = np.full(num_members, -np.inf)
        self._flight: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(num_envs)]

    def observe(self, stored: np.ndarray, mask: np.ndarray, done: np.ndarray,
                truncated: np.ndarray | None = None) -> np.ndarray:
        """One agent step of N envs: stored (N, R, k), mask (N, R), done (N,) terminated or
        truncated, truncated (N,) cut by the time limit (default none). Returns the (M, T) rewards
        of the episodes that ended in this step, side by side (T = 0 when none did)."""
        cut = np.zeros(len(done), bool) if truncated is None else np.asarray(truncated, bool)
        ended = []
        for n, episode in enumerate(self._flight):
            episode.append((np.asarray(stored[n]), np.asarray(mask[n])))
            if done[n]:
                ended.append(self._finish(n, bool(cut[n])))
        return np.concatenate(ended, axis=1) if ended else np.zeros((len(self.low), 0))

    def _episode_rewards(self, n: int) -> np.ndarray:
        """(M, T) rewards of env n's episode, in one call padded to a power of two of steps (few shapes
        to compile)."""
        stored = np.stack([s for s, _ in self._flight[n]])
        mask = np.stack([m for _, m in self._flight[n]])
        steps = len(stored)
        padded = max(64, 1 << (steps - 1).bit_length())
        stored = np.concatenate([stored, np.repeat(stored[-1:], padded - steps, axis=0)])
        mask = np.concatenate([mask, np.zeros((padded - steps,) + mask.shape[1:], mask.dtype)])
        return np.asarray(self.rewards_of(stored, mask), np.float64)[:, :steps]

    def _finish(self, n: int, truncated: bool) -> np.ndarray:
        episode = self._episode_rewards(n)  # (M, T)
        self._flight[n] = []
        rewards = episode.T
        value = rewards.mean(0) / (1.0 - self.gamma) if truncated else np.zeros(rewards.shape[1])
        low, high = np.full_like(value, np.inf), np.full_like(value, -np.inf)
        for r in rewards[::-1]:
            value = r + self.gamma * value
            low, high = np.minimum(low, value), np.maximum(high, value)
        counts = self.pairs[:, n]
        self.low = np.where(counts, np.minimum(self.low, low), self.low)
        self.high = np.where(counts, np.maximum(self.high, high), self.high)
        return episode

    def scale(self) -> np.ndarray:
        if not self.enabled:
            return -np.ones_like(self.low, np.float32)
        seen = np.isfinite(self.high)
        return np.where(seen, np.maximum(np.abs(self.high), np.abs(self.low)), 0.0).astype(np.float32)

    def state_dict(self) -> dict[str, np.ndarray]:
        rows = [step for episode in self._flight for step in episode]
        state = {"low": self.low, "high": self.high,
                 "flight_steps": np.array([len(e) for e in self._flight], np.int64)}
        if rows:
            state["flight_stored"] = np.stack([s for s, _ in rows])
            state["flight_mask"] = np.stack([m for _, m in rows])
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        if np.shape(state["low"]) != self.low.shape:
            raise ValueError(f"reward normalizer has {np.shape(state['low'])[0]} members in the "
                             f"checkpoint, {self.low.shape[0]} here")
        self.low = np.asarray(state["low"], np.float64)
        self.high = np.asarray(state["high"], np.float64)
        steps = np.asarray(state.get("flight_steps", np.zeros(len(self._flight), np.int64)))
        bounds = np.concatenate([[0], np.cumsum(steps)])
        self._flight = [[(state["flight_stored"][t], state["flight_mask"][t]) for t in range(a, b)]
                        for a, b in zip(bounds[:-1], bounds[1:])]
