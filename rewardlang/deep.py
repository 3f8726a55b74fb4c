"""Deep trees without a stack overflow: the tree-walking stages run on a thread with a big stack.

A spec's trees are as deep as its longest chain: `a + b + ...` with 5000 operands is 5000 levels of
`BinOp`, and inlining a chain of terms (each using the one before) into lowered tuples is as deep
as the chain is long. The checker, the IR, the analysis and the code generator are plain recursive
walks over those trees, and so are the `__eq__`/`__hash__` of frozen dataclasses and tuples. Rather
than bound every walk by Python's default limit of 1000 frames, `loads`, `load`, `compile` and
`load_artifact` run through `run` here: on a worker thread whose stack is `STACK_BYTES` (reserved
address space; only the pages a deep tree touches are used), with the recursion limit raised to
`RECURSION_LIMIT` for as long as any such call runs, then restored. The limit is far below what
the stack can hold, so an even deeper tree ends in a `RecursionError` (a diagnostic for the
caller), never in a crash. Nested calls (`compile` inside `load_artifact`) run inline.
"""

from __future__ import annotations

import sys
import threading
from typing import Callable, TypeVar

T = TypeVar("T")

STACK_BYTES = 1 << 30
RECURSION_LIMIT = 200_000

_state = threading.local()
_lock = threading.Lock()
_active = 0
_saved_limit = 0


def run(fn: Callable[..., T], *args, **kwargs) -> T:
    """`fn(*args, **kwargs)` with room for deep recursion; its result or its exception."""
    if getattr(_state, "deep", False):
        return fn(*args, **kwargs)
    outcome: dict = {}

    def work():
        _state.deep = True
        try:
            outcome["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # handed to the caller's thread below
            outcome["error"] = exc

    worker = threading.Thread(target=work, name="rewardlang-deep", daemon=True)
    with _lock:  # the stack size applies to threads started while it is set
        previous = threading.stack_size(STACK_BYTES)
        try:
            _raise_limit()
            worker.start()
        except RuntimeError:  # no room for such a stack: run on the caller's, as it is
            _restore_limit()
            worker = None
        finally:
            threading.stack_size(previous)
    if worker is None:
        return fn(*args, **kwargs)
    try:
        worker.join()
    finally:
        with _lock:
            _restore_limit()
    if "error" in outcome:
        raise outcome.pop("error")
    return outcome["value"]


def _raise_limit() -> None:
    """Called with `_lock` held."""
    global _active, _saved_limit
    if _active == 0:
        _saved_limit = sys.getrecursionlimit()
        sys.setrecursionlimit(max(_saved_limit, RECURSION_LIMIT))
    _active += 1


def _restore_limit() -> None:
    """Called with `_lock` held."""
    global _active
    _active -= 1
    if _active == 0:
        sys.setrecursionlimit(_saved_limit)
