"""The replay ring buffer: wrap-around, uniform sampling, row masks, filled-part save/restore."""

import numpy as np

from rcrl_backend.replay import ReplayBuffer, row_mask


def _fill(buf, n, start=0):
    i = np.arange(start, start + n, dtype=np.float32)
    buf.add(obs=i[:, None].repeat(3, 1), action=-i[:, None].repeat(2, 1), next_obs=i[:, None].repeat(3, 1) + 0.5,
            terminated=(i % 2), stored=np.broadcast_to(i[:, None, None], (n, 2, 4)),
            n_valid=np.where(i % 3 == 0, 1, 2).astype(np.uint8))


def test_ring_wraps_and_keeps_the_newest():
    buf = ReplayBuffer(5, obs_dim=3, action_dim=2, repeat=2, stored_dim=4)
    _fill(buf, 3)
    _fill(buf, 4, start=3)
    assert buf.size == 5 and buf.pos == 2
    assert sorted(buf.data["obs"][:, 0]) == [2, 3, 4, 5, 6]


def test_sample_is_consistent_and_masked():
    buf = ReplayBuffer(100, obs_dim=3, action_dim=2, repeat=2, stored_dim=4)
    _fill(buf, 50)
    batch = buf.sample(np.random.default_rng(0), 64)
    assert batch["stored"].shape == (64, 2, 4) and batch["mask"].shape == (64, 2)
    i = batch["obs"][:, 0]
    np.testing.assert_array_equal(batch["next_obs"][:, 0], i + 0.5)
    np.testing.assert_array_equal(batch["action"][:, 0], -i)
    np.testing.assert_array_equal(batch["mask"][:, 1], (i % 3 != 0).astype(np.float32))
    assert batch["obs"].max() < 50


def test_uniform_sampling_covers_the_buffer():
    buf = ReplayBuffer(10, obs_dim=3, action_dim=2, repeat=2, stored_dim=4)
    _fill(buf, 10)
    counts = np.bincount(buf.sample(np.random.default_rng(1), 20_000)["obs"][:, 0].astype(int), minlength=10)
    assert counts.min() > 1700 and counts.max() < 2300


def test_state_dict_saves_only_the_filled_part_in_order():
    buf = ReplayBuffer(6, obs_dim=3, action_dim=2, repeat=2, stored_dim=4)
    _fill(buf, 4)
    state = buf.state_dict()
    assert state["obs"].shape == (4, 3)
    _fill(buf, 5, start=4)  # wraps: holds 3..8
    state = buf.state_dict()
    np.testing.assert_array_equal(state["obs"][:, 0], [3, 4, 5, 6, 7, 8])
    other = ReplayBuffer(6, obs_dim=3, action_dim=2, repeat=2, stored_dim=4)
    other.load_state_dict(state)
    assert other.size == 6
    for name in state:
        if name != "size":
            np.testing.assert_array_equal(other.state_dict()[name], state[name])
    _fill(other, 1, start=9)  # the oldest (3) is overwritten next
    assert sorted(other.data["obs"][:, 0]) == [4, 5, 6, 7, 8, 9]


def test_row_mask():
    np.testing.assert_array_equal(row_mask(np.array([1, 2, 0]), 2), [[1, 0], [1, 1], [0, 0]])
