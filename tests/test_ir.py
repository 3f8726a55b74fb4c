"""Canonical IR: stable under formatting, sensitive to content, and lossless through an artifact."""

import json

import numpy as np
import pytest

import rewardlang
from rewardlang import ir as IR
from rewardlang.compiler import load_artifact, write_artifact
from rewardlang.diagnostics import SpecError
from rewardlang.loader import loads
from rewardlang.spec import RewardInstance

SPEC = """
env dmc("hopper", "hop")
signal height = physics.height()
signal speed  = physics.speed()
term standing = tolerance(height, bounds=(0.6, 2.0))
term hopping  = tolerance(speed, bounds=(2.0, inf), margin=1.0, value_at_margin=0.5, sigmoid="linear")
reward hop = prod(standing ^ 1.0, hopping ^ 1.0)
reward stand_at(h: real in [0.3, 0.7]) = tolerance(height, bounds=(h, h), margin=0.1)
nominal hop
family prc    = perturb(hop, loguniform(0.25, 4.0), stratified, size=8)
family height = grid(stand_at, h = 0.30 .. 0.70 step 0.1)
"""

REFORMATTED = """# the same spec, laid out differently
env dmc( "hopper" , "hop" )

signal height = physics.height()     # torso height
signal speed = physics.speed()
term standing = tolerance(height,
                          bounds = (0.6, 2.0))
term hopping = tolerance(speed, sigmoid="linear", margin=1, bounds=(2, inf), value_at_margin=0.5)
reward hop = prod(standing^1, hopping^1)
reward stand_at(h: real in [0.3, 0.7]) = tolerance(height, bounds=(h, h), margin=0.1)
nominal hop
family prc = perturb(hop, loguniform(0.25, 4), stratified, size=8)
family height = grid(stand_at, h = 0.3 .. 0.7 step 0.1)
"""


def test_hash_ignores_whitespace_comments_and_keyword_order():
    a, b = rewardlang.compile(loads(SPEC)), rewardlang.compile(loads(REFORMATTED))
    assert IR.canonical_json(a.ir) == IR.canonical_json(b.ir)
    assert a.hash == b.hash and len(a.hash) == 64


def test_hash_changes_with_content_and_seed():
    base = rewardlang.compile(loads(SPEC))
    changed = rewardlang.compile(loads(SPEC.replace("(0.6, 2.0)", "(0.65, 2.0)")))
    assert changed.hash != base.hash
    assert rewardlang.compile(loads(SPEC), seed=1).hash != base.hash


def test_canonical_json_has_sorted_keys_and_no_nan_literals():
    text = IR.canonical_json(rewardlang.compile(loads(SPEC)).ir)
    assert "Infinity" not in text and '"inf"' in text
    data = json.loads(text)
    assert list(data) == sorted(data)
    assert data["terms"][1]["expr"][0] == "Call"


def test_artifact_decodes_its_ir_when_the_source_no_longer_checks(tmp_path):
    c = rewardlang.compile(loads(SPEC, "hop.rew"), seed=2)
    path = write_artifact(c, tmp_path)
    doc = json.loads(path.read_text())
    doc["source"] = doc["source"].replace("reward hop", "reward hop hop")  # no longer parses
    path.write_text(json.dumps(doc))
    back = load_artifact(tmp_path)
    assert back.hash == c.hash and back.spec.rewards["hop"].span == c.spec.rewards["hop"].span
    np.testing.assert_array_equal(back.family("prc").members, c.family("prc").members)


def test_expressions_round_trip_through_the_ir():
    spec = loads(SPEC)
    for term in spec.terms.values():
        encoded = IR.encode_expr(term.expr)
        assert IR.encode_expr(IR.decode_expr(encoded, term.span)) == encoded


def test_artifact_rebuilds_the_same_compiled_spec(tmp_path):
    spec = loads(SPEC, "hop.rew")
    c = rewardlang.compile(spec, seed=3)
    path = write_artifact(c, tmp_path)
    assert path.name.endswith(".ir.json")
    assert (tmp_path / path.name.replace(".ir.json", ".sha256")).read_text().startswith(c.hash)
    back = load_artifact(tmp_path)
    assert back.hash == c.hash and back.spec.source == spec.source
    assert back.spec.rewards["hop"].span == spec.rewards["hop"].span
    assert back.spec.terms["hopping"].expr.span == spec.terms["hopping"].expr.span
    np.testing.assert_array_equal(back.family("prc").members, c.family("prc").members)
    rng = np.random.default_rng(0)
    sig = {"height": rng.uniform(0, 2, 20), "speed": rng.uniform(0, 3, 20)}
    np.testing.assert_array_equal(back.store(sig), c.store(sig))
    psi = c.family("height").members
    np.testing.assert_array_equal(back.reward_np(psi[:, None], c.store(sig)),
                                  c.reward_np(psi[:, None], c.store(sig)))


def test_an_edited_artifact_is_a_spec_error(tmp_path):
    path = write_artifact(rewardlang.compile(loads(SPEC, "hop.rew")), tmp_path)
    doc = json.loads(path.read_text())
    doc["hash"] = "0" * 64
    path.write_text(json.dumps(doc))
    with pytest.raises(SpecError) as err:
        load_artifact(tmp_path)
    assert [d.code for d in err.value.diagnostics] == ["E703"]


def test_a_reward_outside_the_psi_layout_is_a_spec_error():
    c = rewardlang.compile(loads(SPEC + "reward still = standing\n", "hop.rew"))
    with pytest.raises(SpecError) as err:
        c.psi_of(RewardInstance("still"))
    assert [d.code for d in err.value.diagnostics] == ["E701"]


PARAMETERIZED_NOMINAL = """
env dmc("hopper", "hop")
signal height = physics.height()
signal speed  = physics.speed()
term hopping  = tolerance(speed, bounds=(2.0, inf), margin=1.0, value_at_margin=0.5, sigmoid="linear")
reward hop = prod(hopping ^ 1.0)
reward stand_at(h: real in [0.3, 0.7]) = sum(1.0 * tolerance(height, bounds=(h, 2)), 0.5 * hopping)
nominal stand_at(h=0.5)
family prc = perturb(stand_at, loguniform(0.5, 2), size=4)
"""


@pytest.mark.parametrize("other", ["family tasks = set(hop, stand_at(h=0.4))",
                                   "family heights = grid(stand_at, h = 0.3 .. 0.7 step 0.1)",
                                   "family heights = sample(stand_at, h ~ uniform(0.3, 0.7))"])
def test_a_perturbed_parameterized_nominal_compiles_beside_families_that_vary_it(other):
    compiled = rewardlang.compile(loads(PARAMETERIZED_NOMINAL + other + "\n"))
    h = next(s.index for s in compiled.psi_slots if s.label == "stand_at.h")
    members = compiled.family("prc").members
    np.testing.assert_array_equal(members[:, h], 0.5)  # perturbed around the nominal's h
    # at height 0.45 the reward reads h: below h = 0.5 standing is 0, the hopping term (speed 2.5) 1
    stored = compiled.store({"height": np.float64(0.45), "speed": np.float64(2.5)})
    rewards = compiled.reward_np(members, np.broadcast_to(stored, (len(members), len(stored))))
    weights = members[:, [s.index for s in compiled.psi_slots if s.kind == "coefficient"]]
    np.testing.assert_allclose(rewards, weights[:, 1], rtol=1e-6)
    assert len(set(weights[:, 1])) == len(members)
