"""`rewardlang report RUNS... -o DIR`: normalized scores, aggregates, curves and steering of a set of runs.

The report is Markdown with PNG figures beside it, plus `report.json` with every number it shows:
Markdown renders where results are committed and reviewed (a repository's web view) and diffs
line by line when a benchmark is rerun; the JSON is what scripts and tests read. Modules:
`runs` (tasks and variants), `scores` (references, rliable aggregates, bootstrap), `steering` (eval
sweeps on a numeric axis), `plots`, `markdown`.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from rcrl_backend.errors import UsageError
from rcrl_backend.report import markdown, plots, runs as runs_mod, scores, steering

KINDS = ("final", "auc")


def build(paths: list[Path], out: Path, *, signal: str | None = None, reps: int = 2000, seed: int = 0) -> dict:
    """Read the runs at `paths`, write `out/report.md`, `out/report.json` and the figures; returns
    the JSON document. UsageError for a path that is not a run directory or an unusable `out`."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o {out}: exists and is not a directory")
    notes: list[str] = []
    runs = runs_mod.load([Path(p) for p in paths], notes)
    fields, by_sweep = runs_mod.assign_variants(runs)
    variants = sorted({r.variant for r in runs})
    tasks = _tasks(runs, reps, seed)
    doc = {"runs": [_run_row(r) for r in runs], "notes": notes, "variant_fields": fields,
           "variants_named_by": "sweep" if by_sweep else "fields", "variants": variants,
           "bootstrap": {"reps": reps, "seed": seed, "confidence": 0.95}, "tasks": tasks}
    doc["aggregates"] = {k: _aggregates(tasks, k, reps, seed) for k in KINDS}
    doc["profiles"] = _profiles(tasks, reps, seed)
    doc["steering_skipped"] = []
    doc["steering"] = _steering(runs, signal, reps, seed, doc["steering_skipped"])
    if signal is not None and doc["steering"] and not any(e["signal"] == signal for e in doc["steering"]):
        recorded = sorted({s for e in doc["steering"] for s in e["signals"]})
        raise UsageError(f"--signal {signal}: no eval sweep of these runs records it (signals: "
                         f"{', '.join(recorded) or 'none'})")
    out.mkdir(parents=True, exist_ok=True)
    doc["figures"] = _figures(doc, out)
    (out / "report.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "report.md").write_text(markdown.render(doc))
    return doc


def _run_row(run) -> dict:
    steps = [int(s[-1]) for s, _ in run.curves.values() if len(s)]
    return {"path": str(run.path), "variant": run.variant, "seed": run.seed, "tasks": run.tasks,
            "evals": max((len(s) for s, _ in run.curves.values()), default=0),
            "last_step": max(steps, default=None), "sweeps": [s["family"] for s in run.sweeps]}


def _tasks(runs, reps: int, seed: int) -> dict:
    """Per task: its reference returns and, per variant, every seed's final/auc and the mean curve."""
    table = scores.references()
    found: dict[str, list] = {}
    for run in sorted(runs, key=lambda r: (r.variant, r.seed, str(r.path))):
        for task, curve in run.curves.items():
            found.setdefault(task, []).append((run, curve, scores.reference(run.env, run.own_reward[task], table)))
    tasks = {}
    for task, rows in sorted(found.items()):
        refs = {ref for _, _, ref in rows}
        ref = refs.pop() if len(refs) == 1 else None  # one task name on several envs: no common scale
        t = tasks[task] = {"env": list(rows[0][0].env), "reference": ref, "variants": {}, "curves": {}}
        curves: dict[str, list] = {}
        for run, (steps, returns), _ in rows:
            v = t["variants"].setdefault(run.variant, {"runs": [], "seeds": [], "final_return": [],
                                                       "final": [], "auc": []})
            norm = scores.normalize(returns, ref) if ref else None
            final, auc = scores.final_and_auc(norm) if ref else (None, None)
            for key, value in (("runs", str(run.path)), ("seeds", run.seed), ("final_return", float(returns[-1])),
                               ("final", final), ("auc", auc)):
                v[key].append(value)
            curves.setdefault(run.variant, []).append((steps, returns if norm is None else norm))
        t["curves"] = {name: _mean_curve(c, reps, seed) for name, c in curves.items()}
    return tasks


def _mean_curve(curves: list, reps: int, seed: int) -> dict:
    """The mean over seeds at the evaluation steps every seed has, with its bootstrap band."""
    steps = functools.reduce(np.intersect1d, [s for s, _ in curves])
    values = np.stack([y[np.searchsorted(s, steps)] for s, y in curves])
    mean, low, high = scores.mean_band(values, reps, seed)
    return {"steps": [int(s) for s in steps], "seeds": len(curves), "mean": _listed(mean),
            "low": None if low is None else _listed(low), "high": None if high is None else _listed(high)}


def _matrix(tasks: dict, variant: str, kind: str) -> tuple[np.ndarray, list[str], int]:
    """(runs, tasks) scores of a variant over its normalized tasks; with unequal seed counts, the first
    n seeds of every task (n the smallest count). Returns the matrix, its tasks, and the runs left out."""
    cols = {name: t["variants"][variant][kind] for name, t in tasks.items()
            if t["reference"] and variant in t["variants"]}
    if not cols:
        return np.zeros((0, 0)), [], 0
    n = min(len(c) for c in cols.values())
    return np.array([c[:n] for c in cols.values()]).T, list(cols), sum(len(c) - n for c in cols.values())


def _aggregates(tasks: dict, kind: str, reps: int, seed: int) -> dict:
    out = {}
    for variant in sorted({v for t in tasks.values() for v in t["variants"]}):
        matrix, names, dropped = _matrix(tasks, variant, kind)
        if not names:
            continue
        est = scores.aggregates(matrix, reps, seed)
        out[variant] = {"tasks": names, "runs_per_task": int(matrix.shape[0]), "runs_left_out": dropped,
                        "metrics": {m: {"point": p, "ci95": None if lo is None else [lo, hi]}
                                    for m, (p, lo, hi) in est.items()}}
    return out


def _profiles(tasks: dict, reps: int, seed: int) -> dict:
    """Performance profiles of the final scores, on one tau grid for every variant."""
    mats = {}
    for variant in sorted({v for t in tasks.values() for v in t["variants"]}):
        matrix, names, _ = _matrix(tasks, variant, "final")
        if names:
            mats[variant] = matrix
    if not mats:
        return {}
    every = np.concatenate([m.ravel() for m in mats.values()])
    taus = np.linspace(min(0.0, every.min()), max(1.0, every.max()), 101)
    out = {"taus": taus.tolist(), "variants": {}}
    for variant, matrix in mats.items():
        frac, low, high = scores.profile(matrix, taus, reps, seed)
        out["variants"][variant] = {"fraction": frac.tolist(), "low": None if low is None else low.tolist(),
                                    "high": None if high is None else high.tolist()}
    return out


def _compiler():
    """The compiled spec of a run, compiled once per (spec, seed, nominal) among the runs."""
    cache = {}

    def compiled(run):
        info = run.dir.info
        key = (info["spec_hash"], info.get("compile_seed"), info.get("reward"))
        if key not in cache:
            cache[key] = run.dir.compiled()
        return cache[key]

    return compiled


def _steering(runs, signal: str | None, reps: int, seed: int, skipped: list) -> list[dict]:
    """Every eval sweep, grouped by (task, family, parameter), with the behaviour, returns and rho;
    sweeps whose members have no numeric parameter that varies (a `set` family) go to `skipped`."""
    groups: dict[tuple, list] = {}
    compiled_of = _compiler()
    for run in runs:
        for sweep_doc in run.sweeps:
            compiled = compiled_of(run)
            found = steering.sweeps_of(run, compiled, sweep_doc)
            for s in found:
                groups.setdefault((run.home, s.family, s.param), []).append((s, compiled.spec))
            if not found:
                skipped.append({"path": str(run.path), "family": sweep_doc["family"]})
    out = []
    for (task, family, param), members in sorted(groups.items()):
        sweeps = [s for s, _ in members]
        name, shared = steering.pick_signal(sweeps, members[0][1], signal)
        entry = {"task": task, "family": family, "param": param, "signal": name, "shares_units": shared,
                 "signals": sorted({k for s in sweeps for k in s.signals}), "variants": {}}
        for s in sorted(sweeps, key=lambda s: (s.run.variant, s.run.seed)):
            order = np.argsort(s.x, kind="stable")
            v = entry["variants"].setdefault(s.run.variant, {"runs": []})
            top, reach = steering.within_reach(s.x, s.signals[name]) if name and shared else (None, None)
            v["runs"].append({"path": str(s.run.path), "seed": s.run.seed, "conditioning": s.conditioning,
                              "x": s.x[order].tolist(), "labels": [s.labels[i] for i in order],
                              "returns": s.returns[order].tolist(),
                              "signal": _listed(s.signals[name][order]) if name else None,
                              "rho": _listed([steering.rho(s.x, s.signals[name])])[0] if name else None,
                              "top": _listed([top])[0] if top is not None else None,
                              "rho_reach": _listed([reach])[0] if reach is not None else None})
        for v in entry["variants"].values():
            _steering_summary(v, name, reps, seed)
        out.append(entry)
    return out


def _steering_summary(v: dict, signal: str | None, reps: int, seed: int) -> None:
    """Mean curves over runs (at the x values every run has) and the mean rho with its bootstrap CI."""
    xs = functools.reduce(np.intersect1d, [np.array(r["x"]) for r in v["runs"]])
    v["x"] = xs.tolist()
    for key in ("returns", "signal") if signal else ("returns",):
        rows = [np.array(r[key], np.float64)[np.searchsorted(np.array(r["x"]), xs)] for r in v["runs"]]
        v[f"mean_{key}"] = _listed(np.mean(rows, axis=0))
    rhos = np.array([r["rho"] for r in v["runs"] if r["rho"] is not None])
    v["rho_mean"] = float(rhos.mean()) if len(rhos) else None
    _, low, high = scores.mean_band(rhos[:, None], reps, seed) if len(rhos) else (None, None, None)
    v["rho_ci95"] = None if low is None else [float(low[0]), float(high[0])]
    for key in ("rho", "rho_reach"):  # the IQM over runs with its stratified-bootstrap 95% interval
        values = np.array([r[key] for r in v["runs"] if r[key] is not None], np.float64)
        values = values[np.isfinite(values)]
        point, low, high = scores.interval(values[:, None], scores.AGGREGATES["IQM"], reps, seed) \
            if len(values) else (None, None, None)
        v[f"{key}_iqm"] = None if point is None else float(point)
        v[f"{key}_iqm_ci95"] = None if low is None else [float(low), float(high)]


def _figures(doc: dict, out: Path) -> dict:
    """Draw every figure into `out`, first removing those a previous report left there."""
    for old in [*out.glob("steering-*.png"), *(out / f"{n}.png" for n in ("curves", "aggregates", "profile"))]:
        old.unlink(missing_ok=True)
    figures = {}
    if doc["tasks"]:
        plots.curves(doc["tasks"], doc["variants"], out / "curves.png")
        figures["curves"] = "curves.png"
    if doc["aggregates"]["final"]:
        plots.intervals(doc["aggregates"], doc["variants"], out / "aggregates.png")
        figures["aggregates"] = "aggregates.png"
    if doc["profiles"]:
        plots.profile(doc["profiles"]["variants"], np.array(doc["profiles"]["taus"]), doc["variants"],
                      out / "profile.png", "final")
        figures["profile"] = "profile.png"
    for entry in doc["steering"]:
        name = "steering-" + "-".join(_slug(x) for x in (entry["task"], entry["family"], entry["param"])) + ".png"
        plots.steering(entry, doc["variants"], out / name)
        entry["figure"] = name
    return figures


def _listed(values) -> list:
    """Floats for JSON, None where a value is missing or not finite."""
    return [float(x) if x is not None and np.isfinite(x) else None for x in values]


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "._" else "_" for c in text).strip("_")
