"""`tolerance` equals dm_control's, for every sigmoid, bound kind and margin, in NumPy and JAX."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dm_control.utils import rewards

from rewardlang.codegen.tolerance import SIGMOIDS, tolerance

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # dm_control on inf inputs

INF = np.inf
BOUNDS = [(0.0, 0.0), (-1.0, 2.0), (0.5, INF), (-INF, 0.25), (-INF, INF), (1.5, 1.5)]
MARGINS = [0.0, 0.3, 2.0]
VALUES = [0.1, 0.5, 0.9]


def _inputs(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    edges = [0.0, -1.0, 2.0, 0.5, 0.25, 1.5, 1.8, 2.3, -1.3, 1e6, -1e6, INF, -INF]
    return np.concatenate([rng.normal(0, 2, 200), rng.uniform(-5, 5, 200), edges])


@pytest.mark.parametrize("sigmoid", SIGMOIDS)
def test_numpy_float64_equals_dm_control(sigmoid):
    x = _inputs(0)
    for (lo, hi), margin, vam in itertools.product(BOUNDS, MARGINS, VALUES):
        want = rewards.tolerance(x, (lo, hi), margin, sigmoid, vam)
        with np.errstate(all="ignore"):
            got = tolerance(np, x, lo, hi, margin, sigmoid, vam)
        np.testing.assert_array_equal(got, want, err_msg=f"{lo, hi, margin, vam}")


@pytest.mark.parametrize("sigmoid", SIGMOIDS)
def test_jax_float32_matches_dm_control(sigmoid):
    x = _inputs(1)
    f = jax.jit(tolerance, static_argnums=(0, 5))
    for (lo, hi), margin, vam in itertools.product(BOUNDS, MARGINS, VALUES):
        want = rewards.tolerance(x, (lo, hi), margin, sigmoid, vam)
        got = np.asarray(f(jnp, jnp.asarray(x, jnp.float32), lo, hi, margin, sigmoid, vam))
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=f"{lo, hi, margin, vam}")


def test_traced_bounds_and_margin_match_constants():
    """psi-dependent bounds and margin (arrays under jit), including a traced zero margin."""
    x = jnp.asarray(_inputs(2)[:-2], jnp.float32)

    @jax.jit
    def f(lo, hi, margin):
        return tolerance(jnp, x, lo, hi, margin, "gaussian", 0.1)

    for lo, hi, margin in [(0.3, 0.3, 0.1), (-1.0, 2.0, 0.0), (0.5, INF, 1.0)]:
        want = rewards.tolerance(np.asarray(x, np.float64), (lo, hi), margin, "gaussian", 0.1)
        np.testing.assert_allclose(f(lo, hi, margin), want, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("sigmoid", SIGMOIDS)
@pytest.mark.parametrize("margin", [0.0, 0.5])
def test_gradients_are_finite(sigmoid, margin):
    """`where` evaluates both branches; neither the zero margin nor infinite bounds leak nan."""
    x = jnp.linspace(-3.0, 3.0, 61)
    for lo, hi in [(-1.0, 1.0), (0.0, INF), (-INF, INF)]:
        def total(x, lo, hi, m):
            return tolerance(jnp, x, lo, hi, m, sigmoid, 0.1).sum()
        grads = jax.grad(total, argnums=(0, 3))(x, lo, hi, jnp.float32(margin))
        assert all(np.isfinite(np.asarray(g)).all() for g in grads)
