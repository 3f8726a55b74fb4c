"""Random-action rollouts of a bound env, stacked per signal: what `validate` and tests check."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewardlang.bindings.base import Binding, BoundEnv


@dataclass
class Rollout:
    signals: dict[str, np.ndarray]  # (T, ...) per signal, one row per env step
    env_reward: np.ndarray  # (T,)
    agent_step: np.ndarray  # (T,) int: the agent step each env step belongs to (action repeat)
    episodes: int


def random_rollout(binding: Binding, env: BoundEnv, steps: int, seed: int, repeat: int = 1) -> Rollout:
    """`steps` agent steps of uniform random actions (of any action space), each repeated `repeat` times.

    An episode that ends inside a repeat ends that agent step, as in the trainer; the env is then
    reset and the rollout continues.
    """
    rng = np.random.default_rng(seed)
    rows, rewards, owner = [], [], []
    env.reset(seed=seed)
    episodes = 1
    for i in range(steps):
        action = binding.sample_action(rng)
        for _ in range(repeat):
            step = env.step(action)
            rows.append(step.signals)
            rewards.append(step.reward)
            owner.append(i)
            if step.terminated or step.truncated:
                break
        if step.terminated or step.truncated:
            env.reset()
            episodes += 1
    signals = {name: np.stack([r[name] for r in rows]) for name in rows[0]} if rows else {}
    return Rollout(signals, np.asarray(rewards, dtype=np.float64), np.asarray(owner), episodes)
