"""The runs a report reads: each run's tasks, its variant, its evaluation curves and its eval sweeps.

A task is what a score is about: the spec (by its file's stem) with its nominal reward, so a finetuned
run's task is `<spec>:<target reward>` and each task of a multi-task run is `<spec>:<task>` (its
`return/<task>` evaluation field). A variant is what a run was trained with, seeds aside: the agent,
the family it was conditioned on (or `baseline`), the multi-task family, whether it was finetuned,
and every config field whose value differs between runs that share a task and those four: e.g.
`simbav2 baseline` vs `simbav2 rcrl:prc`, or `simbav2 rcrl:prc agent.alpha=0.3` in an alpha sweep.
Where runs that a sweep trained differ in config fields, and the sweep's variant names (their
`trial.json`) tell those variants apart one to one, the names replace the fields: `simbav2 rcrl:prc
utd4` rather than every field that one override moved (`agent.utd=4 agent.lr_decay_steps=76004`).
Seeds are the replicates.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcrl_backend.errors import UsageError
from rewardlang.diagnostics import SpecError
from rcrl_backend.metrics import read_records
from rcrl_backend.run import RunDir
from rcrl_backend.sweep import TRIAL

REPLICATE_FIELDS = ("seed",)  # config fields that tell replicates apart, never variants


@dataclass
class Run:
    """One run directory as the report sees it."""

    dir: RunDir
    seed: int
    env: tuple[str, ...]  # ("dmc", "cheetah", "run") or ("gym", "HalfCheetah-v5")
    base: str  # the variant's name before the fields that vary: agent, family, tasks, finetuned
    config: dict[str, object]  # the flattened config, "agent.alpha" -> 0.5
    curves: dict[str, tuple[np.ndarray, np.ndarray]]  # task -> (eval steps, nominal returns)
    own_reward: dict[str, bool]  # task -> its returns are the env's own (see `_env_reward`)
    home: str  # the task its nominal reward is: `<spec>`, or `<spec>:<reward>` when finetuned
    sweeps: list[dict] = field(default_factory=list)  # the RUN/eval/sweep-*.json documents
    variant: str = ""
    sweep_variant: str | None = None  # the variant's name in the sweep that trained the run, if one did
    problems: list[str] = field(default_factory=list)  # what did not read and was skipped

    @property
    def path(self) -> Path:
        return self.dir.path

    @property
    def tasks(self) -> list[str]:
        return list(self.curves) if self.curves else [self.home]


def is_run(path: Path) -> bool:
    return (path / "config.json").is_file() and (path / "run.json").is_file() and (path / "spec.rew").is_file()


def load(paths: list[Path], notes: list[str] | None = None) -> list[Run]:
    """The runs at `paths`, each once (variants not yet named: `assign_variants`); UsageError
    naming every path that is not a run. A run given twice (by two paths to one directory, or a
    copy of a run directory: the same run id) is read once, with a line in `notes`."""
    missing = [str(p) for p in paths if not Path(p).exists()]
    if missing:
        raise UsageError(f"no such file or directory: {', '.join(missing)}")
    bad = [Path(p) for p in paths if not is_run(Path(p))]
    if bad:
        holders = [p for p in bad if p.is_dir() and any(is_run(c) for c in p.iterdir() if c.is_dir())]
        hint = f"; {holders[0]} holds run directories: pass them ({holders[0] / '*'})" if holders else ""
        raise UsageError(f"not run directories (no config.json, run.json and spec.rew from `rewardlang "
                         f"train`): {', '.join(map(str, bad))}{hint}")
    if not paths:
        raise UsageError("no run directories given")
    notes = [] if notes is None else notes
    seen: dict[object, Path] = {}
    unique = []
    for path in map(Path, paths):
        run = RunDir(path)
        keys = [path.resolve()] + ([("id", run.run_id)] if run.run_id else [])
        first = next((seen[k] for k in keys if k in seen), None)
        if first is not None:
            how = "the same directory" if keys[0] in seen else "a copy of the same run (one run id)"
            notes.append(f"{path} is {how} as {first}: counted once")
            continue
        seen.update(dict.fromkeys(keys, path))
        unique.append(run)
    runs = [_read(run) for run in unique]
    notes += [problem for r in runs for problem in r.problems]
    return runs


def _read(run: RunDir) -> Run:
    """The run as the report sees it; UsageError naming a run file that does not read."""
    cfg, info = run.config, run.info
    spec_path = info["spec"]
    try:
        ref = spec_of(run.spec_source(), spec_path).env
    except SpecError as err:
        raise UsageError(f"{run.path / 'spec.rew'} does not check ({err.args[0]})") from None
    metrics = run.path / "metrics.jsonl"
    records, malformed = read_records(metrics) if metrics.is_file() else ([], 0)
    evals = [r for r in records if r["kind"] == "eval"]
    good = [r for r in evals if _numbers(r)]
    malformed += len(evals) - len(good)
    evals = sorted(good, key=lambda r: r["step"])
    stem = Path(spec_path).stem
    finetuned = "reward" in info
    home = f"{stem}:{info['reward']}" if finetuned else stem
    if cfg.tasks is not None:  # multi-task: each task its own curve
        names = [k.split("/", 1)[1] for k in (evals[0] if evals else {}) if k.startswith("return/")]
        curves = {f"{stem}:{n}": _curve(evals, f"return/{n}") for n in names}
        own = dict.fromkeys(curves, False)
    else:
        curves = {home: _curve(evals, "return")} if evals else {}
        own = dict.fromkeys(curves, not finetuned and _env_reward(evals))
    base = " ".join([cfg.agent.name, f"rcrl:{cfg.family}" if cfg.family else "baseline"]
                    + ([f"tasks:{cfg.tasks}"] if cfg.tasks else []) + (["finetuned"] if finetuned else []))
    problems = [f"{metrics}: {malformed} malformed line(s) or eval record(s) skipped"] if malformed else []
    sweeps = []
    for path in sorted((run.path / "eval").glob("sweep-*.json")):
        try:
            sweeps.append(_sweep(path))
        except UsageError as err:
            problems.append(f"{err}: skipped")
    return Run(run, cfg.seed, (ref.kind, *ref.args) if ref else (), base, _flatten(cfg.model_dump(mode="json")),
               curves, own, home, sweeps, sweep_variant=_sweep_variant(run.path), problems=problems)


def _sweep_variant(path: Path) -> str | None:
    """The variant name a sweep gave the run (its `trial.json`); None for a run no sweep trained."""
    try:
        name = json.loads((path / TRIAL).read_bytes()).get("variant")
    except (OSError, ValueError, AttributeError):
        return None
    return name if isinstance(name, str) and name else None


def _numbers(record: dict) -> bool:
    """An eval record whose returns are numbers (a damaged one is skipped and counted)."""
    returns = [v for k, v in record.items() if k in ("return", "env_return") or k.startswith("return/")]
    return "return" in record and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in returns)


def _sweep(path: Path) -> dict:
    """An eval sweep document (`rcrl_backend.evaluate.sweep`); fields it does not know are kept."""
    try:
        doc = json.loads(path.read_bytes())
    except ValueError as err:
        raise UsageError(f"{path}: not an eval sweep file ({err})") from None
    members = doc.get("members") if isinstance(doc, dict) else None
    if not isinstance(doc.get("family") if isinstance(doc, dict) else None, str) or not isinstance(members, list) \
            or not all(isinstance(m, dict) for m in members):
        raise UsageError(f"{path}: not an eval sweep file (needs 'family' and a list of 'members')")
    return doc


@functools.lru_cache(maxsize=None)
def spec_of(source: str, path: str):
    """The checked spec of a run's `spec.rew` (runs of one spec share it)."""
    import rewardlang

    return rewardlang.loads(source, path)


def _env_reward(evals: list[dict]) -> bool:
    """Whether the evaluated nominal return is the env's own return on the same episodes (the
    shipped specs' nominal rewards are the envs' rewards; a spec with another nominal is not)."""
    pairs = np.array([(r["return"], r["env_return"]) for r in evals if "env_return" in r], np.float64)
    return not len(pairs) or bool(np.allclose(pairs[:, 0], pairs[:, 1], rtol=1e-4, atol=1e-3))


def _curve(evals: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [r for r in evals if key in r]
    return np.array([r["step"] for r in rows], np.int64), np.array([r[key] for r in rows], np.float64)


def _flatten(tree: dict, prefix: str = "") -> dict[str, object]:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = json.dumps(value) if isinstance(value, (list, tuple)) else value
    return out


def assign_variants(runs: list[Run]) -> tuple[list[str], bool]:
    """Name every run's variant; -> the config fields that tell variants apart, and whether the
    sweep's variant names stand for them (see the module doc)."""
    groups: dict[tuple, list[Run]] = {}
    for run in runs:
        for task in run.tasks:
            groups.setdefault((task, run.base), []).append(run)
    varying = sorted({k for members in groups.values() for k in {k for r in members for k in r.config}
                      if k not in REPLICATE_FIELDS and len({repr(r.config.get(k)) for r in members}) > 1})
    for run in runs:
        run.variant = " ".join([run.base] + [f"{k}={run.config[k]}" for k in varying if k in run.config])
    names: dict[str, set] = {}  # each variant by fields -> the sweep names its runs were trained under
    for run in runs:
        names.setdefault(run.variant, set()).add(run.sweep_variant)
    renamed = {run.variant: f"{run.base} {run.sweep_variant}" for run in runs}
    by_sweep = bool(varying) and all(len(n) == 1 and None not in n for n in names.values()) \
        and len(set(renamed.values())) == len(renamed)
    if by_sweep:
        for run in runs:
            run.variant = renamed[run.variant]
    return varying, by_sweep
