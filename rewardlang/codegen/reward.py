"""Source text of `reward(psi, stored)`: select the declaration's branch, evaluate it.

Branch i is the reward with selector value i; selection uses `where`, never a one-hot product,
so an inf or nan in an unselected branch cannot leak (inf * 0 is nan).
"""

from __future__ import annotations

import math

from rewardlang.codegen.emit import Emitter, function
from rewardlang.codegen.lower import Shapes
from rewardlang.codegen.nodes import meta, tag


def stored_leaf(offset: int, shape: tuple, single: bool = False) -> str:
    size = math.prod(shape)
    lead = "" if single else "..., "
    if not shape:
        return f"stored[{lead}{offset}]"
    view = f"stored[{lead}{offset}:{offset + size}]"
    return view if len(shape) == 1 else f"{view}.reshape(stored.shape[:-1] + {shape!r})"


def reward_source(branches: list[tuple[int, tuple]], selector: int,
                  slots: list[tuple[int, tuple]], signal_shape, dtype: str, finish: str,
                  single: bool = False) -> str:
    """`branches` pairs a selector value with the lowered reward over psi/stored leaves; a psi
    whose selector matches no pair gets the last branch. `single`: psi (p,) and stored (k,) only,
    indexed to scalars."""
    shapes = Shapes(signal_shape, lambda i: slots[i][1])
    loaded: dict[tuple, str] = {}
    prologue = [f"psi = xp.asarray(psi, dtype={dtype})", f"stored = xp.asarray(stored, dtype={dtype})"]

    def leaf(node: tuple) -> str:
        if node not in loaded:
            slot, psi = meta(node), tag(node) == "psi"
            name = f"{'p' if psi else 't'}{slot}"
            src = f"psi[{'' if single else '..., '}{slot}]" if psi else stored_leaf(*slots[slot], single)
            prologue.append(f"{name} = {src}")
            loaded[node] = name
        return loaded[node]

    body = Emitter(shapes, leaf)
    values = [(i, body.value(b)) for i, b in branches]
    out = values[-1][1]
    if len(values) > 1:
        sel = leaf(("psi", selector))
        for i, value in reversed(values[:-1]):
            out = f"sx.where({sel} == {float(i)!r}, {value}, {out})"
    shape = "()" if single else "xp.broadcast_shapes(psi.shape[:-1], stored.shape[:-1])"
    epilogue = [f"r = {out}", f"return {finish}(r, {shape})"]
    return function("reward", "psi, stored", prologue, body, epilogue)
