"""The RCRL training loop (paper Algorithm 1) with evaluation, metrics and checkpoints.

Per agent step: act on the normalized observation under the nominal reward (or, with
`explore_family`, under a family member drawn per episode), step N envs with action repeat, store
the transition with its stored values (R, k), update every member's reward-normalization statistics
with that member's reward, and, once `agent.warmup_steps` transitions are in the buffer, run `utd`
updates on uniform batches. Multi-task (`--tasks`, see `rcrl_backend.tasks`): env i acts under
task row i, the replay keeps one buffer per task and batches are task-balanced, evaluation runs
every task; with relabelling, rows whose rewards are identical on the data collected by the end of
warm-up are merged once (an `arc` metrics record says which).

Everything a run mutates lives in one `Trainer` and goes into every checkpoint, so a resumed run
continues from the exact agent, optimizer, normalizer, replay and RNG state, and its envs in the
very state they were in (see `rcrl_backend.envs`): it continues bit for bit as if it had never
stopped.

Updates never wait for the host: their metrics stay on the device until a log, evaluation or
checkpoint point (or a non-finite action) brings them over in one transfer, where they are checked.
So the `update` timer counts batch sampling and dispatch; the wait for the updates falls where
their result is first needed (acting, on the next step).
`Loop` is the loop, for one seed or many (`train --seeds`): N trainers of one config and different
seeds, advanced together one agent step at a time, each writing its own run directory. Their
updates run in turn (each trainer dispatches its own; on the CPU, where that measured as fast as
the seeds one after the other) or vmapped in one call (`vectorize`, the default on accelerators):
the agent states stacked along a leading seed axis, which is then the primary copy (a trainer's
own `agent` is refreshed from it at evaluation and checkpoint points), one jitted call updating
and one acting for every seed. In turn, a seed's results equal a single-seed run of that seed bit
for bit; vmapped, up to floating-point reassociation. A finite family drawn from the seed
(`perturb(..., size=N)`) is a different constant in each seed's update: the vmapped update traces
every seed's update once, checks they are one program up to constants, and batches the constants
that differ. `Loop.run` returns when the runs have their steps; it raises `Diverged` and
`Interrupted` (see there). It installs no signal handler: whoever wants Ctrl-C to stop a run
cleanly sets the event from one (the command line does).
"""

from __future__ import annotations

import inspect
import math
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rcrl_backend import checkpoint, rcrl, relabel, tasks
from rcrl_backend.errors import Diverged, Interrupted, UsageError
from rcrl_backend.evaluate import rollout, summary
from rcrl_backend.replay.frames import FrameReplay
from rcrl_backend.metrics import MetricsWriter
from rcrl_backend.normalize import ObsNormalizer, RewardNormalizer
from rcrl_backend.replay import Batch, ReplayBuffer, TaskReplay, row_mask
from rcrl_backend.run import EVAL_SEED, RunDir, Setup, sections


def all_finite(tree) -> bool:
    """Every floating-point leaf finite; checked on the host (no compile, ~ms for millions)."""
    for leaf in jax.tree.leaves(tree):
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            continue
        value = np.asarray(leaf)
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            return False
    return True


class Trainer:
    """All mutable state of one run (one seed), and the steps `Loop` advances it by."""

    def __init__(self, setup: Setup, run_dir: RunDir, policy_warmup: bool = False):
        s, cfg = setup, setup.cfg
        self.setup, self.cfg, self.run_dir = s, cfg, run_dir
        self.policy_warmup = policy_warmup  # finetuning explores with the transferred policy
        self.backbone = s.backbone
        obs_dim = s.spaces.obs_dim
        self.action_dim = s.spaces.action_dim
        self.env = s.make_env(cfg.num_envs, cfg.seed)
        eval_tasks = 1 if s.env_tasks is None else len(s.env_tasks)  # multi-task: every task is evaluated
        self.eval_env = s.make_env(cfg.eval_episodes * eval_tasks, cfg.seed + EVAL_SEED)
        if s.env_tasks is None:
            self.replay = self._replay(cfg.buffer_capacity, cfg.num_envs)
        else:
            self.replay = TaskReplay(cfg.buffer_capacity, s.env_tasks, lambda capacity: self._replay(capacity, 1))
        self.obs_norm = ObsNormalizer(obs_dim, cfg.normalize_obs)
        self.member_rewards = rcrl.member_rewards(s.compiled, s.family, s.members)
        self.reward_norm = self.backbone.reward_normalizer(s) or RewardNormalizer(
            len(s.members), cfg.num_envs, cfg.agent.discount, cfg.agent.g_max, cfg.normalize_reward,
            rewards_of=self.member_rewards)
        # rows with identical rewards on the collected data are merged once updates start (`tasks`)
        self.merges_rows = (self.backbone.multitask and s.family is not None
                            and s.family.size is not None and rcrl.relabels(s.family, cfg.agent))
        self.member_rep: np.ndarray | None = None
        self.rng = np.random.default_rng(cfg.seed)
        key = jax.random.key(cfg.seed)
        key, init_key = jax.random.split(key)
        self.key = key
        self.agent = s.init_agent(init_key)
        self.update = relabel.make_update(self.backbone, s.compiled, s.family, cfg.agent)  # relabel, then update
        self.act_cond = s.acting_conds(cfg.num_envs)
        self.env_steps = self.agent_steps = self.updates = self.episodes = 0
        self.last_eval = float("nan")
        self.obs = self.env.reset()
        self._since_log: list[dict] = []
        self.pending: list[dict] = []  # metrics of the updates since the last check, on the device
        self._logged_at = -1
        self.timers = dict.fromkeys(("env", "act", "replay", "normalize", "update", "eval", "checkpoint"), 0.0)

    def _replay(self, capacity: int, num_envs: int) -> ReplayBuffer:
        """A replay of `num_envs` envs' transitions with the backbone's n-step windows; pixel
        observations keep each frame once."""
        s, nstep = self.setup, self.cfg.agent.nstep
        if s.pixels is None:
            return ReplayBuffer(capacity, s.spaces.obs_dim, self.action_dim, s.repeat, s.compiled.stored.size,
                                num_envs=num_envs, nstep=nstep)
        return FrameReplay(capacity, (s.pixels.size, s.pixels.size, 3), s.pixels.stack, self.action_dim,
                           s.repeat, s.compiled.stored.size, num_envs=num_envs, nstep=nstep)

    # -- state -----------------------------------------------------------------------------

    def next_key(self):
        self.key, sub = jax.random.split(self.key)
        return sub

    def state_arrays(self) -> dict[str, np.ndarray]:
        arrays = {f"replay/{k}": v for k, v in self.replay.state_dict().items()}
        arrays |= {f"obs_norm/{k}": v for k, v in self.obs_norm.state_dict().items()}
        arrays |= {f"reward_norm/{k}": v for k, v in self.reward_norm.state_dict().items()}
        arrays |= {f"env/{k}": v for k, v in self.env.state_dict().items()}
        arrays["key"] = np.asarray(jax.random.key_data(self.key))
        arrays["act_cond"] = self.act_cond
        if self.member_rep is not None:
            arrays["member_rep"] = self.member_rep
        return arrays

    def meta(self) -> dict:
        return {"env_steps": self.env_steps, "agent_steps": self.agent_steps, "updates": self.updates,
                "episodes": self.episodes, "last_eval": self.last_eval,
                "rng": self.rng.bit_generator.state, "since_log": self._since_log, "logged_at": self._logged_at}

    def save(self) -> Path:
        t = time.perf_counter()
        self.check_metrics()
        if not all_finite(self.agent):
            raise Diverged("non-finite parameters")
        path = checkpoint.save(self.run_dir.checkpoints, self.env_steps, self.agent, self.state_arrays(),
                               self.meta(), keep=self.cfg.keep_checkpoints,
                               owner={"run_id": self.run_dir.run_id})
        self.timers["checkpoint"] += time.perf_counter() - t
        return path

    def restore(self, path: Path) -> None:
        """Everything the run mutates, from checkpoint `path`; `checkpoint.Damaged` if it is not
        whole or not of this configuration (the trainer is then to be restored from another)."""
        agent, arrays, meta = checkpoint.load(path, self.agent)
        try:
            parts = sections(arrays)
            self.replay.load_state_dict(parts["replay"])
            self.obs_norm.load_state_dict(parts["obs_norm"])
            self.reward_norm.load_state_dict(parts["reward_norm"])
            self.key = jax.random.wrap_key_data(parts[""]["key"])
            self.act_cond = parts[""]["act_cond"]
            self.member_rep = parts[""].get("member_rep")
            self.env_steps, self.agent_steps = meta["env_steps"], meta["agent_steps"]
            self.updates, self.episodes, self.last_eval = meta["updates"], meta["episodes"], meta["last_eval"]
            self.rng.bit_generator.state = meta["rng"]
            self._since_log, self._logged_at = meta["since_log"], meta["logged_at"]
            self.obs = self.env.load_state_dict(parts["env"])
        except (KeyError, ValueError, TypeError) as err:
            raise checkpoint.Damaged(f"{path} does not fit this run: {type(err).__name__}: {err}") from None
        self.agent = agent

    # -- one agent step ----------------------------------------------------------------------

    def _explore_conds(self, envs: np.ndarray) -> None:
        _, cond = self.setup.family.sample(self.next_key(), len(envs))
        self.act_cond[envs] = np.asarray(cond)

    def policy_input(self) -> tuple | None:
        """Fold the current observation into its statistics; -> what the policy acts on
        (normalized obs, cond, key), or None while warm-up acts at random (`random_action`)."""
        self.obs_norm.update(self.obs)
        if self.replay.size < self.cfg.agent.warmup_steps and not self.policy_warmup:
            return None
        return self.obs_norm(self.obs), self.act_cond, self.next_key()

    def random_action(self) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, (self.cfg.num_envs, self.action_dim))

    def collect(self, writer: MetricsWriter, action: np.ndarray | None = None) -> None:
        """One agent step; `action` is this step's, chosen elsewhere from `policy_input` (several
        seeds acting in one call, `rcrl_backend.seeds`), or None to act here."""
        t0 = time.perf_counter()
        if action is None:
            inputs = self.policy_input()
            action = self.random_action() if inputs is None else np.asarray(
                self.backbone.act(self.agent, *inputs, False))
        if not np.isfinite(action).all():  # the policy went non-finite: say which update did it
            self.check_metrics()
            raise Diverged("non-finite actions")
        t1 = time.perf_counter()
        step = self.env.step(action)
        t2 = time.perf_counter()
        self.replay.add(self.obs, action, step.next_obs, step.terminated, step.stored, step.n_valid,
                        step.truncated)
        t3 = time.perf_counter()
        mask, done = row_mask(step.n_valid, self.setup.repeat), step.terminated | step.truncated
        rewards = self.reward_norm.observe(step.stored, mask, done, truncated=step.truncated)
        if not np.isfinite(rewards).all():
            member = int(np.flatnonzero(~np.isfinite(rewards).all(axis=1))[0])
            raise Diverged(f"the reward of member {member} is non-finite on a collected transition")
        t4 = time.perf_counter()
        self.obs = step.obs
        self.agent_steps += 1
        self.env_steps += self.cfg.num_envs * self.setup.repeat
        for ep in step.episodes:
            self.episodes += 1
            writer.write("episode", self.env_steps, {
                "return": ep.reward, "length": ep.length, "env_index": ep.env_index,
                **{f"term/{k}": v for k, v in ep.terms.items()},
                **{f"contrib/{k}": v for k, v in ep.contributions.items()},
                **{f"signal/{k}": v for k, v in ep.signals.items()}})
        if self.cfg.explore_family and step.episodes:
            self._explore_conds(np.array([ep.env_index for ep in step.episodes]))
        for name, dt in (("act", t1 - t0), ("env", t2 - t1), ("replay", t3 - t2), ("normalize", t4 - t3)):
            self.timers[name] += dt
        if self.merges_rows and self.member_rep is None and self.replay.size >= self.cfg.agent.warmup_steps:
            self.merge_rows(writer)

    def merge_rows(self, writer: MetricsWriter) -> None:
        """Merge the family rows whose rewards are identical on everything collected so far, and
        report which (an `arc` record)."""
        data = self.replay.all()
        rewards = np.asarray(self.member_rewards(data["stored"], data["mask"]))
        # the rows envs act under win their group, so updates train the row acting uses (on a single
        # task the nominal's, which a finetune onto a member of the family sets to that member's row)
        acting = self.setup.env_tasks if self.setup.env_tasks is not None else [int(self.setup.nominal_cond)]
        self.member_rep = tasks.merge_identical(rewards, acting)
        if self.setup.env_tasks is not None:
            self.act_cond = self.member_rep[self.setup.env_tasks]
        merged = tasks.merged_pairs(self.member_rep, self.setup.family.labels)
        distinct = sorted({int(r) for r in self.member_rep[1:]})
        writer.write("arc", self.env_steps, {
            "merged": "; ".join(merged) or "none", "rows": len(self.member_rep),
            "distinct": len(distinct),
            "distinct_rows": " ".join(self.setup.family.labels[r] for r in distinct)})

    def train_updates(self) -> None:
        """`utd` updates, dispatched without waiting for them (see `check_metrics`)."""
        if self.replay.size < self.cfg.agent.warmup_steps:
            return
        t = time.perf_counter()
        scale = jnp.asarray(self.reward_norm.scale())
        for _ in range(self.cfg.agent.utd):
            self.agent, metrics = self.update(self.agent, self.sample_batch(), scale, self.next_key())
            self.pending.append(metrics)
            self.updates += 1
        self.timers["update"] += time.perf_counter() - t

    def sample_batch(self) -> Batch:
        """One update batch from the replay, observations normalized."""
        batch = self.replay.sample(self.rng, self.cfg.agent.layout.size)
        batch["obs"] = self.obs_norm(batch["obs"])
        batch["next_obs"] = self.obs_norm(batch["next_obs"])
        if self.member_rep is not None:
            batch["member_rep"] = self.member_rep
        return batch

    def check_metrics(self) -> None:
        """Bring the metrics of the updates since the last check to the host in one transfer (the
        only point where the loop waits for its updates) and raise `Diverged` at the first
        non-finite one; the finite ones join what the next `train` record averages."""
        pending, self.pending = jax.device_get(self.pending), []
        first = self.updates - len(pending) + 1
        for i, metrics in enumerate(pending):
            metrics = {k: float(v) for k, v in metrics.items()}
            bad = sorted(k for k, v in metrics.items() if not math.isfinite(v))
            if bad:
                raise Diverged(f"non-finite {', '.join(bad)} at update {first + i}")
            self._since_log.append(metrics)

    def evaluate(self, writer: MetricsWriter) -> dict:
        self.check_metrics()
        t = time.perf_counter()
        n = self.cfg.eval_episodes
        if self.setup.env_tasks is not None:
            return self._evaluate_tasks(writer, t)
        psi = np.broadcast_to(self.setup.members[0], (n, self.setup.members.shape[1]))
        seeds = self.cfg.seed * 7919 + EVAL_SEED + np.arange(n)
        result = rollout(self.backbone, self.agent, self.eval_env, self.setup.compiled, self.obs_norm,
                         self.setup.nominal_conds(n), psi, seeds)
        record = summary(result)
        self.last_eval = record["return"]
        writer.write("eval", self.env_steps, record)
        self.timers["eval"] += time.perf_counter() - t
        return record

    def _evaluate_tasks(self, writer: MetricsWriter, t: float) -> dict:
        """Multi-task: `eval_episodes` episodes of every task, each under its own row and judged by
        its own reward; `return/<task>` per task, `return` their mean."""
        n, rows = self.cfg.eval_episodes, self.setup.env_tasks
        each = np.repeat(rows, n)
        cond = each if self.member_rep is None else self.member_rep[each]
        seeds = self.cfg.seed * 7919 + EVAL_SEED + np.tile(np.arange(n), len(rows))
        result = rollout(self.backbone, self.agent, self.eval_env, self.setup.compiled, self.obs_norm,
                         cond, self.setup.members[each], seeds)
        record = summary(result)
        for r in rows:
            record[f"return/{self.setup.family.labels[r]}"] = float(result["return"][each == r].mean())
        self.last_eval = record["return"]
        writer.write("eval", self.env_steps, record)
        self.timers["eval"] += time.perf_counter() - t
        return record

    def mark(self, now: float) -> None:
        """Start the rates of the next `train` record at time `now`."""
        self._log_mark = (now, self.env_steps, self.updates)

    def log(self, writer: MetricsWriter) -> None:
        """One `train` record: update statistics averaged since the last one, counters, rates."""
        self.check_metrics()
        now, steps0, updates0 = time.perf_counter(), *self._log_mark[1:]
        elapsed = max(now - self._log_mark[0], 1e-9)
        self._log_mark = (now, self.env_steps, self.updates)
        values = {}
        if self._since_log:
            values = {k: float(np.mean([m[k] for m in self._since_log])) for k in self._since_log[0]}
        scale = self.reward_norm.scale()
        values |= {"updates": self.updates, "episodes": self.episodes, "buffer_size": self.replay.size,
                   "reward_scale/nominal": float(scale[0]), "reward_scale/mean": float(scale.mean())}
        timers = dict(self.timers)
        timers["env_other"] = timers.pop("env") - sum(self.env.timers.values())  # loop and bookkeeping
        timers |= {"env_step": self.env.timers["env"], "store": self.env.timers["store"],
                   "term_sums": self.env.timers["terms"], "render": self.env.timers["render"]}
        values |= {"perf/env_steps_per_s": (self.env_steps - steps0) / elapsed,
                   "perf/updates_per_s": (self.updates - updates0) / elapsed,
                   **{f"perf/frac_{k}": v / elapsed for k, v in timers.items()}}
        writer.write("train", self.env_steps, values)
        self._since_log = []
        self._logged_at = self.env_steps
        self.timers = dict.fromkeys(self.timers, 0.0)
        self.env.timers = dict.fromkeys(self.env.timers, 0.0)

    def due(self, before: int) -> tuple[str, ...]:
        """The periodic points the last agent step crossed, coming from env step `before`."""
        crossed = lambda every: self.env_steps // every > before // every  # noqa: E731
        cfg = self.cfg
        return tuple(name for name, every in (("eval", cfg.eval_every), ("log", cfg.log_every),
                                              ("checkpoint", cfg.checkpoint_every)) if crossed(every))

    def at_points(self, points: tuple[str, ...], writer: MetricsWriter) -> None:
        """Evaluate, log and checkpoint, as `points` (from `due`) say."""
        if "eval" in points:
            self.evaluate(writer)
        if "log" in points:
            self.log(writer)
        if "checkpoint" in points:
            self.save()

    def finish(self, writer: MetricsWriter) -> None:
        """The end of a run: an evaluation and a log record unless the last step wrote them, and
        the final checkpoint."""
        if self.env_steps % self.cfg.eval_every:
            self.evaluate(writer)
        if self._logged_at != self.env_steps:
            self.log(writer)
        self.save()


def _progress(console):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[sps]:,.0f} env steps/s"), TextColumn("{task.fields[ups]:.1f} updates/s"),
        TextColumn("last eval {task.fields[ev]}"), TimeRemainingColumn(),
        console=console, transient=False, refresh_per_second=4,
    )


def _fmt(value: float) -> str:
    return f"{value:.1f}" if math.isfinite(value) else "-"


def vectorized_by_default() -> bool:
    """vmap the seeds' updates on an accelerator, run them in turn on the CPU (see the docstring)."""
    return jax.default_backend() != "cpu"


class Loop:
    """The training loop over N >= 1 trainers of one config and different seeds, advanced one
    agent step at a time (see the module docstring)."""

    def __init__(self, trainers: list[Trainer], vectorize: bool | None = None):
        self.trainers = trainers
        cfgs = {t.cfg.model_copy(update={"seed": 0}).model_dump_json() for t in trainers}
        if len(cfgs) != 1:
            raise UsageError("the seeds of one group need the same configuration")
        steps = {t.env_steps for t in trainers}
        if len(steps) != 1:
            raise UsageError(f"the seeds of one group start at one env step; got {sorted(steps)}")
        want = vectorized_by_default() if vectorize is None else vectorize
        self.vectorize = want and len(trainers) > 1
        self.stacked = None  # the primary agent states when vectorized: leaves (seeds, ...)
        self._pending: list[dict] = []  # stacked metrics of the vmapped updates since the last check
        self._updates: dict = {}  # vmapped updates, one per batch structure
        if self.vectorize:
            backbone = trainers[0].backbone
            self.stacked = _stack([t.agent for t in trainers])
            self._act = jax.jit(jax.vmap(lambda s, o, c, k: backbone.act(s, o, c, k, False)))

    # -- one agent step of every seed ----------------------------------------------------------

    def collect(self, writers: list[MetricsWriter]) -> None:
        if not self.vectorize:
            for i, (t, w) in enumerate(zip(self.trainers, writers)):
                self._seeded(i, t.collect, w)
            return
        t0 = time.perf_counter()
        inputs = [t.policy_input() for t in self.trainers]
        if inputs[0] is None:
            actions = [t.random_action() for t in self.trainers]
        else:
            obs, cond, key = (jnp.stack([x[j] for x in inputs]) for j in range(3))
            actions = list(np.asarray(self._act(self.stacked, obs, cond, key)))
            if not np.isfinite(actions).all():  # the collect below raises: with the loss that did it
                self._deliver()
        dt = time.perf_counter() - t0
        for i, (t, w, action) in enumerate(zip(self.trainers, writers, actions)):
            t.timers["act"] += dt
            self._seeded(i, t.collect, w, action)

    def train_updates(self) -> None:
        lead = self.trainers[0]
        if not self.vectorize:
            for t in self.trainers:
                t.train_updates()
            return
        if lead.replay.size < lead.cfg.agent.warmup_steps:
            return
        t0 = time.perf_counter()
        scales = jnp.asarray(np.stack([t.reward_norm.scale() for t in self.trainers]))
        for _ in range(lead.cfg.agent.utd):
            batches = [t.sample_batch() for t in self.trainers]
            keys = [t.next_key() for t in self.trainers]
            update, consts = self._update_for(batches, scales, keys)
            batch = {k: np.stack([b[k] for b in batches]) for k in batches[0]}
            self.stacked, metrics = update(consts, self.stacked, batch, scales, jnp.stack(keys))
            self._pending.append(metrics)
            for t in self.trainers:
                t.updates += 1
        dt = time.perf_counter() - t0
        for t in self.trainers:
            t.timers["update"] += dt

    def _update_for(self, batches, scales, keys):
        """The vmapped update for this batch structure (built on first use, see the docstring)."""
        struct = jax.tree.structure(batches[0])
        if struct not in self._updates:
            traced = [jax.make_jaxpr(inspect.unwrap(t.update), return_shape=True)(t.agent, b, s, k)
                      for t, b, s, k in zip(self.trainers, batches, scales, keys)]
            self._updates[struct] = _lift([j for j, _ in traced], jax.tree.structure(traced[0][1]))
        return self._updates[struct]

    def _deliver(self) -> None:
        """Hand each trainer its seed's share of the vmapped updates' metrics (one transfer)."""
        pending, self._pending = jax.device_get(self._pending), []
        for i, t in enumerate(self.trainers):
            t.pending += [{k: v[i] for k, v in m.items()} for m in pending]

    def _unstack(self) -> None:
        """Each trainer's `agent` from the stacked states (for evaluation and checkpoints)."""
        if self.vectorize:
            for i, t in enumerate(self.trainers):
                t.agent = jax.tree.map(lambda x: x[i], self.stacked)
            self._deliver()

    def _seeded(self, i: int, fn, *args):
        """`fn(*args)` for seed i; a divergence names the seed (of several) and its last good
        checkpoint."""
        try:
            return fn(*args)
        except Diverged as err:
            t = self.trainers[i]
            last = t.run_dir.latest()
            kept = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
            who = f"seed {t.cfg.seed}" if len(self.trainers) > 1 else "training"
            raise Diverged(f"{who} diverged at env step {t.env_steps} ({err}); {kept}") from None

    def _each(self, method: str, writers, *args) -> None:
        self._unstack()
        for i, (t, w) in enumerate(zip(self.trainers, writers)):
            self._seeded(i, getattr(t, method), *args, w)

    # -- the loop --------------------------------------------------------------------------------

    def run(self, writers: list[MetricsWriter], console=None, stop: threading.Event | None = None) -> None:
        """Train every seed to `cfg.steps` env steps, or until every seed's callbacks asked to stop
        (`rcrl_backend.callbacks`), with a progress bar on `console`. Raises
        `Diverged` (a non-finite loss, parameter, action or reward: nothing after the last good
        checkpoint is saved; of several seeds, it names the seed) and `Interrupted` (`stop` was set:
        every seed saves a checkpoint first)."""
        lead, cfg, n = self.trainers[0], self.trainers[0].cfg, len(self.trainers)
        stop = stop or threading.Event()
        start, steps0 = time.perf_counter(), lead.env_steps
        updates0 = sum(t.updates for t in self.trainers)
        for t in self.trainers:
            t.mark(start)
        progress = _progress(console) if console is not None else None
        task = progress.add_task("train", total=cfg.steps, completed=lead.env_steps, sps=0.0, ups=0.0,
                                 ev=_fmt(self._mean_eval())) if progress else None
        try:
            if progress:
                progress.start()
            if cfg.eval_at_start and lead.env_steps == 0:
                self._each("evaluate", writers)
            while lead.env_steps < cfg.steps and not stop.is_set() \
                    and not all(w.stop_requested for w in writers):  # a callback ends it early
                before = lead.env_steps
                self.collect(writers)
                self.train_updates()
                points = lead.due(before)
                if points:
                    self._each("at_points", writers, points)
                if progress:  # rates of all seeds together
                    elapsed = max(time.perf_counter() - start, 1e-9)
                    updates = sum(t.updates for t in self.trainers) - updates0
                    progress.update(task, completed=lead.env_steps, sps=n * (lead.env_steps - steps0) / elapsed,
                                    ups=updates / elapsed, ev=_fmt(self._mean_eval()))
            if stop.is_set():
                self._unstack()
                paths = [self._seeded(i, t.save) for i, t in enumerate(self.trainers)]
                how = "--resume" if n == 1 else "--seeds ... --resume"
                raise Interrupted(f"interrupted at env step {lead.env_steps}; saved {', '.join(map(str, paths))}; "
                                  f"continue with {how}", paths[0])
            self._each("finish", writers)
            if progress:
                progress.update(task, ev=_fmt(self._mean_eval()))
        finally:
            if progress:
                progress.stop()

    def _mean_eval(self) -> float:
        return float(np.mean([t.last_eval for t in self.trainers]))


def _stack(trees: list):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _lift(jaxprs: list, out_tree):
    """One jitted `update(consts, stacked_state, batch, scale, key)` vmapped over seeds, from the
    seeds' traced updates. The seeds share one configuration up to the seed (`Loop` checks
    it), so their updates are one program whose constants differ (a family's members drawn from
    each seed); that is checked structurally (the same primitives, constants of the same shapes),
    not by printing the programs. Constants that differ between seeds are stacked and batched,
    the others shared. -> (update, consts)."""
    form = _form(jaxprs[0])
    if any(_form(j) != form for j in jaxprs[1:]):
        raise UsageError("the seeds' updates are different programs; train them without vectorizing")
    consts, axes = [], []
    for values in zip(*(j.consts for j in jaxprs)):
        same = all(_equal(values[0], v) for v in values[1:])
        consts.append(values[0] if same else jnp.stack([jnp.asarray(v) for v in values]))
        axes.append(None if same else 0)
    jaxpr = jaxprs[0].jaxpr
    from jax.extend.core import ClosedJaxpr, jaxpr_as_fun

    def one_seed(consts, state, batch, scale, key):
        out = jaxpr_as_fun(ClosedJaxpr(jaxpr, consts))(*jax.tree.leaves((state, batch, scale, key)))
        return jax.tree.unflatten(out_tree, out)

    update = jax.jit(jax.vmap(one_seed, in_axes=(axes, 0, 0, 0, 0)), donate_argnums=(1,))
    return update, consts


def _form(closed) -> tuple:
    """What two seeds' traced updates share when they are one program: its primitives in order
    and its constants' shapes and dtypes."""
    return (tuple(e.primitive.name for e in closed.jaxpr.eqns),
            tuple((np.shape(c), str(getattr(c, "dtype", type(c)))) for c in closed.consts))


def _equal(a, b) -> bool:
    as_np = lambda x: np.asarray(jax.random.key_data(x)) if jax.dtypes.issubdtype(  # noqa: E731
        getattr(x, "dtype", np.float32), jax.dtypes.prng_key) else np.asarray(x)
    a, b = as_np(a), as_np(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)
