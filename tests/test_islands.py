"""Islands per elliptic orbit, seas and the barrier status (`tumbler_ode.analysis.islands`).

The topology pieces (periodic labels, seas joined by transport, winding) are checked on
synthetic inputs whose answer is known (default suite). The report is checked against
Poincare sections: iterates of seeds inside an island stay in that island and never visit
the other orbit's, and seeds in two seas of a barrier case never reach each other's sea
(`slow`: the orbit search and the FTLE fields compile for about a minute of CPU).
"""

from __future__ import annotations

import numpy as np
import pytest

import tumbler_ode  # noqa: F401
from tumbler_ode import Protocol
from tumbler_ode.analysis import islands as il
from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.core import exact, shells

# --------------------------------------------------------------------------------------
# Synthetic topology
# --------------------------------------------------------------------------------------


def test_grid_labels_joins_across_the_seam_only():
    m = np.zeros((5, 12), bool)
    m[1:3, :2] = True        # touches column 0
    m[1:3, -2:] = True       # touches the last column: the same component
    m[4, 5:7] = True         # separate
    lab, n = il.grid_labels(m)
    assert n == 2
    assert lab[1, 0] == lab[1, -1] != lab[4, 5]
    assert (lab > 0).sum() == m.sum()
    # not periodic in y: rows 0 and 4 are not neighbours
    m2 = np.zeros((5, 12), bool)
    m2[0, 3] = m2[4, 3] = True
    assert il.grid_labels(m2)[1] == 2
    with pytest.raises(ValueError, match="2-D"):
        il.grid_labels(np.zeros(4, bool))


def test_sea_classes_joins_visited_pieces_transitively():
    # pieces 1..4; a cell of 1 visits 3, a cell of 3 visits 4; piece 2 alone
    pieces = np.array([1, 2, 3, 4])
    visits = np.array([[3, 0, 4, 0], [0, 2, 0, 0]])
    root = il.sea_classes(pieces, 4, visits)
    assert root[1] == root[3] == root[4] == 1
    assert root[2] == 2 and root[0] == 0
    # nothing visited: every piece its own sea
    assert list(il.sea_classes(pieces, 4, np.zeros((3, 4), int))) == [0, 1, 2, 3, 4]


def test_winding_counts_only_encircling_curves():
    t = np.arange(200) * 0.3
    q = np.array([0.0, 0.0, 1.0])
    E = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    around = np.stack((0.2 * np.cos(t), 0.2 * np.sin(t), np.ones_like(t)), axis=-1)
    beside = np.stack((0.5 + 0.2 * np.cos(t), 0.2 * np.sin(t), np.ones_like(t)), axis=-1)
    w = il.winding_turns(np.stack((around, beside), axis=1), q, E)
    assert w[0] == pytest.approx(199 * 0.3 / (2 * np.pi), rel=1e-12)
    assert abs(w[1]) < 1.0


# --------------------------------------------------------------------------------------
# The report against Poincare sections
# --------------------------------------------------------------------------------------

P90 = Protocol.symmetric_deg(0.1, 90.0, 90.0)
R90 = 0.7


@pytest.fixture(scope="module")
def report90():
    # the orbit search and the FTLE field compile for about a minute of CPU: slow tests
    orbits = po.periodic_orbits(R90, P90, 2, seeds=8, iterations=30, betas=(1.0,))
    return il.islands(R90, P90, (60, 200), orbits=orbits, n_phi=48, n_y=24)


def _cell_points(field, mask, n, seed=0):
    idx = np.flatnonzero(mask.ravel())
    rng = np.random.default_rng(seed)
    return field.points.reshape(-1, 3)[rng.choice(idx, size=min(n, len(idx)), replace=False)]


def _fraction_in(iterates, mask, rbar, eps):
    """Fraction of the bulk-zone iterates that fall in `mask` (grown by one cell)."""
    from scipy import ndimage

    n_y, n_phi = mask.shape
    grown = ndimage.binary_dilation(np.concatenate([mask[:, -1:], mask, mask[:, :1]], 1),
                                    np.ones((3, 3), bool))[:, 1:-1]
    yc = float(shells.y_c(rbar, eps))
    p = iterates.reshape(-1, 3)
    p = p[p[:, 1] <= yc]
    j = np.clip(((np.arctan2(p[:, 0], p[:, 2]) + np.pi) / (2 * np.pi) * n_phi).astype(int),
                0, n_phi - 1)
    i = np.clip(((p[:, 1] + rbar) / (yc + rbar) * n_y).astype(int), 0, n_y - 1)
    return float(grown[i, j].mean())


@pytest.mark.slow
def test_two_orbits_get_two_islands_that_poincare_confirms(report90):
    r = report90
    assert r.status == "islands"
    ell = r.islands
    assert len(ell) == 2 and all(i.orbit.period == 2 for i in ell)
    assert all(i.status == "island" for i in ell)
    a, b = ell[0].mask, ell[1].mask
    assert not (a & b).any()                      # separate islands
    assert ell[0].shared == ell[1].shared == ()
    assert a.sum() > 0.1 * a.size and b.sum() > 0.1 * b.size
    # every island cell is regular; islands and seas partition nothing twice
    assert not ((a | b) & ~r.regular_mask).any()
    assert len(r.regular) == 2 and r.regular[0] >= r.regular[1]
    assert r.convergence == ("converged" if abs(r.change) <= r.tol else "not_converged")
    # the one-field form gives the same island
    frac, mask = il.orbit_island(r.fields[-1], ell[0].orbit, P90, r.thresholds[-1])
    assert np.array_equal(mask, a) and frac == pytest.approx(ell[0].area)
    # Poincare: seeds inside each island stay in it, never in the other's
    for own, other, s in ((a, b, 1), (b, a, 2)):
        it = np.asarray(exact.trajectory(_cell_points(r.fields[-1], own, 6, s), P90, 400))
        assert _fraction_in(it, own, R90, 0.1) > 0.97
        assert _fraction_in(it, other, R90, 0.1) < 0.03


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="horizons"):
        il.islands(R90, P90, (200,), orbits=[])
    with pytest.raises(ValueError, match="horizons"):
        il.islands(R90, P90, (200, 100), orbits=[])
    with pytest.raises(ValueError, match="symmetric"):
        il.islands(R90, Protocol.from_degrees(0.1, 0.2, 90, 90), (50, 100), orbits=[])
    with pytest.raises(ValueError, match="PeriodicOrbit"):
        il.islands(R90, P90, (50, 100), orbits=[np.zeros(3)])
    with pytest.raises(ValueError, match="rbar"):
        il.islands(1.5, P90, (50, 100), orbits=[])
    from types import SimpleNamespace

    fake = SimpleNamespace(rbar=R90, periods=10, ftle=np.zeros((2, 2)),
                           points=np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="PeriodicOrbit"):
        il.orbit_island(fake, np.zeros(3), P90)


@pytest.mark.slow
def test_small_angles_are_a_barrier_not_an_island():
    """(10, 10) deg, Rbar 0.9: low FTLE everywhere at 200 periods; at 400 the chaotic set
    is two seas that never exchange (the regular curves between them cross the shell)."""
    p, R = Protocol.symmetric_deg(0.1, 10.0, 10.0), 0.9
    orbits = po.periodic_orbits(R, p, 1, seeds=16, iterations=30, betas=(1.0,))
    r = il.islands(R, p, (200, 400), orbits=orbits, n_phi=64, n_y=32)
    assert r.regular[0] > 0.99 and 0.85 < r.regular[1] < 0.97
    assert r.convergence == "not_converged"
    assert r.status == "barrier" and len(r.seas) >= 2
    assert any(i.status == "barrier" for i in r.islands)
    # Poincare: seeds of sea 1 never reach sea 2 in 1000 periods, and back
    s1, s2 = r.sea_labels == 1, r.sea_labels == 2
    for own, other, s in ((s1, s2, 1), (s2, s1, 2)):
        it = np.asarray(exact.trajectory(_cell_points(r.fields[-1], own, 6, s), p, 1000))
        assert _fraction_in(it, other, R, 0.1) < 0.01
