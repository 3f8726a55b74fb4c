"""Applying a critic ensemble member by member or vmapped, chosen by device.

Members are stored as a list of parameter trees whatever the mode, so initialization (one member
at a time, outside any vmap: see the XLA CPU hang in the project notes), optimizer state and
checkpoints do not depend on it, and a run started on a GPU resumes on a CPU. `vmap` stacks the
members inside the jitted update and applies the network once over the stacked axis (one batched
matmul per layer, what a GPU wants); `loop` applies them one after the other, which XLA on CPU
runs faster (benchmarks/README.md, "Critic ensemble"). `auto` is `loop` on the CPU backend and
`vmap` on any other.
"""

from typing import Literal

import jax
import jax.numpy as jnp

Mode = Literal["auto", "vmap", "loop"]


def resolve(mode: Mode) -> Literal["vmap", "loop"]:
    """The mode `auto` stands for on the default backend (`jax.default_backend()`)."""
    if mode != "auto":
        return mode
    return "loop" if jax.default_backend() == "cpu" else "vmap"


def apply(net, members: list, *inputs, mode: Mode) -> jax.Array:
    """Every member's output on the same inputs, stacked: (E, ...)."""
    if resolve(mode) == "loop":
        return jnp.stack([net.apply({"params": p}, *inputs) for p in members])
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *members)
    return jax.vmap(lambda p: net.apply({"params": p}, *inputs))(stacked)
