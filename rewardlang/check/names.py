"""Name resolution: every name in a term or reward refers to something that may appear there.

Also finds the dependency graph between definitions, the cycles in it, and the declarations
nothing uses.
"""

from __future__ import annotations

from rewardlang import ast
from rewardlang.bindings.kinds import source_roots
from rewardlang.check.builtins import BUILTINS, CONSTANTS, check_call
from rewardlang.check.scope import Scope
from rewardlang.check.static import names_in
from rewardlang.diagnostics import Diagnostic, did_you_mean, error, warning

def resolve(scope: Scope) -> tuple[dict[str, set[str]], list[Diagnostic]]:
    """Check every name in terms and rewards; return each definition's global uses.

    Signal expressions are not resolved here: their names are env sources, which the env binding
    knows (a signal may even share a name with a term: the two live in different worlds).
    """
    out: list[Diagnostic] = []
    deps: dict[str, set[str]] = {}
    roots = source_roots(_env_kind(scope))
    for term in scope.terms.values():
        deps[term.name] = _Resolver(scope, {}, out, roots).uses(term.expr)
    for reward in scope.rewards.values():
        local = {p.name: p for p in reward.params}
        deps[reward.name] = _Resolver(scope, local, out, roots).uses(reward.expr)
        read = set(names_in(reward.expr))
        for p in reward.params:
            if p.name not in read:
                out.append(
                    warning("W201", f"parameter '{p.name}' of reward '{reward.name}' is never used", p.span)
                )
    return deps, out


def _env_kind(scope: Scope) -> str | None:
    """The kind of the declared env (`dmc`, `gym`), whose source roots a term must not read."""
    target = scope.envs[0].target if scope.envs else None
    if isinstance(target, ast.Call) and isinstance(target.func, ast.Name):
        return target.func.id
    return None


class _Resolver:
    def __init__(self, scope: Scope, local: dict, out: list[Diagnostic], roots: frozenset[str]):
        self.scope, self.local, self.out, self.roots = scope, local, out, roots
        self.used: set[str] = set()

    def uses(self, expr: ast.Expr) -> set[str]:
        self.visit(expr)
        return self.used

    def visible(self) -> list[str]:
        names = [n for n in self.scope.globals if self.scope.kind_of(n) != "reward"]
        return names + list(self.local) + list(CONSTANTS)

    def visit(self, e) -> None:
        if isinstance(e, ast.Name):
            self.name(e)
        elif isinstance(e, ast.Call):
            self.call(e)
        elif isinstance(e, ast.Attribute):
            self.out.append(
                error(
                    "E206",
                    "env sources can only be read in a signal declaration",
                    e.span,
                    f"declare `signal s = {_source_text(e)}` and use `s` here",
                )
            )
        else:
            for child in ast.children(e):
                self.visit(child)

    def name(self, e: ast.Name) -> None:
        n = e.id
        if n in self.local or n in CONSTANTS:
            return
        kind = self.scope.kind_of(n)
        if kind == "reward":
            self.out.append(
                error(
                    "E205",
                    f"reward '{n}' cannot be used inside an expression",
                    e.span,
                    "share the part as a term",
                )
            )
        elif kind is not None:
            self.used.add(n)
        elif n in BUILTINS:
            self.out.append(
                error("E205", f"built-in function '{n}' used as a value", e.span, f"call it: {n}(...)")
            )
        elif n in self.roots:
            self.out.append(
                error(
                    "E206",
                    f"env source '{n}' can only be read in a signal declaration",
                    e.span,
                    f"declare `signal s = {n}` and use `s` here",
                )
            )
        else:
            self.out.append(error("E201", f"unknown name '{n}'", e.span, self.unknown_hint(n)))

    def unknown_hint(self, n: str) -> str | None:
        """Say what the name is, if it exists where this expression cannot see it."""
        if n in self.scope.families:
            return f"'{n}' is a family; expressions read signals, terms and params"
        owners = [r.name for r in self.scope.rewards.values() if any(p.name == n for p in r.params)]
        if owners:
            return f"'{n}' is a parameter of reward '{owners[0]}' and is visible only there"
        return did_you_mean(n, self.visible())

    def call(self, e: ast.Call) -> None:
        func = e.func
        if isinstance(func, ast.Name) and func.id in BUILTINS:
            self.out.extend(check_call(e, func.id))
        elif isinstance(func, ast.Name) and self.scope.kind_of(func.id) == "reward":
            self.out.append(
                error(
                    "E205",
                    f"reward '{func.id}' cannot be called inside an expression",
                    func.span,
                    "share the part as a term",
                )
            )
        elif isinstance(func, ast.Name):
            self.out.append(
                error("E204", f"unknown function '{func.id}'", func.span, did_you_mean(func.id, BUILTINS))
            )
        elif isinstance(func, ast.Attribute):
            call = f"{_source_text(func)}({'...' if e.args or e.kwargs else ''})"
            self.out.append(
                error(
                    "E206",
                    "env sources can only be read in a signal declaration",
                    e.span,
                    f"declare `signal s = {call}` and use `s` here",
                )
            )
            return
        else:
            self.out.append(error("E204", "only built-in functions can be called", func.span))
            return
        for child in ast.children(e):
            self.visit(child)


def _source_text(e) -> str:
    if isinstance(e, ast.Attribute):
        return f"{_source_text(e.value)}.{e.attr}"
    if isinstance(e, ast.Name):
        return e.id
    return "..."


def cycles(scope: Scope, deps: dict[str, set[str]]) -> list[Diagnostic]:
    """One diagnostic per cycle among terms, at the first term of the cycle in source order."""
    out, state = [], {}  # state: 1 = on the current path, 2 = done
    for root in scope.terms:
        if root in state:
            continue
        path, stack = [], [(root, iter(sorted(_term_deps(root, scope, deps))))]
        state[root] = 1
        path.append(root)
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                stack.pop()
                path.pop()
                state[node] = 2
            elif state.get(child) == 1:
                loop = path[path.index(child) :] + [child]
                first = scope.terms[loop[0]]
                out.append(
                    error(
                        "E203",
                        f"cycle between definitions: {' -> '.join(loop)}",
                        first.name_span,
                        "a term cannot depend on itself",
                    )
                )
            elif child not in state:
                state[child] = 1
                path.append(child)
                stack.append((child, iter(sorted(_term_deps(child, scope, deps)))))
    return out


def _term_deps(name: str, scope: Scope, deps: dict[str, set[str]]) -> set[str]:
    return {d for d in deps.get(name, ()) if d in scope.terms}


def unused(scope: Scope, deps: dict[str, set[str]], also_used: set[str]) -> list[Diagnostic]:
    """Warnings for signals, terms, params and rewards that nothing refers to."""
    used = set(also_used)
    for names in deps.values():
        used |= names
    out = []
    for table, kind in (
        (scope.signals, "signal"),
        (scope.terms, "term"),
        (scope.params, "param"),
        (scope.rewards, "reward"),
    ):
        for name, decl in table.items():
            if name not in used:
                out.append(warning("W201", f"{kind} '{name}' is never used", decl.name_span))
    return out
