"""What a backbone provides, and the registry the rest of the backend reads.

A backbone is one package under `agents/` that registers one object once (`@register("simbav2")`,
like dm_control's `@SUITE.add`). Everything else (collection with stored values, replay,
relabelling, reward normalization, the loop, checkpoints, evaluation) is shared and reads only this
protocol, so nothing outside `agents/` names a specific backbone.

The agent state is a pytree (a `flax.struct.dataclass`) that carries the config it was built with
as a static `cfg` field: checkpoints save it leaf by leaf under its key paths; `update` is pure,
and the loop jits it behind the relabelling (`rcrl_backend.relabel`). The shared loop reads the
fields of `AgentConfig`; a backbone's config subclasses it with its own hyperparameters and a
`name` literal, which is how a saved `config.json` finds its backbone again.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


@dataclass(frozen=True)
class Spaces:
    """The env's observation and action spaces as the agent sees them (actions in [-1, 1])."""

    obs_shape: tuple[int, ...]
    action_dim: int

    @property
    def obs_dim(self) -> int:
        size = 1
        for n in self.obs_shape:
            size *= n
        return size


@dataclass(frozen=True)
class BatchLayout:
    """How many transitions one update samples, and which of them keep the nominal reward: the
    first `nominal` rows always, each later row with probability `alpha` (the others are
    relabelled, `rcrl_backend.relabel`). A split batch is (n + c, n, 0); a mixed one (B, 0, alpha);
    no relabelling (B, B, 1), where a split batch keeps its nominal part alone, so the baseline of
    a 256 + 256 run trains on the backbone's own batch of 256."""

    size: int
    nominal: int
    alpha: float

    @property
    def relabels(self) -> bool:
        """Whether any row can take another reward than the nominal."""
        return self.nominal < self.size and self.alpha < 1.0


class AgentConfig(BaseModel):
    """The hyperparameters the shared loop reads; frozen so it can be a static jit argument.

    Batch layout (`layout`): with `nominal_batch`/`conditioned_batch` an update batch is a fixed
    nominal part followed by a conditioned part, otherwise `batch_size` transitions each nominal
    with probability `alpha`.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    batch_size: int = 256
    utd: int | None = Field(None, ge=1, description="updates per agent step; None = the action "
                            "repeat (resolve)")
    warmup_steps: int = Field(5000, description="transitions collected before the first update")
    discount: float | None = Field(None, description="None = the backbone's default (resolve)")
    g_max: float = Field(5.0, description="bound on normalized returns kept by reward normalization")
    nstep: int = Field(1, ge=1, description="agent steps per return (n-step TD targets)")

    alpha: float = Field(0.5, ge=0.0, le=1.0, description="nominal probability per transition")
    nominal_batch: int | None = None
    conditioned_batch: int | None = None
    embed_dim: int = Field(32, description="embedding width of a finite family's rows")
    no_condition: bool = False

    @model_validator(mode="after")
    def _split_is_complete(self):
        if (self.nominal_batch is None) != (self.conditioned_batch is None):
            raise ValueError("nominal_batch and conditioned_batch are set together")
        return self

    @property
    def split_batch(self) -> bool:
        """True when the update batch is a fixed nominal part followed by a conditioned part."""
        return self.nominal_batch is not None

    @property
    def layout(self) -> "BatchLayout":
        """The update batch these fields describe (the one place they are read)."""
        if self.split_batch:
            if self.alpha == 1.0:  # no relabelling: the nominal part alone is the backbone's own batch
                return BatchLayout(self.nominal_batch, self.nominal_batch, 1.0)
            return BatchLayout(self.nominal_batch + self.conditioned_batch, self.nominal_batch, 0.0)
        return BatchLayout(self.batch_size, self.batch_size if self.alpha == 1.0 else 0, self.alpha)

    @property
    def resolved(self) -> bool:
        return None not in (self.utd, self.discount)

    def resolve(self, *, episodic: bool, action_repeat: int, max_episode_steps: int,
                agent_steps: int) -> "AgentConfig":
        """Fill the run-dependent values the user left unset (here one update per agent step and
        discount 0.99; backbones refine it); `agent_steps` counts the agent steps that update."""
        fill = lambda value, default: default if value is None else value  # noqa: E731
        return self.model_copy(update={"utd": fill(self.utd, 1), "discount": fill(self.discount, 0.99)})

    def rescheduled(self) -> "AgentConfig":
        """The config for a new run of another length (finetuning): schedules that were resolved
        from the old run's length are cleared, so `resolve` fills them again."""
        return self


class Agent:
    """One backbone: a backbone's class subclasses this and registers (`@register("name")`).

    Required: `config` (its `AgentConfig` subclass), `presets` (a name -> overrides of the whole
    `TrainConfig`, agent fields under "agent"; the first is the default), `reward_statistics` (which
    reward scales the loop keeps: one per member of a finite family, "per_member"; the nominal's
    only, "nominal"; or none, "none": rewards used as they are), and `init`, `act`, `update`.

    Optional, declared here with their defaults (the loop reads them, and probes for nothing):
    `observations` says what the backbone reads (one that lists "pixels" gets (H, W, 3 S) uint8
    frame stacks with `--obs pixels`); `multitask = True` says it trains several tasks at once
    (`--tasks`): a finite family's rows are then its tasks, relabelled by ARC (each transition keeps
    the row it was collected under or takes another distinct one, `rcrl_backend.relabel`);
    `reward_normalizer(setup)` returns its own
    reward statistics (a `normalize.RewardStatistics`), None for the loop's `RewardNormalizer`;
    `transfer` (finetuning) carries the learned weights over, and `acting` keeps what acting reads,
    as their defaults say.
    """

    name: ClassVar[str]
    config: ClassVar[type[AgentConfig]]
    presets: ClassVar[dict[str, dict]]
    reward_statistics: ClassVar[Literal["per_member", "nominal", "none"]]
    observations: ClassVar[tuple[str, ...]] = ("state",)
    multitask: ClassVar[bool] = False

    def init(self, key, spaces: Spaces, cond, cfg: AgentConfig) -> Any:
        """The initial state pytree; `cond` is the `rcrl.Conditioning` of the run."""
        raise NotImplementedError

    def act(self, state, obs, cond, key, deterministic: bool = False):
        """Actions in [-1, 1] for normalized observations (..., obs_dim); `cond` broadcasts."""
        raise NotImplementedError

    def update(self, state, batch, reward_scale, key) -> tuple[Any, dict]:
        """One update on a plain batch, pure (the loop jits it after `rcrl_backend.relabel`):
        `batch` a `relabel.Transitions` (obs, action, reward, discount, next_obs, cond, scale_row),
        its rewards recomputed from the stored values and not yet divided by their statistic;
        `reward_scale` (M,) the statistics' divisors, row `scale_row` each transition's. ->
        (state, metrics), metrics a flat dict of scalars."""
        raise NotImplementedError

    def transfer(self, fresh, trained) -> Any:
        """Finetuning: `fresh` with the learned weights of `trained`, its optimizers (and
        temperature) left fresh. The default carries the `actor`, `critic` (with its embedding
        table and, for DrQ-v2, its encoder) and `target_critic` fields over."""
        return fresh.replace(actor=trained.actor, critic=trained.critic, target_critic=trained.target_critic)

    def acting(self, state) -> Any:
        """The part of `state` that `act` reads, every other array field dropped (None): what a
        deployed policy keeps (`rcrl_backend.deploy`). The default keeps `actor`, `step` and the
        critic's embedding table and encoder; override it if `act` reads anything else."""
        kept = {}
        for f in dataclasses.fields(state):
            if not f.metadata.get("pytree_node", True) or f.name in ("actor", "step"):
                continue
            value = getattr(state, f.name)
            kept[f.name] = {k: value[k] for k in ("embed", "encoder") if k in value} if f.name == "critic" else None
        return state.replace(**kept)

    def exported(self, state) -> Any:
        """The acting state as an exported graph (ONNX) traces it: for a batch of symbolic size and
        with no device-specific code path. The default is `state` itself."""
        return state

    def reward_normalizer(self, setup):
        """The backbone's own reward statistics for the run `setup`; None: the loop's default."""
        return None


_REGISTRY: dict[str, Agent] = {}


def register(name: str) -> Callable[[type], type]:
    """Class decorator: register one instance of the class (an `Agent`) as backbone `name`."""

    def add(cls: type) -> type:
        if name in _REGISTRY:
            raise ValueError(f"backbone '{name}' is registered twice")
        if not issubclass(cls, Agent):
            raise TypeError(f"backbone '{name}': {cls.__name__} does not subclass agents.Agent")
        cls.name = name
        _REGISTRY[name] = cls()
        return cls

    return add


def get(name: str) -> Agent:
    """The registered backbone `name` (KeyError names the known ones)."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown agent '{name}' (agents: {', '.join(_REGISTRY)})") from None


def names() -> list[str]:
    return list(_REGISTRY)
