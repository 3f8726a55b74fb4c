"""Time the reference BRC implementation's jitted update on this machine.

The reference is not part of this repository: point `--path` at a checkout of
naumix/BiggerRegularizedCategorical (only `jaxrl/` is imported) and run this file with a Python
environment that has its dependencies (jax 0.4.35, flax, optax, distrax; see benchmarks/README.md).
The networks are the reference's own modules (`Critic`, `NormalTanhPolicy`,
`Temperature`, `Model`) with the optimizers of its `BRC` class; they are initialized eagerly here,
not through the class's jitted init (a jitted init of a vmapped orthogonal ensemble hangs XLA on
CPU, see NOTES.md). Each call runs the reference's `_do_multiple_updates` on `--utd` batches, the
way its training loop does; rates are per update (calls times utd).

With `--serve` it builds the setting and then times it once per line read from stdin (a number of
seconds), printing one JSON line each; `brc_update_throughput.py` drives it that way, alternating
rounds with our update so both see the same machine load.
"""

import argparse
import json
import sys
import time


def build(path, obs_dim, action_dim, batch, critic_width, critic_depth, actor_width, num_tasks, utd):
    """A `step(state) -> state` closure over fixed random batches, and the initial state."""
    sys.path.insert(0, path)
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax
    from jaxrl.agent.brc_learner import _do_multiple_updates
    from jaxrl.networks import Critic, NormalTanhPolicy, Temperature
    from jaxrl.utils import Batch, Model

    multitask = num_tasks > 1
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    actor_in = np.zeros((1, obs_dim + (32 if multitask else 0)), np.float32)
    obs, act, ids = np.zeros((1, obs_dim), np.float32), np.zeros((1, action_dim), np.float32), np.zeros(1, np.int32)
    actor = Model.create(NormalTanhPolicy(action_dim=action_dim, hidden_dims=actor_width), [keys[0], actor_in],
                         tx=optax.adamw(3e-4))
    critic_def = Critic(num_tasks=num_tasks, embedding_size=32, ensemble_size=2,
                                  hidden_dims=critic_width, depth=critic_depth, output_nodes=101,
                                  multitask=multitask)
    critic = Model.create(critic_def, [keys[1], obs, act, ids], tx=optax.adamw(3e-4))
    target = Model.create(critic_def, [keys[1], obs, act, ids])
    temp = Model.create(Temperature(0.1), [keys[2]], tx=optax.adam(3e-4, b1=0.5))
    r = np.random.default_rng(0)
    shape = (utd, batch)
    batches = Batch(observations=jnp.asarray(r.normal(size=shape + (obs_dim,)), jnp.float32),
                    actions=jnp.asarray(r.uniform(-1, 1, shape + (action_dim,)), jnp.float32),
                    rewards=jnp.asarray(r.normal(size=shape), jnp.float32),
                    masks=jnp.ones(shape, jnp.float32),
                    next_observations=jnp.asarray(r.normal(size=shape + (obs_dim,)), jnp.float32),
                    task_ids=jnp.asarray(r.integers(0, num_tasks, shape), jnp.int32))
    state = (keys[3], actor, critic, target, temp, 1)

    def step(state):
        rng, actor, critic, target, temp, count = state
        count, rng, actor, critic, target, temp, _ = _do_multiple_updates(
            rng, actor, critic, target, temp, batches, 0.99, 0.005, -action_dim / 2, 101, 10.0,
            multitask, count, utd)
        return rng, actor, critic, target, temp, count

    for _ in range(2):
        state = step(state)
    return step, jax.block_until_ready(state)


def time_steps(step, state, seconds, utd):
    import jax

    count, start, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        state = step(state)
        count += utd
    jax.block_until_ready(state)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return state, {"updates_per_s": count / wall, "updates_per_cpu_s": count / cpu}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", required=True, help="a checkout of naumix/BiggerRegularizedCategorical")
    parser.add_argument("--obs-dim", type=int, default=24)
    parser.add_argument("--action-dim", type=int, default=6)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--critic-width", type=int, default=256)
    parser.add_argument("--critic-depth", type=int, default=2)
    parser.add_argument("--actor-width", type=int, default=64)
    parser.add_argument("--tasks", type=int, default=1, help="task embeddings (1: single task, none)")
    parser.add_argument("--utd", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--serve", action="store_true")
    args = parser.parse_args()
    step, state = build(args.path, args.obs_dim, args.action_dim, args.batch, args.critic_width,
                        args.critic_depth, args.actor_width, args.tasks, args.utd)
    if args.serve:
        print(json.dumps({"ready": True}), flush=True)
        for line in sys.stdin:
            state, rates = time_steps(step, state, float(line), args.utd)
            print(json.dumps(rates), flush=True)
        return
    _, rates = time_steps(step, state, args.seconds, args.utd)
    print(json.dumps({"impl": "reference-brc", **vars(args), **rates}), flush=True)


if __name__ == "__main__":
    main()
