"""Diagnostics: every problem found in a spec, pointing at its source text.

A diagnostic renders as ``file:line:col: error[E201]: message``, the source line, a caret under the
span and an optional hint. Codes are stable: tools and tests may match on them. Any stage that finds
a problem raises `SpecError` holding all diagnostics found so far (warnings included).

| code | severity | meaning |
| --- | --- | --- |
| E001 | error | syntax: unexpected character |
| E002 | error | syntax: unexpected token |
| E003 | error | syntax: unexpected end of input |
| E004 | error | expression nested too deeply (1000 levels; a chain of one operator: 20000 links) |
| E005 | error | number literal too large for a float |
| E101 | error | malformed `env` declaration, or more than one; none where a command needs an env (`validate`, `train`) |
| E102 | error | no reward declared, or no `nominal` where several rewards exist |
| E103 | error | more than one `nominal` declaration |
| E104 | error | not a reward instance (`R` or `R(p=v, ...)`) where one is required, or text after one |
| E105 | error | unknown parameter type (only `real`) |
| E106 | error | a range must be `[lo, hi]` |
| E107 | error | a constant number is required here |
| E108 | error | a parameter's value or range bound is not a finite float32 (psi is float32) |
| E201 | error | unknown name (with "did you mean") |
| E202 | error | duplicate declaration |
| E203 | error | cycle between definitions |
| E204 | error | unknown function |
| E205 | error | a name used where its kind is not allowed (a reward inside an expression, a built-in as a value) |
| E206 | error | env sources (attributes, `action`, ...) are read in `signal` declarations only |
| E207 | error | a declaration uses a reserved name (a built-in or a constant) |
| E301 | error | shapes do not broadcast |
| E302 | error | a reward must be a scalar |
| E303 | error | wrong number of arguments |
| E304 | error | unknown or repeated keyword argument |
| E305 | error | `tolerance` bounds must be a 2-tuple `(lo, hi)` |
| E306 | error | bounds are inverted (lo > hi) or unmeetable, for some parameter value: `tolerance` bounds, `clip(x, lo, hi)` |
| E307 | error | invalid `tolerance` option (sigmoid, margin, value_at_margin) |
| E308 | error | argument must be static (constants and params only) |
| E309 | error | a string, tuple or vector is used where a number is expected |
| E310 | error | invalid index or slice |
| E401 | error | empty range (lo > hi) |
| E402 | error | a value lies outside its parameter's range |
| E403 | error | grid `step` must be positive (or is missing) |
| E404 | error | a family axis or reward argument names no parameter of the reward |
| E405 | error | a required reward argument is missing |
| E406 | error | a parameter is bound twice |
| E407 | error | grid too large |
| E501 | error | `sqrt` of a value that can be negative |
| E502 | error | `log` of a value that can be zero or negative |
| E503 | error | non-integer power of a value that can be negative |
| E504 | error | arithmetic on known values is undefined (`inf - inf`, `0 * inf`) or leaves float32 (`10 ^ 400`, `1e39`, a perturbed weight) |
| E505 | error | division by the constant zero (also zero in float32, or for some parameter value) |
| E601 | error | unknown family kind |
| E602 | error | `perturb` needs a reward whose top level is `sum(...)` or `prod(...)` with coefficient slots |
| E603 | error | perturbed `prod` exponent on a term that can be negative |
| E604 | error | invalid distribution |
| E605 | error | the nominal reward is outside the family's support |
| E606 | error | invalid family argument |
| E701 | error | a reward or parameter value outside what this compiled spec's psi layout can express |
| E702 | error | a signal's shape is unknown (its env could not be bound), so it cannot be compiled |
| E703 | error | a compiled artifact does not match its hash |
| E801 | error | unknown env (dm_control domain or task, gymnasium id), or a version the installed gymnasium no longer supports |
| E802 | error | unknown signal source (with "did you mean") |
| E803 | error | index out of range for a source |
| E804 | error | bad call of a Physics method (arguments do not fit its signature) |
| E805 | error | not a numeric source: a signal reads env sources (numbers; an entry of a Dict or Tuple space) and may combine them arithmetically |
| E806 | error | the gymnasium wrapper was given an env other than the spec's |
| E807 | error | a vector reward needs a spec whose nominal is a linear `sum` |
| E808 | error | the env cannot be made on this machine (a missing optional dependency, or it fails to load, reset or step) |
| E809 | error | a declared signal range contradicts the range the env guarantees for that source |
| W201 | warning | unused declaration |
| W501 | warning | division by a value that can be zero |
| W701 | warning | two members of a family are the same reward (`check`: identical members; `compile`: identical psi) |
"""

from __future__ import annotations

import difflib
import re

from dataclasses import dataclass
from typing import Iterable

from rewardlang.ast import Span
from rewardlang.files import read_bytes

ERROR, WARNING = "error", "warning"

# Lines end where the parser counts them (\n, \r\n, lone \r), not where `str.splitlines` would
# (it also splits at form feed, vertical tab, U+0085, U+2028, ...); those are shown as spaces.
LINE_BREAK = re.compile(r"\r\n|\r|\n")
_INVISIBLE = re.compile("[\x0b\x0c\x1c-\x1f\x85\u2028\u2029]")


@dataclass(frozen=True)
class Diagnostic:
    code: str
    severity: str  # ERROR or WARNING
    message: str
    span: Span
    hint: str | None = None

    @property
    def is_error(self) -> bool:
        return self.severity == ERROR

    def to_dict(self) -> dict:
        s = self.span
        return {
            "code": self.code,
            "severity": self.severity,
            "message": self.message,
            "file": s.file,
            "line": s.line,
            "col": s.col,
            "end_line": s.end_line,
            "end_col": s.end_col,
            "hint": self.hint,
        }


def error(code: str, message: str, span: Span, hint: str | None = None) -> Diagnostic:
    return Diagnostic(code, ERROR, message, span, hint)


def warning(code: str, message: str, span: Span, hint: str | None = None) -> Diagnostic:
    return Diagnostic(code, WARNING, message, span, hint)


class SpecError(Exception):
    """The spec is wrong; `diagnostics` says where and why (warnings found so far included)."""

    def __init__(self, diagnostics: Iterable[Diagnostic], source: str | None = None):
        self.diagnostics = sorted(diagnostics, key=_position)
        self.source = source
        first = next((d for d in self.diagnostics if d.is_error), None)
        super().__init__(_headline(first) if first else "invalid spec")

    def __str__(self) -> str:
        """Every diagnostic as the command line shows it: headline, source line, caret, hint."""
        return "\n".join(render(d, self.source) for d in self.diagnostics) or self.args[0]


def _position(d: Diagnostic) -> tuple:
    return (d.span.file, d.span.line, d.span.col, d.code)


def _headline(d: Diagnostic) -> str:
    s = d.span
    return f"{s.file}:{s.line}:{s.col}: {d.severity}[{d.code}]: {d.message}"


def render(diag: Diagnostic, source: str | None = None) -> str:
    """The diagnostic as text: headline, the source line with a caret under the span, the hint."""
    lines = [_headline(diag)]
    text = _source_line(diag.span, source)
    if text is not None:
        s = diag.span
        width = (s.end_col - s.col) if s.end_line == s.line else len(text) - s.col + 1
        col = _display_col(text, s.col)
        text, col, width = _window(text, col, max(1, width))
        gutter = f"{s.line:>4} | "
        lines.append(gutter + text)
        lines.append(" " * (len(gutter) + col) + "^" * width)
    if diag.hint:
        lines.append(f"  hint: {diag.hint}")
    return "\n".join(lines)


def _source_line(span: Span, source: str | None) -> str | None:
    if source is None:
        source = _read(span.file)
    if source is None:
        return None
    all_lines = LINE_BREAK.split(source)
    if not 1 <= span.line <= len(all_lines):
        return None
    return _INVISIBLE.sub(" ", all_lines[span.line - 1].expandtabs(1))


SHOWN = 160  # characters of a source line shown around the caret


def _window(text: str, col: int, width: int) -> tuple[str, int, int]:
    """(text, col, width) cut to about SHOWN characters around the span, with an ellipsis at each
    cut: a line of megabytes is shown as the part that matters."""
    if len(text) <= SHOWN:
        return text, col, width
    width = min(width, SHOWN // 2)
    start = max(0, min(col - SHOWN // 3, len(text) - SHOWN))
    shown = text[start:start + SHOWN]
    head, tail = ("..." if start else ""), ("..." if start + SHOWN < len(text) else "")
    return head + shown + tail, col - start + len(head), width


def _display_col(text: str, col: int) -> int:
    return min(col - 1, len(text))


def _read(path: str) -> str | None:
    if path.startswith("<"):
        return None
    try:
        return read_bytes(path).decode("utf-8", errors="replace")
    except OSError:
        return None


def print_diagnostics(diags: Iterable[Diagnostic], source: str | None = None) -> None:
    """Print diagnostics to stderr, coloured when stderr is a terminal."""
    from rich.console import Console
    from rich.text import Text

    console = Console(stderr=True, highlight=False, soft_wrap=True)
    codes: list[str] = []
    for d in diags:
        head, *rest = render(d, source).split("\n")
        style = "bold red" if d.is_error else "bold yellow"
        console.print(Text(head, style=style))
        for line in rest:
            console.print(Text(line, style="cyan" if line.lstrip().startswith(("^", "hint:")) else ""))
        codes += [d.code] if d.code not in codes else []
    if codes:
        console.print(Text(f"more on {', '.join(codes[:6])}{' ...' if len(codes) > 6 else ''}: "
                           f"rewardlang explain {codes[0]}", style="dim"))


__all__ = [
    "Diagnostic",
    "SpecError",
    "ERROR",
    "WARNING",
    "error",
    "warning",
    "render",
    "print_diagnostics",
]


def did_you_mean(name: str, options) -> str | None:
    """A "did you mean 'speed'?" hint naming the closest option, or None."""
    close = difflib.get_close_matches(name, sorted(set(options)), n=1, cutoff=0.6)
    return f"did you mean '{close[0]}'?" if close else None
