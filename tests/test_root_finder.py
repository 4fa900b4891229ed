"""The bracketed, safeguarded root finder of the event location
(`tumbler_ode.integrators._root_finder.SafeguardedNewton`) on scalar functions."""

from __future__ import annotations

import jax.numpy as jnp
import optimistix as optx

from tumbler_ode.integrators._root_finder import SafeguardedNewton


def test_safeguarded_root_finder_contract():
    """Zeros at either end are accepted, a square-root-type zero converges (plain Newton
    oscillates about it), and an invalid bracket returns a code instead of raising."""
    def find(f, lo, hi, newton=True):
        return optx.root_find(f, SafeguardedNewton(1e-14, 1e-14, newton=newton),
                              jnp.float64(hi), options=dict(lower=jnp.float64(lo),
                                                            upper=jnp.float64(hi)),
                              throw=False)

    for newton in (True, False):
        sq = find(lambda t, _: jnp.sign(t - 0.3) * jnp.sqrt(jnp.abs(t - 0.3)), 0.0, 1.0, newton)
        assert abs(float(sq.value) - 0.3) <= 1e-13
        assert int(sq.stats["num_steps"]) <= 110
        assert float(find(lambda t, _: t - 1.0, 0.0, 1.0, newton).value) == 1.0
        assert float(find(lambda t, _: t, 0.0, 1.0, newton).value) == 0.0
        bad = find(lambda t, _: t + 1.0, 0.0, 1.0, newton)
        assert bad.result != optx.RESULTS.successful
