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


# -- n-step windows -----------------------------------------------------------------------------

def _two_envs(capacity=32, nstep=3):
    """Two envs interleaved in the ring (env 0, env 1, env 0, ...), 5 agent steps each. Env 0's
    episode terminates at its step 2; env 1's is truncated at its step 1. A transition's obs is
    100 * env + t, its stored rows 10 * obs + row, its second row padding at t = 1."""
    buf = ReplayBuffer(capacity, obs_dim=1, action_dim=1, repeat=2, stored_dim=1, num_envs=2, nstep=nstep)
    for t in range(5):
        obs = np.array([[t], [100 + t]], np.float32)
        buf.add(obs=obs, action=obs, next_obs=obs + 0.5, terminated=np.array([t == 2, False]),
                stored=10 * obs[:, None, :] + np.arange(2, dtype=np.float32)[None, :, None],
                n_valid=np.array([1 if t == 1 else 2] * 2, np.uint8), truncated=np.array([False, t == 1]))
    return buf


def _by_obs(batch) -> dict:
    out = {}
    for b, key in enumerate(batch["obs"][:, 0].astype(int)):
        out[key] = {name: value[b] for name, value in batch.items()}
    return out


def test_nstep_batches_follow_each_env_and_stop_at_episode_ends():
    """By hand: env 0's window from t = 0 is t = 0, 1, 2 (terminated at 2); from t = 1 it stops
    after t = 2; env 1's from t = 0 stops at the truncation (t = 1) and bootstraps from there; from
    t = 2 it is t = 2, 3, 4 of the next episode. Windows still being collected (t = 3, 4) are never
    drawn."""
    got = _by_obs(_two_envs().sample(np.random.default_rng(0), 2000))
    assert sorted(got) == [0, 1, 2, 100, 101, 102]
    expect = {0: (3, 1.0, 2.5, [0, 1, 2]), 1: (2, 1.0, 2.5, [1, 2]), 2: (1, 1.0, 2.5, [2]),
              100: (2, 0.0, 101.5, [100, 101]), 101: (1, 0.0, 101.5, [101]), 102: (3, 0.0, 104.5, [102, 103, 104])}
    for key, (steps, terminated, next_obs, window) in expect.items():
        b = got[key]
        assert b["steps"] == steps and b["terminated"] == terminated and b["next_obs"][0] == next_obs
        np.testing.assert_array_equal(b["stored"][:steps, :, 0], [[10 * o, 10 * o + 1] for o in window])
        rows = [[1, 0] if o % 100 == 1 else [1, 1] for o in window]
        np.testing.assert_array_equal(b["mask"], rows + [[0, 0]] * (3 - steps))
        assert b["action"][0] == key


def test_nstep_one_is_the_plain_batch():
    buf = _two_envs(nstep=1)
    batch = buf.sample(np.random.default_rng(0), 64)
    assert set(batch) == {"obs", "action", "next_obs", "terminated", "stored", "mask"}
    assert batch["stored"].shape == (64, 2, 1) and batch["mask"].shape == (64, 2)
    np.testing.assert_array_equal(batch["next_obs"], batch["obs"] + 0.5)
    assert set(batch["obs"][:, 0].astype(int)) == {0, 1, 2, 3, 4, 100, 101, 102, 103, 104}


def test_nstep_windows_cross_the_end_of_the_ring():
    """A ring of 7 slots after 5 rounds of 2 envs holds the newest 7 transitions, one env's steps
    split across the physical end: the windows are the same as in a ring that never wrapped."""
    wrapped, flat = _two_envs(capacity=7), _two_envs(capacity=32)
    assert wrapped.pos == 3 and wrapped.size == 7
    a, b = (_by_obs(buf.sample(np.random.default_rng(1), 2000)) for buf in (wrapped, flat))
    assert sorted(a) == [2, 101, 102]  # the oldest three left the ring, and their windows with them
    for key in a:
        for name in ("steps", "terminated", "next_obs", "stored", "mask"):
            np.testing.assert_array_equal(a[key][name], b[key][name])


def test_a_full_nstep_replay_restored_from_its_state_samples_exactly_the_same():
    buf = _two_envs(capacity=7)
    other = ReplayBuffer(7, obs_dim=1, action_dim=1, repeat=2, stored_dim=1, num_envs=2, nstep=3)
    other.load_state_dict(buf.state_dict())
    x, y = (b.sample(np.random.default_rng(2), 50) for b in (buf, other))
    assert sorted(set(x["obs"][:, 0])) == [2, 101, 102]
    for name in x:
        np.testing.assert_array_equal(x[name], y[name])


def test_task_replay_samples_nstep_windows_of_each_task():
    from rcrl_backend.replay import TaskReplay

    tasks = TaskReplay(40, [1, 2], lambda capacity: ReplayBuffer(capacity, 1, 1, 2, 1, nstep=2))
    for t in range(4):
        obs = np.array([[t], [100 + t]], np.float32)
        tasks.add(obs, obs, obs + 0.5, np.array([False, t == 1]), np.zeros((2, 2, 1), np.float32),
                  np.full(2, 2, np.uint8))
    batch = tasks.sample(np.random.default_rng(3), 400)
    got = {int(o): (int(s), float(n), float(term), int(task)) for o, s, n, term, task in
           zip(batch["obs"][:, 0], batch["steps"], batch["next_obs"][:, 0], batch["terminated"], batch["task"])}
    assert got == {0: (2, 1.5, 0, 1), 1: (2, 2.5, 0, 1), 2: (2, 3.5, 0, 1),
                   100: (2, 101.5, 1, 2), 101: (1, 101.5, 1, 2), 102: (2, 103.5, 0, 2)}
