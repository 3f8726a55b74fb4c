"""A sweep: specs x families x variants x seeds x an override grid, each trial one run directory,
trained through `rcrl_backend.train` inside a Ray task.

    out: runs/sweeps/prc              # the sweep's root: one run directory per trial, and sweep.json
    steps: 20000                      # env steps of every trial
    specs:                            # a path, or a path with families of its own
      - specs/dmc/cheetah_run.rew
      - {spec: specs/dmc/hopper_stand.rew, families: [null, height]}
    families: [null, prc]             # null: the baseline
    variants:                         # named override sets (default: one named "default")
      simbav2: {agent: simbav2, preset: cpu-small, config: {eval_every: 5000}}
    seeds: [0, 1, 2]
    overrides: {critic_width: [128, 256]}   # a grid of config fields, as `train(**overrides)` takes them
    config: {eval_episodes: 5}        # overrides shared by every trial (a `--config` mapping)
    cpus_per_trial: 2                 # default: every core of a node, as JAX uses them all
    gpus_per_trial: 1                 # default 0 (then JAX in a trial sees every GPU of its node)

Paths are relative to the working directory (`out` defaults to runs/<sweep file name>). A trial is named `<spec>-<variant>-<family>-s<seed>`
(then `-<field>=<value>` per grid field); the name is its run directory under `out`, so a rerun
finds it: a finished trial is skipped, one with a checkpoint resumes from it, any other starts over,
and one whose run was started with other settings (`trial.json` says which) fails, untouched.
Each trial writes what it prints (and its traceback, if it fails) to `trial.log` in its directory.
On a cluster (`address`), `out` must be on a filesystem that every node shares.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import re
import threading
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated, Any, Callable, Iterator

from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator,
                      model_validator)

from rcrl_backend.errors import UsageError

LOG = "trial.log"
TRIAL = "trial.json"  # in a trial's run directory: the settings it was started with
INDEX = "sweep.json"
AXES = {"family": "families", "seed": "seeds", "steps": "steps"}  # key: the sweep's field that sets it
NAME = re.compile(r"[A-Za-z0-9_.+]+")


def _exists(path: Path) -> Path:
    if not path.exists():
        raise ValueError(f"no such file or directory: {path}")
    return path


class Variant(BaseModel):
    """A named set of overrides: the backbone, its preset and a `--config` mapping."""

    model_config = ConfigDict(extra="forbid")

    agent: str | None = None
    preset: str | None = None
    config: dict[str, Any] = Field(default_factory=dict)

    @field_validator("config")
    @classmethod
    def _no_axes(cls, value):
        return _without_axes(value)


def _families(value: list) -> list:
    if len(set(value)) < len(value):
        raise ValueError("values repeat")
    for name in value:
        if name is not None and not NAME.fullmatch(name):
            raise ValueError(f"'{name}' is not a family name (null is the baseline)")
    return value


Families = Annotated[list[str | None], AfterValidator(_families)]


class SweepSpec(BaseModel):
    """A spec of the sweep: a path, or `{spec: PATH, families: [...]}` for families of its own."""

    model_config = ConfigDict(extra="forbid")

    spec: Annotated[Path, AfterValidator(_exists)]
    families: Families | None = Field(None, min_length=1)


class SweepFile(BaseModel):
    """The sweep file, validated; `trials()` expands it."""

    model_config = ConfigDict(extra="forbid")

    out: Path
    steps: int = Field(gt=0)
    specs: list[SweepSpec] = Field(min_length=1)
    families: Families = Field(default_factory=lambda: [None], min_length=1)
    variants: dict[str, Variant] = Field(default_factory=lambda: {"default": Variant()}, min_length=1)
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    overrides: dict[str, list[Any]] = Field(default_factory=dict)
    config: dict[str, Any] = Field(default_factory=dict)
    cpus_per_trial: float | None = Field(None, gt=0)
    gpus_per_trial: float = Field(0, ge=0)

    @field_validator("specs", mode="before")
    @classmethod
    def _paths(cls, value):
        return [{"spec": v} if isinstance(v, str) else v for v in value] if isinstance(value, list) else value

    @field_validator("specs")
    @classmethod
    def _spec_names(cls, value):
        names = [_spec_name(s.spec) for s in value]
        if len(set(names)) < len(names):
            raise ValueError(f"two specs share a name ({', '.join(names)}); trials are named after them")
        return value

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, value):
        if len(set(value)) < len(value):
            raise ValueError("values repeat")
        if any(s < 0 for s in value):
            raise ValueError("seeds are nonnegative")
        return value

    @field_validator("variants")
    @classmethod
    def _variant_names(cls, value):
        for name in value:
            if not NAME.fullmatch(name):
                raise ValueError(f"variant name '{name}': use letters, digits, '_', '.' or '+' (it names "
                                 f"run directories)")
        return value

    @field_validator("overrides")
    @classmethod
    def _grid(cls, value):
        import inspect

        from rcrl_backend import api

        _without_axes(value)
        own = [p.name for p in inspect.signature(api.train).parameters.values() if p.kind != p.VAR_KEYWORD]
        for key, values in value.items():
            if key in own:
                raise ValueError(f"'{key}' is not a config field (set agent and preset in a variant)")
            if not values:
                raise ValueError(f"{key}: give at least one value")
        return value

    @field_validator("config")
    @classmethod
    def _no_axes(cls, value):
        return _without_axes(value)

    @field_validator("out")
    @classmethod
    def _out_is_a_directory(cls, value):
        if value.exists() and not value.is_dir():
            raise ValueError(f"{value} exists and is not a directory")
        return value

    @model_validator(mode="after")
    def _names_distinct(self):
        """Trial names join one part per axis (no part holds a '-'), so they are distinct when each
        axis's parts are: checked per grid field, without listing the trials."""
        for key, values in self.overrides.items():
            slugs = [_slug(v) for v in values]
            if len(set(slugs)) < len(slugs):
                raise ValueError(f"overrides.{key}: two values name trials alike ({', '.join(slugs)}): grid "
                                 f"values that read the same (e.g. 1 and '1') cannot be told apart")
        return self

    @property
    def count(self) -> int:
        """How many trials the sweep has (without listing them)."""
        grid = math.prod(len(v) for v in self.overrides.values())
        return sum(len(e.families or self.families) for e in self.specs) * len(self.variants) * grid * len(self.seeds)

    def points(self) -> Iterator["Point"]:
        """Every trial's coordinates, in a stable order (spec, variant, family, grid point, seed),
        one at a time: a sweep of millions is counted and checked without holding them all."""
        keys = list(self.overrides)
        axes = [[(v, f"{k}={_slug(v)}") for v in values] for k, values in self.overrides.items()]
        for entry, (vname, variant) in itertools.product(self.specs, self.variants.items()):
            head = f"{_spec_name(entry.spec)}-{vname}"
            for family, cell, seed in itertools.product(entry.families or self.families, itertools.product(*axes),
                                                        self.seeds):
                parts = tuple(part for _, part in cell)
                name = "-".join([head, family or "baseline", f"s{seed}", *parts])
                yield Point(name, (str(entry.spec), vname, family, *parts), entry.spec, vname, variant, family,
                            dict(zip(keys, (v for v, _ in cell))), seed)

    def trial(self, point: "Point") -> "Trial":
        from rcrl_backend.config import merge

        name = point.name
        return Trial(name=name, spec=str(point.spec.resolve()), variant=point.vname, agent=point.variant.agent,
                     preset=point.variant.preset, config=merge(self.config, point.variant.config),
                     family=point.family, seed=point.seed, overrides=point.grid, steps=self.steps,
                     run=str((self.out / name).resolve()))

    def trials(self) -> list["Trial"]:
        """Every trial, in the order of `points`."""
        return [self.trial(p) for p in self.points()]


@dataclass(frozen=True)
class Point:
    """Where a trial sits in the sweep's grid, and the name that gives it."""

    name: str
    setting: tuple  # its coordinates but the seed: trials that differ only in their seeds share it
    spec: Path
    vname: str
    variant: Variant
    family: str | None
    grid: dict
    seed: int


@dataclass(frozen=True)
class Trial:
    """One run of a sweep: what `rcrl_backend.train` is called with, and where it writes."""

    name: str
    spec: str
    variant: str
    agent: str | None
    preset: str | None
    config: dict
    family: str | None
    seed: int
    overrides: dict
    steps: int
    run: str  # its run directory (absolute)

    @property
    def log(self) -> Path:
        return Path(self.run) / LOG


def load(path: Path | str) -> SweepFile:
    """A sweep file; a bad one is a UsageError that names the field (`variants.prc.preset: ...`)."""
    from rewardlang import files

    path = Path(path)
    try:
        data = files.yaml_data(path)
    except OSError as err:
        raise UsageError(f"{path}: {err.strerror or err}") from None
    except ValueError as err:
        raise UsageError(f"{path}: {err}") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: expected a mapping (out, steps, specs, families, variants, seeds, ...)")
    data.setdefault("out", str(Path("runs") / path.stem))
    try:
        return SweepFile.model_validate(data)
    except ValidationError as err:
        lines = [f"  {_where(e['loc'])}: {e['msg'].removeprefix('Value error, ')}" for e in err.errors()]
        raise UsageError(f"{path}: bad sweep file\n" + "\n".join(lines)) from None


def state(trial: Trial) -> tuple[str, int]:
    """(what a run would do, env steps so far): "new", "resume" (a checkpoint short of the
    trial's steps), "finished", "changed" (its run was started with other settings) or "damaged"
    (its run has checkpoints, none of them intact)."""
    try:
        meta = _newest_checkpoint(trial)
    except UsageError:
        return "damaged", 0
    if meta is None:
        return "new", 0
    if changes(trial):
        return "changed", meta["env_steps"]
    return ("finished" if meta["env_steps"] >= trial.steps else "resume"), meta["env_steps"]


LISTED = 50  # trials a dry run lists (it counts them all)
CHECKED = 200  # distinct settings a dry run checks in full; past that, each new axis value once


def preview(sweep: SweepFile, listed: int = LISTED) -> dict:
    """What running the sweep would do, checked as the run checks it and with nothing written.

    A new trial is checked by `check`, the code the run itself starts with. Trials that differ only
    in their seed share a setting, and a setting is checked once: the first CHECKED settings, and
    past them every one that holds an axis value not checked yet (so that every value of every axis
    is); a trial whose directory exists already is checked on its own. -> {"count", "rows" (the
    first `listed` trials: name, what a run would do), "todo" (how many would start, resume, skip,
    fail), "failed" (the first `listed` failures: trial name -> why), "checked", "settings"}.
    """
    present = {p.name for p in sweep.out.iterdir()} if sweep.out.is_dir() else set()
    checked: dict[tuple, str | None] = {}
    values_seen: set[tuple] = set()
    rows, todo, failed, settings = [], {}, {}, set()
    for point in sweep.points():
        key, existing = point.setting, point.name in present
        settings.add(key)
        values = set(enumerate(key[:3])) | set(key[3:])
        first = key not in checked and (len(checked) < CHECKED or not values <= values_seen)
        trial = sweep.trial(point) if existing or first or len(rows) < listed else None
        what, steps = state(trial) if existing else ("new", 0)
        problem = None
        if what == "new" and (first or existing):
            problem = check(trial)
            if first:
                checked[key], values_seen = problem, values_seen | values
        elif what == "new":
            problem = checked.get(key)
        elif what in ("changed", "damaged"):
            problem = _changed_message(trial) if what == "changed" else _damaged_message(trial)
        if len(rows) < listed and problem:
            label = {"changed": "settings changed", "damaged": "no intact checkpoint"}.get(what)
            rows.append((point.name, f"fail: {label or problem.splitlines()[0][:80]}"))
        elif len(rows) < listed:
            rows.append((point.name, {"new": "start", "resume": f"resume at {steps}", "finished": "skip"}[what]))
        if problem and len(failed) < listed:
            failed[point.name] = problem
        what = "fail" if problem else what
        todo[what] = todo.get(what, 0) + 1
    return {"count": sweep.count, "rows": rows, "todo": todo, "failed": failed, "checked": len(checked),
            "settings": len(settings)}


def check(trial: Trial) -> str | None:
    """Why a new `trial` would fail to start, or None: what `rcrl_backend.train` checks before it
    writes anything (`api.plan`), on the trial's own directory."""
    from rcrl_backend import api
    from rewardlang.diagnostics import SpecError

    try:
        api.plan(trial.spec, family=trial.family, agent=trial.agent, preset=trial.preset, steps=trial.steps,
                 seed=trial.seed, out=trial.run, config=trial.config, force=True, **trial.overrides)
    except SpecError as err:
        return err.args[0]  # the headline: file:line:col, code and message, on one line
    except (UsageError, OSError) as err:
        return str(err)
    return None


def _damaged_message(trial: Trial) -> str:
    try:
        _newest_checkpoint(trial)
    except UsageError as err:
        return f"{err}; remove the damaged checkpoints (or the run directory) to start it over"
    return ""


def _settings(trial: Trial) -> dict:
    """What makes a trial's run: everything but where it lives and how long it runs."""
    return json.loads(json.dumps({k: v for k, v in asdict(trial).items() if k not in ("spec", "run", "steps")}))


def changes(trial: Trial) -> list[str]:
    """The settings in which the trial differs from the one its run directory was started for."""
    path = Path(trial.run) / TRIAL
    if not path.exists():
        return []
    then, now = _flat(json.loads(path.read_text())), _flat(_settings(trial))
    keys = sorted(k for k in set(then) | set(now) if k not in then or k not in now or then[k] != now[k])
    return [f"{k}: {then.get(k, '(unset)')} -> {now.get(k, '(unset)')}" for k in keys]


def _flat(mapping: dict, prefix: str = "") -> dict:
    """{"config": {"agent": {"x": 1}}} -> {"config.agent.x": 1}"""
    out = {}
    for key, value in mapping.items():
        if isinstance(value, dict) and value:
            out |= _flat(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = value
    return out


def _newest_checkpoint(trial: Trial) -> dict | None:
    """The counters of the trial's newest intact checkpoint (None: nothing to resume; UsageError:
    checkpoints, none of them intact)."""
    from rcrl_backend.run import RunDir

    run = RunDir(Path(trial.run))
    if not run.resumable:
        return None
    return run.counters()


def run_trial(trial: Trial, stop: threading.Event | None = None) -> dict:
    """Train, resume or skip one trial (in a Ray worker); never raises: a failure is an outcome
    whose log holds the traceback or the diagnostics."""
    from rcrl_backend import api
    from rcrl_backend.errors import Diverged, Interrupted
    from rewardlang.diagnostics import SpecError, print_diagnostics

    Path(trial.run).mkdir(parents=True, exist_ok=True)
    todo, steps = state(trial)
    error = None
    with trial.log.open("a") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        print(f"== {trial.name}: {'starts' if todo == 'new' else f'{todo} at env step {steps}'}", flush=True)
        try:
            if todo == "resume":
                api.Run(trial.run).resume(trial.steps, stop=stop)
            elif todo == "new":  # `force`: no checkpoint here, only this log or a run that died early
                (Path(trial.run) / TRIAL).write_text(json.dumps(_settings(trial), indent=2))
                api.train(trial.spec, family=trial.family, agent=trial.agent, preset=trial.preset,
                          steps=trial.steps, seed=trial.seed, out=trial.run, config=trial.config, force=True,
                          stop=stop, **trial.overrides)
            elif todo == "changed":
                raise UsageError(_changed_message(trial))
            elif todo == "damaged":
                raise UsageError(_damaged_message(trial))
            status = {"new": "done", "resume": "resumed", "finished": "skipped"}[todo]
        except (Interrupted, KeyboardInterrupt) as err:
            print(f"interrupted: {err}", flush=True)
            status = "interrupted"
        except SpecError as err:
            print_diagnostics(err.diagnostics, err.source)
            status, error = "failed", err.diagnostics[0].message if err.diagnostics else str(err)
        except (UsageError, Diverged) as err:  # typed: the message says it all
            print(f"error: {err}", flush=True)
            status, error = "failed", str(err)
        except Exception as err:  # a trial's failure is reported, and the others go on
            traceback.print_exc()
            status, error = "failed", f"{type(err).__name__}: {err}"
    return outcome(trial, status, error)


def outcome(trial: Trial, status: str, error: str | None = None) -> dict:
    """A trial's entry in the summary and in sweep.json: its status and its newest checkpoint."""
    try:
        meta = _newest_checkpoint(trial) or {"env_steps": 0, "last_eval": None}
    except UsageError:
        meta = {"env_steps": 0, "last_eval": None}
    return {"name": trial.name, "status": status, "env_steps": meta["env_steps"],
            "last_eval": _finite(meta["last_eval"]),
            "run": trial.run, "log": str(trial.log), "error": error}


def run(sweep: SweepFile, *, address: str | None = None, cpus_per_trial: float | None = None,
        stop: threading.Event | None = None, trial_fn: Callable[[Trial], dict] = run_trial,
        progress: bool = True) -> list[dict]:
    """Run every trial as a Ray task; -> their outcomes, in the sweep's order.

    Starts a local Ray instance unless `address` names a cluster (or Ray is already initialized,
    which it then keeps). When `stop` is set, the queued trials are cancelled and the running ones
    are interrupted (`trial_fn` decides what that does: the command line's saves a checkpoint).
    Ray is the `sweep` extra; without it this is a UsageError that says so.
    """
    try:
        import ray
    except ImportError:
        raise UsageError("a sweep runs its trials on Ray: pip install 'rewardlang[sweep]' "
                         "(`rewardlang sweep --dry-run` checks a sweep file without it)") from None

    trials = sweep.trials()
    root = sweep.out.resolve()
    root.mkdir(parents=True, exist_ok=True)
    started = not ray.is_initialized()
    if started:  # "local": a new instance, even where `ray start` left one running
        local = {} if address else {"include_dashboard": False}
        ray.init(address=address or "local", log_to_driver=False, logging_level=logging.WARNING, **local)
    pending = []
    try:
        cpus = cpus_per_trial or sweep.cpus_per_trial or _largest_node("CPU")
        for need, resource in ((cpus, "CPU"), (sweep.gpus_per_trial, "GPU")):
            if need > _largest_node(resource):  # Ray would wait for such a node forever
                raise UsageError(f"{need:g} {resource}s per trial, but the largest Ray node has "
                                 f"{_largest_node(resource):g}")
        todo = {t.name: state(t)[0] for t in trials}
        results = {t.name: outcome(t, "skipped") for t in trials if todo[t.name] == "finished"}
        results |= {t.name: outcome(t, "failed", _changed_message(t)) for t in trials if todo[t.name] == "changed"}
        results |= {t.name: outcome(t, "failed", _damaged_message(t)) for t in trials if todo[t.name] == "damaged"}
        task = ray.remote(trial_fn)
        by_ref = {task.options(num_cpus=cpus, num_gpus=sweep.gpus_per_trial, max_retries=0, name=t.name)
                  .remote(t): t for t in trials if t.name not in results}
        pending = list(by_ref)
        if progress:
            for i, r in enumerate(results.values()):
                _report(i + 1, len(trials), r)
        _write_index(root, trials, results)
        cancelled = False
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.1)  # a Ctrl-C reaches the trials within 0.1 s
            for ref in done:
                trial = by_ref[ref]
                results[trial.name] = _collect(ray, ref, trial)
                _write_index(root, trials, results)
                if progress:
                    _report(len(results), len(trials), results[trial.name])
            if stop is not None and stop.is_set() and not cancelled:
                for ref in pending:
                    ray.cancel(ref)
                cancelled = True
        return [results[t.name] for t in trials]
    except BaseException:  # a second Ctrl-C, or a lost cluster: no trial goes on without us
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def _collect(ray, ref, trial: Trial) -> dict:
    try:
        return ray.get(ref)
    except ray.exceptions.TaskCancelledError:
        return outcome(trial, "cancelled")
    except ray.exceptions.RayError as err:  # the worker died (out of memory, a crash)
        return outcome(trial, "failed", str(err).strip().splitlines()[-1] if str(err).strip() else repr(err))


def _changed_message(trial: Trial) -> str:
    return (f"{trial.run} was started with other settings ({'; '.join(changes(trial))}); give the sweep "
            f"a new `out` or remove that run directory")


def _largest_node(resource: str) -> float:
    """How much of `resource` ("CPU", "GPU") the largest live Ray node has."""
    import ray

    return max([n["Resources"].get(resource, 0.0) for n in ray.nodes() if n["Alive"]], default=0.0)


def _report(i: int, n: int, result: dict) -> None:
    from rich.console import Console

    ev = "-" if result["last_eval"] is None else f"{result['last_eval']:.1f}"
    line = f"[{i}/{n}] {result['name']}: {result['status']}, {result['env_steps']} env steps, last eval {ev}"
    if result["status"] == "failed":
        line += f" ({result['error']}; log {result['log']})"
    Console(stderr=True).print(line, markup=False, highlight=False, soft_wrap=True)


def _write_index(root: Path, trials: list[Trial], results: dict[str, dict]) -> None:
    """sweep.json: every trial, its run directory (relative to the root) and its outcome so far."""
    entries = []
    for t in trials:
        r = results.get(t.name, {})
        entry = {k: v for k, v in asdict(t).items() if k not in ("run", "spec")}
        entries.append({**entry, "spec": t.spec, "run": Path(t.run).name, "status": r.get("status", "pending"),
                        "env_steps": r.get("env_steps"), "last_eval": r.get("last_eval"),
                        "log": str(Path(t.run).name) + "/" + LOG, "error": r.get("error")})
    tmp = root / (INDEX + ".tmp")
    tmp.write_text(json.dumps({"trials": entries}, indent=2))
    tmp.replace(root / INDEX)


def _finite(x):
    import math

    return x if x is None or math.isfinite(x) else None


def _spec_name(path: Path) -> str:
    return path.stem if path.suffix == ".rew" else path.name


def _slug(value) -> str:
    return re.sub(r"[^A-Za-z0-9_.+]+", "_", str(value)).strip("_") or "_"


def _without_axes(mapping: dict) -> dict:
    for key, field in AXES.items():
        if key in mapping:
            raise ValueError(f"'{key}' is an axis of the sweep: set it with the sweep's '{field}' field")
    return mapping


def _where(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"
