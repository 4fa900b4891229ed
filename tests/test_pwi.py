"""The zero-thickness-layer limit (`tumbler_ode.integrators.pwi`): the cut-and-shuffle map.

Asserted against the exact map's `eps -> 0` limit, and the invariants a PWI of the
hemispherical shell has by construction: `|p|` conserved, `y <= 0`, distances preserved
between points with the same itinerary (the same pieces), hard places (free surface, its
ends, poles, the axis, the cuts) included.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_points
from hypothesis import given, settings
from hypothesis import strategies as st

from tumbler_ode import Protocol, exact
from tumbler_ode.integrators import pwi

P4545 = Protocol.symmetric_deg(0.1, 45.0, 45.0)
P5757 = Protocol.symmetric_deg(0.1, 57.0, 57.0)


def _hard_points():
    """Free surface (both ends of every diameter, the axes), poles of both rotations, the
    bottom pole, the centre, the cuts of the first rotation and points a rounding error
    from them."""
    a = np.linspace(-np.pi, np.pi, 17)
    surf = np.stack((np.cos(a), np.zeros_like(a), np.sin(a)), -1) * 0.7
    pts = [surf, [[0, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0],
                  [0, -1e-300, 0.5], [-0.5, -1e-17, 0.2], [0.3, -0.4, 0.0]]]
    # points on the cut of a 45 deg z-rotation (phase pi - pi/4) and just either side of it
    s = np.pi - np.pi / 4 + np.array([-1e-12, 0.0, 1e-12])
    w = np.array([-0.5, 0.0, 0.5])
    S, W = np.meshgrid(s, w)
    rho = np.sqrt(1 - W**2) * 0.9
    pts.append(np.stack((rho * np.cos(S), -rho * np.sin(S), W), -1).reshape(-1, 3))
    return np.concatenate([np.asarray(p, float) for p in pts])


def test_one_rotation_is_the_rigid_rotation_modulo_the_free_surface():
    # a point at phase s goes to (s + theta) mod pi on its own circle
    rho, s, theta = 0.6, 0.3, 2.0
    p = np.array([[rho * np.cos(s), -rho * np.sin(s), 0.4]])
    q = pwi.rotate(p, "z", theta)
    s1 = (s + theta) % np.pi
    np.testing.assert_allclose(q, [[rho * np.cos(s1), -rho * np.sin(s1), 0.4]], atol=1e-15)
    # the x-rotation is the same in (z, y) with x along the axis
    p2 = p[:, ::-1]
    np.testing.assert_allclose(pwi.rotate(p2, "x", theta), q[:, ::-1], atol=1e-15)


def test_free_surface_is_identified_end_to_end():
    # (-rho, 0) reappears at (+rho, 0): both ends of a diameter have phase 0
    p = np.array([[-0.5, 0.0, 0.1], [0.5, 0.0, 0.1]])
    q = pwi.rotate(p, "z", 0.0)
    np.testing.assert_allclose(q, [[0.5, 0.0, 0.1], [0.5, 0.0, 0.1]], atol=1e-16)
    # a rotation by pi is the identity (mod pi) away from the free surface
    r = random_points(200, 1)
    np.testing.assert_allclose(pwi.rotate(r, "z", np.pi), r, atol=1e-14)


def test_hard_places_stay_on_their_shell_in_the_half_ball():
    p = _hard_points()
    for proto in (P4545, P5757, Protocol.symmetric_deg(0.2, 180.0, 355.0, order="xz")):
        q = pwi.trajectory(p, proto, 5)
        assert np.all(np.isfinite(q))
        assert np.all(q[..., 1] <= 0.0)
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1),
                                   np.broadcast_to(np.linalg.norm(p, axis=-1), q.shape[:-1]),
                                   rtol=1e-14, atol=1e-15)
    # the centre and the axis point of the z-rotation on the free surface are fixed
    np.testing.assert_array_equal(pwi.period_map(np.zeros((1, 3)), P5757, 3), np.zeros((1, 3)))


def test_period_map_loop_composes_bitwise():
    # period_map runs UNROLL periods per pass of its loop over blocks of BLOCK points (the
    # same block shape whatever the number of points), two halves on two threads from
    # 2 BLOCK points on. Each period must be computed alike wherever it falls in a pass:
    # then n periods equal a periods followed by n - a, bitwise, and a point's image does
    # not depend on the points passed with it. (Fusing the periods of a pass, i.e.
    # without the optimization barrier, breaks the first: 4e-16 apart; tried.)
    p = np.concatenate([pwi.uniform_on_shell(2 * pwi.BLOCK + 124, 1.0, 5), _hard_points()])
    assert len(p) % 2 == 1                     # two threads, the second half padded
    for proto in (P5757, Protocol.symmetric_deg(0.1, 30.0, 140.0, order="xz")):
        n = 2 * pwi.UNROLL + 1
        q = pwi.period_map(p, proto, n)
        for a in (1, 2, pwi.UNROLL + 1):
            np.testing.assert_array_equal(pwi.period_map(pwi.period_map(p, proto, a), proto,
                                                         n - a), q, err_msg=str(a))
        np.testing.assert_array_equal(pwi.period_map(p[:1000], proto, n), q[:1000])
        # the trajectory (a scan over whole arrays, compiled for their size) to rounding
        tr = pwi.trajectory(p, proto, n)
        for k in range(1, n + 1):
            np.testing.assert_allclose(pwi.period_map(p, proto, k), tr[k], rtol=0,
                                       atol=1e-15 * k)


def test_eps_to_zero_limit_of_the_exact_map():
    # bulk points far from the cuts: the exact map at eps differs by O(eps)
    p = random_points(4000, 2)
    for eps in (1e-3, 1e-4):
        proto = Protocol.symmetric_deg(eps, 45.0, 65.0)
        e = np.linalg.norm(np.asarray(exact.period_map(p, proto, 1)) - pwi.period_map(p, proto, 1),
                           axis=1)
        # O(eps) except on a set of measure O(eps) (near the cuts and in the layer): the
        # median and p90 scale with eps (validation/val_pwi.py: p99/eps ~ 3 at these eps)
        assert np.median(e) < 2 * eps and np.percentile(e, 90) < 5 * eps
        assert np.mean(e > np.sqrt(eps)) < 5 * eps


def test_layer_depths_are_ignored():
    p = random_points(50, 3)
    a = pwi.period_map(p, Protocol.symmetric_deg(0.5, 57.0, 57.0), 4)
    b = pwi.period_map(p, Protocol.from_degrees(0.01, 0.3, 57.0, 57.0), 4)
    np.testing.assert_array_equal(a, b)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1),
       tz=st.floats(0.0, 2 * np.pi), tx=st.floats(0.0, 2 * np.pi),
       periods=st.integers(1, 4), order=st.sampled_from(["zx", "xz"]))
def test_property_isometry_on_the_shell(seed, tz, tx, periods, order):
    proto = Protocol(0.1, 0.1, tz, tx, order)
    rng = np.random.default_rng(seed)
    R = rng.uniform(0.05, 1.0)
    p = pwi.uniform_on_shell(64, R, seed)
    q = pwi.period_map(p, proto, periods)
    # stays on its shell and in the half ball
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), R, rtol=1e-14)
    assert np.all(q[:, 1] <= 0.0)
    # pairs with the same itinerary are moved by the same rigid rotations: distances kept
    it = pwi.itinerary(p, proto, periods)
    same = np.all(it[:, None, :] == it[None, :, :], axis=-1)
    i, j = np.nonzero(np.triu(same, 1))
    d0 = np.linalg.norm(p[i] - p[j], axis=1)
    d1 = np.linalg.norm(q[i] - q[j], axis=1)
    np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-13)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), tz=st.floats(0.0, 10.0), tx=st.floats(0.0, 10.0))
def test_property_group_and_nearby_points(seed, tz, tx):
    # two rotations about one axis compose: rotate(rotate(p, a), b) = rotate(p, a + b)
    p = random_points(32, seed % 1000)
    np.testing.assert_allclose(pwi.rotate(pwi.rotate(p, "z", tz), "z", tx),
                               pwi.rotate(p, "z", tz + tx), atol=1e-12)
    # nearby points (1e-6 apart) with the same itinerary stay 1e-6 apart
    proto = Protocol(0.1, 0.1, tz, tx)
    rng = np.random.default_rng(seed)
    p = pwi.uniform_on_shell(64, 0.8, seed)
    t = rng.normal(size=p.shape)
    t -= (t * p).sum(1, keepdims=True) * p / 0.64
    q0 = p + 1e-6 * t / np.linalg.norm(t, axis=1, keepdims=True)
    q0 *= 0.8 / np.linalg.norm(q0, axis=1, keepdims=True)
    q0[:, 1] = np.minimum(q0[:, 1], 0.0)
    same = np.all(pwi.itinerary(p, proto, 3) == pwi.itinerary(q0, proto, 3), axis=1)
    d0 = np.linalg.norm(p - q0, axis=1)
    d1 = np.linalg.norm(pwi.period_map(p, proto, 3) - pwi.period_map(q0, proto, 3), axis=1)
    np.testing.assert_allclose(d1[same], d0[same], rtol=1e-8)
    assert same.mean() > 0.8     # cuts are measure zero: most pairs do not straddle one


def test_cutting_lines_and_coverage():
    lines = pwi.cutting_lines(P5757, 6, rbar=1.0, spacing=0.01)
    # two fresh half great circles per period (length pi each), spacing kept (isometry)
    assert len(lines.points) == 2 * 6 * int(np.ceil(np.pi / 0.01))
    np.testing.assert_allclose(np.linalg.norm(lines.points, axis=1), 1.0, rtol=1e-14)
    assert np.all(lines.points[:, 1] <= 0.0)
    c = pwi.coverage(P5757, [1, 3, 6], [0.02, 0.08], samples=4000, spacing=0.005)
    # coverage grows with the iteration count and with the thickness, stays in [0, 1]
    assert np.all(np.diff(c.phi, axis=0) >= 0) and np.all(np.diff(c.phi, axis=1) >= 0)
    assert 0 < c.phi[0, 0] < c.phi[-1, -1] < 1
    # one period: two half great circles of length pi on an area 2 pi: Phi ~ 2 pi d / 2 pi
    assert abs(c.phi[0, 0] - 0.02) < 4 * c.se[0, 0] + 0.004
    rho = pwi.line_density(P5757, 1, 0.02, samples=4000, spacing=0.005)
    assert 0.5 < rho < 1.5          # length 2 pi / area 2 pi = 1 per unit area


def _phi_9090(d, periods):
    """Coverage of (90, 90) degrees: the cutting lines are the half great circles x = 0 and
    z = 0 (each invariant under the other rotation), and from the second period on the
    last x-rotation carries the z = 0 line of the period before onto the free surface,
    counted at both ends of its diameter (docs/MODEL.md, "The free-surface band"). Within
    the chord distance d/2 of a great circle lie the points with |x| <= s (resp. |z|, |y|),
    s = (d/2) sqrt(1 - d^2/16): the bands have area 2 pi s each on the hemisphere (area
    2 pi) and overlap pairwise in squares of area ~ (2 s)^2 (x = z = 0 at the bottom pole)
    and ~ 2 s^2 at each of the four ends on the free surface. So Phi = 2 s - 2 s^2 / pi
    (one period) and 3 s - 6 s^2 / pi (two or more), up to O(s^3)."""
    s = 0.5 * d * np.sqrt(1.0 - d * d / 16.0)
    return 2 * s - 2 * s * s / np.pi if periods == 1 else 3 * s - 6 * s * s / np.pi


def test_coverage_of_90_90_is_the_area_of_its_lines_and_the_free_surface_band():
    # a hard place: the lines lie on the free surface (rounding decides which end the map
    # puts them at); both estimators count the band as defined
    pr = Protocol.symmetric_deg(0.1, 90.0, 90.0)
    d, ns = 0.02, [1, 3]
    want = np.array([_phi_9090(d, n) for n in ns])
    for c in (pwi.coverage(pr, ns, d, samples=100000, seed=3),
              pwi.coverage(pr, ns, d, samples=100000, seed=4, method="lines",
                           spacing=d / 8)):
        assert np.all(np.abs(c.phi[:, 0] - want) <= 4 * c.err[:, 0] + 1e-4), (c.method, c.phi)


def test_orbit_distance_is_the_distance_to_the_cutting_lines():
    # one period: the orbit method's exact distance (to each rotation's cutting line just
    # after it) against the distance at the end of the period to the lines sampled h = 1e-4
    # apart. Sampling adds at most (h^2/4)(1 + D/R)/(2 D) at distance D; the x-rotation cuts
    # the z-rotation's line, and near a cut end the line has moved away (the orbit method
    # counts the material within d/2 at the cut, docs/MODEL.md): larger, never smaller, and
    # for ~1% of the points (measured 0.1% to 0.9% on 20,000, three protocols)
    from scipy.spatial import cKDTree

    for th in ((57.0, 57.0), (30.0, 140.0)):
        pr = Protocol.symmetric_deg(0.1, *th)
        q = pwi.uniform_on_shell(3000, 0.8, 2)
        dist = pwi._orbit_distances(q, pr, np.array([1]))[:, 0]
        lines = pwi.cutting_lines(pr, 1, rbar=0.8, spacing=1e-4)
        ds, _ = cKDTree(lines.points).query(pwi.period_map(q, pr, 1))
        near = dist < 0.05
        assert near.sum() > 200
        e, D = ds[near] - dist[near], dist[near]
        assert np.all(e >= -1e-12)
        bound = 2.5e-9 * (1 + 0.05 / 0.8) / (2 * np.maximum(D, 1e-6)) + 1e-12
        assert np.mean(e > bound) < 0.03
        assert np.median(e) < 1e-7


def test_coverage_estimators_agree_and_the_line_bracket_holds():
    pr = P5757
    d, ns = 0.02, [4, 8]
    o = pwi.coverage(pr, ns, d, samples=40000, seed=5)
    fine = pwi.coverage(pr, ns, d, samples=40000, seed=6, spacing=d / 16)
    coarse = pwi.coverage(pr, ns, d, samples=40000, seed=6, spacing=d / 2)
    assert o.method == "orbit" and fine.method == "lines" and np.all(o.disc == 0)
    # independent points: the two estimators agree within their combined errors
    assert np.all(np.abs(o.phi - fine.phi) <= 4 * np.hypot(o.err, fine.err))
    # same points: the coarse bracket contains the fine one, and is wider
    assert np.all(fine.phi - fine.disc >= coarse.phi - coarse.disc - 1e-12)
    assert np.all(fine.phi + fine.disc <= coarse.phi + coarse.disc + 1e-12)
    assert np.all(coarse.disc > 4 * fine.disc)
    np.testing.assert_allclose(fine.err, fine.se + fine.disc)


def test_coverage_against_the_peer_code():
    # Phi of T. F. Lynn's program (the CUDA code of Park et al., Phys. Rev. E 95, 042208
    # (2017), ported to the CPU with its kernel as written), as reported in the project's
    # issue 31; its error taken as the binomial one of its grid, the 785,456 nodes of a
    # 1000 x 1000 Lambert grid (validation/val_pwi.py --peer-convention reproduces the
    # table on that grid)
    for th, n, d, peer in (((30.0, 30.0), 500, 0.01, 0.7031), ((60.0, 45.0), 100, 0.01, 0.6222),
                           ((15.0, 75.0), 200, 0.004, 0.4597)):
        c = pwi.coverage(Protocol.symmetric_deg(0.1, *th), n, d, samples=60000, seed=9)
        peer_err = np.sqrt(peer * (1 - peer) / 785456)
        assert abs(c.phi[0, 0] - peer) <= 3 * np.hypot(c.err[0, 0], peer_err), (th, c.phi)
    # (90, 90): the peer's 0.0072 is 1.2 times the area of its lines and band (0.0060,
    # test above). Its lines x = 0 and z = 0 lie on the grid's axes, between two node
    # columns that the band |x| < d/2 always holds and two it never holds: the grid's
    # quadrature over-counts them. On the peer's grid the orbit method gives the peer's
    # value; on the same grid turned off the axes, or a 400 x 400 one, it does not.
    pr = Protocol.symmetric_deg(0.1, 90.0, 90.0)
    grid = pwi.lambert_grid(1000)
    assert len(grid) == 785456
    assert abs(pwi.coverage(pr, 200, 0.004, points=grid).phi[0, 0] - 0.0072) < 5e-5
    a = np.radians(37.0)
    turned = grid @ np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    s = 0.002 * np.sqrt(1 - 0.004**2 / 16)
    area = 3 * s - 6 * s * s / np.pi
    assert abs(pwi.coverage(pr, 200, 0.004, points=turned).phi[0, 0] - area) < 3e-4
    assert pwi.coverage(pr, 200, 0.004, points=pwi.lambert_grid(400)).phi[0, 0] < 0.003


def test_bad_input_is_refused_in_the_users_units():
    with pytest.raises(ValueError, match="periods"):
        pwi.period_map(np.zeros((1, 3)), P5757, -1)
    with pytest.raises(ValueError, match="outside the tumbler"):
        pwi.period_map(np.array([[2.0, -0.1, 0.0]]), P5757, 1)
    with pytest.raises(ValueError, match="spacing"):
        pwi.cutting_lines(P5757, 2, spacing=0.0)
    with pytest.raises(ValueError, match="thickness"):
        pwi.coverage(P5757, [2], [-0.1])
    with pytest.raises(ValueError, match="rbar"):
        pwi.cutting_lines(P5757, 2, rbar=1.5)
    with pytest.raises(ValueError, match="method"):
        pwi.coverage(P5757, [2], [0.1], method="grid")
    with pytest.raises(ValueError, match="rbar"):
        pwi.coverage(P5757, [2], [0.1], rbar=2.0)


def test_lambert_grid_is_the_peers_grid_and_equal_in_area():
    q = pwi.lambert_grid(400)
    assert len(q) == 125676                     # the timing run (issue 31)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    assert (q[:, 1] <= 0).all()
    # equal area: a zone's area is linear in y, so half the nodes lie above y = -1/2
    assert np.mean(q[:, 1] > -0.5) == pytest.approx(0.5, abs=2e-3)
    assert np.allclose(np.linalg.norm(pwi.lambert_grid(20, rbar=0.5), axis=1), 0.5)
    # coverage on given points is coverage on those points
    pr = Protocol.symmetric_deg(0.1, 57.0, 57.0)
    a = pwi.coverage(pr, 3, 0.02, samples=3000, seed=4)
    b = pwi.coverage(pr, 3, 0.02, points=pwi.uniform_on_shell(3000, 1.0, 4))
    assert a.phi[0, 0] == b.phi[0, 0] and b.samples == 3000
    with pytest.raises(ValueError, match="points"):
        pwi.coverage(pr, 3, 0.02, points=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="points"):
        pwi.coverage(pr, 3, 0.02, points=q[:10], spacing=0.001)
