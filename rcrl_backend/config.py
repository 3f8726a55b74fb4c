"""The training run's configuration: the loop's own settings around the agent's `AgentConfig`.

Presets name both parts at once (`simbav2`: the paper's values; `cpu-small`: minutes on 2 CPU
cores). `--config FILE` (JSON or YAML) overrides fields of the preset; nested `agent:` keys override
agent fields. Command-line options override both. Step counts are env steps unless a name says
otherwise (`agent.warmup_steps` is SimbaV2's: transitions collected before the first update).
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from rcrl_backend.agents.config import PRESETS as AGENT_PRESETS
from rcrl_backend.agents.config import AgentConfig


class TrainConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    agent: AgentConfig = Field(default_factory=AgentConfig)
    family: str | None = Field(None, description="conditioning family; None = baseline (alpha forced to 1)")
    explore_family: bool = Field(False, description="act under a family member sampled per episode")
    steps: int = Field(1_000_000, gt=0, description="total env steps")
    seed: int = 0
    num_envs: int = Field(1, gt=0)
    action_repeat: int | None = Field(None, gt=0, description="None = the env's default (dmc 2, gym 1)")
    max_episode_steps: int = Field(1000, gt=0, description="env steps per episode at most")
    buffer_capacity: int = Field(1_000_000, gt=0)
    normalize_obs: bool = True
    normalize_reward: bool = True
    eval_every: int = Field(50_000, gt=0)
    eval_episodes: int = Field(10, gt=0)
    log_every: int = Field(5_000, gt=0)
    checkpoint_every: int = Field(50_000, gt=0)
    keep_checkpoints: int = Field(2, gt=0)


PRESETS: dict[str, dict] = {
    "simbav2": {"agent": AGENT_PRESETS["simbav2"]},
    "cpu-small": {
        "agent": AGENT_PRESETS["cpu-small"],
        "eval_every": 10_000,
        "log_every": 1_000,
        "checkpoint_every": 10_000,
        "buffer_capacity": 200_000,
    },
}


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def read_file(path: Path) -> dict:
    """A JSON or YAML mapping of overrides (ValueError with the reason otherwise)."""
    text = Path(path).read_text()
    if Path(path).suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise ValueError(f"{path}: {err}") from None
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of config fields")
    return data


def build(preset: str, overrides: dict | None = None) -> TrainConfig:
    """Preset + overrides -> a validated config (KeyError: unknown preset; pydantic ValidationError)."""
    return TrainConfig(**_merge(PRESETS[preset], overrides or {}))
