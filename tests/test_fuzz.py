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
NUMBERS = [
    "1e999",
    "-1e999",
    "1e308",
    "0",
    "-0",
    "0.0",
    "1e-320",
    "99999999999999999999999",
    ".5",
    "inf",
    "-inf",
]
WORDS = [
    "env",
    "signal",
    "term",
    "param",
    "reward",
    "nominal",
    "family",
    "in",
    "step",
    "real",
    "sum",
    "prod",
    "tolerance",
    "perturb",
    "grid",
    "set",
    "sample",
    "stratified",
    "size",
    "inf",
    "pi",
    "action",
    "obs",
]

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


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
