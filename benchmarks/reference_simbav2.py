"""Time the reference SimbaV2 implementation's jitted update on this machine.

The reference is not part of this repository: point `--path` at a checkout of
DAVIAN-Robotics/SimbaV2 and run this file with a Python environment that has its pinned
dependencies (jax 0.4.25, flax 0.8.4, optax 0.2.2, tensorflow-probability 0.24, gymnasium).
Prints one JSON line per setting. With `--serve`, it builds one setting and then times it once per
line read from stdin (`update_throughput.py --reference-python` drives it that way, alternating
rounds with its own update so both see the same machine load).
The agent values are those of the reference's configs/agent/simbaV2.yaml (dmc: one critic, gamma 0.99).
"""

import argparse
import json
import math
import sys
import time


def reference_config(module, batch_cdq: bool, action_dim: int):
    """The reference's SimbaV2Config with its yaml defaults, for a 1M-step dmc run."""
    actor_w, critic_w = 128, 512
    return module.SimbaV2Config(
        seed=0, normalize_observation=True, normalize_reward=True, normalized_g_max=5.0,
        load_only_param=True, load_param_key=None, load_observation_normalizer=True,
        load_reward_normalizer=True, learning_rate_init=1e-4, learning_rate_end=5e-5,
        learning_rate_decay_rate=1.0, learning_rate_decay_step=1_000_000,
        actor_num_blocks=1, actor_hidden_dim=actor_w, actor_c_shift=3.0,
        actor_scaler_init=math.sqrt(2 / actor_w), actor_scaler_scale=math.sqrt(2 / actor_w),
        actor_alpha_init=1 / 2, actor_alpha_scale=1 / math.sqrt(actor_w), actor_bc_alpha=0.0,
        critic_use_cdq=batch_cdq, critic_num_blocks=2, critic_hidden_dim=critic_w,
        critic_c_shift=3.0, critic_num_bins=101, critic_min_v=-5.0, critic_max_v=5.0,
        critic_scaler_init=math.sqrt(2 / critic_w), critic_scaler_scale=math.sqrt(2 / critic_w),
        critic_alpha_init=1 / 3, critic_alpha_scale=1 / math.sqrt(critic_w), target_tau=0.005,
        temp_initial_value=0.01, temp_target_entropy=-0.5 * action_dim,
        temp_target_entropy_coef=-0.5, gamma=0.99, n_step=1,
    )


def build_update(module, obs_dim, action_dim, batch_size, cdq):
    """A `step(nets) -> nets` closure over a fixed random batch, and the initial networks."""
    import jax
    import numpy as np

    cfg = reference_config(module, cdq, action_dim)
    rng, actor, critic, target, temp = module._init_simbav2_networks(obs_dim, action_dim, cfg)
    r = np.random.default_rng(0)
    batch = {
        "observation": r.normal(size=(batch_size, obs_dim)).astype(np.float32),
        "action": r.uniform(-1, 1, (batch_size, action_dim)).astype(np.float32),
        "reward": r.normal(size=(batch_size,)).astype(np.float32),
        "terminated": np.zeros((batch_size,), np.float32),
        "next_observation": r.normal(size=(batch_size, obs_dim)).astype(np.float32),
    }
    batch = {k: jax.numpy.asarray(v) for k, v in batch.items()}
    kwargs = dict(gamma=cfg.gamma, n_step=cfg.n_step, actor_bc_alpha=cfg.actor_bc_alpha,
                  critic_use_cdq=cfg.critic_use_cdq, critic_min_v=cfg.critic_min_v,
                  critic_max_v=cfg.critic_max_v, critic_num_bins=cfg.critic_num_bins,
                  target_tau=cfg.target_tau, temp_target_entropy=cfg.temp_target_entropy)
    nets = (rng, actor, critic, target, temp)

    def step(nets):
        *nets, info = module._update_simbav2_networks(*nets, batch=batch, **kwargs)
        return nets

    for _ in range(3):
        nets = step(nets)
    return step, jax.block_until_ready(nets)


def time_steps(step, nets, seconds):
    """Updates per second of wall time and per second of this process's CPU time."""
    import jax

    count, start, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        nets = step(nets)
        count += 1
    jax.block_until_ready(nets)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return nets, {"updates_per_s": count / wall, "updates_per_cpu_s": count / cpu}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", required=True, help="a checkout of DAVIAN-Robotics/SimbaV2")
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--action-dim", type=int, default=6)
    parser.add_argument("--batch", type=int, nargs="+", default=[256])
    parser.add_argument("--critics", type=int, nargs="+", default=[1])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--serve", action="store_true",
                        help="time the first setting once per stdin line (a number of seconds)")
    args = parser.parse_args()
    sys.path.insert(0, args.path)
    from scale_rl.agents.simbaV2 import simbaV2_agent as module

    settings = [(c, b) for c in args.critics for b in args.batch]
    if args.serve:
        step, nets = build_update(module, args.obs_dim, args.action_dim, args.batch[0],
                                  args.critics[0] == 2)
        print(json.dumps({"ready": True}), flush=True)
        for line in sys.stdin:
            nets, rates = time_steps(step, nets, float(line))
            print(json.dumps(rates), flush=True)
        return
    for critics, batch in settings:
        step, nets = build_update(module, args.obs_dim, args.action_dim, batch, critics == 2)
        _, rates = time_steps(step, nets, args.seconds)
        print(json.dumps({"impl": "reference", "critics": critics, "batch": batch, **rates}),
              flush=True)


if __name__ == "__main__":
    main()
