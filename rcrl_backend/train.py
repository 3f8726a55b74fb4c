"""The RCRL training loop (paper Algorithm 1) with evaluation, metrics, checkpoints and resume.

Per agent step: act on the normalized observation under the nominal reward (or, with
`explore_family`, under a family member drawn per episode), step N envs with action repeat, store
the transition with its stored values (R, k), update every member's reward-normalization statistics
with that member's reward, and, once `agent.warmup_steps` transitions are in the buffer, run `utd`
updates on uniform batches. Everything a run mutates lives in one `Trainer` and goes into every
checkpoint, so a resumed run continues from the exact agent, optimizer, normalizer, replay and RNG
state (the episodes in flight when it stopped are restarted).

Exit codes of `Trainer.run`: 0 done, 3 diverged (non-finite loss or parameter; nothing after the
last good checkpoint is saved), 130 interrupted by Ctrl-C (a checkpoint is saved first).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rcrl_backend import checkpoint, rcrl
from rcrl_backend.agents.simbav2 import act, init_agent, make_update
from rcrl_backend.config import TrainConfig
from rcrl_backend.envs import VecEnv
from rcrl_backend.evaluate import rollout, summary
from rcrl_backend.metrics import MetricsWriter
from rcrl_backend.normalize import ObsNormalizer, RewardNormalizer
from rcrl_backend.replay import ReplayBuffer, row_mask

EXIT_OK, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 3, 130
EVAL_SEED = 1_000_003  # eval episodes start from fixed seeds: every evaluation sees the same starts


class Diverged(Exception):
    """A loss or a parameter became NaN/inf."""


@dataclass
class Setup:
    """What is fixed for a run: the spec, its env, the family, the resolved configs."""

    compiled: object
    binding: object
    cfg: TrainConfig  # with cfg.agent resolved
    family: object | None
    cond: rcrl.Conditioning
    members: np.ndarray  # (M, p): rows with their own reward statistics (row 0 = nominal)
    repeat: int

    @property
    def nominal_cond(self):
        if self.cond.kind == "none":
            return 0
        return self.family.nominal_cond


def make_setup(compiled, cfg: TrainConfig, retarget: tuple[np.ndarray, int] | None = None) -> Setup:
    """Bind the env, pick the family and resolve the run-dependent agent settings.

    `retarget = (psi, cond)` makes another reward the nominal (finetuning): it is acted on, judged
    and trained as the nominal, conditioned on `cond` (the row of the family that holds it, or 0).
    Raises ValueError for an inconsistent config.
    """
    from rewardlang.bindings import bind

    binding = bind(compiled.spec.env)
    repeat = cfg.action_repeat or binding.default_action_repeat
    family = compiled.family(cfg.family) if cfg.family else None
    if retarget is not None:
        psi, cond = retarget
        compiled = dataclasses.replace(compiled, nominal_psi=np.asarray(psi, np.float32))
        if family is not None:
            members = np.array(family.members, np.float32)
            members[0] = psi
            family = dataclasses.replace(family, members=members, nominal_cond=cond)
    agent_cfg = cfg.agent if family is not None else cfg.agent.model_copy(update={"alpha": 1.0})
    agent_steps = math.ceil(cfg.steps / (cfg.num_envs * repeat))
    first_update = math.ceil(agent_cfg.warmup_steps / cfg.num_envs)
    agent_cfg = agent_cfg.resolve(
        episodic=binding.kind == "gym", action_repeat=repeat,
        max_episode_steps=cfg.max_episode_steps, agent_steps=max(agent_steps - first_update + 1, 1),
    )
    cond = rcrl.conditioning(family, agent_cfg)
    if cfg.explore_family and cond.kind == "none":
        raise ValueError("--explore-family needs a conditioned agent: a family, alpha < 1, and conditioning on")
    per_member = family is not None and family.size is not None and rcrl.relabels(family, agent_cfg)
    members = np.asarray(family.members if per_member else compiled.nominal_psi[None], np.float32)
    return Setup(compiled, binding, cfg.model_copy(update={"agent": agent_cfg}), family, cond, members, repeat)


def member_reward_fn(compiled, members: np.ndarray):
    """Jitted (stored (N, R, k), mask (N, R)) -> (M, N) agent-step rewards of every member."""
    psi = jnp.asarray(members)[:, None, None, :]

    @jax.jit
    def rewards(stored, mask):
        rows = compiled.reward(psi, stored[None])
        return jnp.where(mask[None] > 0, rows, 0.0).sum(-1)

    return rewards


def all_finite(tree) -> bool:
    """Every floating-point leaf finite; checked on the host (no compile, ~ms for millions)."""
    for leaf in jax.tree.leaves(tree):
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            continue
        value = np.asarray(leaf)
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            return False
    return True


def use_compilation_cache() -> None:
    """Reuse compiled updates across runs and resumes (the first compile takes ~15 s on CPU)."""
    import os

    if jax.config.jax_compilation_cache_dir is None:
        path = os.environ.get("REWARDLANG_JAX_CACHE") or str(Path.home() / ".cache" / "rewardlang" / "jax")
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # eager init compiles ~100 tiny ops


class Trainer:
    """All mutable state of one run, with the loop that advances it."""

    def __init__(self, setup: Setup, run_dir: Path, progress: bool = True, policy_warmup: bool = False):
        s, cfg = setup, setup.cfg
        self.setup, self.cfg, self.run_dir, self.show_progress = s, cfg, Path(run_dir), progress
        self.policy_warmup = policy_warmup  # finetuning explores with the transferred policy
        obs_dim = int(np.prod(s.binding.obs_shape))
        self.action_dim = int(np.prod(s.binding.action_shape))
        self.env = VecEnv(s.binding, s.compiled, cfg.num_envs, cfg.seed, s.repeat, cfg.max_episode_steps)
        self.eval_env = VecEnv(s.binding, s.compiled, cfg.eval_episodes, cfg.seed + EVAL_SEED, s.repeat,
                               cfg.max_episode_steps)
        self.replay = ReplayBuffer(cfg.buffer_capacity, obs_dim, self.action_dim, s.repeat, s.compiled.stored.size)
        self.obs_norm = ObsNormalizer(obs_dim, cfg.normalize_obs)
        self.reward_norm = RewardNormalizer(len(s.members), cfg.num_envs, cfg.agent.discount, cfg.agent.g_max,
                                            cfg.normalize_reward)
        self.rng = np.random.default_rng(cfg.seed)
        key = jax.random.key(cfg.seed)
        key, init_key = jax.random.split(key)
        self.key = key
        self.agent = init_agent(init_key, obs_dim, self.action_dim, s.cond, cfg.agent)
        self.update = make_update(s.compiled, s.family, cfg.agent)
        self.member_rewards = member_reward_fn(s.compiled, s.members)
        self.act_cond = self._nominal_conds(cfg.num_envs)
        self.env_steps = self.agent_steps = self.updates = self.episodes = 0
        self.last_eval = float("nan")
        self.obs = self.env.reset()
        self.stop_requested = False
        self._since_log: list[dict] = []
        self._logged_at = -1
        self._timers = dict.fromkeys(("env", "act", "replay", "normalize", "update", "eval", "checkpoint"), 0.0)

    # -- state -----------------------------------------------------------------------------

    def _nominal_conds(self, n: int) -> np.ndarray:
        c = np.asarray(self.setup.nominal_cond)
        return np.broadcast_to(c, (n,) + c.shape).copy()

    def _next_key(self):
        self.key, sub = jax.random.split(self.key)
        return sub

    def state_arrays(self) -> dict[str, np.ndarray]:
        arrays = {f"replay/{k}": v for k, v in self.replay.state_dict().items()}
        arrays |= {f"obs_norm/{k}": v for k, v in self.obs_norm.state_dict().items()}
        arrays |= {f"reward_norm/{k}": v for k, v in self.reward_norm.state_dict().items()}
        arrays["key"] = np.asarray(jax.random.key_data(self.key))
        arrays["act_cond"] = self.act_cond
        return arrays

    def meta(self) -> dict:
        return {"env_steps": self.env_steps, "agent_steps": self.agent_steps, "updates": self.updates,
                "episodes": self.episodes, "last_eval": self.last_eval,
                "rng": self.rng.bit_generator.state}

    def save(self) -> Path:
        t = time.perf_counter()
        if not all_finite(self.agent):
            raise Diverged("non-finite parameters")
        path = checkpoint.save(self.run_dir / "checkpoints", self.env_steps, self.agent, self.state_arrays(),
                               self.meta(), keep=self.cfg.keep_checkpoints)
        self._timers["checkpoint"] += time.perf_counter() - t
        return path

    def restore(self, path: Path) -> None:
        self.agent, arrays, meta = checkpoint.load(path, self.agent)
        sub = lambda prefix: {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
        self.replay.load_state_dict(sub("replay/"))
        self.obs_norm.load_state_dict(sub("obs_norm/"))
        self.reward_norm.load_state_dict(sub("reward_norm/"))
        self.reward_norm.ret[:] = 0.0  # the episodes in flight are restarted below
        self.key = jax.random.wrap_key_data(arrays["key"])
        self.act_cond = arrays["act_cond"]
        self.env_steps, self.agent_steps = meta["env_steps"], meta["agent_steps"]
        self.updates, self.episodes, self.last_eval = meta["updates"], meta["episodes"], meta["last_eval"]
        self.rng.bit_generator.state = meta["rng"]
        self.obs = self.env.reset(self.rng.integers(0, 2**31 - 1, size=self.cfg.num_envs))
        if self.cfg.explore_family:
            self._explore_conds(np.arange(self.cfg.num_envs))

    # -- one agent step ----------------------------------------------------------------------

    def _explore_conds(self, envs: np.ndarray) -> None:
        _, cond = self.setup.family.sample(self._next_key(), len(envs))
        self.act_cond[envs] = np.asarray(cond)

    def collect(self, writer: MetricsWriter) -> None:
        t0 = time.perf_counter()
        self.obs_norm.update(self.obs)
        if self.replay.size < self.cfg.agent.warmup_steps and not self.policy_warmup:
            action = self.rng.uniform(-1.0, 1.0, (self.cfg.num_envs, self.action_dim))
        else:
            action = np.asarray(act(self.agent, self.obs_norm(self.obs), self.act_cond, self._next_key(), False))
        t1 = time.perf_counter()
        step = self.env.step(action)
        t2 = time.perf_counter()
        self.replay.add(self.obs, action, step.next_obs, step.terminated, step.stored, step.n_valid)
        t3 = time.perf_counter()
        rewards = np.asarray(self.member_rewards(step.stored, row_mask(step.n_valid, self.setup.repeat)), np.float64)
        if not np.isfinite(rewards).all():
            member = int(np.flatnonzero(~np.isfinite(rewards).all(axis=1))[0])
            raise Diverged(f"the reward of member {member} is non-finite on a collected transition")
        self.reward_norm.update(rewards, step.terminated | step.truncated)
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
            self._timers[name] += dt

    def train_updates(self) -> None:
        if self.replay.size < self.cfg.agent.warmup_steps:
            return
        t = time.perf_counter()
        scale = jnp.asarray(self.reward_norm.scale())
        for _ in range(self.cfg.agent.utd):
            batch = self.replay.sample(self.rng, self.cfg.agent.update_batch_size)
            batch["obs"] = self.obs_norm(batch["obs"])
            batch["next_obs"] = self.obs_norm(batch["next_obs"])
            self.agent, metrics = self.update(self.agent, batch, scale, self._next_key())
            metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
            bad = sorted(k for k, v in metrics.items() if not math.isfinite(v))
            if bad:
                raise Diverged(f"non-finite {', '.join(bad)}")
            self._since_log.append(metrics)
            self.updates += 1
        self._timers["update"] += time.perf_counter() - t

    def evaluate(self, writer: MetricsWriter) -> dict:
        t = time.perf_counter()
        n = self.cfg.eval_episodes
        psi = np.broadcast_to(self.setup.members[0], (n, self.setup.members.shape[1]))
        seeds = self.cfg.seed * 7919 + EVAL_SEED + np.arange(n)
        result = rollout(self.agent, self.eval_env, self.setup.compiled, self.obs_norm,
                         self._nominal_conds(n), psi, seeds)
        record = summary(result)
        self.last_eval = record["return"]
        writer.write("eval", self.env_steps, record)
        self._timers["eval"] += time.perf_counter() - t
        return record

    def log(self, writer: MetricsWriter) -> None:
        """One `train` record: update statistics averaged since the last one, counters, rates."""
        now, steps0, updates0 = time.perf_counter(), *self._log_mark[1:]
        elapsed = max(now - self._log_mark[0], 1e-9)
        self._log_mark = (now, self.env_steps, self.updates)
        values = {}
        if self._since_log:
            values = {k: float(np.mean([m[k] for m in self._since_log])) for k in self._since_log[0]}
        scale = self.reward_norm.scale()
        values |= {"updates": self.updates, "episodes": self.episodes, "buffer_size": self.replay.size,
                   "reward_scale/nominal": float(scale[0]), "reward_scale/mean": float(scale.mean())}
        timers = dict(self._timers)
        timers["env_other"] = timers.pop("env") - sum(self.env.timers.values())  # loop and bookkeeping
        timers |= {"env_step": self.env.timers["env"], "store": self.env.timers["store"],
                   "term_sums": self.env.timers["terms"]}
        values |= {"perf/env_steps_per_s": (self.env_steps - steps0) / elapsed,
                   "perf/updates_per_s": (self.updates - updates0) / elapsed,
                   **{f"perf/frac_{k}": v / elapsed for k, v in timers.items()}}
        writer.write("train", self.env_steps, values)
        self._since_log = []
        self._logged_at = self.env_steps
        self._timers = dict.fromkeys(self._timers, 0.0)
        self.env.timers = dict.fromkeys(self.env.timers, 0.0)

    # -- the loop ------------------------------------------------------------------------------

    def run(self, writer: MetricsWriter, console=None) -> int:
        """Train until `cfg.steps` env steps; returns an exit code (see module docstring)."""
        cfg = self.cfg
        if self.env_steps >= cfg.steps:
            _say(console, f"the run is already at {self.env_steps} env steps (--steps {cfg.steps}); "
                          f"pass a larger --steps to continue it")
            return EXIT_OK
        previous = signal.signal(signal.SIGINT, self._on_sigint)
        start, steps0, updates0 = time.perf_counter(), self.env_steps, self.updates
        self._log_mark = (start, steps0, updates0)
        progress = _progress(console) if self.show_progress else None
        task = progress.add_task("train", total=cfg.steps, completed=self.env_steps,
                                 sps=0.0, ups=0.0, ev=_fmt(self.last_eval)) if progress else None
        try:
            if progress:
                progress.start()
            while self.env_steps < cfg.steps and not self.stop_requested:
                before = self.env_steps
                self.collect(writer)
                self.train_updates()
                crossed = lambda every: self.env_steps // every > before // every
                if crossed(cfg.eval_every):
                    self.evaluate(writer)
                if crossed(cfg.log_every):
                    self.log(writer)
                if crossed(cfg.checkpoint_every):
                    self.save()
                if progress:
                    elapsed = max(time.perf_counter() - start, 1e-9)
                    progress.update(task, completed=self.env_steps, sps=(self.env_steps - steps0) / elapsed,
                                    ups=(self.updates - updates0) / elapsed, ev=_fmt(self.last_eval))
            if self.stop_requested:
                path = self.save()
                if progress:
                    progress.stop()
                _say(console, f"interrupted at env step {self.env_steps}; saved {path}; "
                              f"continue with --resume")
                return EXIT_INTERRUPTED
            if self.env_steps % cfg.eval_every:
                self.evaluate(writer)
                if progress:
                    progress.update(task, ev=_fmt(self.last_eval))
            if self._logged_at != self.env_steps:
                self.log(writer)
            self.save()
            return EXIT_OK
        except Diverged as err:
            last = checkpoint.latest(self.run_dir / "checkpoints")
            kept = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
            if progress:
                progress.stop()
            _say(console, f"error: training diverged at env step {self.env_steps} ({err}); {kept}")
            return EXIT_DIVERGED
        finally:
            if progress:
                progress.stop()
            signal.signal(signal.SIGINT, previous)

    def _on_sigint(self, signum, frame) -> None:
        if self.stop_requested:  # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        self.stop_requested = True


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


def _say(console, text: str) -> None:
    if console is not None:
        console.print(text, markup=False, highlight=False, soft_wrap=True)
    else:
        print(text)


# -- run directories ------------------------------------------------------------------------------

def write_run_files(run_dir: Path, cfg: TrainConfig, spec_source: str, spec_name: str, compile_seed: int,
                    spec_hash: str, extra: dict | None = None) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "spec.rew").write_text(spec_source)
    (run_dir / "config.json").write_text(cfg.model_dump_json(indent=2))
    info = {"spec": spec_name, "compile_seed": compile_seed, "spec_hash": spec_hash, **(extra or {})}
    (run_dir / "run.json").write_text(json.dumps(info, indent=2))


def read_run_files(run_dir: Path) -> tuple[TrainConfig, str, dict]:
    cfg = TrainConfig.model_validate_json((run_dir / "config.json").read_text())
    return cfg, (run_dir / "spec.rew").read_text(), json.loads((run_dir / "run.json").read_text())


def clear_run_dir(run_dir: Path) -> None:
    """--force: remove what a previous run wrote (only that), so the new run starts clean."""
    for name in ("checkpoints", "tb"):
        shutil.rmtree(run_dir / name, ignore_errors=True)
    for name in ("metrics.jsonl", "train.csv", "episode.csv", "eval.csv", "config.json", "run.json", "spec.rew"):
        (run_dir / name).unlink(missing_ok=True)


# -- commands -------------------------------------------------------------------------------------

def _drop_none(options: dict) -> dict:
    out = {}
    for key, value in options.items():
        if isinstance(value, dict):
            value = _drop_none(value)
            if value:
                out[key] = value
        elif value is not None:
            out[key] = value
    return out


def load_compiled(path: Path, seed: int):
    """A compiled spec from a .rew file (finite families drawn with `seed`) or a
    `rewardlang compile -o` artifact directory (drawn with the artifact's own seed)."""
    import rewardlang

    if Path(path).is_dir():
        from rewardlang.compiler import load_artifact

        return load_artifact(path)
    return rewardlang.compile(rewardlang.load(path), seed=seed)


def compile_run_spec(source: str, info: dict):
    """Recompile the spec a run directory keeps, checking it is the one the run was trained on."""
    import rewardlang

    compiled = rewardlang.compile(rewardlang.loads(source, info["spec"]), seed=info["compile_seed"])
    if compiled.hash != info["spec_hash"]:
        raise ValueError(f"the run's spec compiles to {compiled.hash[:12]}, the run was trained on "
                         f"{info['spec_hash'][:12]}")
    return compiled


def _check_family(compiled, name: str | None, error) -> None:
    if name is not None and name not in compiled.families:
        known = ", ".join(compiled.families) or "none"
        raise error(f"the spec has no family '{name}' (families: {known})")


def _make_cfg(preset: str, config_file: Path | None, options: dict, error) -> TrainConfig:
    from pydantic import ValidationError

    from rcrl_backend.config import PRESETS, _merge, build, read_file

    if preset not in PRESETS:
        raise error(f"unknown preset '{preset}' (presets: {', '.join(PRESETS)})")
    try:
        overrides = read_file(config_file) if config_file else {}
        return build(preset, _merge(overrides, _drop_none(options)))
    except (ValueError, ValidationError) as err:  # ValidationError is a ValueError; both read well
        raise error(f"bad configuration: {err}") from None


def _prepare_dir(out: Path, force: bool, error) -> None:
    if out.exists() and not out.is_dir():
        raise error(f"{out} exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        if not force:
            raise error(f"run directory {out} already exists; pass --resume to continue it or --force "
                        f"to start over")
        clear_run_dir(out)


def _console():
    from rich.console import Console

    return Console(stderr=True)


def _train_in(run_dir: Path, setup: Setup, resume_from: Path | None, init=None,
              policy_warmup: bool = False) -> int:
    """Build the trainer (restoring or initializing it), train, close the metrics files."""
    trainer = Trainer(setup, run_dir, policy_warmup=policy_warmup)
    if resume_from is not None:
        trainer.restore(resume_from)
    elif init is not None:
        init(trainer)
    writer = MetricsWriter(run_dir, resume_step=trainer.env_steps if resume_from else None)
    console = _console()
    try:
        code = trainer.run(writer, console)
    finally:
        writer.close()
    if code == EXIT_OK:
        last = trainer.last_eval
        console.print(f"done: {trainer.env_steps} env steps, {trainer.updates} updates, last eval return "
                      f"{last:.1f}; run directory {run_dir}", markup=False, highlight=False, soft_wrap=True)
    return code


def default_run_dir(spec_path: Path, family: str | None, seed: int) -> Path:
    name = Path(spec_path).stem if Path(spec_path).suffix == ".rew" else Path(spec_path).name
    return Path("runs") / f"{name}-{family or 'baseline'}-s{seed}"


def run_train(spec_path: Path, *, preset: str, config_file: Path | None, options: dict, out: Path | None,
              resume: bool, force: bool, error) -> int:
    """`rewardlang train`: validate everything first, so bad input never touches the disk."""
    use_compilation_cache()
    if resume:
        out = out or default_run_dir(spec_path, options.get("family"), options.get("seed") or 0)
        last = checkpoint.latest(out / "checkpoints")
        if last is None or not (out / "config.json").exists():
            raise error(f"nothing to resume in {out}: no complete checkpoint")
        cfg, source, info = read_run_files(out)
        if options.get("steps"):
            cfg = cfg.model_copy(update={"steps": options["steps"]})
        try:
            compiled = compile_run_spec(source, info)
        except ValueError as err:
            raise error(str(err)) from None
        retarget = info.get("retarget")
        if retarget is not None:
            retarget = (np.asarray(retarget["psi"], np.float32), retarget["cond"])
        setup = make_setup(compiled, cfg, retarget)
        (out / "config.json").write_text(setup.cfg.model_dump_json(indent=2))
        return _train_in(out, setup, last, policy_warmup=retarget is not None)

    cfg = _make_cfg(preset, config_file, options, error)
    try:
        compiled = load_compiled(spec_path, cfg.seed)
    except FileNotFoundError as err:
        raise error(str(err)) from None
    if compiled.spec.env is None:
        raise error(f"{spec_path} has no env line; training needs the env to act in")
    _check_family(compiled, cfg.family, error)
    try:
        setup = make_setup(compiled, cfg)
    except ValueError as err:
        raise error(str(err)) from None
    out = out or default_run_dir(spec_path, cfg.family, cfg.seed)
    _prepare_dir(out, force, error)
    write_run_files(out, setup.cfg, compiled.spec.source, compiled.spec.path, compiled.seed, compiled.hash)
    return _train_in(out, setup, None)


def run_finetune(run_dir: Path, *, reward: str, steps: int, out: Path | None, seed: int | None,
                 force: bool, error) -> int:
    """`rewardlang finetune`: the paper's transfer protocol.

    Actor and critic come from the run's last checkpoint, the optimizer and the temperature start
    fresh, the conditioning switches to the target reward (its row of the run's finite family, when
    the family holds it), the target becomes the nominal reward, exploration starts from the
    transferred policy, and the observation normalizer carries over.
    """
    use_compilation_cache()
    last = checkpoint.latest(run_dir / "checkpoints")
    if last is None or not (run_dir / "config.json").exists():
        raise error(f"{run_dir} is not a run directory with a checkpoint")
    cfg0, source, info = read_run_files(run_dir)
    try:
        compiled = compile_run_spec(source, info)
    except ValueError as err:
        raise error(str(err)) from None
    target = compiled.with_nominal(reward, "--reward")
    psi = target.nominal_psi
    source_setup = make_setup(compiled, cfg0)
    cond = 0
    if source_setup.cond.kind == "vector":
        raise error("finetune switches the conditioning to a trained member: it needs a run trained on a "
                    "finite family (or without conditioning)")
    if source_setup.cond.kind == "embedding":
        rows = np.flatnonzero(np.all(np.isclose(source_setup.family.members[1:], psi, atol=1e-6), axis=1))
        cond = int(rows[0]) + 1 if len(rows) else 0
    cfg = cfg0.model_copy(update={"steps": steps, "seed": cfg0.seed if seed is None else seed,
                                  "agent": cfg0.agent.model_copy(update={"lr_decay_steps": None})})
    setup = make_setup(target, cfg, (psi, cond))
    slug = "".join(c if c.isalnum() or c in "._-" else "_" for c in reward).strip("_")
    out = out or run_dir.parent / f"{run_dir.name}-ft-{slug}"
    _prepare_dir(out, force, error)
    write_run_files(out, setup.cfg, source, info["spec"], info["compile_seed"], info["spec_hash"],
                    {"finetune_of": str(run_dir), "reward": reward,
                     "retarget": {"psi": [float(x) for x in psi], "cond": cond}})

    def transfer(trainer: Trainer) -> None:
        template = init_agent(jax.random.key(0), trainer.obs_norm.rms.mean.shape[0], trainer.action_dim,
                              source_setup.cond, source_setup.cfg.agent)
        source_state, arrays, _ = checkpoint.load(last, template)
        trainer.agent = trainer.agent.replace(actor=source_state.actor, critic=source_state.critic,
                                              target_critic=source_state.target_critic)
        trainer.obs_norm.load_state_dict({k[len("obs_norm/"):]: v for k, v in arrays.items()
                                          if k.startswith("obs_norm/")})

    where = f"row {cond} of family '{cfg0.family}'" if cond else "the nominal row"
    _console().print(f"finetuning {run_dir} on {reward}, conditioned on {where}", markup=False, highlight=False,
                     soft_wrap=True)
    return _train_in(out, setup, None, init=transfer, policy_warmup=True)
