"""Pseudo-arclength continuation of periodic orbits (`tumbler_ode.analysis.continuation`).

Every branch point is checked as a periodic point of its own shell and protocol
(residual, shell label), against an independent Newton solve at the same parameter; the
located events against the trace they name; a border collision (hard place: an orbit point
crossing the layer/bulk boundary); bad input.
"""

from __future__ import annotations

import numpy as np
import pytest

import tumbler_ode  # noqa: F401
from tumbler_ode import Protocol
from tumbler_ode.analysis import continuation as co
from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.core import exact, shells

EPS = 0.15
P90 = Protocol.symmetric_deg(EPS, 90.0, 90.0)


@pytest.fixture(scope="module")
def period2():
    orbs = po.periodic_orbits(0.7, P90, 2, seeds=8, iterations=30, betas=(1.0,))
    return [o for o in orbs if o.period == 2 and o.kind == "elliptic"][0]


def test_branch_in_rbar_is_a_family_of_periodic_orbits(period2):
    b = co.continue_orbit(period2.points[0], 0.7, P90, 2, "rbar", stop=0.6, step=0.03)
    assert b.stopped == "reached stop"
    assert b.values[0] == pytest.approx(0.7)
    # the last point lies on stop (the landing step holds the parameter there), once
    assert abs(b.values[-1] - 0.6) <= 4 * np.spacing(0.6)
    assert np.all(np.abs(np.diff(b.values)) > 1e-6), np.diff(b.values)
    assert np.all(b.residual <= 1e-12)
    assert np.allclose(shells.shell_label(b.points, EPS), b.values, atol=1e-12)
    assert np.allclose(b.det, 1.0, atol=1e-9)
    # the end point agrees with an independent Newton solve on that shell
    q, r = po.shell_newton(b.points[-1] + 1e-4, 0.6, P90, 2)
    assert r <= 1e-12 and np.allclose(q, b.points[-1], atol=1e-9)
    tr = np.trace(po.tangent_jacobian(q, 0.6, P90, 2))
    assert tr == pytest.approx(b.trace[-1], abs=1e-8)
    assert np.all(b.kind == "elliptic")


@pytest.mark.slow
def test_branch_in_theta_z(period2):  # ~15 s: compiles the theta_z variant
    stop = np.deg2rad(96.0)
    b = co.continue_orbit(period2.points[0], 0.7, P90, 2, "theta_z", stop=stop, step=0.03)
    assert abs(b.values[-1] - stop) <= 4 * np.spacing(stop)  # not a hair short of it
    assert np.all(np.abs(np.diff(b.values)) > 1e-6)  # no near-duplicate end point
    p = Protocol.symmetric(EPS, stop, np.deg2rad(90.0))
    q = b.points[-1]
    assert np.linalg.norm(np.asarray(exact.period_map(q, p, 2)) - q) <= 1e-12


@pytest.mark.slow
def test_branch_in_eps_ends_on_the_orbit_of_the_other_eps(period2):  # ~10 s: compiles
    b = co.continue_orbit(period2.points[0], 0.7, P90, 2, "eps", stop=0.05, step=0.02)
    assert b.values[-1] == pytest.approx(0.05)
    p05 = Protocol.symmetric_deg(0.05, 90.0, 90.0)
    q = b.points[-1]
    assert np.linalg.norm(np.asarray(exact.period_map(q, p05, 2)) - q) <= 1e-12
    assert np.allclose(shells.shell_label(q, 0.05), 0.7, atol=1e-12)
    other = [o for o in po.periodic_orbits(0.7, p05, 2, seeds=8, iterations=30)
             if o.period == 2 and o.kind == "elliptic"]
    assert any(np.min(np.linalg.norm(o.points - q, axis=1)) < 1e-8 for o in other)


def test_events_located_and_border_collision(period2):
    # below Rbar ~0.38 the period-2 orbit reaches its 1:3 resonance (trace -1) and meets
    # the layer/bulk boundary
    b = co.continue_orbit(period2.points[0], 0.7, P90, 2, "rbar", stop=0.36, step=0.04)
    kinds = [e.kind for e in b.events]
    assert "1:3 resonance" in kinds and "border collision" in kinds
    e = [e for e in b.events if e.kind == "1:3 resonance" and e.smooth][0]
    q, r = po.shell_newton(e.point, e.value, P90, 2)
    assert r <= 1e-12
    assert np.trace(po.tangent_jacobian(q, e.value, P90, 2)) == pytest.approx(-1.0, abs=1e-6)


@pytest.mark.parametrize("kw, match", [
    (dict(parameter="alpha", stop=0.6), "parameter"),
    (dict(parameter="rbar", stop=1.2), "stop for rbar"),
    (dict(parameter="theta_z", stop=-1.0), "theta_z"),
    (dict(parameter="rbar", stop=0.6, step=0.0), "step"),
    (dict(parameter="rbar"), "stop"),
])
def test_bad_input(period2, kw, match):
    with pytest.raises(ValueError, match=match):
        co.continue_orbit(period2.points[0], 0.7, P90, 2, **kw)


def test_not_a_periodic_point():
    with pytest.raises(ValueError, match="q0 is not close"):
        co.continue_orbit(np.array([0.3, -0.55, 0.2]), 0.7, P90, 3, "rbar", stop=0.6)
