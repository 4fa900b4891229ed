"""diffrax integration with event location (`tumbler_ode.integrators.diffrax_ivp`), checked
against the exact solution.

Compiled configurations of the default set (each compiles once, ~5 s of CPU): Tsit5,
Dopri5, Dopri8 (adaptive, events), Tsit5 without events, Heun fixed-step with events, and
an unbatched Tsit5 with a counting callback (nfev check); batches of 128 and 1024 points.
The slow set (`-m slow`) adds Kvaerno5, Heun without events and Euler's nfev count.

Error constants: error / rtol after one rotation (atol = rtol). The tests assert
`max <= C rtol` with `C = ERR_CONST[solver]` only on orbits away from the wall corners
(relative gap > 1e-3, where the map is not square-root conditioned), and the median
<= C rtol / 10.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SILENT_FACTOR, random_points, silent_bound

from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import diffrax_ivp as integrate

ERR_CONST = {"tsit5": 500.0, "dopri5": 1000.0, "dopri8": 150.0, "kvaerno5": 2e4}
THETA = 5.0


def _err(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)


def _assert_crossings(counts, pts, axis, eps, theta):
    """Counts over (0, theta] equal the exact count up to marks within 1e-9 in phase of
    either end (points that start or end on the boundary)."""
    lo, hi = (np.asarray(a) for a in exact.crossing_range(pts, axis, eps, theta))
    counts = np.asarray(counts)
    assert ((counts >= lo) & (counts <= hi)).all(), (counts, lo, hi)


def hard_points(eps: float) -> np.ndarray:
    """Hard cases of MODEL.md for the z-rotation (w = z), all with a unique ODE solution:
    on the layer boundary (entry, exit, near the centre) and 1e-9 either side of it,
    1e-6 below the free surface, near the pole (w = 0.999), in the layer 1e-3 from the
    wall ends, 1e-2 from the orbit centre, in the bulk next to the wall."""
    w = 0.3
    L = np.sqrt(1 - w * w)
    on = lambda u: -eps * np.sqrt(L * L - u * u)
    pts = [[u, on(u), w] for u in (-0.5, 0.5, -0.05)]
    pts += [[-0.5, on(-0.5) + 1e-9, w], [-0.5, on(-0.5) - 1e-9, w]]
    pts += [[0.2, -1e-6, w], [-0.7, -1e-6, 0.0]]
    pw = 0.999
    Lw = np.sqrt(1 - pw * pw)
    pts += [[0.5 * Lw, -0.5 * Lw, pw], [0.0, -0.9 * Lw, pw]]
    uu = 0.999 * L
    d = eps * np.sqrt(L * L - uu * uu)
    pts += [[uu, -0.5 * d, w], [-uu, -0.5 * d, w]]
    pts += [[1e-2, -eps * L, w], [0.0, -0.999999 * L, w], [-0.99 * L, -0.1, w]]
    p = np.array(pts)
    assert model.in_domain(p).all()
    return p


# ------------------------------------------------------------------------------------------
# Accuracy scales with the tolerance
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", [
    "tsit5", "dopri5", "dopri8",
    # Kvaerno5 (implicit; ~10 s to compile, ~50x slower than Tsit5 here): slow set
    pytest.param("kvaerno5", marks=pytest.mark.slow),
])
def test_error_scales_with_rtol(solver):
    n = 32 if solver == "kvaerno5" else 128
    rtols = (1e-6, 1e-8, 1e-10) if solver == "kvaerno5" else (1e-6, 1e-8, 1e-10, 1e-12)
    pts = random_points(n, seed=11)
    C = ERR_CONST[solver]
    for axis, eps in (("z", 0.15), ("x", 0.01)):
        ex = exact.rotate(pts, axis, eps, THETA)
        for rtol in rtols:
            r = integrate.rotate_with_stats(pts, axis, eps, THETA, solver=solver, rtol=rtol,
                                            atol=rtol)
            err = _err(r.points, ex)
            assert r.success.all()
            # the claim C rtol holds away from the wall corners (orbits with relative gap
            # (L^2 - r^2)/L^2 > 1e-3); nearer, the map is square-root conditioned (see the
            # never-silent tests, whose bound's constant validation/val_never_silent.py
            # states as percentiles)
            o = exact.orbit(pts, axis, eps)
            far = np.asarray(o.gap) / np.asarray(o.L) ** 2 > 1e-3
            assert far.mean() > 0.9
            assert err[far].max() <= C * rtol, (axis, eps, rtol, err[far].max() / rtol)
            assert np.median(err) <= C * rtol / 10, (axis, eps, rtol, np.median(err) / rtol)


@pytest.mark.slow
def test_kvaerno5_error_at_rtol_1e12():
    pts = random_points(32, seed=11)
    ex = exact.rotate(pts, "z", 0.15, THETA)
    r = integrate.rotate_with_stats(pts, "z", 0.15, THETA, solver="kvaerno5", rtol=1e-12,
                                    atol=1e-12)
    assert _err(r.points, ex).max() <= ERR_CONST["kvaerno5"] * 1e-12


@pytest.mark.parametrize("solver", ["tsit5", "dopri8"])
@pytest.mark.parametrize("eps", [0.15, 0.01])
def test_hard_cases(solver, eps):
    pts = hard_points(eps)
    C = ERR_CONST[solver]
    for rtol in (1e-8, 1e-12):
        r = integrate.rotate_with_stats(pts, "z", eps, THETA, solver=solver, rtol=rtol,
                                        atol=rtol)
        ex = exact.rotate(pts, "z", eps, THETA)
        err = _err(r.points, ex)
        assert r.success.all()
        assert err.max() <= C * rtol, (rtol, err / rtol)
        _assert_crossings(r.crossings, pts, "z", eps, THETA)
        assert r.crossing_residual.max() <= 1e-12


# ------------------------------------------------------------------------------------------
# Crossings
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", ["tsit5", "dopri8"])
def test_crossings_counted_and_on_boundary(solver):
    pts = random_points(128, seed=5)
    for axis, eps, theta in (("z", 0.15, 9.0), ("x", 0.05, 2.5)):
        r = integrate.rotate_with_stats(pts, axis, eps, theta, solver=solver, rtol=1e-10,
                                        atol=1e-12)
        n_exact = np.asarray(exact.crossings(pts, axis, eps, theta))
        np.testing.assert_array_equal(r.crossings, n_exact)
        assert (n_exact > 0).mean() > 0.5  # the test does exercise crossings
        # every located crossing lies on y = -delta
        assert r.crossing_residual.max() <= 1e-12
        assert (r.segments == r.crossings + 1).all()


def test_points_on_boundary_start_in_the_right_region():
    eps, w = 0.15, 0.3
    L = np.sqrt(1 - w * w)
    u = np.array([-0.6, -0.2, 0.2, 0.6])
    pts = np.stack([u, -eps * np.sqrt(L * L - u * u), np.full(4, w)], axis=-1)
    for theta in (1e-3, 0.5, 4.0):
        r = integrate.rotate_with_stats(pts, "z", eps, theta, rtol=1e-11, atol=1e-11)
        # a start on the boundary is not a crossing: counts over (0, theta], up to the
        # rounding of the start (a point a rounding error inside the layer at the exit
        # leaves it at t ~ 1e-16)
        _assert_crossings(r.crossings, pts, "z", eps, theta)
        assert _err(r.points, exact.rotate(pts, "z", eps, theta)).max() <= 1e-8


# ------------------------------------------------------------------------------------------
# What the events buy
# ------------------------------------------------------------------------------------------


def test_events_beat_integrating_through_the_jump():
    pts = random_points(128, seed=2)
    ex = exact.rotate(pts, "z", 0.15, THETA)
    on = integrate.rotate_with_stats(pts, "z", 0.15, THETA, rtol=1e-8, atol=1e-8)
    off = integrate.rotate_with_stats(pts, "z", 0.15, THETA, rtol=1e-8, atol=1e-8,
                                      events=False)
    e_on, e_off = _err(on.points, ex), _err(off.points, ex)
    # at equal tolerance: >= 10x more accurate (max and median) ...
    assert e_off.max() >= 10 * e_on.max()
    assert np.median(e_off) >= 10 * np.median(e_on)
    # ... and cheaper: fewer evaluations and far fewer rejected steps
    assert on.nfev.mean() < off.nfev.mean()
    assert on.rejected_steps.mean() * 3 < off.rejected_steps.mean()
    assert (off.crossings == 0).all() and (off.segments == 1).all()


@pytest.mark.parametrize("events", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_fixed_step_order(events):
    """Heun is 2nd order: with events the error falls 4x per halving of dt; integrated
    through the jump (slow set: one more compile) it falls only ~2x (first order)."""
    pts = random_points(48, seed=3)
    ex = exact.rotate(pts, "z", 0.15, 2.0)
    def err(dt, events):
        r = integrate.rotate_with_stats(pts, "z", 0.15, 2.0, solver="heun", dt=dt,
                                        events=events)
        return _err(r.points, ex).max()
    e1, e2 = err(2e-3, events), err(1e-3, events)
    if events:
        assert 3.0 < e1 / e2 < 5.0
        assert e2 <= 3e-5
    else:
        assert e1 / e2 < 2.8
        assert e2 >= 5e-5


# ------------------------------------------------------------------------------------------
# Invariants along integrated trajectories
# ------------------------------------------------------------------------------------------


def test_invariants_along_trajectory():
    pts = random_points(64, seed=8)
    eps = 0.15
    o0 = exact.orbit(pts, "z", eps)
    for theta in (0.7, 2.1, 4.4):
        r = integrate.rotate_with_stats(pts, "z", eps, theta, rtol=1e-10, atol=1e-10)
        # the axial coordinate is untouched, the orbit label r is conserved
        np.testing.assert_array_equal(r.points[:, 2], pts[:, 2])
        o = exact.orbit(r.points, "z", eps)
        assert np.abs(np.asarray(o.r) - np.asarray(o0.r)).max() <= 1e-7


def test_shell_label_conserved_symmetric_protocol():
    eps = 0.15
    pts = random_points(64, seed=9)
    rb0 = np.asarray(shells.shell_label(pts, eps))
    r = integrate.period_map_with_stats(pts, Protocol(eps, eps, np.deg2rad(45), np.deg2rad(65)), 4,
                                        rtol=1e-10, atol=1e-10)
    rb = np.asarray(shells.shell_label(r.points, eps))
    assert np.abs(rb - rb0).max() <= 1e-7


def test_period_map_matches_exact_and_does_not_recompile():
    pts = random_points(64, seed=10)
    args = (0.15, 0.05, np.deg2rad(30), np.deg2rad(180))
    r = integrate.period_map_with_stats(pts, Protocol(*args), 2, rtol=1e-11, atol=1e-11)
    before = integrate.compile_count()
    r3 = integrate.period_map_with_stats(pts, Protocol(*args), 3, rtol=1e-11, atol=1e-11)
    assert integrate.compile_count() == before
    for res, n in ((r, 2), (r3, 3)):
        ex = exact.period_map(pts, Protocol(*args), n)
        # a few periods: chaotic amplification is still mild
        assert _err(res.points, ex).max() <= 1e-6
        assert np.median(_err(res.points, ex)) <= 1e-8
    # stats are summed over the rotations: crossings equal the exact counts along the
    # exact trajectory, rotation by rotation
    for res, n in ((r, 2), (r3, 3)):
        q, total = pts, 0
        for _ in range(n):
            for axis, eps, theta in (("z", args[0], args[2]), ("x", args[1], args[3])):
                total = total + np.asarray(exact.crossings(q, axis, eps, theta))
                q = np.asarray(exact.rotate(q, axis, eps, theta))
        np.testing.assert_array_equal(res.crossings, total)


# ------------------------------------------------------------------------------------------
# Batching, compilation, cost, failures
# ------------------------------------------------------------------------------------------


def test_vmap_matches_point_by_point():
    """The batched result on 1,000 points equals point-by-point solves (a Python loop over
    20 of them, each a batch of one) to round-off."""
    pts = random_points(1000, seed=12)
    big = integrate.rotate_with_stats(pts, "x", 0.15, 3.0, rtol=1e-9, atol=1e-9)
    assert big.success.all()
    idx = np.linspace(0, 999, 20).astype(int)
    for i in idx:
        one = integrate.rotate_with_stats(pts[i], "x", 0.15, 3.0, rtol=1e-9, atol=1e-9)
        assert one.points.shape == (3,)
        np.testing.assert_allclose(one.points, big.points[i], rtol=0, atol=1e-13)
        assert one.accepted_steps == big.accepted_steps[i]
        assert one.crossings == big.crossings[i]


def test_traced_parameters_do_not_recompile():
    pts = random_points(16, seed=1)
    integrate.rotate_with_stats(pts, "z", 0.15, 1.0, rtol=1e-8, atol=1e-10)
    key = ("tsit5", True, True, integrate.MAX_STEPS, integrate.ROOT_FINDERS["newton"],
           integrate.LOCATE_MODES["step"])
    n = integrate.compile_count(key)
    assert n >= 1
    for eps, theta, rtol, atol, axis in ((0.05, 2.0, 1e-6, 1e-7, "x"),
                                         (0.3, 0.1, 1e-11, 1e-13, "z")):
        integrate.rotate_with_stats(pts, axis, eps, theta, rtol=rtol, atol=atol,
                                    max_segments=50)
    assert integrate.compile_count(key) == n


def test_cost_bounds_at_rtol_1e8():
    pts = random_points(128, seed=4)
    r = integrate.rotate_with_stats(pts, "z", 0.15, THETA, rtol=1e-8, atol=1e-8)
    # ~0.8 of a rotation with ~2 crossings: a few hundred evaluations per point
    assert r.nfev.mean() <= 600
    d8 = integrate.rotate_with_stats(pts, "z", 0.15, THETA, solver="dopri8", rtol=1e-8,
                                     atol=1e-8)
    assert d8.nfev.mean() <= 900


@pytest.mark.parametrize("solver,adaptive", [
    ("tsit5", True), pytest.param("euler", False, marks=pytest.mark.slow)])
def test_nfev_matches_counted_evaluations(monkeypatch, solver, adaptive):
    counter = [0]
    orig = integrate._forced_field

    def bump():
        counter[0] += 1

    def counted(t, s, args):
        jax.debug.callback(bump)
        return orig(t, s, args)

    monkeypatch.setattr(integrate, "_forced_field", counted)
    f = jax.jit(functools.partial(integrate.rotate_plane_unchecked, solver=solver,
                                  adaptive=adaptive, events=True))
    r = f(jnp.float64(-0.3), jnp.float64(-0.5), jnp.float64(0.2), 0.15, 3.0, 1e-8, 1e-10,
          0.01, 1000)
    jax.effects_barrier()
    assert int(r["crossings"]) == int(exact.crossings(np.array([-0.3, -0.5, 0.2]), "z",
                                                      0.15, 3.0))
    # the formula counts every evaluation of the steps (segments start with a given step,
    # so there is no initial step-size selection); the start's region test (the boundary
    # function's first and second derivative along the bulk flow) adds up to two
    extra = counter[0] - int(r["nfev"])
    assert 0 <= extra <= 2, (counter[0], int(r["nfev"]))


def test_failures_are_reported():
    pts = random_points(8, seed=6)
    # too many segments for a long rotation: code 100
    r = integrate.rotate_with_stats(pts, "z", 0.15, 30.0, max_segments=3,
                                    raise_on_failure=False)
    bad = ~r.success
    assert bad.any()
    assert np.isnan(r.points[bad]).all() and np.isfinite(r.points[~bad]).all()
    assert (r.result[bad] == integrate.CODE_TOO_MANY_SEGMENTS).all()
    assert "max_segments" in r.messages()[0]
    with pytest.raises(RuntimeError, match="failed"):
        integrate.rotate(pts, "z", 0.15, 30.0, max_segments=3)
    # max_steps reached in a segment (fixed step far too small)
    r = integrate.rotate_with_stats(pts[:2], "z", 0.15, 1.0, solver="heun", dt=1e-6,
                                    raise_on_failure=False)
    assert not r.success.any()
    assert "maximum number of solver steps" in r.messages()[0]
    assert (r.result == 1).all()


def test_period_map_failure_is_reported():
    pts = random_points(8, seed=6)
    r = integrate.period_map_with_stats(pts, Protocol(0.15, 0.15, 30.0, 0.5), 2, max_segments=3,
                                        raise_on_failure=False)
    assert (~r.success).any() and np.isnan(r.points[~r.success]).all()
    assert np.isfinite(r.points[r.success]).all()
    with pytest.raises(RuntimeError):
        integrate.period_map(pts, Protocol(0.15, 0.15, 30.0, 0.5), 2, max_segments=3)


def test_bad_options_raise():
    p = random_points(2)
    with pytest.raises(ValueError, match="unknown solver"):
        integrate.rotate(p, "z", 0.15, 1.0, solver="rk99")
    with pytest.raises(ValueError, match="fixed step"):
        integrate.rotate(p, "z", 0.15, 1.0, solver="euler")
    with pytest.raises(ValueError, match="rtol"):
        integrate.rotate(p, "z", 0.15, 1.0, rtol=-1.0)
    with pytest.raises(ValueError, match="eps"):
        integrate.rotate(p, "z", 1.5, 1.0)
    with pytest.raises(ValueError, match="outside"):
        integrate.rotate(p * 3, "z", 0.15, 1.0)
    with pytest.raises(ValueError, match="locate"):
        integrate.rotate(p, "z", 0.15, 1.0, locate="guess")


def test_strategies_are_objects_or_their_names():
    """`locate` and `root_finder` take the strategy objects or their names in the one table
    each; both spell the same compiled configuration and the same result."""
    p = random_points(16, seed=1)
    by_name = integrate.rotate_with_stats(p, "z", 0.15, 1.0, rtol=1e-8, atol=1e-10,
                                          locate="step", root_finder="newton")
    by_obj = integrate.rotate_with_stats(
        p, "z", 0.15, 1.0, rtol=1e-8, atol=1e-10, locate=integrate.Step(),
        root_finder=integrate.SafeguardedNewton(rtol=integrate.ROOT_RTOL,
                                                atol=integrate.ROOT_ATOL))
    np.testing.assert_array_equal(by_name.points, by_obj.points)
    assert integrate.LOCATE_MODES["step"] == integrate.Step()
    integrate.check_options("kvaerno5", locate=integrate.Resolve())
    for kw, match in ((dict(solver="kvaerno5", locate=integrate.Step()), "explicit solver"),
                      (dict(root_finder="secant"), "root finder"),
                      (dict(locate=integrate.ROOT_FINDERS["newton"]), "locate mode")):
        with pytest.raises(ValueError, match=match):
            integrate.check_options(**kw)


def test_hundred_orbits_locate_every_crossing():
    # ~300 crossings over ~100 orbits: each segment's event time, relative to the segment's
    # start, must still meet the root finder's 1e-14 tolerance
    q = np.concatenate([np.array([[0.2343, -0.5513, -0.2158]]), random_points(15, seed=5)])
    theta = 100 * float(np.asarray(exact.orbit(q, "z", 0.5).period).max())
    res = integrate.rotate_with_stats(q, "z", 0.5, theta, solver="tsit5", rtol=1e-10,
                                      atol=1e-12, raise_on_failure=False)
    assert res.success.all(), res.messages()[:2]
    np.testing.assert_array_equal(res.crossings, np.asarray(exact.crossings(q, "z", 0.5, theta)))
    # ~300 crossings and ~100 orbits of phase error: C * rtol per orbit
    assert np.abs(res.points - np.asarray(exact.rotate(q, "z", 0.5, theta))).max() < 1e-5


# ------------------------------------------------------------------------------------------
# Never silently wrong: every result is flagged or within its bound, at every hard place
# ------------------------------------------------------------------------------------------

# The bound a successful result must meet is `helpers.silent_bound`, the stated
# 30 sqrt(tol) (1 + theta/pi) / sqrt(1 - eps^2) (docs/MODEL.md, "Integrators at the hard
# places").


def test_stated_bound_is_the_library_formula():
    """The tests' statement of the bound and the integrators' in-loop one agree."""
    from tumbler_ode.integrators.result import error_bound

    for tol, theta, eps in ((1e-8, np.pi, 0.99), (1e-12, 100.0, 0.01), (1e-4, 3.0, 0.5)):
        assert np.isclose(error_bound(tol, theta, eps), silent_bound(tol, tol, theta, eps),
                          rtol=1e-15, atol=0)
        assert np.isclose(silent_bound(tol, tol * 1e-4, theta, eps),
                          silent_bound(tol, tol, theta, eps), rtol=1e-15)


def _catalogue(eps, axis, n=12, seed=0):
    from tumbler_ode.core import hard_places

    pts = hard_places.samples(n, eps, axis, seed)
    cats = np.concatenate([[c] * len(v) for c, v in pts.items()])
    return np.concatenate(list(pts.values())), cats


@pytest.mark.parametrize("solver", [
    "tsit5", "dopri5", "dopri8",
    pytest.param("bosh3", marks=pytest.mark.slow),
    pytest.param("kvaerno5", marks=pytest.mark.slow),
])
def test_never_silently_wrong_at_hard_places(solver):
    """Free surface, layer ends, near-wall orbits, wall circle and corners, orbit centre,
    grazing orbits, poles and random points (`tumbler_ode.core.hard_places`), both axes,
    eps 0.15 and 0.01, rtol 1e-6/1e-8/1e-10 with atol = rtol and rtol/100: every result is
    flagged as failed or within the stated bound of the exact map; where the problem is
    well posed and rtol <= 1e-8 nothing fails."""
    from tumbler_ode.core import hard_places

    for axis, eps in (("z", 0.15), ("x", 0.01)):
        pts, cats = _catalogue(eps, axis, n=12 if solver != "kvaerno5" else 4)
        ex = np.asarray(exact.rotate(pts, axis, eps, 3.0))
        well_posed = np.isin(cats, hard_places.WELL_POSED)
        for rtol in (1e-6, 1e-8, 1e-10):
            for atol in (rtol, rtol / 100):
                r = integrate.rotate_with_stats(pts, axis, eps, 3.0, solver=solver,
                                                rtol=rtol, atol=atol,
                                                raise_on_failure=False)
                err = _err(r.points, ex)
                bound = silent_bound(rtol, atol, 3.0, eps)
                silent = r.success & ~(err <= bound)
                assert not silent.any(), (axis, eps, rtol, atol, cats[silent], err[silent])
                assert np.isnan(r.points[~r.success]).all()
                # no failures where the problem is well posed: checked for the explicit
                # solvers. Kvaerno5's Newton iteration uses the field's Jacobian, which is
                # unbounded at the wall (d delta/du ~ 1/sqrt(L^2 - u^2)): its steps shrink
                # at the corners (see ROUNDING_FACTOR); this sample is not measured for
                # it (flagged failures allowed, never silent).
                if rtol <= 1e-8 and solver != "kvaerno5":
                    bad = well_posed & ~r.success
                    assert not bad.any(), (axis, eps, rtol, atol, cats[bad],
                                           r.messages()[:3])


def test_free_surface_follows_the_bulk_rule():
    """On y = 0 the layer carries a point to the wall corner (L, 0), which lies on
    y = -delta and so belongs to the bulk: the point goes on down the wall circle (a point
    left at the corner would be off by ~1.8)."""
    rng = np.random.default_rng(3)
    w = rng.uniform(-0.9, 0.9, 64)
    L = np.sqrt(1 - w * w)
    pts = np.stack([L * rng.uniform(-1, 1, 64), np.zeros(64), w], -1)
    for eps in (0.15, 0.05):
        r = integrate.rotate_with_stats(pts, "z", eps, 3.0, raise_on_failure=False)
        assert r.success.all()
        err = _err(r.points, exact.rotate(pts, "z", eps, 3.0))
        # the corner crossing is square-root conditioned: sqrt(rtol) = 1e-5 at the default
        assert err.max() <= SILENT_FACTOR * 1e-5
        _assert_crossings(r.crossings, pts, "z", eps, 3.0)


@pytest.mark.parametrize("root_finder", integrate.ROOT_FINDERS)
def test_root_finders_never_crash_a_batch(root_finder):
    """Both root finders run a batch of random points (where most elements have no event
    in a given step) without raising, and agree with the exact map (`optx.Bisection`
    raises "The root is not contained in [lower, upper]" there)."""
    pts = random_points(64, seed=21)
    r = integrate.rotate_with_stats(pts, "z", 0.15, 4.0, rtol=1e-10, atol=1e-12,
                                    root_finder=root_finder, raise_on_failure=False)
    assert r.success.all(), r.messages()[:3]
    assert _err(r.points, exact.rotate(pts, "z", 0.15, 4.0)).max() <= 1e-7
    _assert_crossings(r.crossings, pts, "z", 0.15, 4.0)


def test_invariant_violations_have_their_own_codes():
    """Euler with a step far too large for the layer (eps 0.05: the layer passage lasts
    0.16) breaks the invariants: those points fail with the invariant's code and message
    (fixed-step solves are not retried), never as successes."""
    for code in (integrate.CODE_LAYER_TIME, integrate.CODE_BULK_TIME,
                 integrate.CODE_OUTSIDE, integrate.CODE_WRONG_REGION,
                 integrate.CODE_NOT_LOCATED, integrate.CODE_LABEL):
        assert code in integrate.RESULT_MESSAGES
    p = random_points(64, seed=4)
    r = integrate.rotate_with_stats(p, "z", 0.05, 3.0, solver="euler", dt=0.05,
                                    raise_on_failure=False)
    inv = (r.result >= integrate.CODE_LAYER_TIME) & (r.result <= integrate.CODE_LABEL)
    assert inv.sum() >= 32
    assert np.isnan(r.points[inv]).all()
    assert any("eps*pi" in m or "half ball" in m for m in r.messages())


def test_orbit_centre_is_a_fixed_point_or_flagged():
    """The orbit centre (0, -eps L) is a stagnation point of the layer field on the
    boundary; the exact map keeps it fixed. The integrated result is either flagged or
    within the bound."""
    w = np.array([0.0, 0.4, -0.8])
    pts = np.stack([0 * w, -0.15 * np.sqrt(1 - w * w), w], -1)
    for solver in ("tsit5", "dopri8"):
        r = integrate.rotate_with_stats(pts, "z", 0.15, 3.0, solver=solver,
                                        raise_on_failure=False)
        err = _err(r.points, exact.rotate(pts, "z", 0.15, 3.0))
        assert (~r.success | (err <= silent_bound(1e-10, 1e-12, 3.0, 0.15))).all()


def test_thick_layer_hard_places():
    """eps 0.99 (the layer fills nearly the section), Tsit5 rtol = atol = 1e-8, theta = pi,
    at the orbit centre, grazing orbits (tangential crossings), layer ends and near-wall
    orbits, and eps 0.15 layer ends: nothing silent, nothing well posed fails, and the
    orbit centre itself is a fixed point."""
    from tumbler_ode.core import hard_places

    for eps, cats in ((0.99, ("orbit centre", "grazing", "layer ends", "near wall")),
                      (0.15, ("layer ends",))):
        pts = np.concatenate([hard_places.sample(c, 32, eps, "z", seed=7) for c in cats])
        names = np.repeat(cats, 32)
        r = integrate.rotate_with_stats(pts, "z", eps, np.pi, rtol=1e-8, atol=1e-8,
                                        raise_on_failure=False)
        err = _err(r.points, exact.rotate(pts, "z", eps, np.pi))
        silent = r.success & ~(err <= silent_bound(1e-8, 1e-8, np.pi, eps))
        assert not silent.any(), (eps, names[silent], err[silent])
        bad = ~r.success & np.isin(names, hard_places.WELL_POSED)
        assert not bad.any(), (eps, names[bad], r.result[bad])
    p = np.array([[0.0, -0.99 * np.sqrt(1 - 0.3**2), 0.3]])
    r = integrate.rotate_with_stats(p, "z", 0.99, 7.0, rtol=1e-8, atol=1e-8)
    assert np.abs(r.points - p).max() <= 1e-12


def test_event_at_a_corner_is_tested_to_rounding_in_position():
    """The rounding test of an event whose root find saw no sign change (the wall corner,
    where one ulp of u is ~1e-8 in the event condition): true within a few ulp of the
    boundary in position, false a little further, above the free surface, or for NaN."""
    eps = 0.9
    one = np.nextafter(1.0, 0.0)
    u_mid = 0.6
    y_mid = -eps * np.sqrt(1 - u_mid * u_mid)
    for s, expect in (((1.0, 0.0), True), ((one, 0.0), True),
                      ((np.nextafter(one, 0.0), 0.0), True), ((u_mid, y_mid), True),
                      ((1.0 - 1e-12, 0.0), False), ((u_mid, y_mid + 1e-12), False),
                      ((1.0, 1e-9), False), ((np.nan, 0.0), False)):
        got = bool(integrate._on_boundary(jnp.array(s), jnp.float64(eps)))
        assert got is expect, (s, got)
        # the square-root condition itself is ~1e-8 off at two ulp from the corner
    g = float(model.boundary_plane(np.nextafter(one, 0.0), 0.0, 0.0, eps))
    assert g > 1e-8


@pytest.mark.slow
def test_kvaerno5_free_surface_reaches_the_corner():
    """Kvaerno5 (dense-output location) on free-surface points at eps 0.9: the last step
    before the exit corner lies within two ulp of it, where the dense output shows no sign
    change of the event condition; the event is the crossing (it failed with the root
    finder's code 8 before), within the bound of the exact map."""
    p = np.array([[0.91493584, 0.0, 0.04693209], [-0.2216034, 0.0, -0.2904714],
                  [0.58813207, 0.0, -0.02459885], [0.4398191, 0.0, -0.09808146]])
    r = integrate.rotate_with_stats(p, "z", 0.9, 3.0, solver="kvaerno5", rtol=1e-8,
                                    atol=1e-8, raise_on_failure=False)
    assert r.success.all(), r.messages()
    err = _err(r.points, exact.rotate(p, "z", 0.9, 3.0))
    assert (err <= silent_bound(1e-8, 1e-8, 3.0, 0.9)).all(), err
    _assert_crossings(r.crossings, p, "z", 0.9, 3.0)


def test_orbit_period_is_the_exact_maps():
    """`orbit_period(r)` (the shear term of the error estimate) is the exact map's period
    of the orbit of layer label r, from the orbit centre to the free surface."""
    eps = 0.5
    r = np.array([0.0, 1e-6, 0.3, 0.9, 1.0 - 1e-9, 1.0])
    # the layer point of label r at u = 0 (scaled L = 1): (y + delta)/eps = r
    o = exact.orbit_plane(np.zeros_like(r), -eps + eps * r, np.zeros_like(r), eps)
    np.testing.assert_allclose(integrate.orbit_period(r, eps), np.asarray(o.period),
                               rtol=1e-12, atol=1e-12)


def test_label_drift_becomes_a_phase_error_that_is_caught():
    """A field whose bulk circles shrink slowly (rho' = -1e-3 rho: every per-segment
    invariant holds, the label jumps sum to a tenth of the bound) leaves a near-wall orbit
    for ever shorter ones: their periods differ, so the phase error grows every period,
    to twice the bound after theta = 30. The error estimate's shear term (the phase lag
    of the accumulated label error) flags it (code 110) instead of a silent success."""
    orig = integrate._forced_field

    def drifting(t, s, args):
        f = orig(t, s, args)
        return jnp.where(args[1], f, f - 1e-3 * s)

    eps, theta, tol = 0.5, 30.0, 1e-6
    u0, y0 = 0.0, -eps + eps * 0.999   # layer label r = 0.999 (scaled L = 1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(integrate, "_forced_field", drifting)
        f = jax.jit(functools.partial(integrate.rotate_plane_unchecked, solver="tsit5",
                                      adaptive=True, events=True))
        r = f(jnp.float64(u0), jnp.float64(y0), jnp.float64(0.0), eps, theta, tol, tol,
              0.01, 1000)
    ue, ye = exact.rotate_plane(jnp.float64(u0), jnp.float64(y0), jnp.float64(0.0), eps,
                                theta)
    err = float(np.hypot(float(r["u"]) - float(ue), float(r["y"]) - float(ye)))
    bound = silent_bound(tol, tol, theta, eps)
    assert int(r["result"]) == integrate.CODE_ERROR_ESTIMATE or err <= bound, (
        int(r["result"]), err / bound)
    assert int(r["result"]) == integrate.CODE_ERROR_ESTIMATE


@pytest.mark.slow
def test_kvaerno5_long_rotation_near_the_wall_is_not_silent():
    """Kvaerno5 rtol = atol = 1e-8 at eps 0.5, theta 100: near-wall, layer-end and
    wall-circle points whose label drifts inwards by ~1e-6 a period at the corners (its
    Newton iteration needs the field's unbounded Jacobian there) while every passage time
    stays right; the phase error grew to 1.6x the bound with no flag. Now each such point
    is retried at a tighter tolerance or flagged, never silent."""
    from tumbler_ode.core import hard_places

    # the worst three of validation/val_never_silent's batch (eps 0.5, axis z, seed 3)
    p = np.stack([hard_places.sample("wall circle", 16, 0.5, "z", seed=306)[12],
                  hard_places.sample("layer ends", 16, 0.5, "z", seed=304)[10],
                  hard_places.sample("near wall", 16, 0.5, "z", seed=305)[6]])
    r = integrate.rotate_with_stats(p, "z", 0.5, 100.0, solver="kvaerno5", rtol=1e-8,
                                    atol=1e-8, raise_on_failure=False)
    err = _err(r.points, exact.rotate(p, "z", 0.5, 100.0))
    assert not (r.success & ~(err <= silent_bound(1e-8, 1e-8, 100.0, 0.5))).any(), err


def test_a_layer_entry_located_in_the_bulk_starts_on_its_circle():
    """Dopri5 rtol = atol = 1e-12, eps 0.99, a free-surface point: its bulk arc along the
    wall circle ends 6e-11 outside it, where the continued boundary function has a square
    root at the entry corner; the located entry lay 3e-6 inside the bulk, and the layer
    field there (`y' = u y / delta`, `|y| >> delta`) threw the point above the free surface
    at the exit corner (code 105 after both retries). The layer segment now starts where
    the bulk circle enters the layer (`bulk_entry`)."""
    p = np.array([[-0.13265329796645275, 0.0, -0.9852385477670476]])
    eps, theta, tol = 0.99, 9.5, 1e-12
    r = integrate.rotate_with_stats(p, "x", eps, theta, solver="dopri5", rtol=tol, atol=tol,
                                    raise_on_failure=False)
    assert r.success.all(), r.messages()
    err = _err(r.points, exact.rotate(p, "x", eps, theta))
    assert (err <= silent_bound(tol, tol, theta, eps)).all(), err


def test_bulk_entry_is_on_the_circle_and_the_boundary():
    """`bulk_entry`: the point where a bulk circle enters the layer lies on the circle
    (same rho) and on the boundary `g = 0`, on the entry side `u < 0`; the corner for a
    circle on or outside the wall circle."""
    eps = 0.95
    for rho in (0.96, 0.999, 1.0 - 1e-11):
        s = np.array([-rho * np.cos(0.3), -rho * np.sin(0.3)])
        e = integrate.bulk_entry(s, eps)
        assert e[0] < 0.0 and abs(np.hypot(e[0], e[1]) - rho) <= 1e-15
        # on the boundary u^2 + (y/eps)^2 = 1 to rounding (its polynomial form: the
        # condition g itself is square-root conditioned at the corner)
        assert abs(1.0 - e[0] ** 2 - (e[1] / eps) ** 2) <= 16 * np.finfo(float).eps
    for s in ([-1.0, -3e-6], [-1.0 - 6e-11, -1e-7]):
        np.testing.assert_array_equal(integrate.bulk_entry(np.array(s), eps), [-1.0, 0.0])


def test_an_atol_below_the_floor_is_the_floors_solve():
    """The controller's atol is at least `ATOL_FLOOR * rtol`: atol 1e-16 at rtol 1e-12 is
    the same solve, bitwise and in cost, as atol 1e-14, on a near-wall point at eps 0.95
    (an atol under the float64 rounding of the field at the wall corner made Dopri5 take
    7x the steps here and Dopri8 spend `MAX_STEPS` in one segment, code 1), within the
    bound, which depends on `max(rtol, atol)` only."""
    p = np.array([[0.04265171013622404, -0.1446355635069222, -0.9885653167041545]])
    eps, theta, rtol = 0.95, 3.0, 1e-12
    kw = dict(solver="dopri5", rtol=rtol, raise_on_failure=False)
    low = integrate.rotate_with_stats(p, "x", eps, theta, atol=1e-16, **kw)
    floor = integrate.rotate_with_stats(p, "x", eps, theta, atol=integrate.ATOL_FLOOR * rtol,
                                        **kw)
    assert low.success.all() and floor.success.all(), (low.messages(), floor.messages())
    np.testing.assert_array_equal(low.points, floor.points)
    np.testing.assert_array_equal(low.nfev, floor.nfev)
    err = _err(low.points, exact.rotate(p, "x", eps, theta))
    assert (err <= silent_bound(rtol, 1e-16, theta, eps)).all(), err


@pytest.mark.slow
def test_kvaerno5_tight_atol_on_the_free_surface_succeeds():
    """Kvaerno5 rtol 1e-10, atol 1e-14 at eps 0.01: free-surface points ran out of steps
    (code 1, `MAX_STEPS` in one segment) at the corners, where the error estimate of `y`
    near 0 is float64 rounding at that atol; with the controller's atol floor
    (`ATOL_FLOOR * rtol`) they succeed within the bound."""
    p = np.array([[-0.23528176930158584, 0.0, -0.4686701488404011],
                  [0.9730546749237681, 0.0, -0.04776246184461306]])
    eps, theta, rtol, atol = 0.01, 3.0, 1e-10, 1e-14
    r = integrate.rotate_with_stats(p, "x", eps, theta, solver="kvaerno5", rtol=rtol,
                                    atol=atol, raise_on_failure=False)
    assert r.success.all(), r.messages()
    err = _err(r.points, exact.rotate(p, "x", eps, theta))
    assert (err <= silent_bound(rtol, atol, theta, eps)).all(), err
