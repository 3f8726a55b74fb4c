"""No input, however malformed, gets past the frontend as anything but a Spec or a SpecError.

Random text, and random token-level mutations of every shipped spec and of the DESIGN.md example:
deleted, duplicated and swapped tokens, truncation, inserted unicode, numbers replaced by huge or
degenerate ones. Every diagnostic must also render.
"""

import re
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rewardlang.diagnostics import Diagnostic, SpecError, render
from rewardlang.loader import loads

ROOT = Path(__file__).resolve().parents[1]
CORPUS = sorted(ROOT.glob("specs/**/*.rew")) + sorted((ROOT / "tests" / "specs").glob("**/*.rew"))
SOURCES = [p.read_text() for p in CORPUS]

TOKEN = re.compile(r'\s+|#[^\n]*|\d+(?:\.\d+)?(?:[eE][+-]?\d+)?|[A-Za-z_]\w*|"[^"\n]*"|\.\.|[<>=!]=|.', re.S)
NUMBERS = "1e999 -1e999 1e308 0 -0 0.0 1e-320 99999999999999999999999 .5 inf -inf".split()
WORDS = (
    "env signal term param reward nominal family in step real sum prod tolerance perturb grid set sample "
    "stratified size inf pi action obs"
).split()

FUZZ = settings(  # four tests, 200 examples in all: seconds, not minutes
    max_examples=50,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example],
)


def assert_clean(text: str) -> None:
    try:
        loads(text, "fuzz.rew")
    except SpecError as err:
        assert err.diagnostics
        for d in err.diagnostics:
            assert isinstance(d, Diagnostic)
            assert render(d, text).startswith(f"fuzz.rew:{d.span.line}:{d.span.col}: ")


def test_corpus_is_not_empty():
    assert len(CORPUS) > 5


@st.composite
def mutated(draw):
    tokens = TOKEN.findall(draw(st.sampled_from(SOURCES)))
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(tokens) - 1))
        op = draw(st.sampled_from(["delete", "duplicate", "swap", "number", "word", "unicode", "truncate"]))
        if op == "delete":
            del tokens[i]
        elif op == "duplicate":
            tokens.insert(i, tokens[i])
        elif op == "swap":
            j = draw(st.integers(0, len(tokens) - 1))
            tokens[i], tokens[j] = tokens[j], tokens[i]
        elif op == "number":
            numbers = [k for k, t in enumerate(tokens) if t[:1].isdigit()] or [i]
            tokens[draw(st.sampled_from(numbers))] = draw(st.sampled_from(NUMBERS))
        elif op == "word":
            tokens[i] = draw(st.sampled_from(WORDS))
        elif op == "unicode":
            tokens.insert(i, draw(st.text(min_size=1, max_size=3)))
        else:
            tokens = tokens[:i]
        if not tokens:
            break
    return "".join(tokens)


@FUZZ
@given(mutated())
def test_mutated_specs_fail_cleanly(text):
    assert_clean(text)


@FUZZ
@given(st.text(max_size=300))
def test_random_text_fails_cleanly(text):
    assert_clean(text)


GRAMMAR_CHARS = "abxyz_019.()[],=+-*/^<>~:#\"' \n"


@FUZZ
@given(st.lists(st.sampled_from(WORDS + list(GRAMMAR_CHARS)), max_size=80).map(" ".join))
def test_random_token_soup_fails_cleanly(text):
    assert_clean(text)


# --- well-formed files with random expressions: reach the type, interval and family checks ------

LEAVES = st.one_of(
    st.sampled_from(
        ["height", "speed", "u", "t0", "k", "h", "inf", "pi", "[1, -2]", "(speed > 0)", "'linear'", "(0, 1)"]
    ),
    st.sampled_from(["0", "1", "-1", "0.5", "2", "1e300", "1e-300", "3"]),
)
FUNCTIONS = ["abs", "sqrt", "exp", "log", "cos", "sin", "tanh", "mean", "norm", "sum", "prod", "min", "max"]


def _compose(children):
    binary = st.tuples(children, st.sampled_from("+-*/^<"), children).map(lambda t: f"({t[0]} {t[1]} {t[2]})")
    unary = st.tuples(st.sampled_from(FUNCTIONS), st.lists(children, min_size=1, max_size=3)).map(
        lambda t: f"{t[0]}({', '.join(t[1])})"
    )
    tolerance = st.tuples(
        children, children, children, st.sampled_from(["gaussian", "linear", "cosine"])
    ).map(lambda t: f'tolerance({t[0]}, bounds=({t[1]}, {t[2]}), margin=1, sigmoid="{t[3]}")')
    other = st.tuples(children, children, children).map(
        lambda t: st.sampled_from(
            [f"clip({t[0]}, {t[1]}, {t[2]})", f"where({t[0]}, {t[1]}, {t[2]})", f"{t[0]}[{t[1]}]"]
        )
    )
    return st.one_of(binary, unary, tolerance, other.flatmap(lambda s: s))


EXPRESSIONS = st.recursive(LEAVES, _compose, max_leaves=8)
FAMILIES = st.sampled_from(
    [
        "perturb(r, loguniform(0.25, 4.0), stratified, size=4)",
        "perturb(r, lognormal(0.5))",
        "grid(r, h = 0 .. 1 step 0.25, k in [0.5, 2])",
        "set(r, r(h=0.5))",
        "sample(r, h ~ uniform(0, 1))",
    ]
)


@FUZZ
@given(EXPRESSIONS, EXPRESSIONS, FAMILIES)
def test_random_well_formed_specs_fail_cleanly(term, reward, family):
    assert_clean(
        "signal height = physics.height()\nsignal speed = physics.speed()\nsignal u = action\n"
        f"param k = 1 in [0.5, 2]\nterm t0 = {term}\n"
        f"reward r(h: real in [0, 1] = 0.5) = sum({reward}, -0.1 * t0)\nfamily f = {family}\n"
    )
