"""No input, however malformed, gets past the library as anything but a Spec or a SpecError, and
whatever checks compiles and runs.

Random text, and random token-level mutations of every shipped spec and of the DESIGN.md example:
deleted, duplicated and swapped tokens, truncation, inserted unicode, numbers replaced by huge or
degenerate ones. Every diagnostic must also render. Then specs bound to real dm_control and
gymnasium envs, with random expressions over their real sources, params, rewards with params and
families of every kind: each one that checks must compile, and its NumPy and JAX rewards must
agree, be finite where the proven interval is finite and stay inside it (`adversarial/evaluate.py`).
The examples are derandomized, so a run in CI is reproducible.
"""

import re
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rewardlang
from adversarial.evaluate import assert_runs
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
    derandomize=True,
    database=None,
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


# --- env-bound specs: binding, shapes, intervals and the compiler -----------------------------

# Each env with real sources of it: (signal name, source, shape). Every spec declares them all, so
# each env is bound and rolled out once per session.
ENVS = {
    "cheetah": ('env dmc("cheetah", "run")', [("speed", "physics.speed()", ()), ("z", "qpos.rootz", ()),
                                             ("a", "action", (6,)), ("vel", "sensor.torso_subtreelinvel", (3,)),
                                             ("torso", "body.torso", (3,))]),
    "walker": ('env dmc("walker", "walk")', [("up", "physics.torso_upright()", ()),
                                            ("height", "physics.torso_height()", ()),
                                            ("vx", "physics.horizontal_velocity()", ()), ("a", "action", (6,)),
                                            ("ori", "physics.orientations()", (14,))]),
    "half_cheetah": ('env gym("HalfCheetah-v5")', [("vx", "info.x_velocity", ()), ("x", "data.qpos[0]", ()),
                                                   ("a", "action", (6,)), ("qv", "data.qvel[1:3]", (2,)),
                                                   ("o", "obs", (17,))]),
    "cartpole": ('env gym("CartPole-v1")', [("a", "action", ()), ("o", "obs", (4,))]),
}
LITERALS = st.sampled_from(["0", "1", "-1", "0.5", "2", "3", "0.1", "10", "pi"])
POSITIVE = st.sampled_from(["0.5", "1", "2", "10"])
RANGES = st.sampled_from(["", "", "", " in [-1, 1]", " in [0, 2]", " in [-10, 10]"])
SIGMOIDS = st.sampled_from(["gaussian", "hyperbolic", "long_tail", "reciprocal", "cosine", "linear",
                            "quadratic", "tanh_squared"])
UNARY = ["abs", "sqrt", "exp", "log", "cos", "sin", "tanh"]


def expressions(scalars: list[str], vectors: list[str], depth: int = 2):
    """(scalar, vector) expression strategies over the given leaves, nested at most `depth` deep;
    a vector appears in a scalar position only under a reduction or an index."""
    scalar_leaf = st.one_of(st.sampled_from(scalars), LITERALS)
    vector_leaf = st.sampled_from(vectors) if vectors else None

    def binary(x, y):
        ops = st.sampled_from(["+", "-", "*", "/", "^", "<", ">", ">=", "=="])
        return st.tuples(x, ops, y).map(lambda t: f"({t[0]} {t[1]} {t[2]})")

    def nodes(x, value):
        """Expressions of x's shape: x combined with `value` (a scalar or of x's shape)."""
        unary = st.tuples(st.sampled_from(UNARY + ["-"]), x).map(lambda t: f"{t[0]}({t[1]})")
        tolerance = st.tuples(x, LITERALS, LITERALS, st.sampled_from(["0.5", "1", "2"]), SIGMOIDS).map(
            lambda t: f'tolerance({t[0]}, bounds=(min({t[1]}, {t[2]}), max({t[1]}, {t[2]})), margin={t[3]}, '
                      f'sigmoid="{t[4]}", value_at_margin=0.1)')
        other = st.tuples(x, value, POSITIVE).flatmap(lambda t: st.sampled_from([
            f"clip({t[0]}, -{t[2]}, {t[2]})", f"where({t[0]} > 0, {t[0]}, {t[1]})", f"max({t[0]}, {t[1]})",
            f"min({t[0]}, {t[1]})"]))
        return st.one_of(binary(x, value), unary, tolerance, other)

    scalar, vector = scalar_leaf, vector_leaf
    for _ in range(depth):
        if vectors:
            reduced = st.tuples(st.sampled_from(["sum", "mean", "norm", "max", "min", "prod"]), vector).map(
                lambda t: f"{t[0]}({t[1]})")
            scalar, vector = (
                st.one_of(scalar_leaf, nodes(scalar, scalar), reduced, vector.map(lambda v: f"({v})[0]")),
                st.one_of(vector_leaf, nodes(vector, st.one_of(scalar, vector)), binary(scalar, vector)))
        else:
            scalar = st.one_of(scalar_leaf, nodes(scalar, scalar))
    return scalar, vector


@st.composite
def env_bound_specs(draw, typed: bool = True):
    """A spec over one env's real sources: two terms, a plain and a parameterized reward, families."""
    env_line, sources = ENVS[draw(st.sampled_from(sorted(ENVS)))]
    lines = [env_line]
    for name, source, shape in sources:
        lines.append(f"signal {name} = {source}{draw(RANGES) if shape == () else ''}")
    scalars = [n for n, _, shape in sources if shape == ()] + ["k"]
    shapes = sorted({shape for _, _, shape in sources if shape != ()})
    if typed and shapes:  # one vector shape per spec, so that vectors broadcast
        shapes = [draw(st.sampled_from(shapes))]
    vectors = [n for n, _, shape in sources if shape in shapes]
    scalar, vector = expressions(scalars, vectors)
    anything = st.one_of(scalar, vector) if vectors else scalar
    lines.append("param k = 1 in [0.5, 2]")
    lines.append(f"term t0 = {draw(scalar if typed else anything)}")
    lines.append(f"term t1 = {draw(st.one_of(scalar, anything) if not typed else scalar)}")
    scalar_p, _ = expressions(scalars + ["t0", "t1", "p"], vectors)
    factor = st.one_of(st.sampled_from(["t0", "t1"]), scalar if typed else anything).map(
        lambda e: f"tolerance({e}, bounds=(0, 1), margin=1)")
    combine = st.one_of(
        st.lists(st.tuples(LITERALS, st.sampled_from(["t0", "t1"])), min_size=1, max_size=3).map(
            lambda ts: "sum(" + ", ".join(f"{w} * {t}" for w, t in ts) + ")"),
        st.lists(st.tuples(st.one_of(factor, st.sampled_from(["abs(t0)", "(t1 > 0)", "exp(-abs(t0))"])),
                           st.sampled_from(["1.0", "0.5", "2"])), min_size=1, max_size=3).map(
            lambda fs: "prod(" + ", ".join(f"{f} ^ {e}" for f, e in fs) + ")"),
        scalar if typed else anything,
    )
    lines.append(f"reward r = {draw(combine)}")
    lines.append(f"reward rp(p: real in [0, 1] = 0.5) = sum(1.0 * {draw(scalar_p)}, k * t0)")
    lines.append("nominal r")
    families = [
        "perturb(r, loguniform(0.5, 2), stratified, size=4)", "perturb(r, lognormal(0.3))",
        "perturb(rp, loguniform(0.25, 4))", "grid(rp, p = 0 .. 1 step 0.5)", "grid(rp, p in [0, 1], k in [0.5, 2])",
        "set(r, rp(p=0.25), rp)", "sample(rp, p ~ uniform(0, 1), k ~ loguniform(0.5, 2))",
    ]
    for i, fam in enumerate(draw(st.lists(st.sampled_from(families), max_size=3, unique=True))):
        lines.append(f"family f{i} = {fam}")
    return "\n".join(lines) + "\n"


ENV_FUZZ = settings(FUZZ, max_examples=30, suppress_health_check=list(HealthCheck))


def check_compile_run(text: str) -> None:
    """A SpecError whose diagnostics render, or a spec that compiles and runs."""
    try:
        spec = loads(text, "fuzz.rew")
    except SpecError:
        assert_clean(text)
        return
    assert_runs(spec, rewardlang.compile(spec))


@ENV_FUZZ
@given(env_bound_specs())
def test_every_well_typed_env_bound_spec_that_checks_compiles_and_its_rewards_agree(text):
    check_compile_run(text)


@settings(ENV_FUZZ, max_examples=60)
@given(env_bound_specs(typed=False))
def test_ill_typed_env_bound_specs_fail_cleanly_or_run(text):
    check_compile_run(text)
