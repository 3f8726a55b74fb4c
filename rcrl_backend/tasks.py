"""Multi-task training from one spec, and auxiliary reward conditioning (ARC), over a finite family.

Rows of a finite family (row 0 the nominal) are the tasks. Multi-task training (`--tasks F`) runs one
env per row 1.. of F, each acting under its own row; every transition keeps the row it was collected
under (`task`), and an update batch takes equally many transitions of every task. ARC (paper 3.1,
appendix D.2; `--family F`) relabels transitions with the other rows' rewards, recomputed exactly
from the stored values of every repeated env step: in a split batch the first part keeps each
transition's own task, the rest gets a row drawn uniformly among the other distinct rewards. On a
single task the own task is the nominal (row 0) and the other rows are auxiliary rewards.

Rows whose rewards are identical on the collected data (walker's nominal `walk` and the set's
`walk`; HumanoidBench's tasks that differ only in their scene) are merged: `merge_identical` maps
every row to one representative, the one an env acts under when the group has one. Relabelling
draws among representatives only and conditions on them, so merged rows share one embedding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def merge_identical(rewards: np.ndarray, acting_rows) -> np.ndarray:
    """rewards (M, N): every row's reward on N collected transitions -> (M,) int32 representative
    of each row: rows with bitwise-equal rewards share one, the lowest acting row of the group if
    it has one, else its lowest row."""
    rewards = np.asarray(rewards)
    acting = set(int(r) for r in np.ravel(acting_rows))
    rep = np.arange(len(rewards), dtype=np.int32)
    _, group = np.unique(rewards, axis=0, return_inverse=True)
    group = np.ravel(group)
    for g in np.unique(group):
        rows = np.flatnonzero(group == g)
        preferred = [r for r in rows if r in acting]
        rep[rows] = min(preferred) if preferred else rows.min()
    return rep


def merged_pairs(rep: np.ndarray, labels: list[str]) -> list[str]:
    """What `merge_identical` merged, readably: ["nominal = walk", ...]."""
    return [f"{labels[i]} = {labels[r]}" for i, r in enumerate(rep) if r != i]


def identity(size: int) -> np.ndarray:
    """The representatives before anything is merged: every row its own."""
    return np.arange(size, dtype=np.int32)


def draw_other(key, rep, own_row):
    """(B,) rows drawn uniformly among the representatives among rows 1.. other than each own row
    (the own row where there is none). O(B + M log M): one sorted list of the representatives, and
    one uniform position in it per transition that skips the own row, instead of a (B, M) draw."""
    index = jnp.arange(rep.shape[0])
    candidate = (rep == index) & (index > 0)
    order = jnp.sort(jnp.where(candidate, index, rep.shape[0]))  # the representatives first, ascending
    own_in = candidate[own_row]
    count = candidate.sum() - own_in
    j = jax.random.randint(key, own_row.shape, 0, jnp.maximum(count, 1))
    j = j + (own_in & (j >= jnp.searchsorted(order, own_row)))  # step over the own row
    return jnp.where(count > 0, order[j], own_row)

