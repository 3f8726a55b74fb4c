"""Source text -> `rewardlang.ast.Module`, with a span on every node.

The grammar (grammar.lark) is parsed by lark's LALR parser in strict mode, so the grammar itself is
proven free of conflicts when the parser is built. Syntax errors become `SpecError`s that name the
expected tokens in words. Nesting deeper than `MAX_DEPTH` (parentheses, calls, unary signs,
powers) is refused, and so are chains of more than `MAX_CHAIN` operators: a left-nested chain of one
precedence level (`a + b - c + ...`, `a * b / c * ...`) counts as one level of nesting, since that
is how it reads. The later passes walk such trees on a big stack (`rewardlang.deep`).

A line ends at `\n`, `\r\n` or a lone `\r`, as in Python source and in editors; the lexer sees
every lone `\r` as `\n` (same offsets), so its line numbers are the ones `diagnostics.render` shows.
Form feed is whitespace within a line; other Unicode line separators are not line breaks.
"""

from __future__ import annotations

import contextlib
import difflib
import hashlib
import io
import math
import re
import sys
from functools import lru_cache
from pathlib import Path

import lark
from lark import Lark, Token, Transformer_NonRecursive, Tree, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from rewardlang import ast, cache
from rewardlang.ast import Span
from rewardlang.diagnostics import Diagnostic, SpecError, error

MAX_DEPTH = 1000
MAX_CHAIN = 20_000
MAX_BRACKETS = 10 * MAX_DEPTH  # redundant parentheses add no depth, but cost parse time
MAX_SYNTAX_ERRORS = 20
DECL_KEYWORDS = ("env", "signal", "term", "param", "reward", "nominal", "family")
_DECL_START = re.compile(r"^[ \t]*(%s)\b" % "|".join(DECL_KEYWORDS), re.M)


_LARK_OPTIONS = dict(parser="lalr", strict=True, propagate_positions=True, maybe_placeholders=True,
                     start=["start", "instance"])


@lru_cache(maxsize=1)
def _lark() -> Lark:
    """The parser, built once per grammar, lark and Python version and then read from the cache
    (`rewardlang.cache`): building it, with strict mode's proof that no two terminals collide,
    takes ~0.7 s, reading it back ~20 ms."""
    grammar = (Path(__file__).parent / "grammar.lark").read_text()
    key = hashlib.sha256(f"{grammar}{_LARK_OPTIONS}{lark.__version__}{sys.version_info[:2]}".encode()).hexdigest()
    name = f"parser-{key[:16]}.lark"
    saved = cache.read(name)
    if saved is not None:
        with contextlib.suppress(Exception):  # an entry this lark cannot read is rebuilt
            return Lark.load(io.BytesIO(saved))
    parser = Lark(grammar, **_LARK_OPTIONS)
    built = io.BytesIO()
    parser.save(built)
    cache.write(name, built.getvalue())
    return parser


def parse(text: str, path: str = "<string>") -> ast.Module:
    """Parse a whole `.rew` file; raises `SpecError` on syntax errors or too-deep nesting."""
    lexed = unify_newlines(text)
    _check_brackets(lexed, text, path)
    tree = _parse_tree(lexed, text, path)
    _check_depth(tree, path, text)
    builder = _Builder(path)
    module = builder.transform(tree)
    if builder.diagnostics:
        raise SpecError(builder.diagnostics, text)
    return module


def parse_reward_instance(text: str, path: str = "<reward>") -> ast.Expr:
    """Parse exactly one reward instance, `R` or `R(p=v, ...)` as after `nominal`, e.g. a
    command-line argument; `path` names it in diagnostics (e.g. "--reward"). Whether R exists and
    its values fit is for `rewardlang.loader.reward_instance` to check against a spec."""
    lexed = unify_newlines(text)
    _check_brackets(lexed, text, path)
    try:
        tree = _lark().parse(lexed, start="instance")
    except UnexpectedInput as exc:
        found = _syntax_diagnostic(exc, lexed, path)
        if found.code == "E002" and "end of input" in (found.hint or ""):
            found = error("E104", "expected one reward instance and nothing after it", found.span,
                          "e.g. `stand_at(h=0.5)`; declarations belong in the spec")
        raise SpecError([found], text) from None
    _check_depth(tree, path, text)
    builder = _Builder(path)
    expr = builder.transform(tree)
    if builder.diagnostics:
        raise SpecError(builder.diagnostics, text)
    head = expr.func if isinstance(expr, ast.Call) else expr
    if not isinstance(head, ast.Name):
        raise SpecError([error("E104", "expected a reward instance: a reward name, optionally with "
                               "arguments", expr.span, "e.g. `hop` or `stand_at(h=0.5)`")], text)
    return expr


def unify_newlines(text: str) -> str:
    """`text` with every lone CR as LF: the same offsets, and lark counts lines as we do."""
    return _LONE_CR.sub("\n", text)


_LONE_CR = re.compile(r"\r(?!\n)")


def _parse_tree(lexed: str, text: str, path: str) -> Tree:
    """The lark tree, or a SpecError with every syntax error found.

    After an error, parsing resumes at the next line that starts a declaration (the text before it
    blanked, so positions stay true), up to `MAX_SYNTAX_ERRORS` errors.
    """
    found, source, resume = [], lexed, 0
    while True:
        try:
            tree = _lark().parse(source, start="start")
        except UnexpectedInput as exc:
            found.append(_syntax_diagnostic(exc, lexed, path))
            resume = _next_declaration(lexed, max(found[-1].span.start, resume + 1))
            if resume is None or len(found) == MAX_SYNTAX_ERRORS:
                raise SpecError(found, text) from None
            source = re.sub(r"[^\n]", " ", lexed[:resume]) + lexed[resume:]
            continue
        if found:
            raise SpecError(found, text)
        return tree


def _next_declaration(text: str, offset: int) -> int | None:
    """The offset of the first declaration keyword at or after `offset` that begins a line."""
    line_start = text.rfind("\n", 0, offset) + 1
    for match in _DECL_START.finditer(text, line_start):
        if match.start(1) >= offset:
            return match.start(1)
    return None


# --- spans -----------------------------------------------------------------------------------


def _span(path: str, item) -> Span:
    """The span of a lark Token or of a Tree's meta."""
    if getattr(item, "empty", False):
        return Span.unknown(path)
    return Span(
        path,
        item.line,
        item.column,
        item.end_line,
        item.end_column,
        item.start_pos,
        item.end_pos,
    )


def point(path: str, text: str, pos: int) -> Span:
    """A one-character span at offset `pos` (clamped to the text)."""
    text = unify_newlines(text)
    pos = max(0, min(pos, len(text)))
    line = text.count("\n", 0, pos) + 1
    col = pos - (text.rfind("\n", 0, pos) + 1) + 1
    return Span(path, line, col, line, col + 1, pos, pos + 1)


# --- depth guard -----------------------------------------------------------------------------


_BRACKET = re.compile(r"\"([^\"\\\n]|\\.)*\"|'([^'\\\n]|\\.)*'|#[^\n]*|[(\[]|[)\]]")


def _check_brackets(lexed: str, text: str, path: str) -> None:
    """E004 for brackets nested more than `MAX_BRACKETS` deep, found before lark builds the tree."""
    depth = 0
    for match in _BRACKET.finditer(lexed):
        token = match.group()
        if token in "([":
            depth += 1
            if depth > MAX_BRACKETS:
                span = point(path, lexed, match.start())
                raise SpecError([error("E004", f"brackets nested more than {MAX_BRACKETS} deep", span,
                                       "split it into several terms")], text)
        elif token in ")]":
            depth = max(0, depth - 1)


_CHAINS = {"add": "arith", "sub": "arith", "mul": "product", "div": "product"}


def _check_depth(tree: Tree, path: str, text: str) -> None:
    """E004 past `MAX_DEPTH` levels of nesting or `MAX_CHAIN` links of one chain (iterative)."""
    stack = [(tree, 1, 1)]
    while stack:
        node, depth, links = stack.pop()
        if depth > MAX_DEPTH or links > MAX_CHAIN:
            what = (f"expression nested more than {MAX_DEPTH} levels deep" if depth > MAX_DEPTH
                    else f"a chain of more than {MAX_CHAIN} operators")
            raise SpecError([error("E004", what, _span(path, node.meta), "split it into several terms")],
                            text)
        chain = _CHAINS.get(node.data)
        for i, child in enumerate(node.children):
            if not isinstance(child, Tree):
                continue
            if i == 0 and chain is not None and _CHAINS.get(child.data) == chain:
                stack.append((child, depth, links + 1))
            else:
                stack.append((child, depth + 1, 1))


# --- syntax errors ---------------------------------------------------------------------------

_WORDS = {
    "NAME": "a name",
    "NUMBER": "a number",
    "STRING": "a string",
    "COMPARE": "a comparison",
    "$END": "end of input",
}
_OPERATORS = {"'+'", "'-'", "'*'", "'/'", "'^'", "'.'", "'('", "'['", "a comparison"}
_EXPRESSION_START = {"a name", "a number", "a string", "'('", "'['", "'-'", "'+'"}


def _terminal_word(name: str) -> str:
    if name in _WORDS:
        return _WORDS[name]
    try:
        pattern = _lark().get_terminal(name).pattern
    except KeyError:
        return name.lower()
    return f"'{pattern.value}'" if pattern.type == "str" else name.lower()


def _describe_expected(names: set[str]) -> str:
    words = {_terminal_word(n) for n in names}
    parts = []
    decls = {f"'{k}'" for k in DECL_KEYWORDS}
    if decls <= words:
        words -= decls
        parts.append("a new declaration")
    if {"a name", "a number"} <= words:
        words -= _EXPRESSION_START
        parts.append("an expression")
    if len(_OPERATORS & words) >= 4:
        words -= _OPERATORS
        parts.append("an operator")
    parts.extend(sorted(words))
    if len(parts) > 8:
        parts = parts[:8] + ["..."]
    return ", ".join(parts)


def _syntax_diagnostic(exc: UnexpectedInput, text: str, path: str) -> Diagnostic:
    if isinstance(exc, UnexpectedCharacters):
        ch = text[exc.pos_in_stream] if exc.pos_in_stream < len(text) else ""
        span = point(path, text, exc.pos_in_stream)
        hint = None
        if ch in "\"'":
            hint = "strings must close on the same line"
        elif ch in "&|!?":
            hint = (
                "there are no logical operators: multiply conditions for 'and', use where(c, a, b) to choose"
            )
        elif ch in "\x0b\x85\u2028\u2029":
            hint = "not a line break in a spec: lines end with a newline (\\n, \\r\\n or \\r)"
        elif not ch.isascii():
            hint = "names and operators are ASCII; non-ASCII text can only appear in comments and strings"
        return error("E001", f"unexpected character {ch!r}", span, hint)
    if isinstance(exc, UnexpectedToken) and exc.token.type != "$END":
        tok = exc.token
        span = _span(path, tok)
        expected = _describe_expected(set(exc.accepts or exc.expected))
        return error("E002", f"unexpected {_token_word(tok)}", span, _token_hint(tok, exc, expected))
    expected = _describe_expected(set(getattr(exc, "expected", ()) or ()))
    end = len(text.rstrip())
    return error(
        "E003",
        "unexpected end of input",
        point(path, text, max(0, end - 1)),
        f"expected {expected}" if expected else None,
    )


def _token_word(tok: Token) -> str:
    value = tok.value if len(tok.value) <= 40 else tok.value[:40] + "..."  # the caret shows the rest
    if tok.type in ("NAME", "NUMBER", "STRING"):
        return f"{_WORDS[tok.type][2:]} {value!r}"
    return f"{value!r}"


def _token_hint(tok: Token, exc: UnexpectedToken, expected: str) -> str:
    prev = exc.token_history[-1] if getattr(exc, "token_history", None) else None
    if tok.value == "*" and prev is not None and prev.value == "*":
        return "use ^ for powers"
    if tok.value == "..":
        return "ranges are written [lo, hi]; `p = a .. b step s` is a grid axis"
    if tok.type == "NAME" and "a new declaration" in expected:
        close = difflib.get_close_matches(tok.value, DECL_KEYWORDS, n=1)
        if close:
            return f"did you mean '{close[0]}'?"
        return "a declaration starts with " + ", ".join(DECL_KEYWORDS)
    if tok.value in DECL_KEYWORDS:
        return f"'{tok.value}' is a keyword; expected {expected}"
    return f"expected {expected}"


# --- tree -> AST -----------------------------------------------------------------------------

_ESCAPE = re.compile(r"\\(.)")
_BINOPS = {"add": "+", "sub": "-", "mul": "*", "div": "/", "pow": "^"}


@v_args(meta=True)
class _Builder(Transformer_NonRecursive):
    """Builds AST nodes bottom-up; number overflows are collected as diagnostics."""

    def __init__(self, path: str):
        super().__init__()
        self.path = path
        self.diagnostics: list[Diagnostic] = []

    def _s(self, meta) -> Span:
        return _span(self.path, meta)

    # declarations
    def start(self, meta, decls):
        return ast.Module(tuple(decls), self._s(meta))

    def instance(self, meta, c):
        return c[0]

    def env_decl(self, meta, c):
        return ast.EnvDecl(c[0], self._s(meta))

    def signal_decl(self, meta, c):
        return ast.SignalDecl(str(c[0]), c[1], _span(self.path, c[0]), self._s(meta))

    def signal_decl_ranged(self, meta, c):
        return ast.SignalDecl(str(c[0]), c[1], _span(self.path, c[0]), self._s(meta), c[2])

    def term_decl(self, meta, c):
        return ast.TermDecl(str(c[0]), c[1], _span(self.path, c[0]), self._s(meta))

    def param_decl(self, meta, c):
        return ast.ParamDecl(str(c[0]), c[1], c[2], _span(self.path, c[0]), self._s(meta))

    def reward_decl(self, meta, c):
        return ast.RewardDecl(str(c[0]), c[1], c[2], _span(self.path, c[0]), self._s(meta))

    def reward_decl_plain(self, meta, c):
        return ast.RewardDecl(str(c[0]), (), c[1], _span(self.path, c[0]), self._s(meta))

    def reward_params(self, meta, c):
        return tuple(c)

    def reward_param(self, meta, c, default=None):
        name, typ, rng = c[:3]
        return ast.RewardParamDecl(str(name), str(typ), rng, default, _span(self.path, typ), self._s(meta))

    def reward_param_default(self, meta, c):
        return self.reward_param(meta, c[:3], c[3])

    def nominal_decl(self, meta, c, custom=False):
        return ast.NominalDecl(c[0], self._s(meta), custom)

    def nominal_decl_custom(self, meta, c):
        return self.nominal_decl(meta, c, custom=True)

    def family_decl(self, meta, c):
        name, kind, *args = c
        return ast.FamilyDecl(
            str(name), str(kind), tuple(args), _span(self.path, name), _span(self.path, kind), self._s(meta)
        )

    def axis_range(self, meta, c):
        return ast.AxisRange(str(c[0]), c[1], c[3], None, self._s(meta))

    def axis_range_step(self, meta, c):
        return ast.AxisRange(str(c[0]), c[1], c[3], c[4], self._s(meta))

    def axis_list(self, meta, c):
        return ast.AxisList(str(c[0]), c[1], self._s(meta))

    def axis_sample(self, meta, c):
        return ast.AxisSample(str(c[0]), c[1], self._s(meta))

    # expressions
    def number(self, meta, c):
        value = float(c[0])
        if math.isinf(value):
            self.diagnostics.append(
                error("E005", f"number {str(c[0])!r} is too large", self._s(meta), "write inf for infinity")
            )
        return ast.Number(value, self._s(meta))

    def name(self, meta, c):
        return ast.Name(str(c[0]), self._s(meta))

    def string(self, meta, c):
        return ast.String(_ESCAPE.sub(r"\1", str(c[0])[1:-1]), self._s(meta))

    def compare(self, meta, c):
        return ast.BinOp(str(c[1]), c[0], c[2], self._s(meta))

    def neg(self, meta, c):
        return ast.UnaryOp("-", c[0], self._s(meta))

    def pos(self, meta, c):
        return ast.UnaryOp("+", c[0], self._s(meta))

    def attribute(self, meta, c):
        return ast.Attribute(c[0], str(c[1]), self._s(meta))

    def call(self, meta, c):
        func, *rest = c
        items = rest[0] if rest else ()
        for before, item in zip(items, items[1:]):
            if isinstance(before, ast.Keyword) and not isinstance(item, ast.Keyword):
                self.diagnostics.append(
                    error("E002", "positional argument after a keyword argument", item.span, "put it first")
                )
        args = tuple(a for a in items if not isinstance(a, ast.Keyword))
        kwargs = tuple(a for a in items if isinstance(a, ast.Keyword))
        return ast.Call(func, args, kwargs, self._s(meta))

    def call_args(self, meta, c):
        return tuple(c)

    def keyword(self, meta, c):
        return ast.Keyword(str(c[0]), c[1], self._s(meta))

    def index(self, meta, c):
        return ast.Index(c[0], c[1], self._s(meta))

    def slice(self, meta, c):
        return ast.Slice(*c, span=self._s(meta))

    def tuple(self, meta, c):
        return ast.Tuple(tuple(c), self._s(meta))

    def vector(self, meta, c):
        return ast.Vector(tuple(c), self._s(meta))


def _binop(op: str):
    def build(self, meta, c):
        return ast.BinOp(op, c[0], c[1], self._s(meta))

    return build


for _rule, _op in _BINOPS.items():
    setattr(_Builder, _rule, v_args(meta=True)(_binop(_op)))
