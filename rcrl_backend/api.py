"""The Python API: train a run, then evaluate, finetune or resume it, from a script or a notebook.

    import rcrl_backend
    run = rcrl_backend.train("specs/dmc/cheetah_run.rew", family="prc", preset="cpu-small",
                             steps=5000, out="runs/quickstart", warmup_steps=1000)
    run.evaluate(family="target_speed", episodes=2)
    ft = run.finetune(reward="run_at(v=3)", steps=2000)

These are the bodies of `rewardlang train / eval / finetune`. They raise typed errors
(`rcrl_backend.errors`, `rewardlang.SpecError`) and touch no process-wide state: no signal handler,
no JAX configuration (the command line's, one CPU device per core and a compilation cache, is
`rcrl_backend.cli.configure_jax()`: call it first in a script to train as fast as it does). Pass a `threading.Event` as `stop` to end a run cleanly (with a checkpoint)
from elsewhere; the command line sets one from its Ctrl-C handler.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from rcrl_backend import config as config_mod
from rcrl_backend import seeds as seed_group
from rcrl_backend.config import TrainConfig
from rcrl_backend.errors import UsageError
from rcrl_backend import evaluate
from rcrl_backend.loop import Loop, Trainer
from rcrl_backend.callbacks import Callback
from rcrl_backend.metrics import MetricsWriter, closing_with_status, read_jsonl
from rcrl_backend.run import (COUNTERS, RunDir, Setup, default_run_dir, load_compiled, make_setup,
                              outside_source, switch_nominal)


class Run:
    """A run directory written by `train` or `finetune`, with what can be done to it. Iterating
    it gives its runs (itself), as iterating a `RunGroup` gives its seeds' runs."""

    def __init__(self, path: Path | str):
        self.dir = RunDir(Path(path))

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r})"

    def __iter__(self):
        return iter([self])

    def __len__(self) -> int:
        return 1

    @property
    def path(self) -> Path:
        return self.dir.path

    @property
    def config(self) -> TrainConfig:
        return self.dir.config

    @property
    def state(self) -> dict:
        """The counters of the newest intact checkpoint: env_steps, agent_steps, updates, episodes,
        last_eval."""
        meta = self.dir.counters()
        return {k: meta[k] for k in COUNTERS}

    def metrics(self, kind: str | None = None) -> list[dict]:
        """The records of `metrics.jsonl` (of one kind: "train", "episode" or "eval"); malformed
        lines are skipped (`rcrl_backend.metrics.read_records` counts them)."""
        records = read_jsonl(self.path / "metrics.jsonl")
        return [r for r in records if kind is None or r["kind"] == kind]

    def policy(self):
        """The run's policy from its newest intact checkpoint, to act with (`rcrl_backend.deploy`)."""
        from rcrl_backend.deploy import load_policy

        return load_policy(self.path)

    def evaluate(self, family: str | None = None, *, episodes: int = 10, members: int = 33,
                 out: Path | str | None = None, nominal: bool = False) -> dict:
        """Zero-shot steering sweep over a family (default: the run's; see `evaluate.sweep`); with
        `nominal`, or for a run without a family, the nominal return's mean and spread over
        `episodes` episodes (`evaluate.nominal`)."""
        cfg = self.config
        if nominal or (family is None and cfg.family is None and cfg.tasks is None):
            if family is not None:
                raise UsageError("a nominal evaluation takes no family; pass one or the other")
            return evaluate.nominal(self.dir, episodes=episodes, out=out and Path(out))
        return evaluate.sweep(self.dir, family=family, episodes=episodes, out=out and Path(out),
                              max_members=members)

    def resume(self, steps: int | None = None, *, progress: bool = True,
               stop: threading.Event | None = None, callbacks: Sequence[Callback] = ()) -> "Run":
        """Continue from the newest intact checkpoint (to `steps` env steps in all, default the run's)."""
        return self._resume(lambda: self.config if steps is None else
                            self.config.model_copy(update={"steps": steps}), progress, stop, callbacks)

    def _resume(self, config_of, progress: bool, stop, callbacks: Sequence[Callback] = ()) -> "Run":
        """Resume under the lock, with the config `config_of()` gives (read under the lock)."""
        if not self.path.is_dir():
            raise UsageError(f"nothing to resume in {self.path}: no such run directory")
        with self.dir.writing(create=False):
            self.dir.require_resumable()
            setup = self.dir.setup(config_of())
            _train_in(self.dir, setup, resume=True, policy_warmup=self.dir.target_cond() is not None,
                      progress=progress, stop=stop, callbacks=callbacks)
        return self

    def finetune(self, reward: str, steps: int, *, out: Path | str | None = None, seed: int | None = None,
                 force: bool = False, progress: bool = True, stop: threading.Event | None = None,
                 callbacks: Sequence[Callback] = ()) -> "Run":
        """The paper's transfer protocol, into a new run directory (default RUN-ft-<reward>).

        Actor and critic come from the run's newest checkpoint, the optimizer and the temperature
        start fresh, the conditioning switches to the target reward (its row of the run's finite
        family, when the family holds it; for a continuous family, its standardized vector, and a
        target outside the family's support is a UsageError), the target becomes the nominal
        reward, exploration starts from the transferred policy, and the observation normalizer
        carries over. A
        multi-task run (`--tasks F`) is finetuned on one of its tasks: one env acting under that
        task's row, judged by its reward (a reward outside F is a UsageError).
        """
        cfg0 = self.config
        compiled = self.dir.compiled()
        target = switch_nominal(compiled, reward)
        psi = target.nominal_psi
        source_setup = make_setup(compiled, cfg0, self.dir.target_cond())
        cond, update = 0, {}
        if source_setup.env_tasks is not None:  # multi-task: one env, under the target's task row
            cond, update = _task_row(source_setup.family, psi, reward), {"num_envs": 1}
        elif source_setup.cond.kind == "vector":
            cond = _member_vector(source_setup, psi, reward)
        elif source_setup.cond.kind == "embedding":
            rows = np.flatnonzero(np.all(np.isclose(source_setup.family.members[1:], psi, atol=1e-6), axis=1))
            cond = int(rows[0]) + 1 if len(rows) else 0
        cfg = cfg0.model_copy(update={"steps": steps, "seed": cfg0.seed if seed is None else seed,
                                      "agent": cfg0.agent.rescheduled(), **update})
        setup = make_setup(target, cfg, cond)
        slug = "".join(c if c.isalnum() or c in "._-" else "_" for c in reward).strip("_")
        run = RunDir(Path(out) if out else self.path.parent / f"{self.path.name}-ft-{slug}")
        outside_source(self.path, run.path, "finetune's output")
        trained, parts, _ = self.dir.load(source_setup)  # before anything is written

        def transfer(trainer: Trainer) -> None:
            trainer.agent = setup.backbone.transfer(trainer.agent, trained)
            trainer.obs_norm.load_state_dict(parts["obs_norm"])

        with run.writing():
            _report_removed(run, run.prepare(force), progress)
            run.write(setup.cfg, compiled, {"finetune_of": str(self.path), "reward": reward,
                                            "retarget": {"psi": [float(x) for x in psi], "cond": cond}})
            if progress:
                family = f"family '{cfg0.tasks or cfg0.family}'"
                where = f"the vector {cond} of {family}" if isinstance(cond, list) else \
                    f"row {cond} of {family}" if cond else "the nominal row"
                _console().print(f"finetuning {self.path} on {reward}, conditioned on {where}", markup=False,
                                 highlight=False, soft_wrap=True)
            _train_in(run, setup, init=transfer, policy_warmup=True, progress=progress, stop=stop,
                      callbacks=callbacks)
        return Run(run.path)


class RunGroup(Run):
    """The runs of one `train(seeds=[...])`, `OUT/s<seed>`, with a run's interface: each question
    a `Run` answers for itself, a group answers for every seed, as a list in seed order; `resume`
    continues them together."""

    def __init__(self, runs: list[Run]):
        self.runs = list(runs)
        self.dir = RunDir(self.runs[0].path.parent)

    def __repr__(self) -> str:
        return f"RunGroup({[str(r.path) for r in self.runs]!r})"

    def __iter__(self):
        return iter(self.runs)

    def __len__(self) -> int:
        return len(self.runs)

    def __getitem__(self, i: int) -> Run:
        return self.runs[i]

    @property
    def config(self) -> list[TrainConfig]:
        return [r.config for r in self.runs]

    @property
    def state(self) -> list[dict]:
        return [r.state for r in self.runs]

    def metrics(self, kind: str | None = None) -> list[list[dict]]:
        return [r.metrics(kind) for r in self.runs]

    def policy(self) -> list:
        return [r.policy() for r in self.runs]

    def evaluate(self, family: str | None = None, **options) -> list[dict]:
        return [r.evaluate(family, **options) for r in self.runs]

    def resume(self, steps: int | None = None, *, progress: bool = True,
               stop: threading.Event | None = None, callbacks: Sequence[Callback] = ()) -> "RunGroup":
        seeds = [r.config.seed for r in self.runs]
        config_of = (lambda run: run.config) if steps is None else \
            (lambda run: run.config.model_copy(update={"steps": steps}))
        seed_group.resume(self.path, seeds, config_of, progress=progress, stop=stop, callbacks=callbacks)
        return self

    def finetune(self, reward: str, steps: int, **options) -> "RunGroup":
        """Each seed's run finetuned (into its default directory, or `out/s<seed>`)."""
        out = options.pop("out", None)
        return RunGroup([r.finetune(reward, steps, out=out and Path(out) / r.path.name, **options)
                         for r in self.runs])


def _member_vector(setup: Setup, psi, reward: str) -> list[float]:
    """The standardized vector a run conditioned on a continuous family acts under for `psi`: the
    family's own (`Family.condition`), or the run's nominal one when psi is not a member. Outside
    the family's support it is a UsageError: that input was never trained, so nothing transfers."""
    try:
        vector = setup.family.condition(psi)
    except ValueError as err:
        raise UsageError(f"{reward}: {err}; finetune onto a member the run was trained on") from None
    return [float(x) for x in (setup.nominal_cond if vector is None else vector)]


def _task_row(family, psi, reward: str) -> int:
    """The task row of a multi-task run's family that `psi` is (the lowest, if several are)."""
    rows = np.flatnonzero(np.all(np.isclose(family.members[1:], psi, atol=1e-6), axis=1))
    if not len(rows):
        raise UsageError(f"{reward} is not one of the run's tasks ({', '.join(family.labels[1:])}); "
                         f"finetune a multi-task run on one of them")
    return int(rows[0]) + 1


def train(spec: Path | str, *, family: str | None = None, agent: str | None = None,
          preset: str | None = None, steps: int | None = None, seed: int | None = None,
          out: Path | str | None = None, config: Path | str | dict | None = None, resume: bool = False,
          force: bool = False, progress: bool = True, stop: threading.Event | None = None,
          seeds: list[int] | None = None, callbacks: Sequence[Callback] = (), **overrides) -> Run:
    """Train on a spec's env and nominal reward, conditioned on `family` (None: the baseline).

    `agent` names the backbone (default simbav2), `preset` one of its presets (default its
    first); `config` is a JSON/YAML file or a mapping of overrides; `overrides` set `TrainConfig`
    fields (`eval_every=1000`) or, for any other name, fields of the agent's config
    (`warmup_steps=200`). The run directory `out` (default runs/<spec>-<family>-s<seed>) must be
    new or empty unless `force` (start over: only a run directory is replaced) or `resume`
    (continue its newest intact checkpoint: the spec and every setting passed must be the run's,
    except `steps` and the operational fields `RESUMABLE`, which apply).
    `seeds` (instead of `seed`) trains one run per seed in this process, in `out/s<seed>` (default
    runs/<spec>-<family>/s<seed>), and returns them as a `RunGroup` (see `rcrl_backend.seeds`).
    `callbacks` see every record as it is written and may end the run early
    (`rcrl_backend.callbacks`: `EarlyStopping`; loggers in `rcrl_backend.loggers`: `WandB`, `MLflow`).
    """
    spec = Path(spec)
    if resume and force:
        raise UsageError("pass --resume or --force, not both")
    options = {"family": family, "steps": steps, **overrides}
    if seeds is not None:
        if seed is not None:
            raise UsageError("pass --seed or --seeds, not both")
        out = Path(out) if out else seed_group.default_out(spec, family)
        if resume:
            asked = lambda run: _resumed_config(run, spec, agent, preset, config, options)  # noqa: E731
            return RunGroup([Run(p) for p in seed_group.resume(out, seeds, asked, progress=progress, stop=stop,
                                                               callbacks=callbacks)])
        cfg = _config(agent, preset, config, options)
        for run in seed_group.seed_dirs(out, seeds):
            if run.check_new(force):
                _inputs_outside(run, spec=spec, config=config)
        return RunGroup([Run(p) for p in seed_group.train(spec, cfg, seeds, out, force=force, progress=progress,
                                                          stop=stop, callbacks=callbacks)])
    if resume:
        run = Run(Path(out) if out else default_run_dir(spec, family, seed or 0))
        options["seed"] = seed
        return run._resume(lambda: _resumed_config(run.dir, spec, agent, preset, config, options), progress, stop,
                           callbacks)
    setup, run = plan(spec, agent=agent, preset=preset, config=config, out=out, force=force,
                      **options, seed=seed)
    with run.writing():
        _report_removed(run, run.prepare(force), progress)
        run.write(setup.cfg, setup.compiled)
        _train_in(run, setup, progress=progress, stop=stop, callbacks=callbacks)
    return Run(run.path)


def plan(spec: Path | str, *, agent: str | None = None, preset: str | None = None, config=None,
         out: Path | str | None = None, force: bool = False, **options) -> tuple[Setup, RunDir]:
    """What `train` (a new run) would do, checked as it checks it, with nothing written: the run's
    `Setup` and directory. Raises what `train` would raise before it starts (UsageError,
    SpecError); `rewardlang sweep --dry-run` validates its trials with it."""
    spec = Path(spec)
    cfg = _config(agent, preset, config, options)
    setup = make_setup(load_compiled(spec, cfg.seed), cfg)
    run = RunDir(Path(out) if out else default_run_dir(spec, cfg.family, cfg.seed))
    if run.check_new(force):
        _inputs_outside(run, spec=spec, config=config)
    return setup, run


# What a resume may change: how long it runs and what it logs, evaluates and keeps; nothing that
# changes what is trained.
RESUMABLE = ("steps", "eval_every", "eval_episodes", "eval_at_start", "log_every", "checkpoint_every",
             "keep_checkpoints")


def _resumed_config(run: RunDir, spec: Path | None, agent, preset, config, options: dict) -> TrainConfig:
    """The run's config with the resumable fields asked for; a UsageError naming every other
    setting the request differs in from the run (and an edited spec, by both hashes)."""
    stored = run.config
    if spec is not None:
        info = run.info
        given = load_compiled(spec, info["compile_seed"]).hash
        if given != info["spec_hash"]:
            raise UsageError(f"{spec} is not the spec {run.path} was trained on: it compiles to "
                             f"{given[:12]}, the run's spec.rew to {info['spec_hash'][:12]}; resume without "
                             f"editing the spec, or train a new run")
    asked = {k: v for k, v in options.items() if v is not None}
    if agent is None and preset is None and config is None and asked.keys() <= set(RESUMABLE):
        return stored.model_copy(update=asked)
    if agent is not None and agent != stored.agent.name:
        raise UsageError(f"{run.path} was trained with --agent {stored.agent.name}, not {agent}; a resume "
                         f"continues the run as it was (train a new run for another agent)")
    base = None if preset is not None else stored.model_dump(mode="json")
    wanted = _config(stored.agent.name, preset, config, {"seed": stored.seed, "steps": stored.steps, **asked},
                     base=base)
    resumed = stored.model_copy(update={k: getattr(wanted, k) for k in RESUMABLE})
    compiled = run.compiled()
    now, then = (make_setup(compiled, c, run.target_cond()).cfg for c in (wanted, resumed))
    a, b = _flat(then.model_dump(mode="json")), _flat(now.model_dump(mode="json"))
    changed = [f"{k}: {a.get(k, '(unset)')} -> {b.get(k, '(unset)')}" for k in sorted(a.keys() | b.keys())
               if k not in RESUMABLE and a.get(k) != b.get(k)]
    if changed:
        raise UsageError(f"{run.path} was trained with other settings than this resume asks for "
                         f"({'; '.join(changed)}); a resume may change only --steps and "
                         f"{', '.join(RESUMABLE[1:])} (train a new run for the others)")
    return resumed


def _flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out |= _flat(value, f"{prefix}{key}.")
        else:
            out[prefix + key] = value
    return out


def _inputs_outside(run: RunDir, **inputs) -> None:
    """No input file may lie inside the run directory `--force` would clear."""
    root = run.path.resolve()
    for option, path in inputs.items():
        if isinstance(path, (str, Path)) and root in Path(path).resolve().parents:
            raise UsageError(f"the {option} {path} is inside {run.path}, which --force would clear; "
                             f"copy it elsewhere first")


def _report_removed(run: RunDir, removed: list[str], progress: bool) -> None:
    if removed and progress:
        _console().print(f"--force: removed the previous run's {', '.join(removed)} from {run.path}",
                         markup=False, highlight=False, soft_wrap=True)


def _config(agent: str | None, preset: str | None, config, options: dict, base: dict | None = None) -> TrainConfig:
    """Preset (or `base`, a config as a mapping) < config file < options; every failure is a
    UsageError naming what to change."""
    try:
        file = config if isinstance(config, dict) else config_mod.read_file(Path(config)) if config else {}
    except (OSError, ValueError) as err:
        raise UsageError(f"bad configuration: {err}") from None
    named = file.get("agent", {}).get("name") if isinstance(file.get("agent"), dict) else None
    if agent is not None and named is not None and agent != named:
        raise UsageError(f"the agent is '{agent}' but the configuration names '{named}'")
    agent = agent or named or config_mod.DEFAULT_AGENT
    try:
        table = config_mod.presets(agent)
    except KeyError as err:
        raise UsageError(err.args[0]) from None
    if preset is not None and preset not in table:
        raise UsageError(f"unknown preset '{preset}' for agent '{agent}' (presets: {', '.join(table)})")
    fields = set(TrainConfig.model_fields)
    top = {k: v for k, v in options.items() if k in fields and v is not None}
    agent_fields = {k: v for k, v in options.items() if k not in fields and v is not None}
    over = config_mod.merge(file, top)
    if agent_fields:
        over = config_mod.merge(over, {"agent": agent_fields})
    try:
        return TrainConfig(**config_mod.merge(base, over)) if base is not None else \
            config_mod.build(agent, preset, over)
    except ValidationError as err:
        raise UsageError(f"bad configuration: {'; '.join(map(_problem, err.errors()))}") from None
    except ValueError as err:
        raise UsageError(f"bad configuration: {err}") from None


def _problem(error: dict) -> str:
    """One of pydantic's errors as `field: what is wrong (got value)`."""
    where = ".".join(map(str, error["loc"])) or "config"
    value = error.get("input")
    got = "" if isinstance(value, (dict, list)) else f" (got {repr(value)[:60]})"
    return f"{where}: {error['msg'].removeprefix('Value error, ')}{got}"


def _console():
    from rich.console import Console

    return Console(stderr=True)


def _train_in(run: RunDir, setup: Setup, resume: bool = False, init=None, policy_warmup: bool = False,
              progress: bool = True, stop: threading.Event | None = None,
              callbacks: Sequence[Callback] = ()) -> Trainer:
    """Build the trainer (restoring it from the newest intact checkpoint, or initializing it),
    train, close the metrics files. The caller holds the run's lock."""
    trainer = Trainer(setup, run, policy_warmup=policy_warmup)
    if resume:
        run.open_checkpoint(trainer.restore)
        run.write_config(setup.cfg)  # only once the resume is sure to go ahead
    elif init is not None:
        init(trainer)
    if trainer.env_steps >= setup.cfg.steps:  # a finished run resumed: nothing to do, and that is fine
        if progress:
            _console().print(f"{run.path} is already at {trainer.env_steps} env steps (--steps "
                             f"{setup.cfg.steps}); pass a larger --steps to continue it")
        return trainer
    writer = MetricsWriter(run.path, resume_step=trainer.env_steps if resume else None,
                           config=json.loads(setup.cfg.model_dump_json()), callbacks=callbacks, run_id=run.run_id)
    with closing_with_status([writer]):
        Loop([trainer]).run([writer], _console() if progress else None, stop)
    return trainer
