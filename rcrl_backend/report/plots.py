"""The report's figures, one PNG each (matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colors(variants: list[str]) -> dict[str, object]:
    cmap = _plt().get_cmap("tab10")
    return {v: cmap(i % 10) for i, v in enumerate(variants)}


def curves(tasks: dict, variants: list[str], path: Path) -> None:
    """Per task: each variant's mean (normalized, where the task has references) evaluation return
    over env steps, with its 95% bootstrap band over seeds."""
    plt = _plt()
    color = _colors(variants)
    n = len(tasks)
    cols = min(n, 3)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(5 * cols, 3.6 * ((n + cols - 1) // cols)),
                             squeeze=False)
    for ax, (task, doc) in zip(axes.flat, tasks.items()):
        for v, c in doc["curves"].items():
            steps = np.array(c["steps"])
            ax.plot(steps, np.array(c["mean"], np.float64), "o-", ms=3, color=color[v], label=f"{v} (n={c['seeds']})")
            if c["low"] is not None:
                ax.fill_between(steps, c["low"], c["high"], color=color[v], alpha=0.2, lw=0)
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("env steps")
        ax.set_ylabel("normalized return" if doc["reference"] else "return")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    _save(fig, path)


def profile(profiles: dict, taus: np.ndarray, variants: list[str], path: Path, kind: str) -> None:
    """Fraction of runs with a normalized score above tau, per variant, with 95% bands."""
    plt = _plt()
    color = _colors(variants)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for v, p in profiles.items():
        ax.plot(taus, p["fraction"], color=color[v], label=v)
        if p["low"] is not None:
            ax.fill_between(taus, p["low"], p["high"], color=color[v], alpha=0.2, lw=0)
    ax.set_xlabel(f"normalized {kind} score tau")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    _save(fig, path)


def intervals(aggregates: dict, variants: list[str], path: Path) -> None:
    """rliable's interval plot: each aggregate's point estimate and 95% interval per variant."""
    plt = _plt()
    color = _colors(variants)
    kinds = [k for k, table in aggregates.items() if table]
    metrics = list(next(iter(aggregates[kinds[0]].values()))["metrics"])
    height = 1.5 + 0.45 * len(variants) * len(kinds)
    fig, axes = plt.subplots(len(kinds), len(metrics), figsize=(3.2 * len(metrics), height), squeeze=False)
    for row, kind in enumerate(kinds):
        names = list(aggregates[kind])
        for col, metric in enumerate(metrics):
            ax = axes[row, col]
            for y, v in enumerate(names):
                m = aggregates[kind][v]["metrics"][metric]
                lo, hi = m["ci95"] if m["ci95"] else (m["point"], m["point"])
                ax.errorbar([m["point"]], [y], xerr=[[m["point"] - lo], [hi - m["point"]]], fmt="o",
                            color=color[v], capsize=4, lw=2)
            ax.set_ylim(-0.6, len(names) - 0.4)
            ax.margins(x=0.15)
            ax.set_yticks(range(len(names)), names if col == 0 else [""] * len(names), fontsize=7)
            ax.set_title(f"{metric} ({kind})", fontsize=9)
    _save(fig, path)


def steering(entry: dict, variants: list[str], path: Path) -> None:
    """The achieved behaviour and the return under each member's reward, over the member's parameter."""
    plt = _plt()
    color = _colors(variants)
    panels = ([("signal", f"mean {entry['signal']} per env step")] if entry["signal"] else []) + \
        [("returns", "return under the member's reward")]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    for ax, (key, label) in zip(axes[0], panels):
        for v, doc in entry["variants"].items():
            several = len(doc["runs"]) > 1  # then each run faint, their mean bold
            for i, r in enumerate(doc["runs"]):
                ax.plot(r["x"], np.array(r[key], np.float64), "o-", ms=3, lw=1, alpha=0.35 if several else 1.0,
                        color=color[v], label=None if several or i else v)
            if several:
                ax.plot(doc["x"], np.array(doc[f"mean_{key}"], np.float64), "o-", lw=2, color=color[v],
                        label=f"{v} (mean of {len(doc['runs'])})")
        if key == "signal" and entry["shares_units"]:
            xs = [x for d in entry["variants"].values() for r in d["runs"] for x in r["x"]]
            lo, hi = min(xs), max(xs)
            ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="y = x")
        ax.set_xlabel(entry["param"])
        ax.set_ylabel(label)
    fig.suptitle(f"{entry['task']}: family '{entry['family']}'", fontsize=10)
    # one legend for the panels (the first holds every label), under them: long variant names cover no data
    fig.legend(*axes[0][0].get_legend_handles_labels(), loc="upper center", bbox_to_anchor=(0.5, 0.0),
               fontsize=7, frameon=False)
    _save(fig, path)


def _save(fig, path: Path) -> None:
    """Saved to the artists' own extent: a legend placed outside the axes is kept whole."""
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    _plt().close(fig)
