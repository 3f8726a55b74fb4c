"""Atomic checkpoints of a whole training run: agent (with optimizer), normalizers, replay, RNG, step.

Layout of `RUN/checkpoints/`:

    step_000010000/          one complete checkpoint (never modified once it exists)
        agent.npz            the agent-state pytree, one array per leaf named by its key path
                             (`actor/Trunk_0/.../hyper_kernel`, `critic_opt/0/mu/...`)
        state.npz            every other array: replay (filled part), normalizers, RNG keys
        meta.json            step counters, NumPy RNG state
        manifest.json        written last: each file's size and SHA-256, and who wrote it (`owner`)
    latest                   name of the newest complete checkpoint

A checkpoint is written into a temporary directory and renamed into place, and `latest` is replaced
atomically afterwards, so a run killed at any instant (SIGKILL included) leaves the previous
checkpoint intact; the newest `keep` checkpoints are kept. Restoring needs a template agent state
(a fresh `init` from the same config): each of its leaves is read by name and checked against it.
A leaf the checkpoint lacks (a field added to the agent's state since it was written) keeps the
template's initial value; an array the template has no place for is an error.

Whatever else happens to a checkpoint after it was written (a disk that lost blocks, a file cut
short by a copy, a checkpoint of another run copied in) is found by `verify` against its manifest
or by `load`, and raised as `Damaged`, so that a reader can fall back to an older checkpoint
(`RunDir.open_checkpoint`). Checkpoints written before manifests existed are read unverified.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

import jax
import numpy as np

PREFIX = "step_"
MANIFEST = "manifest.json"
COUNTS = ("step", "env_steps", "agent_steps", "updates", "episodes")  # meta.json's nonnegative integers
FILES = ("agent.npz", "state.npz", "meta.json")


class Damaged(ValueError):
    """A checkpoint that cannot be used as it is on disk; the message names the file and the fault."""


def _is_key(leaf) -> bool:
    return isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key)


def _to_numpy(leaf) -> np.ndarray:
    return np.asarray(jax.random.key_data(leaf)) if _is_key(leaf) else np.asarray(leaf)


def named_leaves(tree) -> tuple[list[str], list, object]:
    """(names, leaves, treedef): names are the leaves' key paths, '/'-separated."""
    with_path, treedef = jax.tree_util.tree_flatten_with_path(tree)
    names = [jax.tree_util.keystr(path, simple=True, separator="/") for path, _ in with_path]
    return names, [leaf for _, leaf in with_path], treedef


def save(root: Path, step: int, agent_state, arrays: dict[str, np.ndarray], meta: dict,
         keep: int = 2, owner: dict | None = None) -> Path:
    """Write checkpoint `step` under `root` atomically; drop all but the newest `keep`. `owner`
    (e.g. the run's id) goes into the manifest, for a reader to tell its own checkpoints."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"{PREFIX}{step:012d}"
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=root))
    try:
        names, leaves, _ = named_leaves(agent_state)
        np.savez(tmp / "agent.npz", **{name: _to_numpy(x) for name, x in zip(names, leaves)})
        np.savez(tmp / "state.npz", **arrays)
        (tmp / "meta.json").write_text(json.dumps({**meta, "step": step}))
        files = {name: {"bytes": (tmp / name).stat().st_size, "sha256": _sha256(tmp / name)} for name in FILES}
        (tmp / MANIFEST).write_text(json.dumps({"format": 1, "owner": owner or {}, "files": files}, indent=1))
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
                  and p.name.removeprefix(PREFIX).isdigit()
                  and ((p / "meta.json").exists() or (p / MANIFEST).exists()))


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            digest.update(chunk)
    return digest.hexdigest()


def manifest(path: Path) -> dict | None:
    """The checkpoint's manifest (None: written before manifests); Damaged if unreadable."""
    file = Path(path) / MANIFEST
    if not file.exists():
        return None
    try:
        doc = json.loads(file.read_bytes())
        files = doc["files"]
        if not all(isinstance(files[n]["bytes"], int) and isinstance(files[n]["sha256"], str) for n in FILES):
            raise TypeError
    except (OSError, ValueError, KeyError, TypeError):
        raise Damaged(f"{file} is not a checkpoint manifest") from None
    return doc


def verify(path: Path, files: tuple[str, ...] = FILES) -> dict | None:
    """Check `files` of checkpoint `path` against its manifest (sizes, then SHA-256); -> the
    manifest (None for a checkpoint without one). Raises Damaged naming the first bad file."""
    path = Path(path)
    doc = manifest(path)
    for name in files:
        file = path / name
        if not file.is_file():
            raise Damaged(f"{file} is missing")
        if doc is None:
            continue
        want = doc["files"][name]
        size = file.stat().st_size
        if size != want["bytes"]:
            raise Damaged(f"{file} has {size} bytes, its manifest says {want['bytes']}")
        if _sha256(file) != want["sha256"]:
            raise Damaged(f"{file} does not match its checksum")
    return doc


def read_meta(path: Path, required: tuple[str, ...] = ()) -> dict:
    """The counters of checkpoint `path` (meta.json verified, holding the `required` keys, its
    counts nonnegative integers); Damaged if they cannot be trusted."""
    verify(path, ("meta.json",))
    file = Path(path) / "meta.json"
    try:
        meta = json.loads(file.read_bytes())
    except (OSError, ValueError):
        raise Damaged(f"{file} is not valid JSON") from None
    if not isinstance(meta, dict) or any(k not in meta for k in required):
        raise Damaged(f"{file} lacks the checkpoint's counters ({', '.join(required)})")
    wrong = [k for k in COUNTS if k in meta and (type(meta[k]) is not int or meta[k] < 0)] + \
        (["last_eval"] if "last_eval" in meta and not isinstance(meta["last_eval"], (int, float)) else [])
    if wrong:
        raise Damaged(f"{file}: {', '.join(wrong)} {'is' if len(wrong) == 1 else 'are'} not a count")
    return meta


def latest(root: Path) -> Path | None:
    """The newest complete checkpoint, or None."""
    found = complete(root)
    return found[-1] if found else None


def restore_leaf(path: Path, name: str, value: np.ndarray, like):
    """`value` as the leaf `like` of the template: an array, or a `jax.ShapeDtypeStruct` of a
    template built with `jax.eval_shape` (no init run; agent states hold no PRNG keys)."""
    abstract = isinstance(like, jax.ShapeDtypeStruct)
    stored = like if abstract else _to_numpy(like)
    if value.shape != tuple(stored.shape) or value.dtype != stored.dtype:
        raise Damaged(f"checkpoint {path}: agent array {name} is {value.dtype}{value.shape}, "
                         f"this configuration needs {stored.dtype}{tuple(stored.shape)}")
    if _is_key(like):
        return jax.random.wrap_key_data(value, impl=jax.random.key_impl(like))
    if abstract or isinstance(like, jax.Array):
        return jax.device_put(value)  # a copy on the device; unlike jnp.asarray, no program per shape
    if isinstance(like, (bool, int, float)):
        return type(like)(value)
    return value


def load(path: Path, agent_template):
    """-> (agent_state, arrays, meta); `meta["initialized"]` lists the agent leaves the checkpoint
    lacked, which keep the template's values. Raises Damaged for a file that does not verify or
    read, or an array that does not fit the template."""
    path = Path(path)
    verify(path)
    meta = read_meta(path)
    try:
        return _load(path, agent_template, meta)
    except Damaged:
        raise
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as err:
        raise Damaged(f"{path} does not read: {type(err).__name__}: {err}") from None


def load_agent(path: Path, template) -> tuple[object, dict]:
    """-> (agent, meta): only the agent leaves `template` names, read from checkpoint `path` (a
    part of an agent state, such as what acting reads), every one required; the rest of the
    checkpoint is neither read nor checked beyond its manifest."""
    path = Path(path)
    verify(path)
    meta = read_meta(path)
    names, leaves, treedef = named_leaves(template)
    try:
        with np.load(path / "agent.npz") as saved:
            missing = [n for n in names if n not in saved.files]
            if missing:
                raise Damaged(f"checkpoint {path} lacks agent arrays {', '.join(missing[:5])}")
            restored = [restore_leaf(path, n, saved[n], like) for n, like in zip(names, leaves)]
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as err:
        raise Damaged(f"{path} does not read: {type(err).__name__}: {err}") from None
    return jax.tree.unflatten(treedef, restored), meta


def read_state(path: Path, wanted) -> dict[str, np.ndarray]:
    """The arrays of checkpoint `path`'s `state.npz` whose names `wanted(name)` accepts (the rest,
    such as the replay, is not read)."""
    try:
        with np.load(Path(path) / "state.npz") as saved:
            return {n: saved[n] for n in saved.files if wanted(n)}
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as err:
        raise Damaged(f"{path} does not read: {type(err).__name__}: {err}") from None


def _load(path: Path, agent_template, meta: dict):
    names, leaves, treedef = named_leaves(agent_template)
    with np.load(path / "agent.npz") as saved:
        unknown = sorted(set(saved.files) - set(names))
        if unknown:
            raise Damaged(f"checkpoint {path} holds agent arrays this configuration has no place "
                             f"for: {', '.join(unknown[:5])}{' ...' if len(unknown) > 5 else ''}")
        restored = [restore_leaf(path, name, saved[name], like) if name in saved.files else like
                    for name, like in zip(names, leaves)]
        meta["initialized"] = [name for name in names if name not in saved.files]
    with np.load(path / "state.npz") as saved:
        arrays = {name: saved[name] for name in saved.files}
    return jax.tree.unflatten(treedef, restored), arrays, meta
