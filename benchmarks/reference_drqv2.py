"""Time the reference DrQ-v2 update (PyTorch, CPU) on this machine.

The reference is not part of this repository: point `--path` at a directory holding
facebookresearch/drqv2's `drqv2.py` and `utils.py` and run this file with a Python environment that
has torch, numpy and hydra-core (which the reference imports; see benchmarks/README.md). The agent is the reference's `DrQV2Agent` with its `cfgs/config.yaml`
values (lr 1e-4, feature dim 50, tau 0.01, std clip 0.3) and `--hidden` (the reference's 1024, the
paper's 256); each timed call is one `agent.update(replay_iter, step)` at an even step (the
reference skips odd ones, `update_every_steps = 2`) on a fixed random uint8 batch, so a call
includes the reference's numpy -> torch conversion, augmentation, encoder, critic and actor steps.

With `--serve` it builds the agent and then times it once per line read from stdin (a number of
seconds), printing one JSON line each; `drqv2_update_throughput.py` drives it that way, alternating
rounds with our update so both see the same machine load.
"""

import argparse
import json
import sys
import time


def build(path, batch, hidden, frames, action_dim, threads):
    """The reference agent and a replay iterator that yields one fixed random batch forever."""
    sys.path.insert(0, path)
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    from drqv2 import DrQV2Agent

    torch.manual_seed(0)
    obs_shape, r = (3 * frames, 84, 84), np.random.default_rng(0)
    agent = DrQV2Agent(obs_shape, (action_dim,), "cpu", lr=1e-4, feature_dim=50, hidden_dim=hidden,
                       critic_target_tau=0.01, num_expl_steps=2000, update_every_steps=2,
                       stddev_schedule="linear(1.0,0.1,500000)", stddev_clip=0.3, use_tb=False)
    data = (r.integers(0, 256, (batch,) + obs_shape, dtype=np.uint8),
            r.uniform(-1, 1, (batch, action_dim)).astype(np.float32),
            r.normal(size=(batch, 1)).astype(np.float32),
            np.full((batch, 1), 0.99**3, np.float32),
            r.integers(0, 256, (batch,) + obs_shape, dtype=np.uint8))

    def forever():
        while True:
            yield data

    replay = forever()
    for step in (0, 2):
        agent.update(replay, step)
    return agent, replay


def time_updates(agent, replay, seconds):
    count, start, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        agent.update(replay, 2 * count)
        count += 1
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return {"updates_per_s": count / wall, "updates_per_cpu_s": count / cpu, "updates": count}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", required=True, help="a directory with the reference's drqv2.py and utils.py")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--action-dim", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--serve", action="store_true")
    args = parser.parse_args()
    agent, replay = build(args.path, args.batch, args.hidden, args.frames, args.action_dim, args.threads)
    if args.serve:
        print(json.dumps({"ready": True}), flush=True)
        for line in sys.stdin:
            print(json.dumps(time_updates(agent, replay, float(line))), flush=True)
        return
    print(json.dumps({"impl": "reference-drqv2", **vars(args), **time_updates(agent, replay, args.seconds)}),
          flush=True)


if __name__ == "__main__":
    main()
