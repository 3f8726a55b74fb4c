"""Compiled rewards equal hand-written references; stored layouts are what the analysis promises."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dm_control.utils.rewards import tolerance as dm_tolerance

import rewardlang
from rewardlang.loader import loads

DESIGN_EXAMPLE = """
env dmc("hopper", "hop")
signal height = physics.height()
signal speed  = physics.speed()
signal u      = action
term standing = tolerance(height, bounds=(0.6, 2.0))
term hopping  = tolerance(speed, bounds=(2.0, inf), margin=1.0, value_at_margin=0.5, sigmoid="linear")
term effort   = sum(u ^ 2)
reward hop = prod(standing ^ 1.0, hopping ^ 1.0)
reward stand_at(h: real in [0.3, 0.7]) = tolerance(height, bounds=(h, h), margin=0.1)
param k_ctrl = 1.0 in [0.0625, 16]
nominal hop
family prc    = perturb(hop, loguniform(0.25, 4.0), stratified, size=1024)
family height = grid(stand_at, h = 0.30 .. 0.70 step 0.05)
family tasks  = set(hop, stand_at(h=0.5))
"""

LINEAR = """
env gym("HalfCheetah-v5")
signal vx = info.x_velocity
signal a  = action
signal z  = data.qpos[1]
term forward      = vx
term control_cost = sum(a ^ 2)
term height       = z
reward run = sum(1.0 * forward, -0.1 * control_cost, 0.5 * height)
nominal run
family prc = perturb(run, loguniform(0.25, 4.0), stratified)
"""


def _signals(rng, n, **shapes):
    return {name: rng.normal(0.0, 1.5, (n,) + shape) for name, shape in shapes.items()}


def _hop_reference(height, speed, e1, e2):
    standing = dm_tolerance(height, (0.6, 2.0))
    hopping = dm_tolerance(speed, (2.0, np.inf), 1.0, "linear", 0.5)
    return standing ** e1 * hopping ** e2


def test_design_example_compiles_with_expected_layouts():
    c = rewardlang.compile(loads(DESIGN_EXAMPLE))
    labels = [s.label for s in c.stored.slots]
    # hop's exponents vary: its two terms; stand_at's target varies: the signal it reads
    assert labels == ["standing", "hopping", "height"]
    assert c.stored.size == 3 and c.stored["height"].slice == slice(2, 3)
    assert [s.label for s in c.psi_slots] == ["selector", "stand_at.h", "hop.e[standing]",
                                             "hop.e[hopping]"]
    assert c.family("prc").size == 1024 and c.family("height").size == 9
    assert c.family("tasks").size == 2


def test_multiplicative_matches_reference_on_random_inputs():
    c = rewardlang.compile(loads(DESIGN_EXAMPLE))
    rng = np.random.default_rng(0)
    sig = _signals(rng, 500, height=(), speed=(), u=(4,))
    sig["height"] = rng.uniform(0.0, 2.5, 500)
    sig["speed"] = rng.uniform(-1.0, 4.0, 500)
    stored = c.store(sig)
    fam = c.family("prc")
    rows = fam.members[rng.integers(0, fam.size + 1, 500)]
    e1, e2 = rows[:, 2].astype(np.float64), rows[:, 3].astype(np.float64)
    want = _hop_reference(sig["height"], sig["speed"], e1, e2)
    np.testing.assert_allclose(c.reward_np(rows, stored), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(c.reward(rows, stored), want, rtol=1e-5, atol=1e-6)


def test_tolerance_target_family_matches_reference():
    c = rewardlang.compile(loads(DESIGN_EXAMPLE))
    rng = np.random.default_rng(1)
    height = rng.uniform(0.0, 1.0, 300)
    stored = c.store({"height": height, "speed": height, "u": np.zeros((300, 4))})
    fam = c.family("height")
    for row, label in zip(fam.members[1:], fam.labels[1:]):
        h = float(label.split("=")[1].rstrip(")"))
        want = dm_tolerance(height, (h, h), 0.1)
        np.testing.assert_allclose(c.reward_np(row, stored), want, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(c.reward(row, stored), want, rtol=1e-5, atol=1e-6)


def test_linear_matches_reference_and_stores_its_terms():
    c = rewardlang.compile(loads(LINEAR))
    assert [s.label for s in c.stored.slots] == ["forward", "control_cost", "height"]
    rng = np.random.default_rng(2)
    sig = _signals(rng, 400, vx=(), a=(6,), z=())
    stored = c.store(sig)
    psi, _ = c.family("prc").sample(jax.random.PRNGKey(0), 400)
    psi = np.asarray(psi, np.float64)
    want = psi[:, 1] * sig["vx"] + psi[:, 2] * (sig["a"] ** 2).sum(-1) + psi[:, 3] * sig["z"]
    np.testing.assert_allclose(c.reward_np(psi, stored), want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(c.reward(psi, stored), want, rtol=1e-5, atol=1e-5)
    nominal = sig["vx"] - 0.1 * (sig["a"] ** 2).sum(-1) + 0.5 * sig["z"]
    np.testing.assert_allclose(c.reward_np(c.nominal_psi, stored), nominal, rtol=1e-5, atol=1e-5)
    parts = c.nominal_contributions(sig)
    np.testing.assert_allclose(sum(parts.values()), nominal, rtol=1e-12)
    np.testing.assert_allclose(c.term_values(sig)["control_cost"], (sig["a"] ** 2).sum(-1))


def test_set_of_fixed_rewards_stores_each_member_value():
    spec = loads(DESIGN_EXAMPLE.split("family prc")[0] + """
reward stand = prod(standing ^ 1.0, tolerance(height, bounds=(1.0, 1.0), margin=0.5) ^ 2.0)
family tasks = set(hop, stand)
""")
    c = rewardlang.compile(spec)
    assert [s.label for s in c.stored.slots] == ["hop", "stand"]
    rng = np.random.default_rng(3)
    sig = {"height": rng.uniform(0, 2, 50), "speed": rng.uniform(0, 3, 50), "u": np.zeros((50, 4))}
    stored = c.store(sig)
    fam = c.family("tasks")
    np.testing.assert_allclose(c.reward_np(fam.members[1], stored),
                               _hop_reference(sig["height"], sig["speed"], 1.0, 1.0), rtol=1e-6)
    want = dm_tolerance(sig["height"], (0.6, 2.0)) * dm_tolerance(sig["height"], (1, 1), 0.5) ** 2
    np.testing.assert_allclose(c.reward(fam.members[2], stored), want, rtol=1e-5, atol=1e-7)


def test_identical_sub_expressions_are_stored_once():
    spec = loads("""
env gym("HalfCheetah-v5")
signal vx = info.x_velocity
signal a = action
term forward = vx
term cost = sum(a ^ 2)
reward run = sum(1.0 * forward, -0.1 * cost)
reward fast = sum(2.0 * forward, -0.1 * sum(a ^ 2))
nominal run
family prc = perturb(run, loguniform(0.25, 4.0), stratified, size=4)
family prc2 = perturb(fast, lognormal(0.5), size=4)
""")
    c = rewardlang.compile(spec)
    assert [s.label for s in c.stored.slots] == ["forward", "cost"]


def test_vector_stored_slot_is_flattened():
    spec = loads("""
env gym("HalfCheetah-v5")
signal a = action
param k = 0.1 in [0.01, 1.0]
reward r = -sum(k * a ^ 2)
nominal r
family ks = grid(r, k in [0.05, 0.1, 0.2])
""")
    c = rewardlang.compile(spec)
    assert c.stored.size == 6 and c.stored.slots[0].shape == (6,)
    rng = np.random.default_rng(4)
    a = rng.normal(size=(3, 5, 6))
    stored = c.store({"a": a})
    assert stored.shape == (3, 5, 6)
    fam = c.family("ks")
    for row, k in zip(fam.members[1:], [0.05, 0.1, 0.2]):
        np.testing.assert_allclose(c.reward(row, stored), -(k * a ** 2).sum(-1), rtol=1e-5)


def test_jit_vmap_and_broadcasting_over_action_repeat():
    c = rewardlang.compile(loads(DESIGN_EXAMPLE))
    rng = np.random.default_rng(5)
    sig = {"height": rng.uniform(0, 2, (8, 2)), "speed": rng.uniform(0, 3, (8, 2)),
           "u": rng.uniform(-1, 1, (8, 2, 4))}
    stored = jnp.asarray(c.store(sig))  # (B, R, k)
    assert stored.shape == (8, 2, 3)
    psi, _ = c.family("prc").sample(jax.random.PRNGKey(1), 8)
    per_step = jax.jit(c.reward)(psi[:, None, :], stored)
    assert per_step.shape == (8, 2)
    agent_step = per_step.sum(-1)
    by_vmap = jax.vmap(lambda p, s: c.reward(p, s).sum())(psi, stored)
    np.testing.assert_allclose(agent_step, by_vmap, rtol=1e-6)
    members = jnp.asarray(c.family("prc").members)  # every member on every transition
    table = jax.jit(jax.vmap(c.reward, in_axes=(0, None)))(members, stored.reshape(-1, 3))
    assert table.shape == (1025, 16)
    np.testing.assert_allclose(table, c.reward_np(np.asarray(members)[:, None, :],
                                                  np.asarray(stored).reshape(-1, 3)),
                               rtol=1e-5, atol=1e-6)


def test_reward_for_a_family_equals_the_full_reward():
    c = rewardlang.compile(loads(DESIGN_EXAMPLE))
    fam = c.family("prc")
    assert fam.rewards == ("hop",) and c.family("height").rewards == ("hop", "stand_at")
    rng = np.random.default_rng(7)
    stored = rng.uniform(0, 1, (200, c.stored.size)).astype(np.float32)
    rows = fam.members[rng.integers(0, fam.size + 1, 200)]
    np.testing.assert_array_equal(c.reward_for(fam.rewards)(rows, stored), c.reward(rows, stored))


def test_unselected_branch_with_inf_does_not_leak_nan():
    spec = loads("""
env gym("HalfCheetah-v5")
signal vx = info.x_velocity
reward a = 1 / vx
reward b = vx
nominal b
family both = set(a, b)
""")
    c = rewardlang.compile(spec)
    stored = c.store({"vx": np.array([0.0, 1.0])})
    psi_b = c.family("both").members[2]
    assert np.isfinite(np.asarray(c.reward(psi_b, stored))).all()
    assert np.isfinite(c.reward_np(psi_b, stored)).all()
    assert np.isinf(c.reward_np(c.family("both").members[1], stored)[0])


@pytest.mark.parametrize("path", ["specs/dmc/hopper_hop.rew", "specs/gym/half_cheetah.rew"])
def test_shipped_specs_compile_and_twins_agree(path):
    c = rewardlang.compile(rewardlang.load(path))
    rng = np.random.default_rng(6)
    stored = rng.uniform(0.0, 1.0, (64, c.stored.size)).astype(np.float32)
    for name in c.families:
        psi, _ = c.family(name).sample(jax.random.PRNGKey(2), 64)
        np.testing.assert_allclose(c.reward(psi, stored), c.reward_np(np.asarray(psi), stored),
                                   rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize("path", ["specs/dmc/hopper_hop.rew", "specs/dmc/walker_walk.rew",
                                  "specs/gym/ant.rew"])
def test_single_transition_path_equals_batched(path):
    """One env step runs a scalar fast path; it must give the batched path's values exactly."""
    c = rewardlang.compile(rewardlang.load(path))
    rng = np.random.default_rng(8)
    edges = [0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 0.6, 2.0, 1e30]
    for trial in range(20):
        sig = {}
        for name, shape in c.signals:
            value = rng.normal(0, 2, shape)
            if trial % 2:
                value = np.where(rng.uniform(size=shape) < 0.3, rng.choice(edges, shape), value)
            sig[name] = value
        single = c.store(sig)
        batched = c.store({k: np.asarray(v)[None] for k, v in sig.items()})[0]
        np.testing.assert_array_equal(single, batched)
        for name in c.families:
            psi = np.asarray(c.family(name).sample(jax.random.PRNGKey(trial), 1)[0][0])
            np.testing.assert_array_equal(c.reward_np(psi, single),
                                          c.reward_np(psi[None], single[None])[0])


def test_shipped_linear_and_multiplicative_specs_match_references():
    rng = np.random.default_rng(9)
    cheetah = rewardlang.compile(rewardlang.load("specs/gym/half_cheetah.rew"))
    sig = {"vx": rng.normal(0, 3, 300), "a": rng.uniform(-1, 1, (300, 6))}
    fam = cheetah.family("prc")
    rows = fam.members[rng.integers(0, fam.size + 1, 300)].astype(np.float64)
    w_fwd, w_ctrl = rows[:, 1], rows[:, 2]
    want = w_fwd * sig["vx"] + w_ctrl * (sig["a"] ** 2).sum(-1)
    np.testing.assert_allclose(cheetah.reward_np(rows, cheetah.store(sig)), want, rtol=1e-5,
                               atol=1e-5)
    np.testing.assert_allclose(cheetah.reward_np(cheetah.nominal_psi, cheetah.store(sig)),
                               sig["vx"] - 0.1 * (sig["a"] ** 2).sum(-1), rtol=1e-5, atol=1e-5)

    hopper = rewardlang.compile(rewardlang.load("specs/dmc/hopper_hop.rew"))
    sig = {"height": rng.uniform(0, 2.5, 300), "speed": rng.uniform(-1, 4, 300),
           "u": rng.uniform(-1, 1, (300, 4))}
    fam = hopper.family("prc")
    rows = fam.members[rng.integers(0, fam.size + 1, 300)].astype(np.float64)
    want = _hop_reference(sig["height"], sig["speed"], rows[:, 2], rows[:, 3])
    np.testing.assert_allclose(hopper.reward(rows, hopper.store(sig)), want, rtol=1e-5, atol=1e-6)
    small_control = (dm_tolerance(sig["u"], (0, 0), 1, "quadratic", 0).mean(-1) + 4) / 5
    stand = dm_tolerance(sig["height"], (0.6, 2.0)) * small_control
    np.testing.assert_allclose(hopper.reward_np(hopper.family("tasks").members[2], hopper.store(sig)),
                               stand, rtol=1e-6, atol=1e-7)


# --- boolean arithmetic, wide calls and long chains ------------------------------------------

CHEETAH = 'env dmc("cheetah", "run")\nsignal h = physics.speed()\nsignal a = action\n'


def _twins_agree(text: str, n: int = 64) -> np.ndarray:
    """NumPy (batched and single-transition) and JAX rewards of the nominal: equal and finite."""
    c = rewardlang.compile(loads(CHEETAH + text))
    rng = np.random.default_rng(0)
    signals = {"h": rng.normal(0, 2, n), "a": rng.uniform(-1, 1, (n, 6))}
    stored = c.store(signals)
    psi = np.broadcast_to(c.nominal_psi, (n, c.psi_size))
    batched = c.reward_np(psi, stored)
    single = np.array([c.reward_np(c.nominal_psi, c.store({k: v[i] for k, v in signals.items()}))
                       for i in range(n)])
    jitted = np.asarray(jax.jit(c.reward)(jnp.asarray(psi), jnp.asarray(stored)))
    assert np.isfinite(batched).all()
    np.testing.assert_allclose(single, batched, rtol=1e-12)
    np.testing.assert_allclose(jitted, batched, rtol=1e-5, atol=1e-5)
    return batched


@pytest.mark.parametrize("text, reference", [
    ("reward r = sum(-(h > 0.5), h)", lambda h, a: h - (h > 0.5)),
    ("term t = (h > 1) - (h > 2)\nreward r = sum(t)", lambda h, a: (h > 1) & (h <= 2)),
    ("term t = (h > 0) * (a[0] > 0)\nreward r = sum(t, 1)", lambda h, a: 1 + ((h > 0) & (a[:, 0] > 0))),
    ("term t = (h > 0) + (a[0] > 0)\nreward r = sum(t)", lambda h, a: (h > 0) * 1.0 + (a[:, 0] > 0)),
    ("term t = where(h > 0, h, -h) + where((h > 1) - (h > 2), 1, 0)\nreward r = sum(t)",
     lambda h, a: abs(h) + ((h > 1) & (h <= 2))),
    ("term t = sum(a > 0) - mean(a < 0)\nreward r = sum(t)",
     lambda h, a: (a > 0).sum(-1) - (a < 0).mean(-1)),
    ("reward r = prod((h > 0) ^ 1.0, (h < 3) ^ 1.0)\nfamily f = perturb(r, loguniform(0.5, 2))",
     lambda h, a: (h > 0) & (h < 3)),
    ("reward r = h > 0.3", lambda h, a: h > 0.3),
    ("term t = sum([h > 0, h < 1] - 0.5)\nreward r = sum(t)", lambda h, a: (h > 0) * 1.0 + (h < 1) - 1.0),
])
def test_arithmetic_on_comparisons_runs_in_numpy_and_jax(text, reference):
    rng = np.random.default_rng(0)
    h, a = rng.normal(0, 2, 64), rng.uniform(-1, 1, (64, 6))
    np.testing.assert_allclose(_twins_agree(text), reference(h, a) * 1.0, rtol=1e-6)  # stored: float32


@pytest.mark.parametrize("fname, reduce", [("sum", np.sum), ("prod", np.prod), ("min", np.min),
                                           ("max", np.max)])
def test_calls_with_thousands_of_arguments_compile(fname, reduce):
    args = [f"{(i % 7) / 4} * h + {i % 3}" if fname != "prod" else f"1 + {(i % 5) * 1e-4} * h"
            for i in range(3000)]
    values = _twins_agree(f"term t = {fname}({', '.join(args)})\nreward r = t + 0", n=8)
    h = np.random.default_rng(0).normal(0, 2, 8)
    expected = reduce(np.stack([eval(arg, {"h": h}) for arg in args]), axis=0)  # noqa: S307
    np.testing.assert_allclose(values, expected, rtol=1e-6)


def test_a_flat_chain_of_thousands_of_operands_lowers_and_runs():
    """The checker and code generator follow a left-nested chain without recursing per operand."""
    from rewardlang import ast
    from rewardlang.check.intervals import IntervalChecker
    from rewardlang.check.shapes import ShapeChecker
    from rewardlang.codegen.emit import Emitter, build, function
    from rewardlang.codegen.lower import Shapes, lower

    chain = ast.Name("h")
    for i in range(3000):
        chain = ast.BinOp("+" if i % 2 else "-", chain, ast.BinOp("*", ast.Number(float(i % 5)), ast.Name("h")))
    expected = 1 + sum((1 if i % 2 else -1) * (i % 5) for i in range(3000))
    assert ShapeChecker({"h": (3,)}, {}, []).shape(chain) == (3,)
    lo, hi = IntervalChecker({"h": (-1.0, 1.0)}, ShapeChecker({"h": ()}, {}, []), []).interval(chain)
    assert lo <= -abs(expected) and hi >= abs(expected)
    body = Emitter(Shapes(lambda s: ()), lambda node: "h")
    value = body.value(lower(chain, lambda name: ("sig", name.id)))
    fn = build(function("f", "h", [], body, [f"return {value}"]), "f", np)
    assert fn(np.float64(2.0)) == 2.0 * expected


def test_a_vector_literal_of_thousands_of_items_compiles():
    items = ", ".join(f"h * {i % 9}" for i in range(3000))
    values = _twins_agree(f"term v = [{items}]\nreward r = sum(v) + max(v)", n=8)
    h = np.random.default_rng(0).normal(0, 2, 8)
    np.testing.assert_allclose(values, h * sum(i % 9 for i in range(3000)) + np.maximum(8 * h, 0), rtol=1e-6)


def test_terms_and_store_of_constants_keep_one_row_per_transition():
    """A term of params only, and a spec that stores nothing, still have the signals' batch."""
    spec = loads('env dmc("hopper", "stand")\nsignal h = physics.height()\nparam k = 1 in [0.5, 2]\n'
                 "term c = 2 * k\nreward r = sum(k * 2)\nfamily g = grid(r, k in [0.5, 2])\n")
    compiled = rewardlang.compile(spec)
    assert compiled.store({"h": np.zeros((4, 5))}).shape == (4, 5, 0)
    assert compiled.term_values({"h": np.zeros((4, 5))})["c"].shape == (4, 5)
