"""rewardlang: a declarative language for composite RL rewards, compiled to exact vectorized JAX.

    spec = rewardlang.load("specs/dmc/hopper_hop.rew")   # parse + static checks -> Spec
    compiled = rewardlang.compile(spec)                    # -> CompiledSpec (pure data + functions)
"""

from rewardlang.loader import load, loads
from rewardlang.compiler import compile

__all__ = ["load", "loads", "compile"]
