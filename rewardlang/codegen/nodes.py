"""The named fields of a lowered node (`rewardlang.codegen.lower`): a tuple `(tag, meta,
*children)` that every reader takes apart through these functions, never by position, so the
layout is written down once. Its own module, below the built-ins that emit code from nodes."""

from __future__ import annotations

LEAVES = ("num", "str", "sig", "psi", "stored")


def tag(node: tuple) -> str:
    """What the node is: one of LEAVES, or "call", "bin", "neg", "tuple", "vec", "index", "slice"."""
    return node[0]


def meta(node: tuple):
    """A leaf's value (number, string, signal name, slot), or an inner node's operator, index,
    slice bounds or call signature."""
    return node[1]


def children(node: tuple) -> tuple:
    return () if node[0] in LEAVES else node[2:]


def left(node: tuple) -> tuple:
    """A "bin" node's left operand."""
    return node[2]


def right(node: tuple) -> tuple:
    """A "bin" node's right operand."""
    return node[3]


def operand(node: tuple) -> tuple:
    """The one child of a "neg", "index" or "slice" node."""
    return node[2]


def rebuild(node: tuple, kids) -> tuple:
    return node if node[0] in LEAVES else (tag(node), meta(node), *kids)
