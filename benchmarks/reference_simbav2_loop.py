"""Drive the reference SimbaV2 training loop on this machine, for `end_to_end_reference.py`.

The reference is not part of this repository: `--path` points at a checkout of
DAVIAN-Robotics/SimbaV2, and this file runs with a Python environment that has its pinned
dependencies (jax 0.4.25, flax 0.8.4, optax 0.2.2, tensorflow-probability 0.24, gymnasium 1.0,
dm-control 1.0.20, mujoco 3.1.6, shimmy 2.0, dotmap, omegaconf). It builds the reference's own
envs, replay buffer and agent from its own config files (`configs/online_rl.yaml` with
`agent: simbaV2`, `buffer: numpy_uniform`, `env: dmc`, composed with OmegaConf as hydra composes
them), fills the buffer with random actions and compiles, then serves: each stdin line (a number of
interaction steps) runs that many steps of `run_online.py`'s loop body (act, env step, buffer add,
`updates_per_interaction_step` updates), waits for the last update and prints one JSON line of
env steps per second of wall and CPU time. The wandb logger and evaluation are left out: the logger
does no device work, and evaluation is off on our side too.
"""

import argparse
import json
import math
import sys
import time
import types


def compose(path: str, env_name: str, num_env_steps: int, seed: int):
    """The reference's `configs/online_rl.yaml` with its defaults list, as hydra composes it."""
    from omegaconf import OmegaConf

    root = OmegaConf.load(f"{path}/configs/online_rl.yaml")
    groups = {"agent": "simbaV2", "buffer": "numpy_uniform", "env": "dmc"}
    del root["defaults"]
    for group, name in groups.items():
        root[group] = OmegaConf.load(f"{path}/configs/{group}/{name}.yaml")
    root.env.env_name, root.env.num_env_steps, root.seed = env_name, num_env_steps, seed
    if not OmegaConf.has_resolver("eval"):
        OmegaConf.register_new_resolver("eval", lambda s: eval(s, {"math": math}))
    OmegaConf.resolve(root)
    return root


class ReferenceLoop:
    """`run_online.py`'s objects and loop state, one interaction step at a time."""

    def __init__(self, cfg):
        from scale_rl.agents import create_agent
        from scale_rl.buffers import create_buffer
        from scale_rl.envs import create_envs

        self.cfg = cfg
        self.env, _ = create_envs(**cfg.env)
        self.buffer = create_buffer(observation_space=self.env.observation_space,
                                    action_space=self.env.action_space, **cfg.buffer)
        self.buffer.reset()
        self.agent = create_agent(observation_space=self.env.observation_space,
                                  action_space=self.env.action_space, cfg=cfg.agent)
        self.observations, _ = self.env.reset()
        self.timestep, self.interaction_step, self.update_step, self.update_counter = None, 0, 0, 0.0

    def step(self):
        """One pass of the reference's loop body (its logging and evaluation aside)."""
        self.interaction_step += 1
        if self.timestep:
            actions = self.agent.sample_actions(self.interaction_step, prev_timestep=self.timestep, training=True)
        if self.buffer.can_sample() is False:
            actions = self.env.action_space.sample()
        next_observations, rewards, terminateds, truncateds, infos = self.env.step(actions)
        next_buffer_observations = next_observations.copy()
        for i in range(self.cfg.num_train_envs):
            if terminateds[i] or truncateds[i]:
                next_buffer_observations[i] = infos["final_obs"][i]
        self.timestep = {"observation": self.observations, "action": actions, "reward": rewards,
                         "terminated": terminateds, "truncated": truncateds,
                         "next_observation": next_buffer_observations}
        self.buffer.add(self.timestep)
        self.timestep["next_observation"] = next_observations
        self.observations = next_observations
        if self.buffer.can_sample():
            self.update_counter += self.cfg.updates_per_interaction_step
            while self.update_counter >= 1:
                self.agent.update(self.update_step, self.buffer.sample())
                self.update_counter -= 1
                self.update_step += 1

    def wait(self):
        """Block until the agent's last update is done (its networks are jax arrays)."""
        import jax

        inner = self.agent
        while hasattr(inner, "agent"):  # the normalization wrappers
            inner = inner.agent
        jax.block_until_ready(inner._critic)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", required=True, help="a checkout of DAVIAN-Robotics/SimbaV2")
    parser.add_argument("--env", default="cheetah-run")
    parser.add_argument("--num-env-steps", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--compile-steps", type=int, default=3)
    args = parser.parse_args()
    sys.path.insert(0, args.path)
    sys.modules.setdefault("d4rl", types.ModuleType("d4rl"))  # imported at the top of its env list; unused for dmc

    loop = ReferenceLoop(compose(args.path, args.env, args.num_env_steps, args.seed))
    while not loop.buffer.can_sample():
        loop.step()
    for _ in range(args.compile_steps):
        loop.step()
    loop.wait()
    print(json.dumps({"ready": True, "action_repeat": loop.cfg.action_repeat,
                      "updates_per_interaction_step": loop.cfg.updates_per_interaction_step,
                      "batch": loop.cfg.buffer.sample_batch_size, "min_length": loop.cfg.buffer.min_length,
                      "critic_hidden_dim": loop.cfg.agent.critic_hidden_dim,
                      "actor_hidden_dim": loop.cfg.agent.actor_hidden_dim,
                      "critic_use_cdq": loop.cfg.agent.critic_use_cdq, "gamma": loop.cfg.gamma}), flush=True)
    for line in sys.stdin:
        steps = int(line)
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(steps):
            loop.step()
        loop.wait()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        env_steps = steps * loop.cfg.num_train_envs * loop.cfg.action_repeat
        print(json.dumps({"env_steps_per_s": env_steps / wall, "env_steps_per_cpu_s": env_steps / cpu}), flush=True)


if __name__ == "__main__":
    main()
