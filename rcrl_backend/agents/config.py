"""Agent hyperparameters with named presets.

`simbav2` is SimbaV2's published configuration (its repository's `configs/agent/simbaV2.yaml`,
`configs/online_rl.yaml` and `configs/buffer/numpy_uniform.yaml`) plus the RCRL values of the paper's
"SimbaV2+RCRL" table. Three values depend on the run and are filled by `resolve`: clipped double-Q
(only for episodic envs), the discount (the episode-length heuristic) and the learning-rate decay
horizon (the run's total number of updates).
"""

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


def heuristic_discount(effective_episode_length: float) -> float:
    """SimbaV2's discount heuristic (from TD-MPC2); length = max episode steps / action repeat."""
    horizon = effective_episode_length / 5.0
    return max(min((horizon - 1.0) / horizon, 0.995), 0.95)


class AgentConfig(BaseModel):
    """Everything the agent needs; frozen so it can be a static argument of jitted functions."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    actor_width: int = 128
    actor_blocks: int = 1
    critic_width: int = 512
    critic_blocks: int = 2
    c_shift: float = 3.0
    num_atoms: int = 101
    v_min: float = -5.0
    v_max: float = 5.0
    log_std_min: float = -10.0
    log_std_max: float = 2.0

    lr_init: float = 1e-4
    lr_end: float = 5e-5
    lr_decay_steps: int | None = Field(None, description="total updates of the run (resolve)")
    tau: float = 0.005
    temp_init: float = 0.01
    target_entropy_coef: float = -0.5
    num_critics: Literal[1, 2] | None = Field(None, description="2 = clipped double-Q (resolve)")
    discount: float | None = Field(None, description="None = heuristic (resolve)")

    batch_size: int = 256
    utd: int | None = Field(None, ge=1, description="updates per agent step; None = the action "
                            "repeat, as SimbaV2 does (2 on dmc, 1 on gym) (resolve)")
    warmup_steps: int = 5000
    g_max: float = 5.0

    alpha: float = Field(0.5, ge=0.0, le=1.0, description="nominal probability per transition")
    nominal_batch: int | None = None
    conditioned_batch: int | None = None
    embed_dim: int = 32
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
    def update_batch_size(self) -> int:
        """How many transitions the loop samples per update."""
        if self.split_batch:
            return self.nominal_batch + self.conditioned_batch
        return self.batch_size

    @property
    def resolved(self) -> bool:
        return None not in (self.lr_decay_steps, self.num_critics, self.discount, self.utd)

    def resolve(
        self, *, episodic: bool, action_repeat: int, max_episode_steps: int, agent_steps: int
    ) -> "AgentConfig":
        """Fill the run-dependent values the user left unset; `agent_steps` counts the agent steps
        that run updates (the learning rate decays over all their updates)."""
        fill = lambda value, default: default if value is None else value
        utd = fill(self.utd, action_repeat)
        return self.model_copy(
            update={
                "utd": utd,
                "num_critics": fill(self.num_critics, 2 if episodic else 1),
                "discount": fill(self.discount, heuristic_discount(max_episode_steps / action_repeat)),
                "lr_decay_steps": fill(self.lr_decay_steps, max(int(agent_steps * utd), 1)),
            }
        )


PRESETS: dict[str, dict] = {
    "simbav2": {},
    "cpu-small": {"critic_width": 256, "critic_blocks": 1, "batch_size": 128, "warmup_steps": 1000},
    "simbav2-rcrl-split": {"nominal_batch": 256, "conditioned_batch": 256},
}


def preset(name: str, **overrides) -> AgentConfig:
    """A named preset with optional field overrides; unknown names raise KeyError."""
    return AgentConfig(**{**PRESETS[name], **overrides})
