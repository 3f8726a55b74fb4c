"""The declarations of a file, sorted by kind, with duplicates and reserved names rejected.

Signals, terms, params and rewards share one namespace (an expression names any of them); families
have their own, so `signal height` and `family height` may coexist.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rewardlang import ast
from rewardlang.check.builtins import RESERVED
from rewardlang.diagnostics import Diagnostic, error

KIND_WORDS = {
    ast.SignalDecl: "signal",
    ast.TermDecl: "term",
    ast.ParamDecl: "param",
    ast.RewardDecl: "reward",
    ast.FamilyDecl: "family",
}


@dataclass
class Scope:
    envs: list[ast.EnvDecl] = field(default_factory=list)
    signals: dict[str, ast.SignalDecl] = field(default_factory=dict)
    terms: dict[str, ast.TermDecl] = field(default_factory=dict)
    params: dict[str, ast.ParamDecl] = field(default_factory=dict)
    rewards: dict[str, ast.RewardDecl] = field(default_factory=dict)
    nominals: list[ast.NominalDecl] = field(default_factory=list)
    families: dict[str, ast.FamilyDecl] = field(default_factory=dict)
    globals: dict[str, object] = field(default_factory=dict)  # name -> its declaration

    def kind_of(self, name: str) -> str | None:
        decl = self.globals.get(name)
        return KIND_WORDS[type(decl)] if decl is not None else None


def collect(module: ast.Module) -> tuple[Scope, list[Diagnostic]]:
    scope, out = Scope(), []
    for decl in module.decls:
        if isinstance(decl, ast.EnvDecl):
            scope.envs.append(decl)
        elif isinstance(decl, ast.NominalDecl):
            scope.nominals.append(decl)
        elif isinstance(decl, ast.FamilyDecl):
            _declare(scope.families, decl, "family", out)
        else:
            if _declare(scope.globals, decl, scope.kind_of(decl.name), out):
                table = {
                    ast.SignalDecl: scope.signals,
                    ast.TermDecl: scope.terms,
                    ast.ParamDecl: scope.params,
                    ast.RewardDecl: scope.rewards,
                }[type(decl)]
                table[decl.name] = decl
    for reward in scope.rewards.values():
        seen: set[str] = set()
        for p in reward.params:
            if p.name in seen:
                out.append(error("E202", f"reward parameter '{p.name}' is declared twice", p.span))
            elif p.name in scope.globals or p.name in RESERVED:
                what = scope.kind_of(p.name) or "built-in"
                out.append(
                    error(
                        "E202",
                        f"reward parameter '{p.name}' shadows the {what} '{p.name}'",
                        p.span,
                        "rename the parameter",
                    )
                )
            seen.add(p.name)
    return scope, out


def _declare(table: dict, decl, previous_kind: str | None, out: list[Diagnostic]) -> bool:
    """Add `decl` to `table` unless its name is reserved or taken; report why not."""
    kind = KIND_WORDS[type(decl)]
    if decl.name in RESERVED and kind != "family":
        out.append(
            error(
                "E207",
                f"'{decl.name}' is a built-in name and cannot be declared",
                decl.name_span,
                "rename it",
            )
        )
        return False
    if decl.name in table:
        first = table[decl.name]
        out.append(
            error(
                "E202",
                f"'{decl.name}' is already declared as a {previous_kind or kind} (line {first.name_span.line})",
                decl.name_span,
                "each name can be declared once",
            )
        )
        return False
    table[decl.name] = decl
    return True
