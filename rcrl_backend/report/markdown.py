"""The report's Markdown: the numbers of `report.json` as tables, the figures beside them, and what
every number means."""

from __future__ import annotations


def render(doc: dict) -> str:
    lines = ["# Report", ""]
    lines += _runs(doc) + _how(doc) + _scores(doc) + _aggregates(doc) + _steering(doc)
    return "\n".join(lines) + "\n"


def _num(x, digits: int = 3) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _ci(m: dict) -> str:
    return f"{_num(m['point'])} [{_num(m['ci95'][0])}, {_num(m['ci95'][1])}]" if m["ci95"] else \
        f"{_num(m['point'])} (no CI)"


def _runs(doc: dict) -> list[str]:
    out = [f"## Runs ({len(doc['runs'])})", "", "| run | variant | seed | tasks | evals | last eval step | sweeps |",
           "| --- | --- | ---: | --- | ---: | ---: | --- |"]
    for r in doc["runs"]:
        evals = str(r["evals"]) if r["evals"] else "no eval records"
        out.append(f"| `{r['path']}` | {r['variant']} | {r['seed']} | {', '.join(r['tasks'])} | {evals} | "
                   f"{r['last_step'] if r['last_step'] is not None else '—'} | {', '.join(r['sweeps']) or '—'} |")
    return out + [""] + [f"Note: {n}." for n in doc["notes"]] + ([""] if doc["notes"] else [])


def _how(doc: dict) -> list[str]:
    fields = ", ".join(f"`{f}`" for f in doc["variant_fields"]) or "none"
    if doc.get("variants_named_by") == "sweep":
        fields += "; the runs' sweep variant names, which tell these apart one to one, stand for them"
    b = doc["bootstrap"]
    return ["## How runs were grouped and scored", "",
            "- **Task**: the spec (its file's stem) with its nominal reward; a finetuned run's task is "
            "`<spec>:<target reward>`, and each task of a multi-task run is `<spec>:<task>` (its "
            "`return/<task>` evaluation field).",
            "- **Variant**: the agent, the family it was conditioned on (`rcrl:<family>`) or `baseline`, the "
            "multi-task family (`tasks:<family>`), `finetuned`, and every config field whose value differs "
            f"between runs of the same task and those four (here: {fields}). Seeds are the replicates.",
            "- **Normalized score**: (return - random) / (optimal - random) with the reference returns of "
            "the paper's appendix F (dm_control: 0 and 1000; gymnasium: the paper's figures for the env's own "
            "reward). Tasks without references are shown in raw returns and left out of the aggregates.",
            "- **final**: the normalized return of a run's last evaluation; **AUC**: the mean normalized "
            "return over all its evaluation points (the normalized area under its learning curve per "
            "evaluation interval).",
            "- **Aggregates**: rliable's IQM, mean, median and optimality gap over the (runs x tasks) matrix of a "
            f"variant, with 95% percentile intervals of a stratified bootstrap ({b['reps']} resamples of the "
            "runs within each task, `scipy.stats.bootstrap`); with unequal seed counts across tasks, the first "
            "n seeds of every task (n the smallest count). Learning-curve bands: 95% bootstrap interval of the "
            "mean over seeds.", ""]


def _scores(doc: dict) -> list[str]:
    out = ["## Normalized scores per task", "",
           "| task | random | optimal | variant | seeds | final return (mean) | final (mean) | AUC (mean) |",
           "| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: |"]
    mean = lambda xs: None if any(x is None for x in xs) else sum(xs) / len(xs)  # noqa: E731
    for task, t in doc["tasks"].items():
        ref = t["reference"] or (None, None)
        for v, s in t["variants"].items():
            out.append(f"| {task} | {_num(ref[0], 1)} | {_num(ref[1], 1)} | {v} | {len(s['seeds'])} | "
                       f"{_num(mean(s['final_return']), 1)} | {_num(mean(s['final']))} | {_num(mean(s['auc']))} |")
    if not doc["tasks"]:
        out.append("| (no run has eval records) | | | | | | | |")
    if "curves" in doc["figures"]:
        out += ["", "Learning curves (mean over seeds, 95% bootstrap band):", "",
                f"![learning curves]({doc['figures']['curves']})"]
    return out + [""]


def _aggregates(doc: dict) -> list[str]:
    out = ["## Aggregates by variant", ""]
    for kind, table in doc["aggregates"].items():
        if not table:
            continue
        metrics = list(next(iter(table.values()))["metrics"])
        out += [f"**{kind}** scores:", "", "| variant | tasks | runs per task | " + " | ".join(metrics) + " |",
                "| --- | ---: | ---: |" + " --- |" * len(metrics)]
        for v, a in table.items():
            left = f" ({a['runs_left_out']} left out)" if a["runs_left_out"] else ""
            out.append(f"| {v} | {len(a['tasks'])} | {a['runs_per_task']}{left} | "
                       + " | ".join(_ci(a["metrics"][m]) for m in metrics) + " |")
        out.append("")
    if any(m["ci95"] is None for t in doc["aggregates"].values() for a in t.values() for m in a["metrics"].values()):
        out += ["(no CI: one run per task, nothing to resample.)", ""]
    if len(out) == 2:
        return out + ["No task with reference returns has eval records: nothing to aggregate.", ""]
    for key, caption in (("aggregates", "Point estimates and 95% intervals"),
                         ("profile", "Performance profile of the final scores (fraction of runs above tau, 95% bands)")):
        if key in doc["figures"]:
            out += [f"{caption}:", "", f"![{key}]({doc['figures'][key]})", ""]
    return out


def _steering(doc: dict) -> list[str]:
    out = ["## Steering (eval sweeps)", ""]
    for s in doc["steering_skipped"]:
        out += [f"The sweep of family `{s['family']}` in `{s['path']}` has no numeric parameter that varies "
                "across its members: not plotted.", ""]
    if not doc["steering"]:
        return out + ["No run has an eval sweep with a numeric parameter (`rewardlang eval RUN --family F`).", ""]
    out += ["x: each member's parameter value; behaviour: the per-step mean of the signal named, over the "
            "sweep's episodes; rho: Spearman's rank correlation of behaviour with x per run, and its mean and IQM "
            "over runs with 95% bootstrap intervals; where the signal shares the parameter's units, top is the "
            "highest behaviour a run reached and `rho up to top` the rank correlation over the commands at most "
            "that high, the ones it could follow. y = x is drawn where the parameter and the signal share "
            "units (the same name, or the parameter bounds a `tolerance` on the signal).", ""]
    for e in doc["steering"]:
        units = " (shares units: y = x drawn)" if e["shares_units"] else ""
        out += [f"### {e['task']}: family `{e['family']}` along `{e['param']}`", "",
                f"Behaviour: `{e['signal']}`{units}." if e["signal"] else "No scalar signal recorded.", "",
                "| variant | run | conditioning | rho | top | rho up to top | returns (low x -> high x) |",
                "| --- | --- | --- | ---: | ---: | ---: | --- |"]
        for v, d in e["variants"].items():
            for r in d["runs"]:
                out.append(f"| {v} | `{r['path']}` | {r['conditioning']} | {_num(r['rho'], 2)} | "
                           f"{_num(r.get('top'), 3)} | {_num(r.get('rho_reach'), 2)} | "
                           + ", ".join(f"{x:.4g}" for x in r["returns"]) + " |")
            ci = d["rho_ci95"]
            agg = f"{_num(d['rho_mean'], 2)}" + (f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")
            out.append(f"| {v} | mean of {len(d['runs'])} | | {agg} | | | |")
            iqm = [_num(d.get(f"{k}_iqm"), 2) + (f" [{c[0]:.2f}, {c[1]:.2f}]" if (c := d.get(f"{k}_iqm_ci95")) else "")
                   for k in ("rho", "rho_reach")]
            out.append(f"| {v} | IQM of {len(d['runs'])} | | {iqm[0]} | | {iqm[1]} | |")
        out += ["", f"![steering]({e['figure']})", ""]
    return out
