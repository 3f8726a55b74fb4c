"""A run directory and what is fixed for a run: config, spec, checkpoints, retargeting, the `Setup`.

Layout of `RUN/`: `config.json` (the resolved `TrainConfig`), `spec.rew` (the spec's source) and
`run.json` (the run's id, its spec's name, compile seed and hash, and for a finetuned run the source
run, the target reward and its conditioning row), `checkpoints/` (see `rcrl_backend.checkpoint`),
the metrics files (see `rcrl_backend.metrics`), `eval/`, and while a process trains in it `.lock`.
This module writes and reads all of it, and keeps the promises a run directory makes:

- **One writer.** Whoever trains in a run holds `RUN/.lock` (an `flock` on it, with the owner's pid
  written inside) from before it touches anything until it is done; a second writer is a
  UsageError naming the owner. The kernel drops the lock when its process dies (SIGKILL included),
  so a lock is never stale. Readers (`eval`, `report`) take no lock.
- **`--force` replaces a run, nothing else.** It removes only what a run writes (the names below,
  `recognised`); a directory holding anything else is a UsageError naming those paths.
- **A damaged checkpoint is not a dead end.** `open_checkpoint` uses the newest checkpoint that
  verifies and reads, warning (`DamagedCheckpoint`) about each newer one it skipped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import re
import shutil
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from rcrl_backend import agents, checkpoint, rcrl
from rcrl_backend.envs import pixels
from rewardlang.bindings import gl
from rcrl_backend.config import TrainConfig
from rcrl_backend.envs import VecEnv
from rcrl_backend.errors import DamagedCheckpoint, UsageError

EVAL_SEED = 1_000_003  # eval episodes start from fixed seeds: every evaluation sees the same starts
RUN_FILES = ("metrics.jsonl", "train.csv", "episode.csv", "eval.csv", "config.json", "run.json", "spec.rew")
RUN_DIRS = ("checkpoints", "tb", "eval")
LOCK = ".lock"
KEPT_FILES = ("trial.log", "trial.json")  # a sweep's, beside the run: --force keeps them
# What a run writes inside its directories, as paths relative to them (anything else is the user's).
_STEP_FILES = "|".join(re.escape(name) for name in (*checkpoint.FILES, checkpoint.MANIFEST))
WRITTEN = {
    "checkpoints": re.compile(rf"{checkpoint.PREFIX}\d+(/({_STEP_FILES}))?|latest|\.latest\.tmp|\.tmp-[^/]+(/.*)?"),
    "tb": re.compile(r"(hparams/)?events\.out\.tfevents\.[^/]+"),  # hparams/: the run's settings at its end
    "eval": re.compile(r"\.?(sweep-[^/]+\.(json|csv|png)|nominal\.json)(\.tmp)?"),
}
STATE_CAPACITY, PIXEL_CAPACITY = 1_000_000, 100_000  # default replay capacities (transitions)
MAX_TASKS = 128  # --tasks: one env per member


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
    env_tasks: np.ndarray | None = None  # multi-task: the family row each env acts under

    @property
    def backbone(self) -> agents.Agent:
        return self.cfg.backbone

    @property
    def pixels(self) -> pixels.Pixels | None:
        """The rendered observations of a pixel run (None: the env's state vector)."""
        cfg = self.cfg
        if cfg.obs != "pixels":
            return None
        return pixels.Pixels(cfg.pixels_size, cfg.pixels_camera, cfg.frame_stack)

    @property
    def spaces(self) -> agents.Spaces:
        shape = self.pixels.shape if self.pixels else tuple(self.binding.obs_shape)
        return agents.Spaces(shape, int(np.prod(self.binding.action_shape)))

    def make_env(self, num_envs: int, seed: int) -> VecEnv:
        """`num_envs` envs of the run's env, observed as the agent sees them."""
        return VecEnv(self.binding, self.compiled, num_envs, seed, self.repeat, self.cfg.max_episode_steps,
                      self.pixels)

    @property
    def nominal_cond(self):
        if self.cond.kind == "none":
            return 0
        return self.family.nominal_cond

    def acting_conds(self, n: int) -> np.ndarray:
        """What n envs act under: each env its task (multi-task), else the nominal."""
        if self.env_tasks is not None:
            return np.asarray(self.env_tasks, np.int32).copy()
        return self.nominal_conds(n)

    def nominal_conds(self, n: int) -> np.ndarray:
        """The nominal's conditioning, once per env (what evaluation under the nominal acts on)."""
        c = np.asarray(self.nominal_cond)
        return np.broadcast_to(c, (n,) + c.shape).copy()

    def init_agent(self, key):
        return self.backbone.init(key, self.spaces, self.cond, self.cfg.agent)

    def replay_bytes(self) -> int:
        """About how much memory the replay takes when full."""
        per = 4 * self.spaces.action_dim + 10 + 4 * self.repeat * self.compiled.stored.size
        if self.pixels is not None:  # each frame once (and 2% slack), plus the stacks' indices
            per += 1.02 * 3 * self.pixels.size ** 2 + 16 * self.pixels.stack
        else:
            per += 8 * self.spaces.obs_dim  # obs and next_obs
        return int(per * self.cfg.buffer_capacity)


def _check_resources(setup: Setup) -> None:
    """A setting that would exhaust the machine is a UsageError before anything is allocated."""
    need, have = setup.replay_bytes(), os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > have:
        raise UsageError(f"a replay of buffer_capacity {setup.cfg.buffer_capacity} transitions takes about "
                         f"{need / 2**30:.1f} GiB, more than this machine's {have / 2**30:.1f} GiB of memory; "
                         f"set a smaller buffer_capacity (--config)")


def switch_nominal(compiled, reward: str):
    """`compiled` with `reward` (e.g. "stand_at(h=0.5)") as its nominal: the one place finetuning
    switches the nominal. The reward is parsed as one instance and checked against the spec, so a bad
    one gets diagnostics that point into the argument (SpecError, exit 1); terms and contributions
    are logged for the target."""
    return compiled.with_nominal(reward, "--reward")


def _require_continuous(binding) -> None:
    """The backbones act in a bounded continuous action space (a vector in [low, high]) and read flat
    observations; other envs check and compile, but cannot be trained on here."""
    space = getattr(binding, "action_space", None)
    dtype = getattr(space, "dtype", None) or np.float64
    shape = binding.action_shape
    if shape is None or len(shape) != 1 or not np.issubdtype(dtype, np.floating) \
            or not (np.isfinite(binding.action_low).all() and np.isfinite(binding.action_high).all()):
        raise UsageError(f"{binding.id}: training needs a bounded continuous action space (a Box vector "
                         f"with finite bounds); this env's actions are {space if space is not None else shape}")
    if binding.obs_shape is None:
        raise UsageError(f"{binding.id}: training needs observations with a flat form; this env's are a "
                         f"Dict or Tuple of spaces")


def _observations(cfg: TrainConfig, binding) -> TrainConfig:
    """`cfg` with what it observes resolved: the replay capacity, and for pixels (dm_control only)
    the camera, no observation normalization, and an offscreen OpenGL backend chosen."""
    if cfg.obs == "state":
        return cfg.model_copy(update={"buffer_capacity": cfg.buffer_capacity or STATE_CAPACITY})
    if not binding.renders:
        raise UsageError(f"{binding.id}: --obs pixels renders dm_control tasks; this env is {binding.kind}'s "
                         f"(train it with --obs state)")
    gl.select()
    if "pixels" not in cfg.backbone.observations:
        readers = [n for n in agents.names() if "pixels" in agents.get(n).observations]
        raise UsageError(f"agent '{cfg.agent.name}' reads state vectors; --obs pixels needs an agent that "
                         f"reads frames ({', '.join(readers) or 'none is registered'})")
    camera = cfg.pixels_camera
    return cfg.model_copy(update={
        "buffer_capacity": cfg.buffer_capacity or PIXEL_CAPACITY, "normalize_obs": False,
        "pixels_camera": pixels.default_camera(binding.id.split("-", 1)[0]) if camera is None else camera})


def make_setup(compiled, cfg: TrainConfig, target_cond=None) -> Setup:
    """Bind the env, pick the family and resolve the run-dependent agent settings.

    With `target_cond` (finetuning), `compiled` carries the target as its nominal (see
    `switch_nominal`): it is acted on, judged and trained as the nominal, conditioned on
    `target_cond` (the row of the family that holds it, or 0; for a continuous family its
    standardized vector). Raises UsageError for an inconsistent config. A multi-task run's
    `target_cond` is the task row the one env acts under.
    """
    from rewardlang.bindings import bind

    if compiled.spec.env is None:
        raise UsageError(f"{compiled.spec.path} has no env line; training needs the env to act in")
    if cfg.family is not None and cfg.family not in compiled.families:
        known = ", ".join(compiled.families) or "none"
        raise UsageError(f"the spec has no family '{cfg.family}' (families: {known})")
    binding = bind(compiled.spec.env)
    _require_continuous(binding)
    cfg = _observations(cfg, binding)
    repeat = cfg.action_repeat or binding.default_action_repeat
    if cfg.tasks is not None:
        return _multitask_setup(compiled, cfg, binding, repeat, target_cond)
    family = compiled.family(cfg.family) if cfg.family else None
    if target_cond is not None and family is not None and family.size is None:  # the target's vector
        family = dataclasses.replace(family, nominal_cond=np.asarray(target_cond, np.float32))
    elif target_cond is not None and family is not None:
        members = np.array(family.members, np.float32)
        members[0] = compiled.nominal_psi
        family = dataclasses.replace(family, members=members, nominal_cond=target_cond)
    agent_cfg = cfg.agent if family is not None else cfg.agent.model_copy(update={"alpha": 1.0})
    agent_steps = math.ceil(cfg.steps / (cfg.num_envs * repeat))
    first_update = math.ceil(agent_cfg.warmup_steps / cfg.num_envs)
    agent_cfg = agent_cfg.resolve(
        episodic=binding.episodic, action_repeat=repeat,
        max_episode_steps=cfg.max_episode_steps, agent_steps=max(agent_steps - first_update + 1, 1),
    )
    cond = rcrl.conditioning(family, agent_cfg)
    if cfg.explore_family and cond.kind == "none":
        raise UsageError("--explore-family needs a conditioned agent: a family, alpha < 1, and conditioning on")
    statistics = cfg.backbone.reward_statistics
    per_member = (statistics == "per_member" and family is not None and family.size is not None
                  and rcrl.relabels(family, agent_cfg))
    members = np.asarray(family.members if per_member else compiled.nominal_psi[None], np.float32)
    resolved = cfg.model_copy(update={"agent": agent_cfg})
    if statistics == "none":
        resolved = resolved.model_copy(update={"normalize_reward": False})
    setup = Setup(compiled, binding, resolved, family, cond, members, repeat)
    _check_resources(setup)
    return setup


def _multitask_setup(compiled, cfg: TrainConfig, binding, repeat: int, target_cond=None) -> Setup:
    """One env per row 1.. of the finite family `cfg.tasks`, conditioned on its row; with
    `cfg.family` (the same family) transitions are also relabelled with the other rows (ARC).
    With `target_cond` (finetuning) one env acts under that row alone."""
    if cfg.tasks not in compiled.families:
        known = ", ".join(compiled.families) or "none"
        raise UsageError(f"the spec has no family '{cfg.tasks}' (families: {known})")
    family = compiled.family(cfg.tasks)
    if family.size is None:
        raise UsageError(f"--tasks needs a finite family; '{cfg.tasks}' is continuous")
    if family.size > MAX_TASKS:
        raise UsageError(f"--tasks {cfg.tasks} would run {family.size} envs, one per member; at most {MAX_TASKS} "
                         f"tasks (a large family is for --family: relabelling, not one env per member)")
    if cfg.family not in (None, cfg.tasks):
        raise UsageError(f"multi-task relabelling uses the tasks themselves: pass --family {cfg.tasks} "
                         f"or no --family (got --family {cfg.family})")
    if not cfg.backbone.multitask:
        multi = [n for n in agents.names() if agents.get(n).multitask]
        raise UsageError(f"agent '{cfg.agent.name}' trains one task; --tasks needs a multi-task agent "
                         f"({', '.join(multi)})")
    if cfg.explore_family:
        raise UsageError("--explore-family and --tasks both choose what the envs act under; pass one")
    rows = np.arange(1, family.size + 1) if target_cond is None else np.array([target_cond])
    rows = rows.astype(np.int32)
    if cfg.num_envs not in (1, len(rows)):
        raise UsageError(f"--tasks {cfg.tasks} runs one env per task ({len(rows)}); "
                         f"got --num-envs {cfg.num_envs}")
    agent_cfg = cfg.agent
    if cfg.family is None:  # each transition keeps its own task: no relabelling (`BatchLayout`)
        agent_cfg = agent_cfg.model_copy(update={"alpha": 1.0})
    agent_steps = math.ceil(cfg.steps / (len(rows) * repeat))
    first_update = math.ceil(agent_cfg.warmup_steps / len(rows))
    agent_cfg = agent_cfg.resolve(
        episodic=binding.episodic, action_repeat=repeat,
        max_episode_steps=cfg.max_episode_steps, agent_steps=max(agent_steps - first_update + 1, 1),
    )
    cond = rcrl.Conditioning() if agent_cfg.no_condition else rcrl.Conditioning(
        "embedding", num=family.size + 1, dim=agent_cfg.embed_dim)
    resolved = cfg.model_copy(update={"agent": agent_cfg, "num_envs": len(rows)})
    if cfg.backbone.reward_statistics == "none":
        resolved = resolved.model_copy(update={"normalize_reward": False})
    members = np.asarray(family.members, np.float32)
    setup = Setup(compiled, binding, resolved, family, cond, members, repeat, env_tasks=rows)
    _check_resources(setup)
    return setup


def load_compiled(path: Path, seed: int):
    """A compiled spec from a .rew file (finite families drawn with `seed`) or a
    `rewardlang compile -o` artifact directory (drawn with the artifact's own seed)."""
    import rewardlang

    path = Path(path)
    if not path.exists():
        raise UsageError(f"no such file or directory: {path}")
    if path.is_dir():
        from rewardlang.compiler import load_artifact

        try:
            return load_artifact(path)
        except (ValueError, KeyError, TypeError, IndexError) as err:  # SpecError (E703) goes up
            raise UsageError(f"{path} is not a compile artifact that reads ({type(err).__name__}: {err})") from None
    return rewardlang.compile(rewardlang.load(path), seed=seed)


def default_run_dir(spec_path: Path, family: str | None, seed: int) -> Path:
    name = Path(spec_path).stem if Path(spec_path).suffix == ".rew" else Path(spec_path).name
    return Path("runs") / f"{name}-{family or 'baseline'}-s{seed}"


def sections(arrays: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """A checkpoint's `state.npz` arrays grouped by their prefix ("replay/obs" -> ["replay"]["obs"])."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, value in arrays.items():
        head, _, tail = name.partition("/")
        out.setdefault(head if tail else "", {})[tail or head] = value
    return out


def _pending(name: str) -> str:
    return f".{name}.tmp"


PENDING = tuple(_pending(name) for name in RUN_FILES)  # what a kill inside `write_atomic` leaves


def write_atomic(path: Path, content: str | bytes) -> None:
    """Replace `path` by `content` in one rename: a reader sees the old file or the new one, whole."""
    tmp = path.with_name(_pending(path.name))
    if isinstance(content, bytes):
        tmp.write_bytes(content)
    else:
        tmp.write_text(content)
    os.replace(tmp, path)


class RunDir:
    """One run directory: its files, its checkpoints and the `Setup` it was trained with."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    # -- the one writer ------------------------------------------------------------------------

    @contextlib.contextmanager
    def writing(self, create: bool = True):
        """Hold the run's lock while the block writes to it (UsageError if another process does).

        The directory is made if `create` (and removed again if the block leaves it empty)."""
        import fcntl

        made = False
        if create:
            try:
                self.path.mkdir(parents=True)
                made = True
            except FileExistsError:  # there already, or made by another writer just now
                pass
        if not self.path.is_dir():
            raise UsageError(f"{self.path} is not a directory" if self.path.exists() else
                             f"no such run directory: {self.path}")
        lock = self.path / LOCK
        while True:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = os.read(fd, 200).decode(errors="replace").strip() or "another process"
                os.close(fd)
                raise UsageError(f"{self.path} is being written by {owner}; one process trains in a run "
                                 f"directory at a time (wait for it, or choose another --out)") from None
            with contextlib.suppress(FileNotFoundError):  # the lock we hold is still the file's
                if os.stat(lock).st_ino == os.fstat(fd).st_ino:
                    break
            os.close(fd)
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"process {os.getpid()} on {os.uname().nodename}\n".encode())
            yield self
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(lock)
            os.close(fd)
            if made:
                with contextlib.suppress(OSError):  # not empty: the run's files, or another writer's lock
                    self.path.rmdir()

    # -- creating ------------------------------------------------------------------------------

    def prepare(self, force: bool) -> list[str]:
        """Make sure a new run may start here (`check_new`), clearing a previous run with `force`;
        -> what was removed. Call it holding the lock (`writing`)."""
        return self.clear() if self.check_new(force) else []

    def check_new(self, force: bool) -> bool:
        """Whether a new run here must first clear a previous one; UsageError if it may not start
        here: a file, a non-empty directory without `force`, or one holding what no run writes."""
        if self.path.exists() and not self.path.is_dir():
            raise UsageError(f"{self.path} exists and is not a directory")
        if not self.path.exists() or not any(p.name != LOCK for p in self.path.iterdir()):
            return False
        if not force:
            raise UsageError(f"run directory {self.path} already exists; pass --resume to continue "
                             f"it or --force to start over")
        foreign = self.foreign()
        if foreign:
            shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
            raise UsageError(f"--force replaces only a run directory, and {self.path} holds what no run "
                             f"writes: {shown}; nothing was removed (move those away, or choose another --out)")
        return True

    def foreign(self) -> list[str]:
        """The paths under the directory (relative) that a run does not write, or that do not
        read as a run's (a `config.json` that is no training config, a `run.json` of no run)."""
        out = []
        for entry in sorted(self.path.iterdir()):
            name = entry.name
            if not os.path.lexists(entry):  # gone since listed: a writer's temporary file renamed into place
                continue
            if name in RUN_DIRS and entry.is_dir() and not entry.is_symlink():
                pattern = WRITTEN[name]
                out += [f"{name}/{rel}" for rel in _relative_files(entry) if not pattern.fullmatch(rel)]
            elif name not in (*RUN_FILES, *KEPT_FILES, LOCK, *PENDING) or not entry.is_file() or entry.is_symlink():
                out.append(name + ("/" if entry.is_dir() else ""))
        if (self.path / "config.json").is_file() and self._read_config() is None:
            out.append("config.json (not a training config)")
        if (self.path / "run.json").is_file() and "spec_hash" not in (self._read_info() or {}):
            out.append("run.json (not a run's)")
        return out

    def clear(self) -> list[str]:
        """Remove what a previous run wrote (only that), so that a new run starts clean; -> what
        was removed, as names."""
        removed = []
        for name in RUN_DIRS:
            if (self.path / name).is_dir():
                shutil.rmtree(self.path / name)
                removed.append(name + "/")
        for name in (*RUN_FILES, *PENDING):
            if (self.path / name).is_file():
                (self.path / name).unlink()
                removed.append(name)
        return removed

    def write(self, cfg: TrainConfig, compiled, extra: dict | None = None) -> None:
        """The run files: config, the spec's source and what recompiles it identically."""
        self.path.mkdir(parents=True, exist_ok=True)
        write_atomic(self.path / "spec.rew", compiled.spec.source)
        self.write_config(cfg)
        info = {"run_id": uuid.uuid4().hex, "spec": compiled.spec.path, "compile_seed": compiled.seed,
                "spec_hash": compiled.hash, **(extra or {})}
        write_atomic(self.path / "run.json", json.dumps(info, indent=2))

    def write_config(self, cfg: TrainConfig) -> None:
        write_atomic(self.path / "config.json", cfg.model_dump_json(indent=2))

    # -- reading -------------------------------------------------------------------------------

    def _read_config(self) -> TrainConfig | None:
        """The run's config; None if it does not read as one `write_config` wrote (that file names
        the agent, the steps and the seed, whatever else it holds)."""
        from pydantic import ValidationError

        try:
            data = json.loads((self.path / "config.json").read_bytes())
            if not isinstance(data, dict) or not {"agent", "steps", "seed"} <= data.keys() \
                    or "name" not in (data["agent"] if isinstance(data["agent"], dict) else {}):
                return None
            return TrainConfig.model_validate(data)
        except (OSError, ValueError, ValidationError):
            return None

    def _read_info(self) -> dict | None:
        try:
            info = json.loads((self.path / "run.json").read_bytes())
        except (OSError, ValueError):
            return None
        return info if isinstance(info, dict) else None

    @property
    def config(self) -> TrainConfig:
        cfg = self._read_config()
        if cfg is None:
            if not (self.path / "config.json").is_file():
                raise UsageError(f"{self.path} is not a run directory (no config.json)")
            raise UsageError(f"{self.path / 'config.json'} does not read as a training config")
        return cfg

    @property
    def info(self) -> dict:
        info = self._read_info()
        if info is None or not isinstance(info.get("spec_hash"), str) or not isinstance(info.get("spec"), str) \
                or not isinstance(info.get("compile_seed"), int):
            raise UsageError(f"{self.path / 'run.json'} does not read as a run's (spec, compile_seed, "
                             f"spec_hash)" if (self.path / "run.json").is_file() else
                             f"{self.path} is not a run directory (no run.json)")
        return info

    @property
    def run_id(self) -> str | None:
        """The id `write` gave the run (None for runs written before ids existed)."""
        return (self._read_info() or {}).get("run_id")

    def latest(self) -> Path | None:
        """The newest complete checkpoint, or None (not verified: see `open_checkpoint`)."""
        return checkpoint.latest(self.checkpoints)

    @property
    def resumable(self) -> bool:
        """Whether there is a run here with a checkpoint to continue from (intact or not)."""
        return self.latest() is not None and (self.path / "config.json").exists()

    def require_resumable(self) -> None:
        if not self.resumable:
            raise UsageError(f"nothing to resume in {self.path}: no complete checkpoint")

    def open_checkpoint(self, read, steps: set[str] | None = None):
        """`read(path)` of the newest checkpoint (of those named in `steps`) that is this run's and
        verifies and reads; -> (path, what `read` returned). Each newer one that fails
        (`checkpoint.Damaged`) is skipped with a `DamagedCheckpoint` warning naming it; none
        left is a UsageError naming them all."""
        if not (self.path / "config.json").is_file():
            raise UsageError(f"{self.path} is not a run directory (no config.json)")
        run_id, damaged, tried = self.run_id, [], set()
        while True:  # listed anew each time: a writer may rotate checkpoints while this reads them
            left = [p for p in reversed(checkpoint.complete(self.checkpoints))
                    if p.name not in tried and (steps is None or p.name in steps)]
            if not left:
                break
            path = left[0]
            tried.add(path.name)
            try:
                found = checkpoint.manifest(path)
                if run_id and found is None:  # this run was written with manifests
                    raise checkpoint.Damaged(f"{path / checkpoint.MANIFEST} is missing")
                owner = (found or {}).get("owner", {}).get("run_id")
                if run_id and owner and owner != run_id:
                    raise checkpoint.Damaged(f"{path} was written by another run (id {owner}, this run's "
                                             f"is {run_id})")
                result = read(path)
            except checkpoint.Damaged as err:
                if path.exists():  # else its writer dropped it as older than the ones it keeps
                    damaged.append(str(err))
                continue
            for problem in damaged:
                warnings.warn(DamagedCheckpoint(f"skipped a damaged checkpoint: {problem}; using "
                                                f"{path.name} (env step {_step(path)})"), stacklevel=2)
            return path, result
        if damaged:
            raise UsageError(f"{self.path} has no intact checkpoint: " + "; ".join(damaged))
        raise UsageError(f"{self.path} is not a run directory with a checkpoint")

    def counters(self) -> dict:
        """The counters of the newest checkpoint whose counters verify (`meta.json`)."""
        return self.open_checkpoint(lambda p: checkpoint.read_meta(p, COUNTERS))[1]

    def compiled(self):
        """The spec the run keeps, recompiled and checked to be the one it was trained on; for a
        finetuned run, with the target as its nominal."""
        return recompile(self.spec_source(), self.info)

    def spec_source(self) -> str:
        """The text of the run's `spec.rew` (UsageError if it does not read)."""
        from rewardlang import files

        try:
            return files.read_text(self.path / "spec.rew")
        except OSError as err:
            raise UsageError(f"{self.path / 'spec.rew'}: {err.strerror or err}") from None

    def target_cond(self):
        """The conditioning of a finetuned run's target, a row or a continuous family's vector (a
        list); None for a run trained from scratch."""
        retarget = self.info.get("retarget")
        return None if retarget is None else retarget["cond"]

    def setup(self, cfg: TrainConfig | None = None) -> Setup:
        return make_setup(self.compiled(), cfg or self.config, self.target_cond())

    def load(self, setup: Setup):
        """-> (agent state, state sections, meta) of the newest intact checkpoint; `meta["checkpoint"]`
        names it."""
        template = jax.eval_shape(setup.init_agent, jax.random.key(0))  # shapes only: no init is run
        path, (agent, arrays, meta) = self.open_checkpoint(lambda p: checkpoint.load(p, template))
        if meta["initialized"]:  # leaves the checkpoint lacks keep their initial values: run init
            path, (agent, arrays, meta) = self.open_checkpoint(
                lambda p: checkpoint.load(p, setup.init_agent(jax.random.key(0))))
        return agent, sections(arrays), {**meta, "checkpoint": path.name}


def outside_source(source: Path, out: Path, what: str, flag: str = "--out") -> None:
    """A command never writes into the run it reads: UsageError if `out` is `source` or inside it
    (a file there would also be one the run does not own, which `--force` refuses to clear)."""
    source, target = Path(source).resolve(), Path(out).resolve()
    if target == source or source in target.parents:
        where = "is" if target == source else "is inside"
        raise UsageError(f"the {what} {out} {where} the run it reads ({source}); a command never writes "
                         f"into its source: pass another {flag}")


def recompile(source: str, info: dict):
    """The spec `source` compiled as a run's `info` (run.json) records it, checked against its hash;
    a finetuned run's with its target as the nominal."""
    import rewardlang

    compiled = rewardlang.compile(rewardlang.loads(source, info["spec"]), seed=info["compile_seed"])
    if compiled.hash != info["spec_hash"]:
        raise UsageError(f"the run's spec compiles to {compiled.hash[:12]}, the run was trained on "
                         f"{info['spec_hash'][:12]}")
    if "reward" in info:
        compiled = switch_nominal(compiled, info["reward"])
    return compiled


COUNTERS = ("env_steps", "agent_steps", "updates", "episodes", "last_eval")


def _step(path: Path) -> int:
    return int(path.name.removeprefix(checkpoint.PREFIX))


def _relative_files(root: Path) -> list[str]:
    """Every file and empty directory under `root`, as '/'-separated paths relative to it."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel = Path(dirpath).relative_to(root)
        out += [(rel / f).as_posix() for f in filenames]
        if not dirnames and not filenames and dirpath != str(root):
            out.append(rel.as_posix())
    return out
