"""`load` / `loads`: a `.rew` file or string -> a checked `Spec` (or a `SpecError`)."""

from __future__ import annotations

from pathlib import Path

from rewardlang.ast import Span
from rewardlang.check import check
from rewardlang.diagnostics import SpecError, error
from rewardlang.parser import parse
from rewardlang.spec import Spec


def loads(text: str, path: str = "<string>") -> Spec:
    """Parse and check spec source text; `path` names it in diagnostics."""
    try:
        return check(parse(text, path), text, path)
    except RecursionError:
        raise SpecError(
            [error("E004", "the spec is nested too deeply to check", Span(path, 1, 1, 1, 2, 0, 1))], text
        ) from None


def load(path: str | Path) -> Spec:
    """Parse and check a `.rew` file."""
    data = Path(path).read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        col = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        span = Span(str(path), line, col, line, col + 1, exc.start, exc.start + 1)
        raise SpecError([error("E001", "the file is not valid UTF-8", span)]) from None
    return loads(text, str(path))
