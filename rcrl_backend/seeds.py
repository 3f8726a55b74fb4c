"""Many seeds in one process (`train --seeds 0,1,2,3`): their run directories, and training or
resuming them together in one `loop.Loop`.

Each seed is a whole `Trainer` of its own (params, optimizers, RNG, replay, normalizers, envs, its
spec compiled with its seed) writing a normal run directory `OUT/s<seed>` (default
`runs/<spec>-<family>/s<seed>`), which `eval`, `finetune` and `--resume` take like any other; how
their updates share the device (in turn, or vmapped) is the loop's (`rcrl_backend.loop`).

A resumed group continues from the newest checkpoint step that every seed has intact (a process
killed while it saved the seeds one after the other leaves them one checkpoint apart; the seeds
ahead redo those steps exactly); seeds that share no checkpoint step (`keep_checkpoints=1`) are a
usage error that says how to resume them one by one.
"""

from __future__ import annotations

import contextlib
import copy
import json
import threading
import warnings
from pathlib import Path


from rcrl_backend import checkpoint
from rcrl_backend.config import MAX_SEED, TrainConfig
from rcrl_backend.errors import DamagedCheckpoint, UsageError
from rcrl_backend.loop import Loop, Trainer
from rcrl_backend.metrics import MetricsWriter, closing_with_status
from rcrl_backend.run import RunDir, default_run_dir, load_compiled, make_setup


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
          vectorize: bool | None = None, callbacks=()) -> list[Path]:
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
        trainers = [Trainer(setup, run) for setup, run in zip(setups, runs)]
        _run(trainers, resumed=False, progress=progress, stop=stop, vectorize=vectorize, callbacks=callbacks)
    return [run.path for run in runs]


def resume(out: Path, seeds: list[int], config_of=None, *, progress: bool = True,
           stop: threading.Event | None = None, vectorize: bool | None = None, callbacks=()) -> list[Path]:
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
            run.require_resumable()
            names.append({p.name for p in checkpoint.complete(run.checkpoints)})
        shared = set.intersection(*names)
        if not shared:
            newest = ", ".join(f"{run.path.name}: {max(n)}" for run, n in zip(runs, names))
            raise UsageError(f"the seeds share no checkpoint step ({newest}); resume them one by one "
                             f"(--seed S --resume --out {Path(out)}/sS)")
        trainers = []
        for run in runs:
            setup = run.setup(config_of(run) if config_of else run.config)
            trainers.append(Trainer(setup, run, policy_warmup=run.target_cond() is not None))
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
        _run(trainers, resumed=True, progress=progress, stop=stop, vectorize=vectorize, callbacks=callbacks)
    return [run.path for run in runs]


def _run(trainers: list[Trainer], *, resumed: bool, progress: bool, stop, vectorize, callbacks=()) -> None:
    """Train the seeds together; each seed's writer gets its own copy of every callback."""
    lead = trainers[0]
    if lead.env_steps >= lead.cfg.steps:
        if progress:
            _console().print(f"the runs are already at {lead.env_steps} env steps (--steps {lead.cfg.steps}); "
                             f"pass a larger --steps to continue them")
        return
    writers: list[MetricsWriter] = []
    with closing_with_status(writers):  # closes the writers made, should making the next one fail
        for t in trainers:
            writers.append(MetricsWriter(t.run_dir.path, resume_step=t.env_steps if resumed else None,
                                         config=json.loads(t.cfg.model_dump_json()),
                                         callbacks=copy.deepcopy(list(callbacks)), run_id=t.run_dir.run_id))
        Loop(trainers, vectorize).run(writers, _console() if progress else None, stop)


def _console():
    from rich.console import Console

    return Console(stderr=True)


