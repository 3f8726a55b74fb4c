"""What the checker needs from an env, kept between runs: each signal's shape and known range.

Binding an env means importing its library and making one env (dm_control's suite alone takes
~0.35 s to import), which is most of what `rewardlang check` costs. What the checker reads from
it per signal is small: the shape and the per-element range the env guarantees. `check` (the
linter) keeps those facts in the cache (`rewardlang.cache`), one entry per env and environment:
keyed by the env, the versions of its libraries and of MuJoCo, and the code of the bindings,
so that an upgrade or a change to a binding's facts starts afresh. A signal the entry lacks binds
the env for real and is added; a source that fails is never cached, so its diagnostic is always
the binding's own. `compile`, `validate` and `train` always bind the env itself (a user's own
gymnasium env may change without a version change; the linter's entry then answers until the
signal's text changes).
"""

from __future__ import annotations

import hashlib
import json
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import numpy as np

from rewardlang import cache

LIBRARIES = {"dmc": ("dm-control", "mujoco"), "gym": ("gymnasium", "mujoco")}


class Facts:
    """One signal's facts, as `Binding.source` gives them (shape, low, high), without a getter."""

    def __init__(self, shape, low, high):
        self.shape = tuple(int(n) for n in shape)
        self.low = np.asarray(low, np.float64).reshape(self.shape)
        self.high = np.asarray(high, np.float64).reshape(self.shape)


@lru_cache(maxsize=1)
def _bindings_code() -> str:
    root = Path(__file__).resolve().parent.parent / "bindings"
    digest = hashlib.sha256()
    for path in sorted(root.glob("*.py")):
        digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()


def _entry_name(kind: str, args: tuple) -> str:
    versions = []
    for name in LIBRARIES.get(kind, ()):
        try:
            versions.append(f"{name}={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{name}=none")
    key = json.dumps([kind, list(args), versions, _bindings_code()])
    return f"envfacts-{hashlib.sha256(key.encode()).hexdigest()[:20]}.json"


def read(kind: str, args: tuple) -> dict[str, Facts] | None:
    """The cached facts of an env's signals by source text; None when the env has no entry (an
    entry exists only for an env that bound, so it also says the env is a known one)."""
    saved = cache.read(_entry_name(kind, args))
    if saved is None:
        return None
    try:
        doc = json.loads(saved)
        return {text: Facts(f["shape"], f["low"], f["high"]) for text, f in doc["sources"].items()}
    except (ValueError, KeyError, TypeError):  # an entry this version cannot read: start afresh
        return None


def write(kind: str, args: tuple, facts: dict[str, Facts]) -> None:
    doc = {"env": [kind, list(args)], "sources": {
        text: {"shape": list(f.shape), "low": f.low.ravel().tolist(), "high": f.high.ravel().tolist()}
        for text, f in facts.items()}}
    cache.write(_entry_name(kind, args), json.dumps(doc).encode())
