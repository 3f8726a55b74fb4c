"""The training run's configuration: the loop's own settings around the backbone's config.

`agent.name` names the backbone (`simbav2`, ...); the rest of `agent` is that backbone's config,
validated by its own model from the registry. Presets belong to a backbone and set both parts at
once (SimbaV2's `simbav2`: the paper's values; `cpu-small`: minutes on 2 CPU cores). `--config FILE`
(JSON or YAML) overrides fields of the preset; nested `agent:` keys override agent fields.
Command-line options override both. Step counts are env steps unless a name says otherwise
(`agent.warmup_steps`: transitions collected before the first update). `obs: pixels` (dm_control
specs) makes the agent see stacks of rendered frames (`rcrl_backend.envs.pixels`) instead of the env's
state vector.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, SerializeAsAny, field_validator

from rcrl_backend import agents

DEFAULT_AGENT = "simbav2"
MAX_SEED = 2**32 - 1  # what NumPy, gymnasium and dm_control take as a seed
MAX_ENVS = 4096  # envs stepped side by side (each a simulator of its own, stepped in this process)


class TrainConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    agent: SerializeAsAny[agents.AgentConfig] = Field(
        default_factory=lambda: agents.get(DEFAULT_AGENT).config())
    family: str | None = Field(None, description="conditioning family; None = baseline (alpha forced to 1)")
    explore_family: bool = Field(False, description="act under a family member sampled per episode")
    tasks: str | None = Field(None, description="multi-task: one env per row 1.. of this finite family, "
                              "each acting under its own row")
    steps: int = Field(1_000_000, gt=0, description="total env steps")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="what the env seeds, the networks' and the "
                      "replay's draws and a `size=N` family's members derive from")
    num_envs: int = Field(1, gt=0, le=MAX_ENVS)
    action_repeat: int | None = Field(None, gt=0, description="None = the env's default (dmc 2, gym 1)")
    max_episode_steps: int = Field(1000, gt=0, description="env steps per episode at most")
    buffer_capacity: int | None = Field(None, gt=0, description="transitions; None = 1e6, or 100k for "
                                        "pixels (about 2.2 GB of 84 x 84 frames, see rcrl_backend.replay.frames)")
    obs: Literal["state", "pixels"] = Field("state", description="what the agent sees: the env's state "
                                            "vector, or stacks of rendered RGB frames (dm_control)")
    pixels_size: int = Field(84, ge=8, description="pixels: frame height and width")
    pixels_camera: int | None = Field(None, ge=0, description="pixels: camera id; None = DrQ-v2's choice "
                                      "(0; quadruped 2)")
    frame_stack: int = Field(3, ge=1, description="pixels: frames per observation")
    normalize_obs: bool = Field(True, description="running mean/std of state observations (pixels: off)")
    normalize_reward: bool = True
    eval_every: int = Field(50_000, gt=0)
    eval_episodes: int = Field(10, gt=0)
    eval_at_start: bool = Field(False, description="also evaluate the untrained policy (a curve's first point)")
    log_every: int = Field(5_000, gt=0)
    checkpoint_every: int = Field(50_000, gt=0)
    keep_checkpoints: int = Field(2, gt=0)

    @field_validator("agent", mode="before")
    @classmethod
    def _backbone_config(cls, value):
        """A mapping is validated by the config model of the backbone it names."""
        if isinstance(value, agents.AgentConfig):
            return value
        if not isinstance(value, dict):
            raise ValueError("agent: expected a mapping of agent fields")
        name = value.get("name", DEFAULT_AGENT)
        try:
            backbone = agents.get(name)
        except KeyError as err:
            raise ValueError(err.args[0]) from None
        return backbone.config(**{**value, "name": name})

    @property
    def backbone(self) -> agents.Agent:
        return agents.get(self.agent.name)


def merge(base: dict, over: dict) -> dict:
    """Nested override: mappings merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in over.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def read_file(path: Path) -> dict:
    """A JSON or YAML mapping of overrides (ValueError with the reason otherwise; OSError for a
    file that cannot be read: see `rewardlang.files`)."""
    from rewardlang import files

    if Path(path).suffix in (".yaml", ".yml"):
        try:
            data = files.yaml_data(path)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None
    else:
        try:
            data = json.loads(files.read_text(path))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of config fields")
    return data


def presets(agent: str) -> dict[str, dict]:
    """The backbone's presets, its default first (KeyError: unknown agent)."""
    return agents.get(agent).presets


def build(agent: str = DEFAULT_AGENT, preset: str | None = None, overrides: dict | None = None) -> TrainConfig:
    """Backbone + preset + overrides -> a validated config (KeyError: unknown agent or preset;
    pydantic ValidationError: a bad value). `preset=None` is the backbone's default."""
    table = presets(agent)
    base = table[preset if preset is not None else next(iter(table))]
    return TrainConfig(**merge(merge(base, {"agent": {"name": agent}}), overrides or {}))
