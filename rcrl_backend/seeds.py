"""Many seeds in one process (`train --seeds 0,1,2,3`): independent runs stepped in lockstep.

Each seed is a whole `Trainer` of its own (params, optimizers, RNG, replay, normalizers, envs, its
spec compiled with its seed) writing a normal run directory `OUT/s<seed>` (default
`runs/<spec>-<family>/s<seed>`), which `eval`, `finetune` and `--resume` take like any other. What
the seeds share is the device: their updates run

- **vmapped** (`vectorize=True`): the agent states are stacked along a leading seed axis, which is
  the primary copy (a trainer's own `agent` is refreshed from it only at evaluation and checkpoint
  points); one jitted call updates every seed and one call acts for every seed; or
- **in turn** (`vectorize=False`): each trainer keeps its own state and dispatches its own update,
  and no update waits for the host (`Trainer.check_metrics`), so one seed's host work can overlap
  another's update.

`vectorized_by_default()` picks by device: in turn on the CPU, where `benchmarks/seeds_throughput.py`
measured the vmapped group at 0.6-1.1x the speed of the seeds one after the other and the group in
turn at about their speed (1.04x on a quiet machine); vmapped on accelerators, where one wide call
instead of N narrow ones is the usual win (not measured here: no GPU was at hand).
In turn, a seed's results equal a single-seed run of that seed bit for bit; vmapped, up to
floating-point reassociation (tests/test_seeds.py).

A finite family drawn from the seed (`perturb(..., size=N)`) is a different constant in each
seed's update. The vmapped update traces every seed's update once and checks that they are the
same program up to constants; the constants that differ become an argument batched over seeds.

A resumed group continues from the newest checkpoint step that every seed has (a process killed
while it saved the seeds one after the other leaves them one checkpoint apart; the seeds ahead
redo those steps exactly); seeds that share no checkpoint step (`keep_checkpoints=1`) are a
usage error that says how to resume them one by one.
"""

from __future__ import annotations

import contextlib
import inspect
import threading
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rcrl_backend import checkpoint
from rcrl_backend.config import MAX_SEED, TrainConfig
from rcrl_backend.errors import DamagedCheckpoint, Diverged, Interrupted, UsageError
from rcrl_backend.loop import Trainer, _fmt, _progress
from rcrl_backend.metrics import MetricsWriter
from rcrl_backend.run import RunDir, default_run_dir, load_compiled, make_setup


def vectorized_by_default() -> bool:
    """vmap the seeds' updates on an accelerator, run them in turn on the CPU (see the docstring)."""
    return jax.default_backend() != "cpu"


def seed_dirs(out: Path, seeds: list[int]) -> list[RunDir]:
    return [RunDir(Path(out) / f"s{seed}") for seed in seeds]


def default_out(spec: Path, family: str | None) -> Path:
    """runs/<spec>-<family>: the single-seed default directory without its seed."""
    single = default_run_dir(spec, family, 0)
    return single.with_name(single.name.removesuffix("-s0"))


MAX_SEEDS = 256  # runs in one process: each holds its own replay, envs and agent


def parse(text: str) -> list[int]:
    """"0,1,2,3" or "0-3" (ranges and lists mix: "0-2,7") -> distinct seeds in order."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            lo, hi = int(lo), int(hi) if sep else int(lo)
            if len(seeds) + hi - lo + 1 > MAX_SEEDS:
                raise UsageError(f"--seeds {text} names more than {MAX_SEEDS} seeds; one process trains at "
                                 f"most {MAX_SEEDS} (a sweep spreads more over processes and machines)")
            seeds += list(range(lo, hi + 1))
    except ValueError:
        raise UsageError(f"--seeds takes seeds like 0,1,2,3 or 0-3; got '{text}'") from None
    check(seeds)
    return seeds


def check(seeds: list[int]) -> None:
    if not seeds:
        raise UsageError("--seeds needs at least one seed")
    if len(seeds) > MAX_SEEDS:
        raise UsageError(f"--seeds names {len(seeds)} seeds; one process trains at most {MAX_SEEDS}")
    if len(set(seeds)) != len(seeds) or any(not 0 <= s <= MAX_SEED for s in seeds):
        shown = ", ".join(map(str, seeds[:10])) + (" ..." if len(seeds) > 10 else "")
        raise UsageError(f"--seeds takes distinct seeds in 0..{MAX_SEED}; got {shown}")


def train(spec: Path, cfg: TrainConfig, seeds: list[int], out: Path, *, force: bool = False,
          progress: bool = True, stop: threading.Event | None = None,
          vectorize: bool | None = None) -> list[Path]:
    """New runs of `cfg`, one per seed in `out/s<seed>`, trained together; -> their directories."""
    check(seeds)
    runs, setups = seed_dirs(out, seeds), []
    for seed in seeds:
        seed_cfg = cfg.model_copy(update={"seed": seed})
        setups.append(make_setup(load_compiled(spec, seed), seed_cfg))
    with contextlib.ExitStack() as held:
        for run in runs:
            held.enter_context(run.writing())
        for run in runs:
            run.prepare(force)
        for run, setup in zip(runs, setups):
            run.write(setup.cfg, setup.compiled)
        trainers = [Trainer(setup, run, progress=False) for setup, run in zip(setups, runs)]
        _run(trainers, resumed=False, progress=progress, stop=stop, vectorize=vectorize)
    return [run.path for run in runs]


def resume(out: Path, seeds: list[int], config_of=None, *, progress: bool = True,
           stop: threading.Event | None = None, vectorize: bool | None = None) -> list[Path]:
    """Continue the runs `out/s<seed>` together from the newest checkpoint step they all have
    intact. `config_of(run)` is the config each resumes with (default: its own)."""
    check(seeds)
    runs = seed_dirs(out, seeds)
    missing = [str(run.path) for run in runs if not run.path.is_dir()]
    if missing:
        raise UsageError(f"nothing to resume in {', '.join(missing)}: no such run directory")
    with contextlib.ExitStack() as held:
        for run in runs:
            held.enter_context(run.writing(create=False))
        names = []
        for run in runs:
            if run.latest() is None or not (run.path / "config.json").exists():
                raise UsageError(f"nothing to resume in {run.path}: no complete checkpoint")
            names.append({p.name for p in checkpoint.complete(run.checkpoints)})
        shared = set.intersection(*names)
        if not shared:
            newest = ", ".join(f"{run.path.name}: {max(n)}" for run, n in zip(runs, names))
            raise UsageError(f"the seeds share no checkpoint step ({newest}); resume them one by one "
                             f"(--seed S --resume --out {Path(out)}/sS)")
        trainers = []
        for run in runs:
            setup = run.setup(config_of(run) if config_of else run.config)
            trainers.append(Trainer(setup, run, progress=False, policy_warmup=run.target_cond() is not None))
        for step in sorted(shared, reverse=True):  # the newest step at which every seed is intact
            try:
                for run, trainer in zip(runs, trainers):
                    run.open_checkpoint(trainer.restore, steps={step})
                break
            except UsageError as err:
                warnings.warn(DamagedCheckpoint(f"{err}; trying the seeds' previous shared checkpoint"))
        else:
            raise UsageError(f"the seeds in {out} share no intact checkpoint step; resume them one by one "
                             f"(--seed S --resume --out {Path(out)}/sS)")
        for run, trainer in zip(runs, trainers):
            run.write_config(trainer.cfg)
        _run(trainers, resumed=True, progress=progress, stop=stop, vectorize=vectorize)
    return [run.path for run in runs]


def _run(trainers: list[Trainer], *, resumed: bool, progress: bool, stop, vectorize) -> None:
    lead = trainers[0]
    if lead.env_steps >= lead.cfg.steps:
        if progress:
            _console().print(f"the runs are already at {lead.env_steps} env steps (--steps {lead.cfg.steps}); "
                             f"pass a larger --steps to continue them")
        return
    writers = [MetricsWriter(t.run_dir.path, resume_step=t.env_steps if resumed else None) for t in trainers]
    try:
        group = SeedGroup(trainers, vectorize)
        group.run(writers, _console() if progress else None, stop)
    finally:
        for writer in writers:
            writer.close()


def _console():
    from rich.console import Console

    return Console(stderr=True)


class SeedGroup:
    """Trainers of the same config and different seeds, advanced one agent step at a time."""

    def __init__(self, trainers: list[Trainer], vectorize: bool | None = None):
        self.trainers = trainers
        cfgs = {t.cfg.model_copy(update={"seed": 0}).model_dump_json() for t in trainers}
        if len(cfgs) != 1:
            raise UsageError("the seeds of one group need the same configuration")
        steps = {t.env_steps for t in trainers}
        if len(steps) != 1:
            raise UsageError(f"the seeds of one group start at one env step; got {sorted(steps)}")
        want = vectorized_by_default() if vectorize is None else vectorize
        self.vectorize = want and len(trainers) > 1
        self.stacked = None  # the primary agent states when vectorized: leaves (seeds, ...)
        self._pending: list[dict] = []  # stacked metrics of the vmapped updates since the last check
        self._updates: dict = {}  # vmapped updates, one per batch structure
        if self.vectorize:
            backbone = trainers[0].backbone
            self.stacked = _stack([t.agent for t in trainers])
            self._act = jax.jit(jax.vmap(lambda s, o, c, k: backbone.act(s, o, c, k, False)))

    # -- one agent step of every seed ----------------------------------------------------------

    def collect(self, writers: list[MetricsWriter]) -> None:
        if not self.vectorize:
            for i, (t, w) in enumerate(zip(self.trainers, writers)):
                self._seeded(i, t.collect, w)
            return
        t0 = time.perf_counter()
        inputs = [t.policy_input() for t in self.trainers]
        if inputs[0] is None:
            actions = [t.random_action() for t in self.trainers]
        else:
            obs, cond, key = (jnp.stack([x[j] for x in inputs]) for j in range(3))
            actions = list(np.asarray(self._act(self.stacked, obs, cond, key)))
            if not np.isfinite(actions).all():  # the collect below raises: with the loss that did it
                self._deliver()
        dt = time.perf_counter() - t0
        for i, (t, w, action) in enumerate(zip(self.trainers, writers, actions)):
            t._timers["act"] += dt
            self._seeded(i, t.collect, w, action)

    def train_updates(self) -> None:
        lead = self.trainers[0]
        if not self.vectorize:
            for t in self.trainers:
                t.train_updates()
            return
        if lead.replay.size < lead.cfg.agent.warmup_steps:
            return
        t0 = time.perf_counter()
        scales = jnp.asarray(np.stack([t.reward_norm.scale() for t in self.trainers]))
        for _ in range(lead.cfg.agent.utd):
            batches = [t.sample_batch() for t in self.trainers]
            keys = [t.next_key() for t in self.trainers]
            update, consts = self._update_for(batches, scales, keys)
            batch = {k: np.stack([b[k] for b in batches]) for k in batches[0]}
            self.stacked, metrics = update(consts, self.stacked, batch, scales, jnp.stack(keys))
            self._pending.append(metrics)
            for t in self.trainers:
                t.updates += 1
        dt = time.perf_counter() - t0
        for t in self.trainers:
            t._timers["update"] += dt

    def _update_for(self, batches, scales, keys):
        """The vmapped update for this batch structure (built on first use, see the docstring)."""
        struct = jax.tree.structure(batches[0])
        if struct not in self._updates:
            traced = [jax.make_jaxpr(inspect.unwrap(t.update), return_shape=True)(t.agent, b, s, k)
                      for t, b, s, k in zip(self.trainers, batches, scales, keys)]
            self._updates[struct] = _lift([j for j, _ in traced], jax.tree.structure(traced[0][1]))
        return self._updates[struct]

    def _deliver(self) -> None:
        """Hand each trainer its seed's share of the vmapped updates' metrics (one transfer)."""
        pending, self._pending = jax.device_get(self._pending), []
        for i, t in enumerate(self.trainers):
            t._pending += [{k: v[i] for k, v in m.items()} for m in pending]

    def _unstack(self) -> None:
        """Each trainer's `agent` from the stacked states (for evaluation and checkpoints)."""
        if self.vectorize:
            for i, t in enumerate(self.trainers):
                t.agent = jax.tree.map(lambda x: x[i], self.stacked)
            self._deliver()

    def _seeded(self, i: int, fn, *args):
        """`fn(*args)` for seed i; a divergence names the seed and its last good checkpoint."""
        try:
            return fn(*args)
        except Diverged as err:
            t = self.trainers[i]
            last = t.run_dir.latest()
            kept = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
            raise Diverged(f"seed {t.cfg.seed} diverged at env step {t.env_steps} ({err}); {kept}") from None

    def _each(self, method: str, writers, *args) -> None:
        self._unstack()
        for i, (t, w) in enumerate(zip(self.trainers, writers)):
            self._seeded(i, getattr(t, method), *args, w)

    # -- the loop --------------------------------------------------------------------------------

    def run(self, writers: list[MetricsWriter], console=None, stop: threading.Event | None = None) -> None:
        """Train every seed to `cfg.steps` env steps; raises like `Trainer.run`, naming the seed."""
        lead, cfg, n = self.trainers[0], self.trainers[0].cfg, len(self.trainers)
        stop = stop or threading.Event()
        start, steps0 = time.perf_counter(), lead.env_steps
        updates0 = sum(t.updates for t in self.trainers)
        for t in self.trainers:
            t.mark(start)
        progress = _progress(console) if console is not None else None
        task = progress.add_task("train", total=cfg.steps, completed=lead.env_steps, sps=0.0, ups=0.0,
                                 ev=_fmt(self._mean_eval())) if progress else None
        try:
            if progress:
                progress.start()
            if cfg.eval_at_start and lead.env_steps == 0:
                self._each("evaluate", writers)
            while lead.env_steps < cfg.steps and not stop.is_set():
                before = lead.env_steps
                self.collect(writers)
                self.train_updates()
                points = lead.due(before)
                if points:
                    self._each("at_points", writers, points)
                if progress:  # rates of all seeds together
                    elapsed = max(time.perf_counter() - start, 1e-9)
                    updates = sum(t.updates for t in self.trainers) - updates0
                    progress.update(task, completed=lead.env_steps, sps=n * (lead.env_steps - steps0) / elapsed,
                                    ups=updates / elapsed, ev=_fmt(self._mean_eval()))
            if stop.is_set():
                self._unstack()
                paths = [self._seeded(i, t.save) for i, t in enumerate(self.trainers)]
                raise Interrupted(f"interrupted at env step {lead.env_steps}; saved {', '.join(map(str, paths))}; "
                                  f"continue with --seeds ... --resume", paths[0])
            self._each("finish", writers)
            if progress:
                progress.update(task, ev=_fmt(self._mean_eval()))
        finally:
            if progress:
                progress.stop()

    def _mean_eval(self) -> float:
        return float(np.mean([t.last_eval for t in self.trainers]))


def _stack(trees: list):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _lift(jaxprs: list, out_tree):
    """One jitted `update(consts, stacked_state, batch, scale, key)` vmapped over seeds, from the
    seeds' traced updates. The seeds share one configuration up to the seed (`SeedGroup` checks
    it), so their updates are one program whose constants differ (a family's members drawn from
    each seed); that is checked structurally (the same primitives, constants of the same shapes),
    not by printing the programs. Constants that differ between seeds are stacked and batched,
    the others shared. -> (update, consts)."""
    form = _form(jaxprs[0])
    if any(_form(j) != form for j in jaxprs[1:]):
        raise UsageError("the seeds' updates are different programs; train them without vectorizing")
    consts, axes = [], []
    for values in zip(*(j.consts for j in jaxprs)):
        same = all(_equal(values[0], v) for v in values[1:])
        consts.append(values[0] if same else jnp.stack([jnp.asarray(v) for v in values]))
        axes.append(None if same else 0)
    jaxpr = jaxprs[0].jaxpr
    from jax.extend.core import ClosedJaxpr, jaxpr_as_fun

    def one_seed(consts, state, batch, scale, key):
        out = jaxpr_as_fun(ClosedJaxpr(jaxpr, consts))(*jax.tree.leaves((state, batch, scale, key)))
        return jax.tree.unflatten(out_tree, out)

    update = jax.jit(jax.vmap(one_seed, in_axes=(axes, 0, 0, 0, 0)), donate_argnums=(1,))
    return update, consts


def _form(closed) -> tuple:
    """What two seeds' traced updates share when they are one program: its primitives in order
    and its constants' shapes and dtypes."""
    return (tuple(e.primitive.name for e in closed.jaxpr.eqns),
            tuple((np.shape(c), str(getattr(c, "dtype", type(c)))) for c in closed.consts))


def _equal(a, b) -> bool:
    as_np = lambda x: np.asarray(jax.random.key_data(x)) if jax.dtypes.issubdtype(  # noqa: E731
        getattr(x, "dtype", np.float32), jax.dtypes.prng_key) else np.asarray(x)
    a, b = as_np(a), as_np(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)
