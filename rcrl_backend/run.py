"""A run directory and what is fixed for a run: config, spec, checkpoints, retargeting, the `Setup`.

Layout of `RUN/`: `config.json` (the resolved `TrainConfig`), `spec.rew` (the spec's source) and
`run.json` (its name, compile seed and hash, and for a finetuned run the source run, the target
reward and its conditioning row), `checkpoints/` (see `rcrl_backend.checkpoint`), the metrics files
(see `rcrl_backend.metrics`) and `eval/`. This module writes and reads all of it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from rcrl_backend import agents, checkpoint, pixels, rcrl
from rcrl_backend.config import TrainConfig
from rcrl_backend.envs import VecEnv
from rcrl_backend.errors import UsageError

EVAL_SEED = 1_000_003  # eval episodes start from fixed seeds: every evaluation sees the same starts
RUN_FILES = ("metrics.jsonl", "train.csv", "episode.csv", "eval.csv", "config.json", "run.json", "spec.rew")
RUN_DIRS = ("checkpoints", "tb", "eval")
STATE_CAPACITY, PIXEL_CAPACITY = 1_000_000, 100_000  # default replay capacities (transitions)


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
    if binding.kind != "dmc":
        raise UsageError(f"{binding.id}: --obs pixels renders dm_control tasks; this env is {binding.kind}'s "
                         f"(train it with --obs state)")
    pixels.select_gl()
    if "pixels" not in getattr(cfg.backbone, "observations", ("state",)):
        readers = [n for n in agents.names() if "pixels" in getattr(agents.get(n), "observations", ())]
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
        episodic=binding.kind == "gym", action_repeat=repeat,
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
    return Setup(compiled, binding, resolved, family, cond, members, repeat)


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
    if cfg.family not in (None, cfg.tasks):
        raise UsageError(f"multi-task relabelling uses the tasks themselves: pass --family {cfg.tasks} "
                         f"or no --family (got --family {cfg.family})")
    if not getattr(cfg.backbone, "multitask", False):
        multi = [n for n in agents.names() if getattr(agents.get(n), "multitask", False)]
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
    if cfg.family is None:  # each transition keeps its own task: no relabelling
        agent_cfg = agent_cfg.model_copy(update={"alpha": 1.0})
        if agent_cfg.split_batch:
            agent_cfg = agent_cfg.model_copy(update={
                "batch_size": agent_cfg.nominal_batch, "nominal_batch": None, "conditioned_batch": None})
    agent_steps = math.ceil(cfg.steps / (len(rows) * repeat))
    first_update = math.ceil(agent_cfg.warmup_steps / len(rows))
    agent_cfg = agent_cfg.resolve(
        episodic=binding.kind == "gym", action_repeat=repeat,
        max_episode_steps=cfg.max_episode_steps, agent_steps=max(agent_steps - first_update + 1, 1),
    )
    cond = rcrl.Conditioning() if agent_cfg.no_condition else rcrl.Conditioning(
        "embedding", num=family.size + 1, dim=agent_cfg.embed_dim)
    resolved = cfg.model_copy(update={"agent": agent_cfg, "num_envs": len(rows)})
    if cfg.backbone.reward_statistics == "none":
        resolved = resolved.model_copy(update={"normalize_reward": False})
    members = np.asarray(family.members, np.float32)
    return Setup(compiled, binding, resolved, family, cond, members, repeat, env_tasks=rows)


def load_compiled(path: Path, seed: int):
    """A compiled spec from a .rew file (finite families drawn with `seed`) or a
    `rewardlang compile -o` artifact directory (drawn with the artifact's own seed)."""
    import rewardlang

    path = Path(path)
    if not path.exists():
        raise UsageError(f"no such file or directory: {path}")
    if path.is_dir():
        from rewardlang.compiler import load_artifact

        return load_artifact(path)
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


class RunDir:
    """One run directory: its files, its checkpoints and the `Setup` it was trained with."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    # -- creating ------------------------------------------------------------------------------

    def prepare(self, force: bool) -> None:
        """Make sure a new run may start here: empty, or cleared with `force`."""
        if self.path.exists() and not self.path.is_dir():
            raise UsageError(f"{self.path} exists and is not a directory")
        if self.path.exists() and any(self.path.iterdir()):
            if not force:
                raise UsageError(f"run directory {self.path} already exists; pass --resume to continue "
                                 f"it or --force to start over")
            self.clear()

    def clear(self) -> None:
        """Remove what a previous run wrote (only that), so that a new run starts clean."""
        for name in RUN_DIRS:
            shutil.rmtree(self.path / name, ignore_errors=True)
        for name in RUN_FILES:
            (self.path / name).unlink(missing_ok=True)

    def write(self, cfg: TrainConfig, compiled, extra: dict | None = None) -> None:
        """The run files: config, the spec's source and what recompiles it identically."""
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "spec.rew").write_text(compiled.spec.source)
        self.write_config(cfg)
        info = {"spec": compiled.spec.path, "compile_seed": compiled.seed, "spec_hash": compiled.hash,
                **(extra or {})}
        (self.path / "run.json").write_text(json.dumps(info, indent=2))

    def write_config(self, cfg: TrainConfig) -> None:
        (self.path / "config.json").write_text(cfg.model_dump_json(indent=2))

    # -- reading -------------------------------------------------------------------------------

    @property
    def config(self) -> TrainConfig:
        return TrainConfig.model_validate_json((self.path / "config.json").read_text())

    @property
    def info(self) -> dict:
        return json.loads((self.path / "run.json").read_text())

    def latest(self) -> Path | None:
        """The newest complete checkpoint, or None."""
        return checkpoint.latest(self.checkpoints)

    def require_checkpoint(self) -> Path:
        last = self.latest()
        if last is None or not (self.path / "config.json").exists():
            raise UsageError(f"{self.path} is not a run directory with a checkpoint")
        return last

    def compiled(self):
        """The spec the run keeps, recompiled and checked to be the one it was trained on; for a
        finetuned run, with the target as its nominal."""
        import rewardlang

        info = self.info
        source = (self.path / "spec.rew").read_text()
        compiled = rewardlang.compile(rewardlang.loads(source, info["spec"]), seed=info["compile_seed"])
        if compiled.hash != info["spec_hash"]:
            raise UsageError(f"the run's spec compiles to {compiled.hash[:12]}, the run was trained on "
                             f"{info['spec_hash'][:12]}")
        if "reward" in info:
            compiled = switch_nominal(compiled, info["reward"])
        return compiled

    def target_cond(self):
        """The conditioning of a finetuned run's target, a row or a continuous family's vector (a
        list); None for a run trained from scratch."""
        retarget = self.info.get("retarget")
        return None if retarget is None else retarget["cond"]

    def setup(self, cfg: TrainConfig | None = None) -> Setup:
        return make_setup(self.compiled(), cfg or self.config, self.target_cond())

    def load(self, setup: Setup, path: Path | None = None):
        """-> (agent state, state sections, meta) of checkpoint `path` (default: the newest)."""
        template = setup.init_agent(jax.random.key(0))
        agent, arrays, meta = checkpoint.load(path or self.require_checkpoint(), template)
        return agent, sections(arrays), meta
