"""Where rewardlang keeps what it can rebuild faster than it builds: the built parser, the env
facts `check` reads (`rewardlang.check.env_facts`), and for the commands JAX's compiled programs
(`rewardlang.cli.use_jax_cache`: only a command line sets JAX's configuration).

The directory is `$REWARDLANG_CACHE`, else `$XDG_CACHE_HOME/rewardlang`, else
`~/.cache/rewardlang`; `REWARDLANG_CACHE=off` turns caching off. Entries are written whole (a
temporary file renamed into place), so a process never reads another's half-written entry; a
directory that cannot be written only means nothing is cached.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def directory() -> Path | None:
    """The cache directory, or None when caching is off."""
    chosen = os.environ.get("REWARDLANG_CACHE")
    if chosen == "off":
        return None
    if chosen:
        return Path(chosen)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rewardlang"


def read(name: str) -> bytes | None:
    """The entry `name`, or None when there is none (or caching is off)."""
    root = directory()
    try:
        return (root / name).read_bytes() if root is not None else None
    except OSError:
        return None


def write(name: str, data: bytes) -> None:
    """Store `data` as the entry `name`, whole; nothing happens where the directory is not writable."""
    root = directory()
    if root is None:
        return
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=root, prefix=f".{name}.")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, root / name)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass
