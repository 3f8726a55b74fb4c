"""Running observation statistics and SimbaV2's return-based reward scale, per family member."""

import numpy as np

from rcrl_backend.normalize import ObsNormalizer, RewardNormalizer, RunningMeanStd


def test_running_moments_match_numpy():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(1000, 4))
    rms = RunningMeanStd((4,), count=0.0)
    for chunk in np.split(data, 10):
        rms.update(chunk)
    np.testing.assert_allclose(rms.mean, data.mean(0), rtol=1e-10)
    np.testing.assert_allclose(rms.var, data.var(0), rtol=1e-10)


def test_obs_normalizer_whitens():
    rng = np.random.default_rng(1)
    norm = ObsNormalizer(3)
    for _ in range(200):
        norm.update(rng.normal([1, -2, 5], [0.1, 3, 10], size=(4, 3)))
    z = norm(rng.normal([1, -2, 5], [0.1, 3, 10], size=(5000, 3)))
    assert z.dtype == np.float32
    np.testing.assert_allclose(z.mean(0), 0, atol=0.1)
    np.testing.assert_allclose(z.std(0), 1, atol=0.1)


def _reference_scale(rewards, dones, gamma, g_max):
    """SimbaV2's single-statistic normalizer, written out for one member and one env."""
    G, rms, gmax = 0.0, RunningMeanStd(()), 0.0
    for r, d in zip(rewards, dones):
        G = gamma * (1 - d) * G + r
        rms.update(np.array([G]))
        gmax = max(gmax, abs(G))
    return max(np.sqrt(rms.var + 1e-8), gmax / g_max)


def test_each_member_gets_its_own_statistics():
    """Members whose rewards differ by a factor c get scales that differ by c (scale-invariance),
    and each equals the single-member reference run on that member's rewards alone."""
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 1, size=500)
    dones = (np.arange(500) % 100 == 99).astype(float)
    factors = np.array([1.0, 0.25, 4.0])
    norm = RewardNormalizer(num_members=3, num_envs=1, gamma=0.99, g_max=5.0)
    for t in range(500):
        norm.update((factors * base[t])[:, None], dones[t : t + 1])
    scale = norm.scale()
    for m, c in enumerate(factors):
        assert np.isclose(scale[m], _reference_scale(c * base, dones, 0.99, 5.0), rtol=1e-4)
    np.testing.assert_allclose(scale / scale[0], factors, rtol=1e-3)


def test_parallel_envs_update_per_env_returns():
    norm = RewardNormalizer(num_members=1, num_envs=2, gamma=0.5, g_max=5.0)
    norm.update(np.array([[1.0, 2.0]]), np.array([False, False]))
    norm.update(np.array([[1.0, 2.0]]), np.array([False, True]))
    np.testing.assert_allclose(norm.ret, [[1.5, 2.0]])
    assert norm.ret_max[0] == 2.0


def test_state_round_trip_and_disabled():
    norm = RewardNormalizer(2, 1, 0.99, 5.0)
    norm.update(np.array([[1.0], [2.0]]), np.array([False]))
    other = RewardNormalizer(2, 1, 0.99, 5.0)
    other.load_state_dict(norm.state_dict())
    np.testing.assert_array_equal(other.scale(), norm.scale())
    assert (RewardNormalizer(2, 1, 0.99, 5.0, enabled=False).scale() == 1).all()
