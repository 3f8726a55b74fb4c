"""Deterministic evaluation episodes, one per env of a `VecEnv`, each under its own conditioning.

The return of an episode under a reward psi is recomputed from the stored values of every env step
(masked sum, see `rcrl_backend.replay`), so one rollout can be judged under the nominal reward or
any family member; the env's own return and the per-term sums come along for the nominal check.
`sweep` is the zero-shot steering evaluation of a finished run over a finite family.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from rcrl_backend.errors import UsageError
from rcrl_backend.normalize import ObsNormalizer
from rcrl_backend.run import EVAL_SEED, RunDir


def masked_reward_np(compiled, psi: np.ndarray, stored: np.ndarray, n_valid: np.ndarray) -> np.ndarray:
    """psi (..., p) per transition, stored (..., R, k) -> (...) agent-step rewards, padding rows zero."""
    rows = compiled.reward_np(np.asarray(psi)[..., None, :], stored)
    mask = np.arange(stored.shape[-2]) < np.asarray(n_valid)[..., None]
    return np.where(mask, rows, 0.0).sum(-1)


def rollout(backbone, agent_state, env, compiled, obs_norm, cond, psi: np.ndarray, seeds) -> dict:
    """Run one episode in every env of `env` (E envs) with the deterministic policy of
    `agent_state` (a state of `backbone`); cond (E,) or (E, d); psi (E, p).

    Returns per-episode arrays: `return` (under each env's psi), `env_return` (the env's own),
    `length` (env steps), and `terms` / `contributions` / `signals`: lists of per-episode sums.
    """
    n = env.num_envs
    obs = env.reset(seeds)
    key = jax.random.key(0)  # unused by deterministic actions
    done = np.zeros(n, bool)
    ret = np.zeros(n)
    out = {"return": np.zeros(n), "env_return": np.zeros(n), "length": np.zeros(n, np.int64),
           "terms": [{} for _ in range(n)], "contributions": [{} for _ in range(n)],
           "signals": [{} for _ in range(n)]}
    while not done.all():
        action = np.asarray(backbone.act(agent_state, obs_norm(obs), cond, key, True))
        step = env.step(action)
        ret += np.where(done, 0.0, masked_reward_np(compiled, psi, step.stored, step.n_valid))
        for ep in step.episodes:
            i = ep.env_index
            if not done[i]:
                out["return"][i], out["env_return"][i], out["length"][i] = ret[i], ep.reward, ep.length
                out["terms"][i], out["contributions"][i], out["signals"][i] = ep.terms, ep.contributions, ep.signals
        done |= step.terminated | step.truncated
        obs = step.obs
    return out


def summary(result: dict) -> dict:
    """Mean/std of the returns and the mean of every term's episode sum, for a metrics record."""
    rec = {"return": float(np.mean(result["return"])), "return_std": float(np.std(result["return"])),
           "env_return": float(np.mean(result["env_return"])), "length": float(np.mean(result["length"]))}
    for field, prefix in (("terms", "term/"), ("contributions", "contrib/"), ("signals", "signal/")):
        names = sorted({k for d in result[field] for k in d})
        for name in names:
            rec[prefix + name] = float(np.mean([d.get(name, 0.0) for d in result[field]]))
    return rec


def sweep(run: RunDir, *, family: str | None, episodes: int, out: Path | None = None,
          max_members: int = 33) -> dict:
    """Zero-shot steering sweep over a finite family's members; returns the table it writes.

    With the family the run was conditioned on, each member is evaluated under its own conditioning
    (steering by the reward alone); with any other finite family, or an unconditioned run, the agent
    acts under the nominal conditioning and each member only judges the same behaviour.
    Families with more than `max_members` rows are swept at that many evenly spaced rows (row 0,
    the nominal, always included). Writes RUN/eval/sweep-<family>.{json,csv,png} (or into `out`).
    """
    last = run.require_checkpoint()
    cfg = run.config
    setup = run.setup(cfg)  # a finetuned run: its nominal is the finetuning target
    compiled = setup.compiled
    name = family or cfg.family or cfg.tasks
    finite = [f for f in compiled.families if compiled.family(f).members is not None]
    if name is None:
        raise UsageError(f"the run has no family; pass --family (finite families: {', '.join(finite) or 'none'})")
    if name not in compiled.families:
        raise UsageError(f"the spec has no family '{name}' (families: {', '.join(compiled.families) or 'none'})")
    fam = compiled.family(name)
    if fam.members is None:
        raise UsageError(f"family '{name}' is continuous; eval sweeps finite families "
                         f"({', '.join(finite) or 'none'})")
    steered = name in (cfg.family, cfg.tasks) and setup.cond.kind == "embedding"
    agent, parts, meta = run.load(setup, last)
    obs_norm = ObsNormalizer(setup.spaces.obs_dim, cfg.normalize_obs)
    obs_norm.load_state_dict(parts["obs_norm"])

    picked = np.unique(np.linspace(0, len(fam.members) - 1, min(max_members, len(fam.members))).round().astype(int))
    m = len(picked)
    rows = np.repeat(picked, episodes)
    cond = rows.astype(np.int32) if steered else np.broadcast_to(
        np.asarray(setup.nominal_cond), (len(rows),) + np.shape(setup.nominal_cond)).copy()
    env = setup.make_env(len(rows), cfg.seed + EVAL_SEED)
    seeds = cfg.seed * 7919 + EVAL_SEED + np.tile(np.arange(episodes), m)
    result = rollout(setup.backbone, agent, env, compiled, obs_norm, cond, fam.members[rows], seeds)

    table = []
    for r in picked:
        sel = rows == r
        entry = {"member": int(r), "label": fam.labels[r], "return": float(result["return"][sel].mean()),
                 "return_std": float(result["return"][sel].std()),
                 "length": float(result["length"][sel].mean())}
        for field in ("terms", "signals"):
            for key in sorted({k for d in result[field] for k in d}):
                per_step = [d.get(key, 0.0) / max(n, 1) for d, n, s in zip(result[field], result["length"], sel) if s]
                entry[f"{field[:-1]}_mean/{key}"] = float(np.mean(per_step))
        table.append(entry)

    out = Path(out) if out else run.path / "eval"
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"sweep-{name}"
    doc = {"run": str(run.path), "checkpoint": last.name, "env_steps": meta["env_steps"], "family": name,
           "conditioning": "member" if steered else "nominal", "episodes": episodes, "members": table,
           "files": [str(stem.with_suffix(s)) for s in (".json", ".csv", ".png")]}
    stem.with_suffix(".json").write_text(json.dumps(doc, indent=2))
    keys = list(table[0])
    stem.with_suffix(".csv").write_text(
        "\n".join([",".join(keys)] + [",".join(json.dumps(e[k]) for k in keys) for e in table]) + "\n")
    _plot(table, stem.with_suffix(".png"), name, steered)
    return doc


def _plot(table: list[dict], path, family: str, steered: bool) -> None:
    """Return per member, and the per-step means of the scalar signals (the behaviour steered: speed,
    height, ...) and of the terms per member."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terms = [k for k in table[0] if k.startswith(("signal_mean/", "term_mean/"))]
    fig, axes = plt.subplots(1, 1 + bool(terms), figsize=(6 + 5 * bool(terms), 4), squeeze=False)
    x = np.arange(len(table))
    ax = axes[0, 0]
    ax.errorbar(x, [e["return"] for e in table], yerr=[e["return_std"] for e in table], fmt="o-", capsize=3)
    ax.set_xticks(x, [e["label"] for e in table], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("return under the member's reward")
    ax.set_title(f"{family}: conditioned on {'each member' if steered else 'the nominal'}")
    if terms:
        ax = axes[0, 1]
        for t in terms:
            ax.plot(x, [e[t] for e in table], "o-", label=t.split("/", 1)[1])
        ax.set_xticks(x, [e["label"] for e in table], rotation=60, ha="right", fontsize=7)
        ax.set_ylabel("mean per env step")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
