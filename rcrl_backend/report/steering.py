"""Eval sweeps on a numeric axis: each member's parameter value, the behaviour it got, Spearman's rho.

A member's parameter values come from the sweep entry's `psi` mapping when it has one, else from its
row of the family in the run's compiled spec: the psi slots the family varies that the member's
reward reads (a reward parameter or a global param by name, a perturbed coefficient by its label,
e.g. `run.e[running]`). The x axis is every such parameter that takes more than one value.

The behaviour is the per-step mean of one scalar signal (`signal_mean/<name>` in the sweep): the
one passed as `signal`, else the one the parameter shares units with, else the one whose rank
correlation with the parameter is strongest (mean |rho| over the runs). A parameter shares units
with a signal when they have the same name, or when it is a bound of a `tolerance` on that signal
(`tolerance(speed, bounds=(v, v), ...)`: the target speed v is in m/s like speed); then the
plot draws y = x.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import stats

from rewardlang import ast
from rewardlang.check.builtins import bind

SIGNAL = "signal_mean/"


@dataclass
class Sweep:
    """One run's sweep over one family along one parameter (members without the parameter left out)."""

    run: object  # runs.Run
    family: str
    conditioning: str
    param: str
    x: np.ndarray
    labels: list[str]
    returns: np.ndarray
    signals: dict[str, np.ndarray]  # signal name -> per-step mean, per member


def member_values(compiled, family: str, entry: dict) -> dict[str, float]:
    """The numeric parameter values of one sweep entry (see the module doc)."""
    if isinstance(entry.get("psi"), dict):
        return {k: float(v) for k, v in entry["psi"].items() if isinstance(v, (int, float))}
    fam = compiled.family(family) if family in compiled.families else None
    row = entry.get("member")
    if fam is None or fam.members is None or not isinstance(row, int) or not 0 <= row < len(fam.members):
        return {}
    psi = fam.members[row]
    reward = compiled.analysis.rewards[int(psi[0])]
    reads = set(compiled.analysis.reads(reward))
    out = {}
    for slot in compiled.psi_slots:
        if slot.index in fam.slots and slot.index in reads and slot.kind != "selector":
            out[slot.name if slot.kind in ("reward_param", "param") else slot.label] = float(psi[slot.index])
    return out


def sweeps_of(run, compiled, doc: dict) -> list[Sweep]:
    """The sweep document `doc` of `run`, one `Sweep` per parameter that varies across its members."""
    family = doc["family"]
    values = [member_values(compiled, family, e) for e in doc["members"]]
    names = sorted({k for v in values for k in v})
    out = []
    for name in names:
        keep = [i for i, v in enumerate(values) if name in v]
        x = np.array([values[i][name] for i in keep])
        if len(np.unique(x)) < 2:
            continue
        entries = [doc["members"][i] for i in keep]
        signals = sorted({k[len(SIGNAL):] for e in entries for k in e if k.startswith(SIGNAL)})
        labels = [str(e.get("label", i)) for i, e in zip(keep, entries)]
        out.append(Sweep(run, family, doc.get("conditioning", ""), name, x, labels,
                         np.array([e.get("return", np.nan) for e in entries], np.float64),
                         {s: np.array([e.get(SIGNAL + s, np.nan) for e in entries]) for s in signals}))
    return out


def shared_units(spec, param: str) -> set[str]:
    """The signals `param` shares units with: same name, or a bound of a tolerance on the signal."""
    found = {param} & set(spec.signals)
    exprs = [r.expr for r in spec.rewards.values()] + [t.expr for t in spec.terms.values()]
    for expr in exprs:
        for node in ast.walk(expr):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "tolerance"):
                continue
            args = bind(node, "tolerance")  # the checker's binding: positional or keyword alike
            x = args.get("x")
            if isinstance(x, ast.Name) and x.id in spec.signals and \
                    param in ast.names(args["bounds"]):
                found.add(x.id)
    return found


def rho(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation (NaN when either side is constant or missing)."""
    ok = np.isfinite(y)
    if ok.sum() < 2 or len(np.unique(y[ok])) < 2:
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", stats.ConstantInputWarning)
        return float(stats.spearmanr(x[ok], y[ok]).statistic)


def within_reach(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(top, rho) for a behaviour `y` in the parameter's own units: the highest behaviour the
    policy reached, and Spearman's rho over the commands at most that high, the ones it could
    follow (a policy that runs at most 4 m/s is judged on the speeds up to 4)."""
    ok = np.isfinite(y)
    if not ok.any():
        return float("nan"), float("nan")
    top = float(np.max(y[ok]))
    reach = ok & (x <= top)
    return top, rho(x[reach], y[reach]) if reach.sum() >= 3 else float("nan")


def pick_signal(sweeps: list[Sweep], spec, requested: str | None) -> tuple[str | None, bool]:
    """(signal, shares units with the parameter) for sweeps of one family along one parameter;
    `requested` when every sweep records it."""
    available = sorted(set.intersection(*(set(s.signals) for s in sweeps)))
    shared = shared_units(spec, sweeps[0].param)
    if requested in available:
        return requested, requested in shared
    if not available:
        return None, False
    if any(s in shared for s in available):
        return next(s for s in available if s in shared), True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a signal constant in every run: no rho
        strength = {s: np.nanmean([abs(rho(w.x, w.signals[s])) for w in sweeps]) for s in available}
    return max(available, key=lambda s: np.nan_to_num(strength[s], nan=-1.0)), False
