"""Deterministic evaluation episodes, one per env of a `VecEnv`, each under its own conditioning.

The return of an episode under a reward psi is recomputed from the stored values of every env step
(masked sum, see `rcrl_backend.replay`), so one rollout can be judged under the nominal reward or
any family member; the env's own return and the per-term sums come along for the nominal check.
`sweep` is the zero-shot steering evaluation of a finished run over a family, finite or continuous.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from rcrl_backend.errors import UsageError
from rcrl_backend.normalize import ObsNormalizer
from rcrl_backend.replay import agent_step_reward
from rcrl_backend.run import EVAL_SEED, RunDir, write_atomic


def masked_reward_np(compiled, psi: np.ndarray, stored: np.ndarray, n_valid: np.ndarray) -> np.ndarray:
    """psi (..., p) per transition, stored (..., R, k) -> (...) agent-step rewards, padding rows zero."""
    rows = compiled.reward_np(np.asarray(psi)[..., None, :], stored)
    return agent_step_reward(rows, np.arange(stored.shape[-2]) < np.asarray(n_valid)[..., None], np)


def rollout(backbone, agent_state, env, compiled, obs_norm, cond, psi: np.ndarray, seeds) -> dict:
    """Run one episode in every env of `env` (E envs) with the deterministic policy of
    `agent_state` (a state of `backbone`); cond (E,) or (E, d); psi (..., E, p): the rewards each
    episode is judged under (leading axes: several rewards judging the same episodes).

    Returns per-episode arrays: `return` (..., E) (under each psi), `env_return` (the env's own),
    `length` (env steps), and `terms` / `contributions` / `signals`: lists of per-episode sums.
    """
    n = env.num_envs
    obs = env.reset(seeds)
    key = jax.random.key(0)  # unused by deterministic actions
    done = np.zeros(n, bool)
    ret = np.zeros(np.shape(psi)[:-1])
    out = {"return": np.zeros(ret.shape), "env_return": np.zeros(n), "length": np.zeros(n, np.int64),
           "terms": [{} for _ in range(n)], "contributions": [{} for _ in range(n)],
           "signals": [{} for _ in range(n)]}
    while not done.all():
        action = np.asarray(backbone.act(agent_state, obs_norm(obs), cond, key, True))
        step = env.step(action)
        ret += np.where(done, 0.0, masked_reward_np(compiled, psi, step.stored, step.n_valid))
        for ep in step.episodes:
            i = ep.env_index
            if not done[i]:
                out["return"][..., i], out["env_return"][i], out["length"][i] = ret[..., i], ep.reward, ep.length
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


MAX_EPISODES = 4096  # member-episodes of one sweep (steered: one env each, stepped side by side)


def sweep(run: RunDir, *, family: str | None, episodes: int, out: Path | None = None,
          max_members: int = 33) -> dict:
    """Zero-shot steering sweep over a family's members; returns the table it writes.

    The members are a finite family's rows (with more than `max_members` rows, that many evenly
    spaced ones, row 0 the nominal always included) or `max_members` draws from a continuous
    family (the same draws for every run, sorted along the parameter when there is one). With the
    family the run was conditioned on, each member is evaluated under its own conditioning
    (steering by the reward alone), `episodes` rollouts each. Otherwise (another family, or an
    unconditioned run) the agent acts under the nominal conditioning, so every member's return is
    computed from ONE set of `episodes` rollouts: the same stored values judged under each
    member's reward. Writes RUN/eval/sweep-<family>.{json,csv,png} (or into `out`).
    """
    if max_members < 1 or episodes < 1:
        raise UsageError("an eval sweep needs at least one member and one episode")
    cfg = run.config
    setup = run.setup(cfg)  # a finetuned run: its nominal is the finetuning target
    compiled = setup.compiled
    name = family or cfg.family or cfg.tasks
    if name is None:
        raise UsageError(f"the run has no family; pass --family (families: {', '.join(compiled.families) or 'none'})")
    if name not in compiled.families:
        raise UsageError(f"the spec has no family '{name}' (families: {', '.join(compiled.families) or 'none'})")
    fam = compiled.family(name)
    steered = name in (cfg.family, cfg.tasks) and setup.cond.kind != "none"
    m = max_members if fam.members is None else min(max_members, len(fam.members))
    if m * episodes > MAX_EPISODES:  # steered, each is an env of its own, all stepped together
        raise UsageError(f"the sweep would judge {m} members x {episodes} episodes = {m * episodes} "
                         f"episodes; at most {MAX_EPISODES}: pass fewer --members or --episodes")
    agent, parts, meta = run.load(setup)
    obs_norm = ObsNormalizer(setup.spaces.obs_dim, cfg.normalize_obs)
    obs_norm.load_state_dict(parts["obs_norm"])

    index, psi, conds, labels = _members(compiled, fam, max_members)
    m = len(psi)
    base = cfg.seed * 7919 + EVAL_SEED
    if steered:  # episodes rollouts per member, each under its own conditioning
        rows = np.repeat(np.arange(m), episodes)
        cond, judge, seeds = conds[rows], psi[rows], base + np.tile(np.arange(episodes), m)
        rolled = np.arange(m * episodes).reshape(m, episodes)
    else:  # one set of rollouts under the nominal, judged under every member's reward
        cond, seeds = setup.nominal_conds(episodes), base + np.arange(episodes)
        judge = np.broadcast_to(psi[:, None, :], (m, episodes, psi.shape[1]))
        rolled = np.broadcast_to(np.arange(episodes), (m, episodes))
    env = setup.make_env(len(seeds), cfg.seed + EVAL_SEED)
    result = rollout(setup.backbone, agent, env, compiled, obs_norm, cond, judge, seeds)
    returns = result["return"].reshape(m, episodes)

    table = []
    for j in range(m):
        eps = rolled[j]
        entry = {"member": int(index[j]), "label": labels[j], "psi": _parameters(compiled, fam, psi[j]),
                 "return": float(returns[j].mean()), "return_std": float(returns[j].std()),
                 "length": float(result["length"][eps].mean())}
        for field in ("terms", "signals"):
            for key in sorted({k for d in result[field] for k in d}):
                per_step = [result[field][e].get(key, 0.0) / max(result["length"][e], 1) for e in eps]
                entry[f"{field[:-1]}_mean/{key}"] = float(np.mean(per_step))
        table.append(entry)

    out = Path(out) if out else run.path / "eval"
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"sweep-{name}"
    doc = {"run": str(run.path), "checkpoint": meta["checkpoint"], "env_steps": meta["env_steps"], "family": name,
           "conditioning": "member" if steered else "nominal", "episodes": episodes,
           "continuous": fam.members is None, "rollouts": len(seeds), "members": table,
           "files": [str(stem.with_suffix(s)) for s in (".json", ".csv", ".png")]}
    write_atomic(stem.with_suffix(".csv"), _csv(table))  # a reader (`report`) sees each whole or not at all
    write_atomic(stem.with_suffix(".json"), json.dumps(doc, indent=2))
    _plot(table, stem.with_suffix(".png"), name, steered)
    return doc


def nominal(run: RunDir, *, episodes: int, out: Path | None = None) -> dict:
    """The nominal return's mean and spread over `episodes` deterministic episodes under the
    nominal conditioning (as SB3's `evaluate_policy`); a `--tasks` run's every task, each under its
    own row and judged by its own reward. Writes RUN/eval/nominal.json (or into `out`)."""
    if not 1 <= episodes <= MAX_EPISODES:
        raise UsageError(f"a nominal evaluation takes 1..{MAX_EPISODES} episodes; got {episodes}")
    cfg = run.config
    setup = run.setup(cfg)
    agent, parts, meta = run.load(setup)
    obs_norm = ObsNormalizer(setup.spaces.obs_dim, cfg.normalize_obs)
    obs_norm.load_state_dict(parts["obs_norm"])
    rows = np.zeros(1, np.int32) if setup.env_tasks is None else np.asarray(setup.env_tasks)
    if len(rows) * episodes > MAX_EPISODES:
        raise UsageError(f"{len(rows)} tasks x {episodes} episodes is more than {MAX_EPISODES} episodes")
    each = np.repeat(rows, episodes)
    if setup.env_tasks is None:
        cond, psi = setup.nominal_conds(len(each)), np.broadcast_to(setup.members[0], (len(each), setup.members.shape[1]))
    else:
        rep = parts[""].get("member_rep")
        cond, psi = (each if rep is None else rep[each]), setup.members[each]
    seeds = cfg.seed * 7919 + EVAL_SEED + np.tile(np.arange(episodes), len(rows))
    env = setup.make_env(len(each), cfg.seed + EVAL_SEED)
    result = rollout(setup.backbone, agent, env, setup.compiled, obs_norm, cond, psi, seeds)
    record = summary(result)
    doc = {"run": str(run.path), "checkpoint": meta["checkpoint"], "env_steps": meta["env_steps"],
           "episodes": episodes, **record, "returns": [float(x) for x in result["return"]]}
    if setup.env_tasks is not None:
        labels = setup.family.labels
        doc["tasks"] = {labels[r]: {"return": float(result["return"][each == r].mean()),
                                    "return_std": float(result["return"][each == r].std())} for r in rows}
    out = Path(out) if out else run.path / "eval"
    out.mkdir(parents=True, exist_ok=True)
    doc["files"] = [str(out / "nominal.json")]
    write_atomic(out / "nominal.json", json.dumps(doc, indent=2))
    return doc


def _members(compiled, fam, k: int):
    """(index, psi (m, p), cond (m,) or (m, d), labels) of the members a sweep evaluates: at most
    k evenly spaced rows of a finite family, or k draws from a continuous one."""
    if fam.members is not None:
        picked = np.unique(np.linspace(0, len(fam.members) - 1, min(k, len(fam.members))).round().astype(int))
        return picked, fam.members[picked], picked.astype(np.int32), [fam.labels[r] for r in picked]
    psi, cond = (np.asarray(x) for x in fam.sample(jax.random.PRNGKey(EVAL_SEED), k))  # same draws every run
    if len(fam.slots) == 1:
        order = np.argsort(psi[:, fam.slots[0]], kind="stable")
        psi, cond = psi[order], cond[order]
    return np.arange(k), psi, cond, [_label(compiled, fam, row) for row in psi]


def _reward_of(compiled, psi: np.ndarray) -> str:
    return compiled.analysis.rewards[int(psi[0])]  # slot 0: the reward selector


def _parameters(compiled, fam, psi: np.ndarray) -> dict[str, float]:
    """The member's values of the slots the family varies that its reward reads, by name (a
    parameter, or the coefficient of a perturbed term): its position on a numeric axis."""
    reward = _reward_of(compiled, psi)
    slots = [compiled.analysis.psi_slots[s] for s in fam.slots if s != 0]
    return {s.name: float(psi[s.index]) for s in slots if s.kind == "param" or s.reward == reward}


def _label(compiled, fam, psi: np.ndarray) -> str:
    """A drawn member's name: `run_at(v=2.374)` for `sample`, `delta=(...)` for `perturb`."""
    reward = _reward_of(compiled, psi)
    if fam.kind == "perturb":
        nominal = dict(compiled.analysis.coefficients[reward])
        deltas = [psi[s] / nominal[s] if nominal[s] else 1.0 for s in fam.slots]
        return "delta=(" + ", ".join(f"{d:.4g}" for d in deltas) + ")"
    return f"{reward}(" + ", ".join(f"{k}={v:.4g}" for k, v in _parameters(compiled, fam, psi).items()) + ")"


def _csv(table: list[dict]) -> str:
    """One row per member; its parameter values last, as `psi/<name>` columns (empty where its
    reward does not read one)."""
    names = list(dict.fromkeys(n for e in table for n in e["psi"]))
    keys = [k for k in table[0] if k != "psi"]
    rows = [[json.dumps(e[k]) for k in keys] + [json.dumps(e["psi"][n]) if n in e["psi"] else "" for n in names]
            for e in table]
    return "\n".join(",".join(r) for r in [keys + [f"psi/{n}" for n in names]] + rows) + "\n"


def _plot(table: list[dict], path, family: str, steered: bool) -> None:
    """Return per member, and the per-step means of the scalar signals (the behaviour steered: speed,
    height, ...) and of the terms per member; on the parameter's numeric axis when every member has
    the same single parameter, else one labelled tick per member."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terms = [k for k in table[0] if k.startswith(("signal_mean/", "term_mean/"))]
    fig, axes = plt.subplots(1, 1 + bool(terms), figsize=(6 + 5 * bool(terms), 4), squeeze=False)
    names = {tuple(e["psi"]) for e in table}
    param = next(iter(names))[0] if len(names) == 1 and len(next(iter(names))) == 1 else None
    if param is not None:
        table = sorted(table, key=lambda e: e["psi"][param])
        x = np.array([e["psi"][param] for e in table])
    else:
        x = np.arange(len(table))

    def axis(ax):
        if param is None:
            ax.set_xticks(x, [e["label"] for e in table], rotation=60, ha="right", fontsize=7)
        else:
            ax.set_xlabel(param)

    ax = axes[0, 0]
    ax.errorbar(x, [e["return"] for e in table], yerr=[e["return_std"] for e in table], fmt="o-", capsize=3)
    axis(ax)
    ax.set_ylabel("return under the member's reward")
    ax.set_title(f"{family}: conditioned on {'each member' if steered else 'the nominal'}")
    if terms:
        ax = axes[0, 1]
        for t in terms:
            ax.plot(x, [e[t] for e in table], "o-", label=t.split("/", 1)[1])
        axis(ax)
        ax.set_ylabel("mean per env step")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
