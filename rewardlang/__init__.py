"""rewardlang: a declarative language for composite RL rewards, compiled to exact vectorized JAX.

    spec = rewardlang.load("specs/dmc/hopper_hop.rew")   # parse + static checks -> Spec
    compiled = rewardlang.compile(spec)                    # -> CompiledSpec (pure data + functions)
"""

from rewardlang.diagnostics import SpecError
from rewardlang.loader import load, loads
from rewardlang.parser import parse_reward_instance

__all__ = ["load", "loads", "compile", "parse_reward_instance", "SpecError"]


def __getattr__(name: str):
    """`compile` is imported on first use: it pulls in JAX, which `rewardlang check` never needs."""
    if name == "compile":
        from rewardlang.compiler import compile

        return compile
    raise AttributeError(f"module 'rewardlang' has no attribute {name!r}")
