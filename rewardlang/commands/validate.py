"""`rewardlang validate SPEC`: roll the env with random actions and check the spec against it.

The central figure is the largest |spec nominal reward - env reward| over the rollout: a shipped
spec must reproduce its env's reward to 1e-5. A spec whose nominal is a reward of its own says so
(`nominal r custom`): the difference is then reported, and not a failure. Around it, the observed behaviour of every term and
family member on the same data: ranges next to the statically proven ones, NaN/inf, members that
coincide on the data (the paper's ARC de-duplication), correlations, and scale problems. A signal
observed outside its declared range (`signal s = ... in [lo, hi]`) fails validation as a mismatch
does: the static analysis relied on that range.

Exit codes: 0 valid, 1 invalid (a mismatch unless custom, NaN/inf members, a declared range left) or a spec error
(E101 when the spec declares no env to roll), 2 usage error.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TOLERANCE = 1e-5
SCALE_RATIO = 100.0  # a member's mean |reward| this far from the nominal's gets a warning
SAMPLED = 256  # members drawn from a continuous family
MEMBER_ROWS = 16  # families up to this size are listed member by member


@dataclass
class Report:
    spec: str
    env: str
    steps: int
    episodes: int
    seed: int
    nominal: str
    max_abs_error: float
    env_reward: dict
    signals: list[dict] = field(default_factory=list)
    terms: list[dict] = field(default_factory=list)
    families: list[dict] = field(default_factory=list)
    warnings: list[dict] = field(default_factory=list)
    nominal_custom: bool = False  # `nominal r custom`: its difference from the env's is reported, not judged

    @property
    def ok(self) -> bool:
        return ((self.nominal_custom or self.max_abs_error <= TOLERANCE)
                and not any(f["nonfinite_members"] for f in self.families)
                and not any(s["steps_outside"] for s in self.signals))


STATES = ("rollout", "random")


def run_validate(path: Path, steps: int = 2000, seed: int = 0, as_json: bool = False, plot: Path | None = None,
                 states: str = "rollout") -> int:
    """`states`: "rollout" (random actions) or "random" (random physics states of a MuJoCo env,
    `rewardlang.bindings.rollout.random_states`: where random play leaves a reward at 0)."""
    import rewardlang
    from rewardlang.bindings import bind
    from rewardlang.bindings.rollout import random_rollout, random_states
    from rewardlang.errors import UsageError

    if states not in STATES:
        raise UsageError(f"--states {states}: one of {', '.join(STATES)}")
    spec = rewardlang.load(path)
    binding = bind(spec.env, spec.path)
    compiled = rewardlang.compile(spec, seed=seed)
    env = binding.make({name: s.expr for name, s in spec.signals.items()}, seed=seed)
    try:
        rollout = (random_states if states == "random" else random_rollout)(binding, env, steps, seed)
    except ValueError as err:
        raise UsageError(str(err)) from None
    report, rewards = build_report(spec, compiled, rollout, f"{binding.kind}:{binding.id}", seed)
    if plot is not None:
        write_heatmap(rewards, plot)
    if as_json:
        print(json.dumps(_finite({**report.__dict__, "ok": report.ok}), indent=1))
    else:
        print_report(report)
    return 0 if report.ok else 1


def build_report(spec, compiled, rollout, env_name: str, seed: int):
    """The report, and each family's (labels, rewards (M, T)) for the heatmap."""
    stored = compiled.store(rollout.signals)
    nominal = np.asarray(compiled.reward_np(compiled.nominal_psi, stored), dtype=np.float64)
    error = np.abs(nominal - rollout.env_reward)
    report = Report(spec=spec.path, env=env_name, steps=len(rollout.env_reward), episodes=rollout.episodes,
                    seed=seed, nominal=_instance(spec.nominal),
                    max_abs_error=float(np.max(error)) if error.size else 0.0,
                    env_reward=_stats(rollout.env_reward), nominal_custom=spec.nominal_custom)
    if not np.all(np.isfinite(error)):
        report.max_abs_error = float("inf")
    env_reward = np.asarray(rollout.env_reward, dtype=np.float64)
    if env_reward.size == 0 or np.ptp(env_reward) == 0:
        report.warnings.append(_warn(
            f"the env's own reward was {_g(env_reward[:1].sum())} on every step of this rollout, so the "
            "comparison exercised none of the reward's other values",
            "roll more steps (--steps) or another --seed, or try --states random (MuJoCo envs): a sparse reward "
            "is non-zero only near its target"))
    elif np.ptp(nominal) == 0:
        tiny = float(np.max(np.abs(env_reward))) < float(np.finfo(np.float32).tiny)
        report.warnings.append(_warn(
            f"the spec's nominal reward was {_g(nominal[:1].sum())} on every step while the env's varied"
            + (f" (|env reward| at most {_g(float(np.max(np.abs(env_reward))))}, below float32's smallest normal "
               "value: in the float32 the spec computes in it rounds to 0)" if tiny else ""),
            "the env's reward is practically zero on this rollout: roll more steps (--steps)" if tiny else
            "check the spec's sources: the env's reward moves and the spec's does not"))
    for name, values in rollout.signals.items():
        report.signals.append(_signal_row(name, values, spec.signals[name], report))
    for name, values in compiled.term_values(rollout.signals).items():
        report.terms.append(_term_row(name, values, spec.terms[name].interval, report))
    rewards = {}
    for name in compiled.families:
        row, labels, member_rewards = _family(spec, compiled, name, stored, seed, report)
        report.families.append(row)
        rewards[name] = (labels, member_rewards)
    return report, rewards


def _signal_row(name, values, signal, report) -> dict:
    """The observed range of a signal, and the steps that leave the range the checker proved for
    it: its declared range, or what the env's facts guarantee (an observation space's bounds)."""
    values = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    declared = signal.range
    row = {"name": name, **_stats(values), "declared": list(declared) if declared else None, "steps_outside": 0}
    lo, hi = signal.interval
    if values.size and (math.isfinite(lo) or math.isfinite(hi)):
        slack = 1e-6 * max(1.0, abs(lo) if math.isfinite(lo) else 0.0, abs(hi) if math.isfinite(hi) else 0.0)
        outside = ~np.all((values >= lo - slack) & (values <= hi + slack), axis=1)  # NaN is outside too
        row["steps_outside"] = int(np.sum(outside))
    if row["steps_outside"]:
        what = "its declared range" if declared is not None else "the range the env's facts give it"
        report.warnings.append(_warn(
            f"signal '{name}' left {what} {_range(lo, hi)} on {row['steps_outside']} of {len(values)} steps "
            f"(observed {_range(row['min'], row['max'])})",
            "the static analysis relied on the declared range: widen it to what the env produces"
            if declared is not None else "the env returned values outside its own declared space: declare the "
            "signal's real range (`signal s = ... in [lo, hi]`) so the checker does not rely on the space's"))
    return row


def _term_row(name, values, interval, report) -> dict:
    values = np.asarray(values, dtype=np.float64)
    row = {"name": name, **_stats(values), "static": list(interval)}
    finite = values[np.isfinite(values)]
    if finite.size and finite.min() == finite.max():
        report.warnings.append(_warn(f"term '{name}' is constant ({_g(finite[0])}) on the data",
                                     "its coefficient cannot change any reward on data like this; check "
                                     "the source, or roll longer / with another seed"))
    if finite.size and (finite.min() < interval[0] - 1e-6 or finite.max() > interval[1] + 1e-6):
        report.warnings.append(_warn(f"term '{name}' leaves its proven range {list(interval)} on the data",
                                     "this is a bug in range analysis; please report it"))
    return row


def _family(spec, compiled, name, stored, seed, report):
    fam = compiled.family(name)
    if fam.members is not None:
        psi, labels = fam.members, list(fam.labels)
    else:
        import jax

        sampled, _ = fam.sample(jax.random.PRNGKey(seed), SAMPLED)
        psi = np.concatenate([compiled.nominal_psi[None], np.asarray(sampled)])
        labels = ["nominal"] + [f"sample {i}" for i in range(1, len(psi))]
    rewards = np.asarray(compiled.reward_np(psi[:, None, :], stored[None]), dtype=np.float64)
    finite = np.isfinite(rewards)
    row = {"name": name, "kind": fam.kind, "size": fam.size, "evaluated": len(psi),
           "nonfinite_members": int(np.sum(~finite.all(axis=1)))}
    if len(psi) <= MEMBER_ROWS + 1:
        row["members"] = [_member_row(spec, compiled, fam, i, labels[i], rewards[i]) for i in range(len(psi))]
    means = np.where(finite.all(axis=1), rewards.mean(axis=1), np.nan)
    row["member_means"] = _quantiles(means)
    row["duplicates"] = _duplicates(rewards[1:], labels[1:])
    row["correlation"] = _correlation(rewards)
    if fam.kind != "perturb":  # re-weighting the nominal's own parts changes its scale by design (a
        _scale_warnings(name, rewards, labels, report)  # tolerance of 0.01 to the 4th is 1e-8)
    if row["nonfinite_members"]:
        report.warnings.append(_warn(f"{row['nonfinite_members']} member(s) of family '{name}' produce NaN/inf",
                                     "look for log/sqrt/division of values the data reaches"))
    return row, labels, rewards


def _member_row(spec, compiled, fam, i, label, rewards) -> dict:
    row = {"label": label, **_stats(rewards)}
    if fam.kind in ("grid", "set"):
        reward = compiled.analysis.rewards[int(fam.members[i][0])]
        row["static"] = list(spec.rewards[reward].interval)
    return row


def _stats(values: np.ndarray) -> dict:
    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    if not finite.size:
        return {"mean": None, "std": None, "min": None, "max": None, "nonfinite": 1.0 if values.size else 0.0}
    return {"mean": float(finite.mean()), "std": float(finite.std()), "min": float(finite.min()),
            "max": float(finite.max()), "nonfinite": float(1 - finite.size / values.size)}


def _quantiles(values: np.ndarray) -> dict:
    finite = values[np.isfinite(values)]
    if not finite.size:
        return {}
    q = np.quantile(finite, [0, 0.5, 1])
    return {"min": float(q[0]), "median": float(q[1]), "max": float(q[2])}


def _duplicates(rewards: np.ndarray, labels: list[str]) -> list[list[str]]:
    """Groups of alternatives whose rewards are identical on the data (to 1e-9): ARC de-dup."""
    groups: dict[bytes, list[str]] = {}
    for label, r in zip(labels, np.round(rewards, 9)):
        groups.setdefault(r.tobytes(), []).append(label)
    return [g for g in groups.values() if len(g) > 1]


def _correlation(rewards: np.ndarray) -> dict:
    """Pearson correlation of each member's rewards with the nominal's (row 0)."""
    centered = rewards - rewards.mean(axis=1, keepdims=True)
    norms = np.linalg.norm(centered, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = centered[1:] @ centered[0] / (norms[1:] * norms[0])
    out = _quantiles(corr)
    if out:
        out["near_nominal"] = int(np.sum(corr > 0.999))
    return out


def _scale_warnings(name, rewards, labels, report) -> None:
    scale = np.mean(np.abs(rewards), axis=1)
    if not np.isfinite(scale[0]) or scale[0] == 0:
        return
    with np.errstate(divide="ignore"):
        ratio = scale / scale[0]
    far = [i for i in range(1, len(ratio)) if np.isfinite(ratio[i]) and not 1 / SCALE_RATIO <= ratio[i] <= SCALE_RATIO]
    if far:
        worst = max(far, key=lambda i: abs(np.log(ratio[i])) if ratio[i] > 0 else np.inf)
        report.warnings.append(_warn(
            f"{len(far)} member(s) of family '{name}' differ from the nominal's reward scale by over "
            f"{SCALE_RATIO:g}x (worst: {labels[worst]}, {_g(ratio[worst])}x)",
            "per-member reward normalization keeps training stable; otherwise rescale that reward"))


def _finite(value):
    """JSON without NaN/inf: non-finite numbers become null."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _warn(message: str, hint: str) -> dict:
    return {"message": message, "hint": hint}


def _instance(inst) -> str:
    args = ", ".join(f"{k}={v:g}" for k, v in inst.args)
    return f"{inst.reward}({args})" if args else inst.reward


def _g(x) -> str:
    return "nan" if x is None else f"{x:.4g}"


def _range(lo, hi) -> str:
    return f"[{_g(lo)}, {_g(hi)}]"


# --- output ---------------------------------------------------------------------------------


def print_report(report: Report) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if not console.is_terminal:
        console.width = max(console.width, 120)
    verdict = "[green]ok[/]" if report.max_abs_error <= TOLERANCE else \
        "(custom: reported, not judged)" if report.nominal_custom else "[red]MISMATCH[/]"
    console.print(f"[bold]{report.spec}[/]  {report.env}  {report.steps} env steps, {report.episodes} episode(s), "
                  f"seed {report.seed}")
    console.print(f"nominal [bold]{report.nominal}[/]: max |spec - env| = [bold]{report.max_abs_error:.3g}[/] "
                  f"{verdict} (tolerance {TOLERANCE:g}); env reward mean {_g(report.env_reward['mean'])}, "
                  f"range {_range(report.env_reward['min'], report.env_reward['max'])}")

    declared = [s for s in report.signals if s["declared"] is not None]
    if declared:
        table = Table("signal", "observed", "declared", "steps outside", title="signals with a declared range")
        for s in declared:
            style = "red" if s["steps_outside"] else ""
            table.add_row(s["name"], _range(s["min"], s["max"]), _range(*s["declared"]),
                          f"[{style}]{s['steps_outside']}[/]" if style else "0")
        console.print(table)

    terms = Table("term", "mean", "std", "observed", "proven", "NaN/inf", title="terms (nominal params)")
    for t in report.terms:
        terms.add_row(t["name"], _g(t["mean"]), _g(t["std"]), _range(t["min"], t["max"]), _range(*t["static"]),
                      f"{t['nonfinite']:.0%}")
    console.print(terms)

    for f in report.families:
        size = f"{f['size']} members" if f["size"] is not None else f"continuous, {f['evaluated'] - 1} sampled"
        corr, means = f["correlation"], f["member_means"]
        console.print(f"family [bold]{f['name']}[/] ({f['kind']}, {size})")
        if "members" in f:
            table = Table("member", "mean", "std", "observed", "proven", "NaN/inf")
            for m in f["members"]:
                table.add_row(m["label"], _g(m["mean"]), _g(m["std"]), _range(m["min"], m["max"]),
                              _range(*m["static"]) if "static" in m else "", f"{m['nonfinite']:.0%}")
            console.print(table)
        if means:
            console.print(f"  member mean reward: min {_g(means['min'])}, median {_g(means['median'])}, "
                          f"max {_g(means['max'])}")
        if corr:
            console.print(f"  correlation with nominal: min {_g(corr['min'])}, median {_g(corr['median'])}, "
                          f"max {_g(corr['max'])}; {corr['near_nominal']} above 0.999")
        for group in f["duplicates"]:
            console.print(f"  [yellow]identical on the data:[/] {', '.join(group[:8])}"
                          + (f" (+{len(group) - 8} more)" if len(group) > 8 else ""))
        if f["nonfinite_members"]:
            console.print(f"  [red]{f['nonfinite_members']} member(s) produce NaN/inf[/]")
    for w in report.warnings:
        console.print(f"[yellow]warning:[/] {w['message']}\n  [dim]hint: {w['hint']}[/]")
    console.print("[green]valid[/]" if report.ok else "[red]invalid[/]")


def write_heatmap(rewards: dict[str, tuple[list[str], np.ndarray]], path: Path, limit: int = 64) -> None:
    """One panel per family: the member-by-member correlation matrix (the first `limit` members)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rewards) or ["(no families)"]
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4.5), squeeze=False)
    for ax, name in zip(axes[0], names):
        ax.set_title(name)
        if name not in rewards:
            continue
        labels, r = rewards[name]
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = np.corrcoef(r[:limit])
        image = ax.imshow(np.atleast_2d(corr), vmin=-1, vmax=1, cmap="RdBu_r")
        if len(labels) <= 20:
            ax.set_xticks(range(len(labels[:limit])), labels[:limit], rotation=90, fontsize=7)
            ax.set_yticks(range(len(labels[:limit])), labels[:limit], fontsize=7)
        fig.colorbar(image, ax=ax, shrink=0.8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
