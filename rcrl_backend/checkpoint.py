"""Atomic checkpoints of a whole training run: agent (with optimizer), normalizers, replay, RNG, step.

Layout of `RUN/checkpoints/`:

    step_000010000/          one complete checkpoint (never modified once it exists)
        agent.npz            the agent-state pytree's leaves, in `jax.tree.leaves` order
        state.npz            every other array: replay (filled part), normalizers, RNG keys
        meta.json            step counters, NumPy RNG state, the agent tree's structure
    latest                   name of the newest complete checkpoint

A checkpoint is written into a temporary directory and renamed into place, and `latest` is replaced
atomically afterwards, so a run killed at any instant (SIGKILL included) leaves the previous
checkpoint intact; the newest `keep` checkpoints are kept. Restoring needs a template agent state of
the same structure (a fresh `init_agent` from the same config): leaves are checked against it.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import jax
import numpy as np

PREFIX = "step_"


def _to_numpy(leaf) -> np.ndarray:
    if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
        return np.asarray(jax.random.key_data(leaf))
    return np.asarray(leaf)


def save(root: Path, step: int, agent_state, arrays: dict[str, np.ndarray], meta: dict,
         keep: int = 2) -> Path:
    """Write checkpoint `step` under `root` atomically; drop all but the newest `keep`."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"{PREFIX}{step:012d}"
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=root))
    try:
        leaves, treedef = jax.tree.flatten(agent_state)
        np.savez(tmp / "agent.npz", **{f"leaf_{i:05d}": _to_numpy(x) for i, x in enumerate(leaves)})
        np.savez(tmp / "state.npz", **arrays)
        (tmp / "meta.json").write_text(json.dumps({**meta, "step": step, "agent_tree": str(treedef)}))
        if final.exists():  # a re-save of the same step (e.g. on Ctrl-C right after a periodic save)
            shutil.rmtree(final)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    pointer = root / ".latest.tmp"
    pointer.write_text(final.name)
    os.replace(pointer, root / "latest")
    for old in complete(root)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def complete(root: Path) -> list[Path]:
    """Complete checkpoints, oldest first (temporary directories never match the prefix)."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith(PREFIX)
                  and (p / "meta.json").exists())


def latest(root: Path) -> Path | None:
    """The newest complete checkpoint, or None."""
    found = complete(root)
    return found[-1] if found else None


def load(path: Path, agent_template):
    """-> (agent_state, arrays, meta). Raises ValueError if the agent tree does not match."""
    path = Path(path)
    meta = json.loads((path / "meta.json").read_text())
    leaves, treedef = jax.tree.flatten(agent_template)
    with np.load(path / "agent.npz") as saved:
        if len(saved.files) != len(leaves):
            raise ValueError(f"checkpoint {path} holds {len(saved.files)} agent arrays, "
                             f"this configuration needs {len(leaves)}")
        restored = []
        for i, like in enumerate(leaves):
            value = saved[f"leaf_{i:05d}"]
            like_np = _to_numpy(like)
            if value.shape != like_np.shape or value.dtype != like_np.dtype:
                raise ValueError(f"checkpoint {path}: agent array {i} is {value.dtype}{value.shape}, "
                                 f"this configuration needs {like_np.dtype}{like_np.shape}")
            if isinstance(like, jax.Array) and jax.dtypes.issubdtype(like.dtype, jax.dtypes.prng_key):
                restored.append(jax.random.wrap_key_data(value, impl=jax.random.key_impl(like)))
            elif isinstance(like, jax.Array):
                restored.append(jax.numpy.asarray(value))
            elif isinstance(like, (bool, int, float)):
                restored.append(type(like)(value))
            else:
                restored.append(value)
    with np.load(path / "state.npz") as saved:
        arrays = {name: saved[name] for name in saved.files}
    return jax.tree.unflatten(treedef, restored), arrays, meta
