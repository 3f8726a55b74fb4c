"""How a call's arguments bind to a built-in of the registry (`rewardlang.builtins`).

Arity and keyword errors are found once, here, so a call that passes the name check can be read by
later stages through `bind` without re-validating it.
"""

from __future__ import annotations

from rewardlang import ast
from rewardlang.builtins import BUILTINS, CONSTANTS, RESERVED
from rewardlang.diagnostics import Diagnostic, did_you_mean, error

__all__ = ["BUILTINS", "CONSTANTS", "RESERVED", "bind", "check_call"]


def check_call(call: ast.Call, fname: str) -> list[Diagnostic]:
    """Arity and keyword errors of a call to the built-in `fname`."""
    sig = BUILTINS[fname]
    out = []
    n = len(call.args)
    if sig.variadic:
        if call.kwargs:
            kw = call.kwargs[0]
            out.append(error("E304", f"{fname}() takes no keyword arguments", kw.span))
        if n == 0:
            out.append(error("E303", f"{fname}() needs at least one argument", call.span))
        return out
    if n > len(sig.params):
        out.append(
            error(
                "E303",
                f"{fname}() takes at most {len(sig.params)} argument(s), got {n}",
                call.args[len(sig.params)].span,
                f"signature: {sig.signature}",
            )
        )
    bound = set(sig.params[:n])
    for kw in call.kwargs:
        if kw.name not in sig.params:
            hint = did_you_mean(kw.name, sig.params) or f"signature: {sig.signature}"
            out.append(error("E304", f"{fname}() has no argument '{kw.name}'", kw.span, hint))
        elif kw.name in bound:
            out.append(error("E304", f"{fname}() got argument '{kw.name}' twice", kw.span))
        bound.add(kw.name)
    missing = [p for p in sig.params[: sig.arity] if p not in bound]
    if missing:
        out.append(
            error(
                "E303",
                f"{fname}() is missing argument '{missing[0]}'",
                call.span,
                f"signature: {sig.signature}",
            )
        )
    return out


def bind(call: ast.Call, fname: str) -> dict[str, ast.Expr]:
    """Arguments by parameter name, defaults filled in (for a call `check_call` accepted)."""
    sig = BUILTINS[fname]
    bound = {p: _node(v) for p, v in sig.defaults.items()}
    bound.update(zip(sig.params, call.args))
    bound.update((kw.name, kw.value) for kw in call.kwargs)
    return bound


def _node(value) -> ast.Expr:
    if isinstance(value, str):
        return ast.String(value)
    if isinstance(value, tuple):
        return ast.Tuple(tuple(ast.Number(float(v)) for v in value))
    return ast.Number(float(value))
