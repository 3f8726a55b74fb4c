"""Update throughput of our DrQ-v2 update vs the reference DrQ-v2 update, and the cost of RCRL.

Pixels at the reference's sizes (84 x 84, frame stack 3, batch 256, cartpole's 1 action), all
settings timed in interleaved rounds inside one run (the machine is shared, so load drifts); each
figure is the median over rounds, ratios compare settings of the same run, per second of wall time
and of process CPU time. Our batches follow the n-step contract (3 agent steps of 2 stored rows
each), so our rate includes recomputing the rewards from stored values. Settings:

    drqv2        ours, no family, batch B              reference    the reference (PyTorch), batch B
    drqv2-2b     ours, no family, batch 2B             drqv2-rcrl   ours, continuous PRC, B nominal + B conditioned
    drqv2-xla    ours, no family, batch B, the encoder's convolutions as `lax.conv` (`conv: xla`)

`agent-step` is one agent step of acting from pixels in the real env (cartpole-swingup, 1 env): the
actor at batch 1, then the action repeated for 2 physics steps with the spec's stored values, then
one 84 x 84 frame rendered (`perf` splits it into rendering and the rest); `agent-step / drqv2` says
where the time of a pixel run goes at UTD 1 (one update per agent step).

`drqv2-rcrl / drqv2-2b` is the RCRL overhead at equal batch; `drqv2 / drqv2-xla` what the im2col
convolutions (the CPU default, `conv: auto`) gain over XLA's own. It also times the random-shift
augmentation of one batch two ways: the integer crop we use (`dynamic_slice` per sample) and the
reference's bilinear sampling (`map_coordinates`, order 1, at the same whole-pixel offsets).

    python benchmarks/drqv2_update_throughput.py --reference-python /work/venv-drq/bin/python \\
        --reference-path /path/to/drqv2 --out benchmarks/results/drqv2_update_throughput.json

Ours runs as the command line does, with one CPU device per core (`rcrl_backend.cli.configure_jax`; the
convolutions split the batch over them); `JAX_NUM_CPU_DEVICES=1` times it on one device.
"""

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import rewardlang
from rcrl_backend import agents, config, rcrl, relabel, run
from rcrl_backend.agents import drqv2
from rcrl_backend.agents.drqv2.conv import PAD, random_shift
from rcrl_backend.cli import configure_jax

ROOT = Path(__file__).resolve().parent.parent
NSTEP, REPEAT, ACT = 3, 2, 1


def repeat_for(seconds, call):
    """Call `call` until `seconds` of wall time have passed: -> (calls, wall seconds, CPU seconds)."""
    count, start, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        call()
        count += 1
    return count, time.perf_counter() - start, time.process_time() - cpu


class Ours:
    """One configuration of our update with its state and a fixed n-step batch of valid stored values."""

    def __init__(self, compiled, family, cfg, frames):
        rng = np.random.default_rng(0)
        size, shape = cfg.layout.size, (84, 84, 3 * frames)
        self.batch = {"obs": jnp.asarray(rng.integers(0, 256, (size,) + shape, dtype=np.uint8)),
                      "next_obs": jnp.asarray(rng.integers(0, 256, (size,) + shape, dtype=np.uint8)),
                      "action": jnp.asarray(rng.uniform(-1, 1, (size, ACT)), jnp.float32),
                      "terminated": jnp.zeros(size), "steps": jnp.full((size,), NSTEP, jnp.int32),
                      "mask": jnp.ones((size, NSTEP, REPEAT)),
                      "stored": jnp.asarray(rng.uniform(size=(size, NSTEP, REPEAT, compiled.stored.size)),
                                            jnp.float32)}
        backbone = agents.get("drqv2")
        cond = rcrl.conditioning(family, cfg)
        self.state = backbone.init(jax.random.key(0), agents.Spaces(shape, ACT), cond, cfg)
        self.update = relabel.make_update(backbone, compiled, family, cfg)
        self.count = 0
        self._run(2)

    def _run(self, n):
        for _ in range(n):
            self.state, _ = self.update(self.state, self.batch, jnp.ones(1), jax.random.key(self.count))
            self.count += 1
        jax.block_until_ready(self.state)

    def time(self, seconds):
        count, wall, cpu = repeat_for(seconds, lambda: self._run(1))
        return {"updates_per_s": count / wall, "updates_per_cpu_s": count / cpu, "updates": count}


class AgentStep:
    """One agent step from pixels: act on the frame stack, step the env (action repeat), render."""

    def __init__(self, compiled, frames):
        cfg = config.build("drqv2", "drqv2-cpu", {"obs": "pixels", "frame_stack": frames, "steps": 10_000})
        self.setup = run.make_setup(compiled, cfg)
        self.env = self.setup.make_env(1, seed=0)
        self.obs = self.env.reset()
        self.state = self.setup.init_agent(jax.random.key(0))
        self.act = self.setup.backbone.act
        self.count = 0
        self._run(3)

    def _run(self, n):
        for _ in range(n):
            action = np.asarray(self.act(self.state, jnp.asarray(self.obs), 0, jax.random.key(self.count)))
            self.obs = self.env.step(action).obs
            self.count += 1

    def time(self, seconds):
        self.env.timers = dict.fromkeys(self.env.timers, 0.0)
        count, wall, cpu = repeat_for(seconds, lambda: self._run(1))
        return {"agent_steps_per_s": count / wall, "agent_steps_per_cpu_s": count / cpu, "agent_steps": count,
                "render_fraction": self.env.timers["render"] / wall}


class Reference:
    """The reference DrQ-v2 update, served by `reference_drqv2.py --serve` in its own venv."""

    def __init__(self, python, path, args):
        cmd = [python, str(ROOT / "benchmarks" / "reference_drqv2.py"), "--serve", "--path", path,
               "--batch", str(args.batch), "--hidden", str(args.hidden), "--frames", str(args.frames),
               "--action-dim", str(ACT)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert json.loads(self.proc.stdout.readline())["ready"]

    def time(self, seconds):
        self.proc.stdin.write(f"{seconds}\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())


def bilinear_shift(key, images, pad: int = PAD):
    """The reference's augmentation in JAX: bilinear sampling of the replicate-padded image at
    whole-pixel offsets (what its grid_sample evaluates), for comparison with `random_shift`."""
    batch, height, width, _ = images.shape
    padded = jnp.pad(images.astype(jnp.float32), ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (batch, 2), 0, 2 * pad + 1).astype(jnp.float32)
    ys, xs = jnp.meshgrid(jnp.arange(height, dtype=jnp.float32), jnp.arange(width, dtype=jnp.float32),
                          indexing="ij")

    def one(image, at):
        sample = lambda channel: jax.scipy.ndimage.map_coordinates(channel, [ys + at[0], xs + at[1]], order=1)  # noqa: E731
        return jax.vmap(sample, in_axes=-1, out_axes=-1)(image)

    return jax.vmap(one)(padded, offsets)


def time_augmentations(batch, frames, repeats=20):
    """Milliseconds per batch of each augmentation (median of `repeats` jitted calls)."""
    images = jnp.asarray(np.random.default_rng(0).integers(0, 256, (batch, 84, 84, 3 * frames), dtype=np.uint8))
    out = {}
    for name, fn in (("integer_crop", random_shift), ("bilinear", bilinear_shift)):
        fn = jax.jit(fn)
        jax.block_until_ready(fn(jax.random.key(0), images))
        times = []
        for i in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(fn(jax.random.key(i), images))
            times.append(time.perf_counter() - start)
        out[f"{name}_ms"] = 1e3 * statistics.median(times)
    same = np.array_equal(np.asarray(random_shift(jax.random.key(3), images)),
                          np.asarray(bilinear_shift(jax.random.key(3), images)).round().astype(np.uint8))
    return {**out, "identical_images": bool(same)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--reference-python", help="interpreter with torch and numpy")
    parser.add_argument("--reference-path", help="a directory with facebookresearch/drqv2's drqv2.py and utils.py")
    parser.add_argument("--only", nargs="*", help="names of the settings to run")
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args()

    configure_jax()  # as the command line runs; JAX_NUM_CPU_DEVICES=1 times one device
    compiled = rewardlang.compile(rewardlang.loads((ROOT / "specs/dmc/cartpole_swingup.rew").read_text()))
    family = compiled.family("cont")
    resolve = lambda cfg: cfg.resolve(episodic=False, action_repeat=REPEAT, max_episode_steps=1000,  # noqa: E731
                                      agent_steps=1)
    size = {"hidden_dim": args.hidden}
    settings = {
        "drqv2": lambda: Ours(compiled, None, resolve(drqv2.DrQv2Config(**size, batch_size=args.batch,
                                                                        alpha=1.0)), args.frames),
        "drqv2-2b": lambda: Ours(compiled, None, resolve(drqv2.DrQv2Config(**size, batch_size=2 * args.batch,
                                                                           alpha=1.0)), args.frames),
        "drqv2-xla": lambda: Ours(compiled, None, resolve(drqv2.DrQv2Config(**size, batch_size=args.batch,
                                                                            alpha=1.0, conv="xla")), args.frames),
        "drqv2-rcrl": lambda: Ours(compiled, family, resolve(drqv2.DrQv2Config(
            **size, nominal_batch=args.batch, conditioned_batch=args.batch)), args.frames),
    }
    settings["agent-step"] = lambda: AgentStep(compiled, args.frames)
    if args.reference_python:
        settings["reference"] = lambda: Reference(args.reference_python, args.reference_path, args)
    names = args.only or list(settings)
    built = {name: settings[name]() for name in names}
    samples = {name: [] for name in names}
    for _ in range(args.rounds):
        for name in names:
            samples[name].append(built[name].time(args.seconds))
            print(name, json.dumps(samples[name][-1]), file=sys.stderr, flush=True)

    results = {name: {k: statistics.median(s[k] for s in samples[name]) for k in samples[name][0] if k not in ("updates", "agent_steps")}
               for name in names}
    ratios = {}
    if "agent-step" in results and "drqv2" in results:  # seconds per agent step / seconds per update
        step, update = results["agent-step"], results["drqv2"]
        ratios["agent-step / drqv2 (seconds)"] = {
            "wall": update["updates_per_s"] / step["agent_steps_per_s"],
            "cpu": update["updates_per_cpu_s"] / step["agent_steps_per_cpu_s"],
            "render_share_of_agent_step": step["render_fraction"]}
    for a, b in [("drqv2", "reference"), ("drqv2-rcrl", "drqv2-2b"), ("drqv2", "drqv2-xla")]:
        if a in results and b in results:
            ratios[f"{a} / {b}"] = {k: results[a][k] / results[b][k] for k in results[a]}
    report = {"device": jax.devices()[0].device_kind, "cpu_devices": len(jax.devices("cpu")), "batch": args.batch, "hidden": args.hidden,
              "frames": args.frames, "rounds": args.rounds, "seconds": args.seconds, "results": results,
              "ratios": ratios, "augmentation": time_augmentations(args.batch, args.frames)}
    print(json.dumps(report, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
