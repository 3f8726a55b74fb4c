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


def random_states(binding: Binding, env: BoundEnv, steps: int, seed: int) -> Rollout:
    """The reward on `steps` random states of a MuJoCo env, far from where random actions go, so
    that a comparison exercises the parts of a reward that random play leaves at 0: each joint set
    over its range (a hinge over a full turn, an unlimited slide over +-0.5) or, for half the
    states, near its start (upright, for the poles), velocities drawn at one of three scales, the
    episode's target kept. dm_control: the task's reward of that state against the signals read
    from it. gymnasium MuJoCo: one random-action step from that state (the env rewards the state a
    step ends in). A state too entangled to simulate is skipped; ValueError for an env without
    MuJoCo physics."""
    rng = np.random.default_rng(seed)
    physics = getattr(env.raw, "physics", None)
    model = physics.model if physics is not None else getattr(env.raw.unwrapped, "model", None)
    if model is None:
        raise ValueError(f"{binding.kind}:{binding.id} has no MuJoCo physics to set states of: validate it with "
                         f"--states rollout")
    rows, rewards = [], []
    env.reset(seed=seed)
    episodes = 1
    for _ in range(steps):
        qpos, qvel = _random_state(model, physics.data.qpos if physics is not None else env.raw.unwrapped.data.qpos,
                                   rng)
        if physics is not None:
            from dm_control.rl.control import PhysicsError

            try:
                if env.step(binding.sample_action(rng)).truncated:  # the task's time limit
                    env.reset()
                    episodes += 1
                with physics.reset_context():
                    physics.data.qpos[:], physics.data.qvel[:] = qpos, qvel
            except PhysicsError:  # the last state set was too wild to simulate on
                env.reset()
                episodes += 1
                continue
            env.refresh_observation()
            rows.append(env.read_signals())
            rewards.append(env.raw.task.get_reward(physics))
            continue
        env.raw.unwrapped.set_state(qpos, qvel)
        step = env.step(binding.sample_action(rng))
        rows.append(step.signals)
        rewards.append(step.reward)
        if step.terminated or step.truncated:
            env.reset()
            episodes += 1
    signals = {name: np.stack([r[name] for r in rows]) for name in rows[0]} if rows else {}
    return Rollout(signals, np.asarray(rewards, dtype=np.float64), np.arange(len(rewards)), episodes)


def _random_state(model, current: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    qpos = np.array(current, dtype=np.float64)
    for j in range(model.njnt):
        if model.jnt_type[j] not in (2, 3):  # slide, hinge; free and ball joints keep their pose
            continue
        hinge = model.jnt_type[j] == 3
        lo, hi = model.jnt_range[j] if model.jnt_limited[j] else ((-np.pi, np.pi) if hinge else (-0.5, 0.5))
        i = model.jnt_qposadr[j]
        near = model.qpos0[i] + rng.normal(0, 0.05)  # the model's reference pose: poles upright
        qpos[i] = np.clip(near, lo, hi) if rng.random() < 0.5 else rng.uniform(lo, hi)
    qvel = rng.normal(0, rng.choice([0.1, 1.0, 5.0]), model.nv)
    return qpos, qvel
