"""Long chains and wide calls: parse, check, compile, evaluate and round-trip without recursion errors."""

import json
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

import rewardlang
from rewardlang.cli import app
from rewardlang.compiler import load_artifact, write_artifact
from rewardlang.diagnostics import SpecError
from rewardlang.parser import MAX_CHAIN, MAX_DEPTH

HEAD = 'env dmc("cheetah", "run")\nsignal speed = physics.speed()\n'


def chain_of_terms(n: int) -> str:
    """One term per line, each using the one before: inlined, a tree n levels deep."""
    lines = ["term t0 = speed"] + [f"term t{i} = t{i - 1} + 0.001 * speed" for i in range(1, n)]
    return HEAD + "\n".join(lines) + f"\nreward r = t{n - 1}\n"


def rewards_at(spec_text: str, speed: float, tmp_path=None):
    """The nominal reward at one speed in NumPy and JAX (and after an artifact round trip)."""
    compiled = rewardlang.compile(rewardlang.loads(spec_text))
    stored = compiled.store({"speed": np.float64(speed)})
    values = [float(compiled.reward_np(compiled.nominal_psi, stored)),
              float(compiled.reward(jnp.asarray(compiled.nominal_psi), jnp.asarray(stored)))]
    if tmp_path is not None:
        write_artifact(compiled, tmp_path)
        again = load_artifact(tmp_path)
        assert again.hash == compiled.hash
        values.append(float(again.reward_np(again.nominal_psi, stored)))
    return values


@pytest.mark.parametrize("n", [200, 5000])
def test_a_flat_sum_of_thousands_of_operands_compiles_and_evaluates(n, tmp_path):
    text = HEAD + "reward r = " + " + ".join(f"{i % 5 + 1} * speed" for i in range(n)) + "\n"
    expected = 2.0 * sum(i % 5 + 1 for i in range(n))
    values = rewards_at(text, 2.0, tmp_path if n < 1000 else None)
    assert values == pytest.approx([expected] * len(values), rel=1e-6)


def test_a_long_product_and_a_mixed_chain_compile():
    product = HEAD + "reward r = " + " * ".join(["(1 + 0.001 * speed)"] * 2000) + "\n"
    assert rewards_at(product, 1.0) == pytest.approx([1.001 ** 2000] * 2, rel=1e-4)
    mixed = HEAD + "reward r = speed" + "".join(f" {'+-'[i % 2]} speed / 2" for i in range(3001)) + "\n"
    assert rewards_at(mixed, 4.0) == pytest.approx([6.0] * 2)


def test_a_chain_of_thousands_of_terms_compiles_and_round_trips(tmp_path):
    text = chain_of_terms(3000)
    assert rewards_at(text, 1.0, tmp_path) == pytest.approx([1.0 + 2.999] * 3, rel=1e-5)


def test_a_sum_of_three_thousand_arguments_compiles_perturbed():
    text = HEAD + "reward r = sum(" + ", ".join(f"{i % 3} * speed" for i in range(3000)) + ")\n"
    text += "family p = perturb(r, loguniform(0.5, 2), size=2)\n"
    compiled = rewardlang.compile(rewardlang.loads(text))
    assert compiled.family("p").size == 2 and compiled.psi_size == 3001
    stored = compiled.store({"speed": np.float64(1.0)})
    assert float(compiled.reward_np(compiled.nominal_psi, stored)) == pytest.approx(3000.0)


def test_honest_nesting_of_a_few_hundred_levels_compiles():
    text = HEAD + "reward r = " + "(speed + " * 400 + "1" + ")" * 400 + "\n"
    assert rewards_at(text, 1.0) == pytest.approx([401.0] * 2)
    calls = HEAD + "reward r = " + "abs(" * 300 + "speed" + ")" * 300 + "\n"
    assert rewards_at(calls, -2.0) == pytest.approx([2.0] * 2)


@pytest.mark.parametrize("expr", ["-(" * 100_000 + "speed" + ")" * 100_000,
                                  "(" * 100_000 + "speed" + ")" * 100_000,
                                  "-" * 3000 + "speed"])
def test_hostile_nesting_is_a_clean_depth_diagnostic(expr):
    with pytest.raises(SpecError) as info:
        rewardlang.loads(HEAD + f"term a = {expr}\nreward r = a\n")
    (d,) = info.value.diagnostics
    assert d.code == "E004" and d.span.line == 3


def test_a_chain_longer_than_the_limit_is_a_depth_diagnostic():
    with pytest.raises(SpecError) as info:
        rewardlang.loads(HEAD + "reward r = " + "+".join(["speed"] * (MAX_CHAIN + 2)) + "\n")
    assert info.value.diagnostics[0].code == "E004"
    assert str(MAX_CHAIN) in info.value.diagnostics[0].message and MAX_DEPTH < MAX_CHAIN


def test_deep_specs_leave_the_recursion_limit_as_it_was():
    before = sys.getrecursionlimit()
    rewardlang.compile(rewardlang.loads(chain_of_terms(300)))
    assert sys.getrecursionlimit() == before


def test_check_and_compile_cli_accept_a_ten_thousand_line_file(tmp_path):
    path = tmp_path / "long.rew"
    path.write_text(chain_of_terms(10_000))
    runner = CliRunner()
    checked = runner.invoke(app, ["check", str(path)])
    assert checked.exit_code == 0, checked.output
    compiled = runner.invoke(app, ["compile", str(path), "--json"])
    assert compiled.exit_code == 0, compiled.output
    summary = json.loads(compiled.stdout[compiled.stdout.index("{"):])
    assert summary["stored"]["size"] == 1 and len(summary["terms"]) == 10_000


def test_specs_load_and_compile_from_several_threads_at_once():
    from concurrent.futures import ThreadPoolExecutor

    before = sys.getrecursionlimit()
    text = HEAD + "reward r = " + " + ".join(["speed"] * 1500) + "\n"
    with ThreadPoolExecutor(3) as pool:
        hashes = set(pool.map(lambda _: rewardlang.compile(rewardlang.loads(text)).hash, range(3)))
    assert len(hashes) == 1 and sys.getrecursionlimit() == before
