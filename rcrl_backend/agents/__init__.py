"""Backbones behind one protocol (`protocol`), each registered once by its own module."""

from rcrl_backend.agents.protocol import Agent, AgentConfig, Spaces, get, names, register
from rcrl_backend.agents import simbav2  # noqa: F401  (registers "simbav2")
from rcrl_backend.agents import brc  # noqa: F401, E402  (registers "brc")
from rcrl_backend.agents import drqv2  # noqa: F401, E402  (registers "drqv2")
from rcrl_backend.agents import sac  # noqa: F401, E402  (registers "sac")

__all__ = ["Agent", "AgentConfig", "Spaces", "get", "names", "register"]
