"""The grammar and parser: every construct of the language, precedence, spans, syntax errors."""

from pathlib import Path

import pytest

import rewardlang
from rewardlang import ast
from rewardlang.diagnostics import SpecError, render
from rewardlang.parser import MAX_DEPTH, _lark, parse

DESIGN_EXAMPLE = Path(__file__).parent / "specs" / "design_example.rew"


def expr_of(source: str) -> ast.Expr:
    """The expression of a one-term file `term t = <source>`."""
    (decl,) = parse(f"term t = {source}").decls
    return decl.expr


def syntax_error(text: str):
    with pytest.raises(SpecError) as info:
        parse(text, "bad.rew")
    (diag,) = info.value.diagnostics
    return diag


def test_grammar_is_strict_lalr():
    parser = _lark()
    assert parser.options.parser == "lalr"
    assert parser.options.strict and parser.options.propagate_positions


def test_the_cached_parser_is_the_built_one(tmp_path, monkeypatch):
    """Built once, written whole to the cache, read back as the same parser; an entry it cannot
    read is rebuilt; with caching off nothing is written."""
    monkeypatch.setenv("REWARDLANG_CACHE", str(tmp_path))
    built = _lark.__wrapped__()
    (entry,) = tmp_path.glob("parser-*.lark")
    cached = _lark.__wrapped__()
    text = DESIGN_EXAMPLE.read_text() + "\nterm broken = (1 +\n"
    for start in ("start", "instance"):
        for source in (text, "run_at(v=3)", "term t = a ** -b[1:2]"):
            outcomes = []
            for parser in (built, cached):
                try:
                    outcomes.append(parser.parse(source, start=start))
                except Exception as err:  # the same error, at the same place
                    outcomes.append((type(err), str(err)))
            assert outcomes[0] == outcomes[1]
    assert cached.options.strict and cached.options.propagate_positions and cached.options.maybe_placeholders
    entry.write_bytes(b"torn")
    assert _lark.__wrapped__().parse("term t = 1", start="start").data == "start"
    assert entry.read_bytes() != b"torn"
    monkeypatch.setenv("REWARDLANG_CACHE", "off")
    entry.unlink()
    _lark.__wrapped__()
    assert not list(tmp_path.iterdir())


def test_design_example_parses_into_declarations():
    module = parse(DESIGN_EXAMPLE.read_text(), str(DESIGN_EXAMPLE))
    kinds = [type(d).__name__ for d in module.decls]
    assert kinds == (
        ["EnvDecl"]
        + ["SignalDecl"] * 3
        + ["TermDecl"] * 3
        + ["RewardDecl"] * 2
        + ["ParamDecl", "NominalDecl"]
        + ["FamilyDecl"] * 3
    )
    env = module.decls[0]
    assert env.target == ast.Call(ast.Name("dmc"), (ast.String("hopper"), ast.String("hop")))
    stand_at = module.decls[8]
    (h,) = stand_at.params
    assert (h.name, h.type, h.default) == ("h", "real", None)
    assert h.range == ast.Vector((ast.Number(0.3), ast.Number(0.7)))
    prc, height, tasks = module.decls[-3:]
    assert (prc.kind, height.kind, tasks.kind) == ("perturb", "grid", "set")
    assert prc.args[2] == ast.Name("stratified")
    assert prc.args[3] == ast.Keyword("size", ast.Number(1024))
    assert height.args[1] == ast.AxisRange("h", ast.Number(0.3), ast.Number(0.7), ast.Number(0.05))
    assert tasks.args[1] == ast.Call(ast.Name("stand_at"), (), (ast.Keyword("h", ast.Number(0.5)),))


def test_power_is_right_associative_and_binds_tighter_than_unary_minus():
    x, two = ast.Name("x"), ast.Number(2)
    assert expr_of("-x ^ 2") == ast.UnaryOp("-", ast.BinOp("^", x, two))
    assert expr_of("x ^ 2 ^ 3") == ast.BinOp("^", x, ast.BinOp("^", two, ast.Number(3)))
    assert expr_of("2 ^ -x") == ast.BinOp("^", two, ast.UnaryOp("-", x))


def test_arithmetic_precedence_and_left_associativity():
    a, b, c = ast.Name("a"), ast.Name("b"), ast.Name("c")
    assert expr_of("a - b - c") == ast.BinOp("-", ast.BinOp("-", a, b), c)
    assert expr_of("a + b * c") == ast.BinOp("+", a, ast.BinOp("*", b, c))
    assert expr_of("a / b * c") == ast.BinOp("*", ast.BinOp("/", a, b), c)
    assert expr_of("a * -b") == ast.BinOp("*", a, ast.UnaryOp("-", b))
    assert expr_of("(a + b) * c") == ast.BinOp("*", ast.BinOp("+", a, b), c)
    assert expr_of("a < b + 1") == ast.BinOp("<", a, ast.BinOp("+", b, ast.Number(1)))
    assert expr_of("a >= b") == ast.BinOp(">=", a, b)


def test_sources_attributes_indices_slices_and_string_keys():
    data = ast.Name("data")
    assert expr_of("data.qpos[0]") == ast.Index(ast.Attribute(data, "qpos"), ast.Number(0))
    assert expr_of("data.qvel[1:3]") == ast.Index(
        ast.Attribute(data, "qvel"), ast.Slice(ast.Number(1), ast.Number(3))
    )
    assert expr_of("v[::2]") == ast.Index(ast.Name("v"), ast.Slice(None, None, ast.Number(2)))
    assert expr_of("v[:-1]") == ast.Index(ast.Name("v"), ast.Slice(None, ast.UnaryOp("-", ast.Number(1))))
    named = expr_of('physics.named.data.xpos["torso"]')
    assert named.index == ast.String("torso")
    assert named.value == ast.Attribute(
        ast.Attribute(ast.Attribute(ast.Name("physics"), "named"), "data"), "xpos"
    )
    assert expr_of("physics.height()") == ast.Call(ast.Attribute(ast.Name("physics"), "height"))


def test_literals_vectors_tuples_strings_and_keywords():
    assert expr_of("[1, 2.5, -3,]") == ast.Vector(
        (ast.Number(1), ast.Number(2.5), ast.UnaryOp("-", ast.Number(3)))
    )
    assert expr_of("(1, inf)") == ast.Tuple((ast.Number(1), ast.Name("inf")))
    assert expr_of("(1,)") == ast.Tuple((ast.Number(1),))
    assert expr_of("[]") == ast.Vector(())
    assert expr_of(r"'a\'b'") == ast.String("a'b")
    assert expr_of(".5e1") == ast.Number(5.0)
    call = expr_of('tolerance(x, bounds=(0, 1), sigmoid="linear")')
    assert call.args == (ast.Name("x"),)
    assert [k.name for k in call.kwargs] == ["bounds", "sigmoid"]


def test_every_family_axis_form():
    (decl,) = parse("family f = grid(r, p = 0 .. 1 step 0.5, q in [1, 2])").decls
    assert decl.args[1] == ast.AxisRange("p", ast.Number(0), ast.Number(1), ast.Number(0.5))
    assert decl.args[2] == ast.AxisList("q", ast.Vector((ast.Number(1), ast.Number(2))))
    (decl,) = parse("family f = sample(r, p ~ uniform(0, 1))").decls
    assert decl.args[1] == ast.AxisSample("p", ast.Call(ast.Name("uniform"), (ast.Number(0), ast.Number(1))))
    (decl,) = parse("family f = grid(r, p = 0..1)").decls
    assert decl.args[1].step is None  # the checker reports the missing step


def test_declarations_span_lines_comments_and_optional_parts():
    text = "# header\nparam k = 1 in [0, 2]  # trailing\nsignal s = obs in [-1, 1]\nreward r(a: real in [0, 1] = 0.5, b: real in [0, 1]) =\n    a * k\n      + b\n"
    param, signal, reward = parse(text).decls
    assert param.value == ast.Number(1)
    assert signal.range == ast.Vector((ast.UnaryOp("-", ast.Number(1)), ast.Number(1)))
    assert [p.default for p in reward.params] == [ast.Number(0.5), None]
    assert reward.expr.span.line == 5 and reward.expr.span.end_line == 6


def test_spans_point_at_the_source_text():
    text = "term standing = tolerance(height,\n    bounds=(0.6, 2.0))\n"
    (decl,) = parse(text, "f.rew").decls
    assert (decl.name_span.line, decl.name_span.col, decl.name_span.end_col) == (1, 6, 14)
    height = decl.expr.args[0]
    assert height.span == ast.Span("f.rew", 1, 27, 1, 33, 26, 32)
    bounds = decl.expr.kwargs[0]
    assert (bounds.span.line, bounds.span.col) == (2, 5)
    assert text[bounds.value.span.start : bounds.value.span.end] == "(0.6, 2.0)"


def test_unexpected_character():
    d = syntax_error("term a = 1 $ 2")
    assert (d.code, d.span.line, d.span.col) == ("E001", 1, 12)
    d = syntax_error("term a = x\nterm b = é")
    assert (d.code, d.span.line, d.span.col) == ("E001", 2, 10)
    assert "ASCII" in d.hint


def test_unexpected_token_names_what_was_expected():
    d = syntax_error("term a = x ** 2")
    assert (d.code, d.span.col, d.hint) == ("E002", 13, "use ^ for powers")
    d = syntax_error("term a = x\nsigal b = 1")
    assert (d.code, d.span.line, d.span.col) == ("E002", 2, 1)
    assert d.hint == "did you mean 'signal'?"
    d = syntax_error("term = 3")
    assert d.message == "unexpected '='" and d.hint == "expected a name"


def test_parsing_resumes_at_the_next_declaration():
    text = "term a = 1 +\nterm b = 2\nterm c = (3\n  * 4\nreward r = $\nterm d = 5\n"
    with pytest.raises(SpecError) as info:
        parse(text)
    assert [(d.code, d.span.line) for d in info.value.diagnostics] == [("E002", 2), ("E002", 5), ("E001", 5)]


def test_positional_argument_after_keyword():
    d = syntax_error("term a = tolerance(x, margin=1, (0, 1))")
    assert (d.code, d.span.col) == ("E002", 33)


def test_unexpected_end_of_input():
    d = syntax_error("term a = tolerance(x,\n")
    assert (d.code, d.span.line) == ("E003", 1)
    assert d.hint == "expected an expression, ')'"


def test_number_too_large_for_a_float():
    d = syntax_error("term a = 1e999")
    assert (d.code, d.span.col, d.span.end_col) == ("E005", 10, 15)


@pytest.mark.parametrize(
    "expr",
    [
        "-" * 5000 + "x",
        "^".join(["x"] * 5000),
        "sum(" * 3000 + "x" + ")" * 3000,
        "[" * 3000 + "x" + "]" * 3000,
    ],
    ids=["unary", "right-deep", "calls", "vectors"],
)
def test_deep_nesting_is_a_diagnostic_not_a_crash(expr):
    d = syntax_error(f"term a = {expr}")
    assert d.code == "E004" and str(MAX_DEPTH) in d.message


@pytest.mark.parametrize("op", ["+", "-", "*", "/"])
def test_a_long_chain_of_one_operator_is_not_deep_nesting(op):
    tree = expr_of(op.join(["x"] * 5000))
    assert isinstance(tree, ast.BinOp) and tree.right == ast.Name("x")


def test_redundant_parentheses_do_not_count_as_depth():
    assert expr_of("(" * 5000 + "x" + ")" * 5000) == ast.Name("x")


def test_render_shows_location_source_line_caret_and_hint():
    text = "term a = x\nterm b = y ** 2\n"
    with pytest.raises(SpecError) as info:
        parse(text, "spec.rew")
    lines = render(info.value.diagnostics[0], text).splitlines()
    assert lines[0] == "spec.rew:2:13: error[E002]: unexpected '*'"
    assert lines[1].endswith("| term b = y ** 2")
    assert lines[2].index("^") == lines[1].index("|") + 2 + 12
    assert lines[3] == "  hint: use ^ for powers"


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"], ids=["LF", "CRLF", "CR"])
def test_the_line_shown_under_an_error_is_the_reported_line_for_every_newline(newline):
    text = newline.join(["term a = 1", "term b = 2", "term c = 3 ** 2", ""])
    with pytest.raises(SpecError) as info:
        parse(text, "spec.rew")
    d = info.value.diagnostics[0]
    lines = render(d, text).splitlines()
    assert lines[0].startswith("spec.rew:3:13:")
    assert lines[1] == "   3 | term c = 3 ** 2"
    assert lines[2].index("^") == lines[1].index("|") + 2 + 12


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"], ids=["LF", "CRLF", "CR"])
def test_a_checker_error_in_a_file_with_any_newline_points_at_its_line(newline):
    text = newline.join(["term a = 1", "term b = a", "reward r = b + zz", ""])
    with pytest.raises(SpecError) as info:
        rewardlang.loads(text, "spec.rew")
    d = next(d for d in info.value.diagnostics if d.code == "E201")
    assert (d.span.line, d.span.col) == (3, 16)
    assert render(d, text).splitlines()[1] == "   3 | reward r = b + zz"


@pytest.mark.parametrize("char", ["\f", "\v", "\x85", "\u2028", "\u2029", "\x1c"],
                         ids=["form-feed", "vertical-tab", "NEL", "LS", "PS", "FS"])
def test_other_line_separators_do_not_shift_line_numbers(char):
    text = f"# page{char}one\nterm a = 1  # a{char}b\nterm c = 3 ** 2\n"
    with pytest.raises(SpecError) as info:
        parse(text, "spec.rew")
    d = info.value.diagnostics[0]
    lines = render(d, text).splitlines()
    assert (d.code, d.span.line, d.span.col) == ("E002", 3, 13)
    assert lines[1] == "   3 | term c = 3 ** 2"


def test_form_feed_is_whitespace_and_a_unicode_line_separator_is_an_error_on_its_line():
    assert expr_of("1\f+\f2") == ast.BinOp("+", ast.Number(1.0), ast.Number(2.0))
    text = "term a = 1\nterm b = 2\nterm c = 3\u2028+ 1\n"
    d = syntax_error(text)
    assert (d.code, d.span.line, d.span.col) == ("E001", 3, 11)
    assert "line break" in d.hint
    assert render(d, text).splitlines()[1] == "   3 | term c = 3 + 1"


def test_invalid_utf8_in_a_cr_only_file_points_at_its_line(tmp_path):
    path = tmp_path / "bad.rew"
    path.write_bytes(b"term a = 1\rterm b = 2\rterm c = \xff\r")
    with pytest.raises(SpecError) as info:
        rewardlang.load(path)
    d = info.value.diagnostics[0]
    assert (d.code, d.span.line, d.span.col) == ("E001", 3, 10)


def test_one_traversal_visits_every_sub_expression_in_source_order():
    (decl,) = parse("term t = f(a[1:n], k=-b) + c * [d, e] - g.h\n", "x.rew").decls
    nodes = list(ast.walk(decl.expr))
    assert ast.names(decl.expr) == ["a", "n", "b", "c", "d", "e"]  # callee f and source g.h read no name
    assert [type(n).__name__ for n in nodes[:4]] == ["BinOp", "BinOp", "Call", "Index"]
    inner = list(ast.walk(decl.expr, innermost_first=True))
    assert inner[-1] is decl.expr and set(map(id, inner)) == set(map(id, nodes))
    shallow = list(ast.walk(decl.expr, into=lambda n: isinstance(n, ast.BinOp)))
    assert not any(isinstance(n, ast.Name) and n.id == "a" for n in shallow)  # Call not entered


def test_a_long_left_chain_unrolls_without_recursion():
    source = "term t = " + " + ".join(f"x{i}" for i in range(5000)) + "\n"
    (decl,) = parse(source, "x.rew").decls
    first, links = ast.left_chain(decl.expr)
    assert first.id == "x0" and len(links) == 4999 and links[-1] is decl.expr
    assert [link.right.id for link in links[:2]] == ["x1", "x2"]
    assert len(ast.names(decl.expr)) == 5000


def test_a_spec_error_renders_its_caret_view_in_python_too():
    with pytest.raises(rewardlang.SpecError) as info:
        rewardlang.loads('env gym("HalfCheetah-v5")\nsignal vx = info.x_velocity\nreward r = vx + zz\n', "bad.rew")
    text = str(info.value)
    assert text.splitlines()[0] == "bad.rew:3:17: error[E201]: unknown name 'zz'"
    assert "   3 | reward r = vx + zz" in text and text.splitlines()[2].strip() == "^^"
