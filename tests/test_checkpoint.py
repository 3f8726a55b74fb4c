"""Checkpoints: exact round trip of a pytree with typed keys, atomic replacement, keep-last-k."""

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rcrl_backend import checkpoint


def _state(x: float):
    return {"w": jnp.full((3, 2), x), "opt": (jnp.zeros(4), jnp.asarray(7, jnp.int32)),
            "key": jax.random.key(int(x))}


def test_round_trip_is_exact(tmp_path):
    state = _state(1.5)
    arrays = {"replay/obs": np.arange(6.0).reshape(3, 2), "key": np.asarray([1, 2], np.uint32)}
    path = checkpoint.save(tmp_path, 100, state, arrays, {"env_steps": 100, "rng": {"a": 2**70}})
    restored, got_arrays, meta = checkpoint.load(path, _state(0.0))
    assert meta["env_steps"] == 100 and meta["step"] == 100 and meta["rng"]["a"] == 2**70
    np.testing.assert_array_equal(restored["w"], state["w"])
    assert restored["opt"][1].dtype == jnp.int32
    np.testing.assert_array_equal(jax.random.key_data(restored["key"]), jax.random.key_data(state["key"]))
    np.testing.assert_array_equal(got_arrays["replay/obs"], arrays["replay/obs"])


def test_keeps_the_newest_and_points_at_it(tmp_path):
    for step in (10, 20, 30):
        checkpoint.save(tmp_path, step, _state(step), {}, {}, keep=2)
    names = [p.name for p in checkpoint.complete(tmp_path)]
    assert names == ["step_000000000020", "step_000000000030"]
    assert (tmp_path / "latest").read_text() == "step_000000000030"
    assert checkpoint.latest(tmp_path).name == "step_000000000030"


def test_a_failed_save_leaves_the_previous_checkpoint(tmp_path):
    checkpoint.save(tmp_path, 10, _state(1.0), {"a": np.ones(2)}, {})
    with pytest.raises(TypeError):
        checkpoint.save(tmp_path, 20, _state(2.0), {"a": np.ones(2)}, {"bad": object()})
    assert [p.name for p in checkpoint.complete(tmp_path)] == ["step_000000000010"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]
    restored, _, _ = checkpoint.load(checkpoint.latest(tmp_path), _state(0.0))
    assert float(restored["w"][0, 0]) == 1.0


def test_a_mismatched_template_is_refused(tmp_path):
    path = checkpoint.save(tmp_path, 1, _state(1.0), {}, {})
    with pytest.raises(ValueError, match="agent array"):
        checkpoint.load(path, {**_state(0.0), "w": jnp.zeros((4, 2))})


@flax.struct.dataclass
class _StateV1:
    params: dict
    opt: tuple
    step: jax.Array


@flax.struct.dataclass
class _StateV2:  # the same state after a release that added a field
    params: dict
    opt: tuple
    step: jax.Array
    ema: dict


def test_a_checkpoint_loads_after_a_field_is_added_to_the_agent_state(tmp_path):
    """Leaves are stored by name, so the old ones are found again and the new field keeps the
    initial value of the template it is loaded into."""
    old = _StateV1({"w": jnp.arange(6.0).reshape(3, 2)}, (jnp.ones(4), jnp.asarray(3, jnp.int32)),
                   jnp.asarray(42, jnp.int32))
    path = checkpoint.save(tmp_path, 5, old, {}, {})
    template = _StateV2({"w": jnp.zeros((3, 2))}, (jnp.zeros(4), jnp.asarray(0, jnp.int32)),
                        jnp.asarray(0, jnp.int32), {"w": jnp.full((3, 2), 0.5)})
    restored, _, meta = checkpoint.load(path, template)
    np.testing.assert_array_equal(restored.params["w"], old.params["w"])
    np.testing.assert_array_equal(restored.opt[0], old.opt[0])
    assert int(restored.step) == 42 and int(restored.opt[1]) == 3
    np.testing.assert_array_equal(restored.ema["w"], template.ema["w"])
    assert meta["initialized"] == ["ema/w"]


def test_an_array_the_agent_has_no_place_for_is_refused(tmp_path):
    path = checkpoint.save(tmp_path, 1, {**_state(1.0), "extra": jnp.zeros(2)}, {}, {})
    with pytest.raises(ValueError, match="no place for: extra"):
        checkpoint.load(path, _state(0.0))
