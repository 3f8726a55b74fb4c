"""N environments stepped in lockstep: action repeat, [-1, 1] actions, time limit, same-step autoreset.

Built on `rewardlang.bindings` (one raw env step + signal extraction per `BoundEnv.step`). One agent
step repeats its action R times; after every env step the spec's stored values are computed, so a
transition carries `stored` (R, k) and the agent-step reward of any reward the spec defines is exact.
An episode that ends inside a repeat leaves padding rows: copies of its last real row, flagged by
`n_valid` (see `rcrl_backend.replay`).

Autoreset happens in the same step: `next_obs` is the true final observation (what the buffer must
keep), `obs` is already the first observation of the next episode (what the agent acts on next).
Vectorized with a plain loop: MuJoCo steps take ~30 us, less than any inter-process copy.

Episode e of env i starts from its own seed, a function of (seed, i, e) only, and the actions of
the episode in flight are kept, so `state_dict` is a few counters and actions: `load_state_dict`
resets each env with its episode's seed and replays those actions, which puts the simulator in
exactly the state it was in (MuJoCo is deterministic). A resumed run continues bit for bit.

With `pixels` (a `rcrl_backend.envs.pixels.Pixels`, dm_control only) the observations are stacks of
rendered frames, (H, W, 3 S) uint8: one frame per agent step, rendered after its last repeated env
step; a reset stack repeats the episode's first frame. Restoring renders the last S replayed steps
again, which gives the same frames (the simulator state is the same).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


def signal_exprs(spec) -> dict:
    """The spec's signals as the bindings take them: name -> source expression."""
    return {name: sig.expr for name, sig in spec.signals.items()}


@dataclass
class VecStep:
    """What one agent step of N envs returns (leading dim N everywhere)."""

    obs: np.ndarray  # (N, *obs_shape) next acting observation (reset obs where an episode ended)
    next_obs: np.ndarray  # (N, *obs_shape) true next observation (final obs where an episode ended)
    reward: np.ndarray  # (N,) the env's own reward summed over the repeat
    terminated: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool (time limit; never set together with terminated)
    stored: np.ndarray  # (N, R, k) float32
    n_valid: np.ndarray  # (N,) uint8: real rows of `stored`
    episodes: list  # one `Episode` per env whose episode ended in this step


@dataclass
class Episode:
    env_index: int
    length: int  # env steps
    reward: float  # the env's own return
    terms: dict  # term name -> raw episode sum
    contributions: dict  # term name -> episode sum of its contribution to the nominal reward
    signals: dict  # scalar signal name -> episode sum (the behaviour: speed, height, ...)


SEED_SPAN = 2**32  # the seeds dm_control and gymnasium take; a larger derived seed wraps around


class VecEnv:
    """N bound envs of one binding, with action repeat R and a time limit in env steps."""

    def __init__(self, binding, compiled, num_envs: int, seed: int, action_repeat: int,
                 max_episode_steps: int = 1000, pixels=None):
        signals = signal_exprs(compiled.spec)
        self.envs = [binding.make(signals, (seed + i) % SEED_SPAN) for i in range(num_envs)]
        self.seed = int(seed)
        self.compiled = compiled
        self.num_envs = num_envs
        self.repeat = int(action_repeat)
        self.max_episode_steps = int(max_episode_steps)
        self.low = np.asarray(binding.action_low, np.float64)
        self.high = np.asarray(binding.action_high, np.float64)
        self.pixels = pixels
        if pixels is not None:
            pixels.check(self.envs[0])
            self.obs = np.zeros((num_envs,) + pixels.shape, np.uint8)
        else:
            self.obs = np.zeros((num_envs,) + tuple(binding.obs_shape), np.float32)
        self.elapsed = np.zeros(num_envs, np.int64)
        self.episode = np.full(num_envs, -1, np.int64)  # index of the episode in flight per env
        self.actions = np.zeros((num_envs, -(-self.max_episode_steps // self.repeat),
                                 len(self.low)))  # of the episode in flight, as given to `step`
        self.agent_steps = np.zeros(num_envs, np.int64)  # of the episode in flight
        self._sums: list[dict] = [{} for _ in range(num_envs)]
        self._rewards = np.zeros(num_envs)
        # seconds: env step + extraction, store, term sums, rendering (pixels)
        self.timers = {"env": 0.0, "store": 0.0, "terms": 0.0, "render": 0.0}

    def episode_seed(self, i: int, episode: int) -> int:
        return int(np.random.SeedSequence([self.seed, i, episode]).generate_state(1)[0])

    def reset(self, seeds=None) -> np.ndarray:
        """Start a new episode in every env: from `seeds` (one per env), or else from the seed of
        each env's next episode."""
        for i, env in enumerate(self.envs):
            if seeds is None:
                self.episode[i] += 1
            self.obs[i] = self._first(i, env.reset(self.episode_seed(i, self.episode[i]) if seeds is None
                                                   else int(seeds[i]) % SEED_SPAN))
            self._start_episode(i)
        return self.obs.copy()

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"episode": self.episode.copy(), "agent_steps": self.agent_steps.copy(),
                "actions": self.actions.copy()}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> np.ndarray:
        """Put every env back into the episode in flight (see the module docstring); -> obs."""
        if state["actions"].shape != self.actions.shape:
            raise ValueError(f"env state holds actions {state['actions'].shape}, here {self.actions.shape}")
        self.episode = np.asarray(state["episode"], np.int64).copy()
        scratch = np.zeros((self.repeat, self.compiled.stored.size), np.float32)
        for i, env in enumerate(self.envs):
            self.obs[i] = self._first(i, env.reset(self.episode_seed(i, self.episode[i])))
            self._start_episode(i)
            steps = int(state["agent_steps"][i])
            for k, action in enumerate(state["actions"][i, :steps]):
                last = self._step_env(i, action, scratch)[-1]
                if self.pixels is None or k >= steps - self.pixels.stack:  # older frames leave the stack
                    self.obs[i] = self._next(i, last)
        return self.obs.copy()

    def to_native(self, action: np.ndarray) -> np.ndarray:
        """[-1, 1] -> the env's native bounds (clipped first: a policy's tanh can hit +-1 exactly)."""
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        return self.low + (a + 1.0) * 0.5 * (self.high - self.low)

    def step(self, action: np.ndarray) -> VecStep:
        n, R = self.num_envs, self.repeat
        k = self.compiled.stored.size
        stored = np.zeros((n, R, k), np.float32)
        n_valid = np.zeros(n, np.uint8)
        reward = np.zeros(n)
        terminated = np.zeros(n, bool)
        truncated = np.zeros(n, bool)
        next_obs = self.obs.copy()
        for i in range(n):
            reward[i], n_valid[i], terminated[i], truncated[i], last = self._step_env(i, action[i], stored[i])
            next_obs[i] = self._next(i, last)
        episodes = []
        obs = next_obs.copy()
        for i in np.flatnonzero(terminated | truncated):
            episodes.append(self._finish_episode(int(i)))
            self.episode[i] += 1
            obs[i] = self._first(int(i), self.envs[i].reset(self.episode_seed(int(i), self.episode[i])))
            self._start_episode(int(i))
        self.obs = obs
        return VecStep(obs.copy(), next_obs, reward, terminated, truncated, stored, n_valid, episodes)

    def _step_env(self, i: int, action: np.ndarray, stored: np.ndarray):
        """One agent step of env i: up to R env steps, `stored` (R, k) filled in place.
        -> (reward, n_valid, terminated, truncated, the env's true next observation)."""
        env, native = self.envs[i], self.to_native(action)
        self.actions[i, self.agent_steps[i]] = action
        self.agent_steps[i] += 1
        reward, terminated, truncated = 0.0, False, False
        for j in range(self.repeat):
            t0 = time.perf_counter()
            step = env.step(native)
            t1 = time.perf_counter()
            stored[j] = self.compiled.store(step.signals)
            t2 = time.perf_counter()
            self._accumulate(i, step.signals)
            self.timers["env"] += t1 - t0
            self.timers["store"] += t2 - t1
            self.timers["terms"] += time.perf_counter() - t2
            self.elapsed[i] += 1
            reward += step.reward
            terminated = bool(step.terminated)
            truncated = not terminated and (bool(step.truncated) or self.elapsed[i] >= self.max_episode_steps)
            if terminated or truncated:
                stored[j + 1 :] = stored[j]
                break
        self._rewards[i] += reward
        return reward, j + 1, terminated, truncated, step.obs

    def _first(self, i: int, obs: np.ndarray) -> np.ndarray:
        """The acting observation at the start of env i's episode (`obs`: the env's own)."""
        return obs if self.pixels is None else self.pixels.first(self._render(i))

    def _next(self, i: int, obs: np.ndarray) -> np.ndarray:
        """The observation after an agent step of env i (`obs`: the env's own)."""
        return obs if self.pixels is None else self.pixels.push(self.obs[i], self._render(i))

    def _render(self, i: int) -> np.ndarray:
        t = time.perf_counter()
        frame = self.pixels.render(self.envs[i])
        self.timers["render"] += time.perf_counter() - t
        return frame

    def _start_episode(self, i: int) -> None:
        self.elapsed[i] = 0
        self.agent_steps[i] = 0
        self._rewards[i] = 0.0
        self._sums[i] = {}

    def _accumulate(self, i: int, signals) -> None:
        sums = self._sums[i]
        for prefix, values in (("term", self.compiled.term_values(signals)),
                               ("contrib", self.compiled.nominal_contributions(signals))):
            for name, value in values.items():
                key = (prefix, name)
                sums[key] = sums.get(key, 0.0) + float(np.sum(value))
        for name, value in signals.items():
            if np.size(value) == 1:
                sums[("signal", name)] = sums.get(("signal", name), 0.0) + float(np.sum(value))

    def _finish_episode(self, i: int) -> Episode:
        sums = self._sums[i]
        part = lambda kind: {name: v for (k, name), v in sums.items() if k == kind}  # noqa: E731
        return Episode(i, int(self.elapsed[i]), float(self._rewards[i]), part("term"), part("contrib"),
                       part("signal"))
