"""Stable and unstable manifolds (`tumbler_ode.analysis.manifolds`).

Checked by invariance (the image of the unstable manifold lies on it, points stay on the
shell), by the dynamics (stable-manifold points go to the fixed point), the spacing bound,
a refined homoclinic point, and bad input (an elliptic point has no manifolds).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tumbler_ode  # noqa: F401
from tumbler_ode import Protocol
from tumbler_ode.analysis import manifolds as mf
from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.core import exact, shells

EPS, RBAR = 0.15, 0.7
P90 = Protocol.symmetric_deg(EPS, 90.0, 90.0)


@pytest.fixture(scope="module")
def setup():
    orbs = po.periodic_orbits(RBAR, P90, 2, seeds=8, iterations=30, betas=(1.0,))
    fixed = [o for o in orbs if o.period == 1 and not o.in_layer[0]][0]
    ell = [o for o in orbs if o.kind == "elliptic"][0]
    U = mf.manifold(fixed.points[0], RBAR, P90, 1, "unstable", 1, arclength=4.0)
    S = mf.manifold(fixed.points[0], RBAR, P90, 1, "stable", 1, arclength=4.0)
    return fixed, ell, U, S


def test_manifold_on_the_shell_and_spacing_bounded(setup):
    fixed, _, U, S = setup
    for m in (U, S):
        assert m.arclength >= 4.0 - 1e-9
        assert m.max_spacing <= 0.01 + 1e-12 and m.unresolved == 0
        # on the shell to round-off: the fundamental domain is put back onto the shell
        # (the tangent line leaves it by s0^2 / (2 RBAR) ~ 7e-9, which the map keeps)
        assert np.max(np.abs(np.asarray(shells.shell_label(m.points, EPS)) - RBAR)) < 1e-13
        assert np.all(np.diff(m.t) > 0)
    # a reflection-hyperbolic point (trace < -2): the growing map is P^2
    assert fixed.trace < -2 and U.steps == 2 and S.steps == -2
    assert U.multiplier == pytest.approx(U.eigenvalue ** 2)


def test_unstable_manifold_is_invariant(setup):
    _, _, U, _ = setup
    t = U.t[(U.t > 0.5) & (U.t < U.t[-1] - 1.0)][::7]
    img = np.asarray(exact.period_map(mf.manifold_points(U, t), P90, 2))
    assert np.allclose(img, mf.manifold_points(U, t + 1.0), atol=1e-7)


def test_stable_manifold_points_go_to_the_fixed_point(setup):
    fixed, _, _, S = setup
    t = S.t[(S.t > 1.0) & (S.t < 3.0)][::5]
    pts = mf.manifold_points(S, t)
    n = np.floor(t).astype(int) + 1
    for q, k in zip(pts, n, strict=True):
        f = np.asarray(exact.period_map(q, P90, 2 * int(k)))
        assert np.linalg.norm(f - fixed.points[0]) < 1e-3 * np.linalg.norm(q - fixed.points[0])


def test_homoclinic_point(setup):
    fixed, _, U, S = setup
    h = mf.homoclinic_points(U, S, max_points=1)
    assert h, "the branches cross within arclength 4"
    h = h[0]
    assert h.gap < 1e-8 and h.angle > 0.05
    assert max(h.forward, h.backward) < 1e-3
    assert np.linalg.norm(h.point - fixed.points[0]) > 0.05


@settings(max_examples=10, deadline=None)
@given(st.floats(0.0, 3.0))
def test_points_from_the_fundamental_domain_are_on_the_polyline(setup, t):
    _, _, U, _ = setup
    q = mf.manifold_points(U, [t])[0]
    d = np.min(np.linalg.norm(U.points - q, axis=1))
    assert d <= 0.5 * 0.01 + 1e-6 or t > U.t[-1]


def test_bad_input(setup):
    _, ell, U, _ = setup
    with pytest.raises(ValueError, match="not hyperbolic"):
        mf.manifold(ell.points[0], RBAR, P90, 2)
    with pytest.raises(ValueError, match="kind"):
        mf.manifold(ell.points[0], RBAR, P90, 2, kind="both")
    with pytest.raises(ValueError, match="not a period-1 point"):
        mf.manifold(np.array([0.3, -0.5, 0.2]), RBAR, P90, 1)
    with pytest.raises(ValueError, match="stable"):
        mf.homoclinic_points(U, U)
