"""The built-in registry: the docs list every built-in with its signature, and each built-in's
rules agree with its generated code (NumPy and JAX alike, values inside the proven interval)."""

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rewardlang
from rewardlang.builtins import BUILTINS
from rewardlang.check.static import evaluate
from rewardlang.loader import loads
from rewardlang.parser import parse

DOCS = Path(__file__).parent.parent / "docs" / "language.md"
PREAMBLE = 'env dmc("cheetah", "run")\nsignal x = physics.speed()\nsignal a = action\n'

# One use of every built-in; a new built-in needs one here (the test below insists).
EXAMPLES = {
    "tolerance": 'tolerance(x, bounds=(-0.5, 1), margin=2, sigmoid="long_tail")',
    "abs": "abs(x - 1)",
    "sqrt": "sqrt(abs(x))",
    "exp": "exp(-x * x)",
    "log": "log(1 + x * x)",
    "cos": "cos(3 * x)",
    "sin": "sin(x) * 2",
    "tanh": "tanh(x)",
    "atan": "atan(2 * x)",
    "asin": "asin(clip(x / 3, -1, 1))",
    "acos": "acos(tanh(x))",
    "atan2": "atan2(sin(x), cos(x)) + sum(atan2(a, 1 + x * x))",
    "mod": "mod(x + pi, 2 * pi) - pi + sum(mod(a, 0.5))",
    "mean": "mean(a * x)",
    "norm": "norm(a - 0.5)",
    "clip": "clip(x, -0.5, 2)",
    "where": "where(x > 0.2, x, 1 - x)",
    "sum": "sum(a) + sum(x, 2 * x, 1)",
    "prod": "prod(a) + prod(x, x - 1)",
    "min": "min(a) + min(x, 0.5, -x)",
    "max": "max(a * x) - max(x, 0)",
}


def _documented_rows() -> list[tuple[str, str]]:
    text = DOCS.read_text()
    table = text[text.index("| built-in | meaning |"):].split("\n\n")[0]
    return re.findall(r"^\| `([^`]+)` \| (.+) \|$", table, re.M)


def test_docs_list_every_builtin_with_its_signature_and_doc_line():
    assert _documented_rows() == [(b.signature, b.doc) for b in BUILTINS.values()]


def test_every_builtin_has_an_example_here():
    assert set(EXAMPLES) == set(BUILTINS)


@pytest.fixture(scope="module")
def compiled():
    terms = "".join(f"term t_{name} = {expr}\n" for name, expr in EXAMPLES.items())
    total = " + ".join(f"t_{name}" for name in EXAMPLES)
    spec = loads(PREAMBLE + terms + f"reward r = {total}\n")
    return spec, rewardlang.compile(spec)


def test_every_builtin_computes_inside_its_proven_interval(compiled):
    spec, c = compiled
    rng = np.random.default_rng(0)
    signals = {"x": rng.normal(0, 2, 512), "a": rng.uniform(-1, 1, (512, 6))}
    values = c.term_values(signals)
    for name in EXAMPLES:
        lo, hi = spec.terms[f"t_{name}"].interval
        v = values[f"t_{name}"]
        assert np.isfinite(v).all() and (v >= lo - 1e-9).all() and (v <= hi + 1e-9).all(), name


def test_every_builtin_lowers_alike_to_numpy_and_jax(compiled):
    _, c = compiled
    rng = np.random.default_rng(1)
    stored = c.store({"x": rng.normal(0, 2, 256), "a": rng.uniform(-1, 1, (256, 6))})
    psi = np.broadcast_to(c.nominal_psi, (256, c.psi_size))
    expected = c.reward_np(psi, stored)
    np.testing.assert_allclose(np.asarray(jax.jit(c.reward)(jnp.asarray(psi), jnp.asarray(stored))),
                               expected, rtol=2e-5, atol=2e-5)
    single = np.array([c.reward_np(c.nominal_psi, row) for row in stored[:16]])
    np.testing.assert_allclose(single, expected[:16], rtol=1e-12)


@pytest.mark.parametrize("expr, value", [
    ("clip(3, 0, 1)", 1.0), ("min(2, -1, 4)", -1.0), ("max(2)", 2.0), ("sum(1, 2, 3)", 6.0),
    ("prod(2, 3)", 6.0), ("where(1 > 2, 5, 7)", 7.0), ("sqrt(16) + abs(-1)", 5.0),
    ("norm(-3)", 3.0), ("mean(4)", 4.0), ("1 / 0", float("inf")), ("10 ^ 400", float("inf")),
])
def test_static_values_follow_the_generated_arithmetic(expr, value):
    e = parse(f"reward r = {expr}").decls[0].expr
    assert evaluate(e) == value


@pytest.mark.parametrize("expr, expected", [
    ("atan2(1, -1)", np.arctan2(1, -1)), ("atan2(-0.5, 2)", np.arctan2(-0.5, 2)), ("atan(3)", np.arctan(3)),
    ("asin(0.5)", np.arcsin(0.5)), ("acos(-1)", np.pi), ("mod(-1, 3)", 2.0), ("mod(7.5, -2)", np.mod(7.5, -2)),
    ("mod(3 * pi + pi, 2 * pi) - pi", -np.pi),
])
def test_the_inverse_trigonometric_and_modulo_built_ins_are_numpys(expr, expected):
    e = parse(f"reward r = {expr}").decls[0].expr
    assert evaluate(e) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("expr, interval", [
    ("atan2(s, c)", (-np.pi, np.pi)), ("atan2(abs(s), c)", (0.0, np.pi)),
    ("atan2(s, 1 + c * c)", (-np.pi / 4, np.pi / 4)), ("acos(clip(s, -1, 1))", (0.0, np.pi)),
    ("atan(s)", (-np.pi / 4, np.pi / 4)), ("mod(s * 10, 3)", (0.0, 3.0)), ("mod(abs(s) * 2, 3)", (0.0, 2.0)),
])
def test_their_intervals_are_proven(expr, interval):
    spec = loads('env gym("Pendulum-v1")\nsignal c = obs[0] in [-1, 1]\nsignal s = obs[1] in [-1, 1]\n'
                 f"term t = {expr}\nreward r = t\n")
    lo, hi = spec.terms["t"].interval
    assert lo == pytest.approx(interval[0]) and hi == pytest.approx(interval[1])


def test_asin_of_a_value_outside_its_domain_is_an_error():
    with pytest.raises(rewardlang.SpecError, match="E506"):
        loads(PREAMBLE + "term t = asin(x)\nreward r = t\n")
