"""Collisional diffusion (`tumbler_ode.effects.diffusion`): the SDE with the piecewise field.

Asserted: reproducibility with the same key (and not with another), tracers never outside
the half ball at any step (hard places included: free surface, layer ends, wall circle,
orbit centre, poles), `D = 0` against the exact map within the fixed-step solver's error,
the same Brownian path refined (free diffusion is exact for every step), the mean squared
displacement `6 D t` of free diffusion, bad input refused, and the planner's spy: the
deterministic paths never build an SDE term or a Brownian tree.
"""

from __future__ import annotations

import diffrax
import numpy as np
import pytest
from helpers import random_points

from tumbler_ode import Protocol, exact
from tumbler_ode.core import hard_places, model
from tumbler_ode.effects import diffusion

PROTO = Protocol.symmetric_deg(0.15, 45.0, 65.0)
DT = 0.05


def _points():
    """Hard places of both rotations at eps = 0.15 and random points (one array, so that
    every call below reuses one compilation)."""
    hard = [hard_places.sample(c, 4, 0.15, ax, seed=i)
            for i, c in enumerate(hard_places.CATEGORIES) for ax in ("z", "x")]
    corners = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0],
                        [0.0, 0.0, 0.0], [0.6, 0.0, -0.8]])
    return np.concatenate(hard + [corners, random_points(120, 4)])


PTS = _points()


def _run(D, key=7, where="layer"):
    return diffusion.period_map(PTS, PROTO, 2, D=D, where=where, key=key, dt=DT)


def test_reproducible_with_the_same_key_and_always_in_the_half_ball():
    a, b, c = _run(0.02), _run(0.02), _run(0.02, key=8)
    np.testing.assert_array_equal(a.points, b.points)
    assert np.abs(a.points - c.points).max() > 1e-3
    for r in (a, c):
        assert np.all(r.outside == 0)             # checked after every step in the loop
        assert np.all(np.linalg.norm(r.points, axis=1) <= 1.0)
        assert np.all(r.points[:, 1] <= 0.0)
        assert r.reflections.sum() > 0            # the free-surface points were reflected
        assert r.crossings.sum() > 0              # and crossings were located
        assert r.steps == 2 * (int(np.ceil(PROTO.theta_z / DT)) + int(np.ceil(PROTO.theta_x / DT)))


def test_D_zero_is_the_deterministic_field():
    r = _run(0.0)
    e = np.linalg.norm(r.points - np.asarray(exact.period_map(PTS, PROTO, 2)), axis=1)
    # Heun at dt = 0.05 (about 9 steps per layer passage) with located crossings, on the
    # random points (measured: median 6.2e-3, p90 3.2e-2 after two periods); the hard
    # places (wall corners, orbit centre: square-root conditioned) only stay in the domain
    e = e[-120:]
    assert np.median(e) < 1.5e-2
    assert np.percentile(e, 90) < 6e-2
    assert np.all(r.outside == 0) and np.all(model.in_domain(r.points, 0.0))


def test_noise_everywhere_reaches_the_bulk():
    lay, ev = _run(0.02, where="layer"), _run(0.02, where="everywhere")
    det = _run(0.0)
    bulk_det = ~np.asarray(model.in_layer(PTS, "z", 0.15))
    # with noise only in the layer some tracers are never touched within two periods;
    # with noise everywhere every tracer moves off the deterministic result
    moved_ev = np.linalg.norm(ev.points - det.points, axis=1) > 1e-6
    assert moved_ev.all()
    assert np.all(lay.layer_fraction >= 0) and np.all(lay.layer_fraction <= 1)
    assert bulk_det.any()


def test_the_same_path_refined_and_the_mean_squared_displacement():
    # free diffusion (no flow, no walls) is X0 + sqrt(2D) W(t) for every step size: the
    # same tree evaluated at dt = 0.5 and dt = 0.05 gives the same end point
    p = np.zeros((2000, 3))
    p[:, 1] = -0.5
    D, t = 0.01, 1.0
    a = diffusion.diffuse(p, t, D=D, key=3, dt=0.5, tol=0.05, reflect_walls=False)
    b = diffusion.diffuse(p, t, D=D, key=3, dt=0.05, tol=0.05, reflect_walls=False)
    np.testing.assert_allclose(a.points, b.points, atol=1e-13)
    msd = np.sum((b.points - p) ** 2, axis=1)
    # E|dX|^2 = 6 D t, standard error sqrt(6) 2 D t / sqrt(n)
    assert abs(msd.mean() - 6 * D * t) < 5 * np.sqrt(6) * 2 * D * t / np.sqrt(len(p))


def test_pure_diffusion_is_reflected_into_the_half_ball():
    # the shape and step count of the test above: one compilation
    p = np.concatenate([PTS, np.zeros((2000 - len(PTS), 3))])
    r = diffusion.diffuse(p, 1.0, D=0.2, key=1, dt=0.05, tol=0.05)
    assert np.all(r.outside == 0) and r.reflections.sum() > 0
    assert np.all(np.linalg.norm(r.points, axis=1) <= 1.0) and np.all(r.points[:, 1] <= 0)


def test_reflect():
    q, hit = diffusion.reflect(np.array([[0.0, 0.2, 0.0], [0.0, -1.1, 0.0], [0.8, 0.3, 0.8],
                                         [0.1, -0.1, 0.1]]))
    q = np.asarray(q)
    np.testing.assert_allclose(q[0], [0, -0.2, 0])
    np.testing.assert_allclose(q[1], [0, -0.9, 0])
    np.testing.assert_allclose(np.linalg.norm(q[2]), 2 - np.sqrt(1.37))
    assert q[2, 1] < 0
    np.testing.assert_array_equal(np.asarray(hit), [True, True, True, False])


def test_peclet():
    assert diffusion.peclet(1e-3) == pytest.approx(1e3)
    assert diffusion.peclet(0.0) == np.inf and diffusion.diffusivity(np.inf) == 0.0


@pytest.mark.parametrize("kw, word", [
    (dict(D=-1.0), "D"), (dict(D=np.nan), "D"), (dict(D=0.1, where="bulk"), "where"),
    (dict(D=0.1, solver="rk4"), "solver"), (dict(D=0.1, dt=0.0), "dt"),
    (dict(D=0.1, dt=2.0), "dt"), (dict(D=0.1, key=-1), "key"), (dict(D=0.1, key="a"), "key"),
    (dict(D=0.1, tol=1.0), "tol"),
])
def test_bad_input_is_refused(kw, word):
    with pytest.raises(ValueError, match=word):
        diffusion.period_map(PTS[:2], PROTO, 1, **kw)


def test_bad_points_and_periods_are_refused():
    with pytest.raises(ValueError, match="periods"):
        diffusion.period_map(PTS[:2], PROTO, -1, D=0.1)
    with pytest.raises(ValueError, match="above the free surface"):
        diffusion.period_map(np.array([[0.0, 0.1, 0.0]]), PROTO, 1, D=0.1)
    with pytest.raises(ValueError, match="time"):
        diffusion.diffuse(PTS[:2], -1.0, D=0.1)
    with pytest.raises(ValueError, match="first_period"):
        diffusion.period_map(PTS[:2], PROTO, 1, D=0.1, first_period=-1)


# --------------------------------------------------------------------------------------
# The planner's spy: a deterministic computation never builds an SDE term or a tree
# --------------------------------------------------------------------------------------


def _spy(monkeypatch):
    built = []
    for name in ("VirtualBrownianTree", "UnsafeBrownianPath", "ControlTerm"):
        real = getattr(diffrax, name)

        def make(*a, _real=real, _name=name, **k):
            built.append(_name)
            return _real(*a, **k)

        monkeypatch.setattr(diffrax, name, make)
    return built


def test_spy_deterministic_paths_build_no_sde_machinery(monkeypatch, tmp_path):
    from tumbler_ode import scenes

    built = _spy(monkeypatch)
    exact.period_map(PTS, PROTO, 2)
    # a deterministic scene run end to end (exact method, shell tracers, I(n) and its fit)
    raw = {"tumbler": {"eps": 0.15}, "protocol": {"theta_z_deg": 45, "theta_x_deg": 65,
                                                    "periods": 3},
           "tracers": {"kind": "shell", "rbar": 0.5, "N": 4, "M": 2},
           "method": {"kind": "exact"}, "outputs": {"intensity": {"plot": False}}}
    scenes.run_scene(scenes.parse_scene(raw, "spy.toml"), tmp_path)
    assert built == []
    # positive control: the diffusion module builds both through these names at call time
    # (a jitted run builds them while tracing, so a cached compilation would not show it)
    tree = diffusion._brownian_tree(1.0, 0.1, diffusion._key(0), diffrax.BrownianIncrement)
    diffusion._terms("z", 0.15, 0.1, 0.0, True, tree)
    assert built == ["VirtualBrownianTree", "ControlTerm"]


@pytest.mark.slow
def test_streamed_period_by_period_draws_the_same_paths():
    # first_period offsets the rotation index of the Brownian paths: two calls of one
    # period give exactly the numbers of one call of two periods (a second compilation)
    a = _run(0.02).points
    q = diffusion.period_map(PTS, PROTO, 1, D=0.02, key=7, dt=DT).points
    b = diffusion.period_map(q, PROTO, 1, D=0.02, key=7, dt=DT, first_period=1).points
    np.testing.assert_array_equal(a, b)


def _loud(monkeypatch):
    monkeypatch.setattr(diffusion, "VERBOSE_S", 0.0)
    monkeypatch.setenv("TUMBLER_ODE_PROGRESS_S", "0.001")


def _assert_same(r, ref):
    np.testing.assert_array_equal(r.points, ref.points)
    for a, b in ((r.crossings, ref.crossings), (r.reflections, ref.reflections),
                 (r.layer_fraction, ref.layer_fraction), (r.outside, ref.outside)):
        np.testing.assert_array_equal(a, b)


def test_long_runs_state_their_estimate_and_show_progress_in_a_log(monkeypatch):
    """A run estimated longer than `VERBOSE_S` states its estimate first, then goes one
    period at a time and writes progress lines with done/total, rate and time left where
    the output is not a terminal; the numbers are bitwise those of the one-call run (the
    paths depend on tracer and period indices)."""
    quiet: list[str] = []
    ref = diffusion.period_map(PTS, PROTO, 2, D=0.02, key=7, dt=DT, log_fn=quiet.append)
    assert len(quiet) == 1 and quiet[0].startswith("diffusion (sde heun, fickian")
    assert "estimate:" in quiet[0] and "tracer-steps" in quiet[0]
    _loud(monkeypatch)
    lines: list[str] = []
    r = diffusion.period_map(PTS, PROTO, 2, D=0.02, key=7, dt=DT, log_fn=lines.append)
    _assert_same(r, ref)
    assert lines[0] == quiet[0]
    prog = [s for s in lines[1:] if s.startswith("diffusion (sde): ")]
    total = 2 * len(PTS)
    assert prog and prog[-1].startswith(f"diffusion (sde): {total}/{total} tracer-periods "
                                        "(100%)"), lines
    assert any("tracer-periods/s" in s and "left" in s for s in prog), prog


@pytest.mark.slow
def test_long_trajectories_show_progress_with_the_same_numbers(monkeypatch):
    ref = diffusion.trajectory(PTS[:10], PROTO, 2, D=0.02, key=3, dt=DT)
    _loud(monkeypatch)
    lines: list[str] = []
    r = diffusion.trajectory(PTS[:10], PROTO, 2, D=0.02, key=3, dt=DT, log_fn=lines.append)
    _assert_same(r, ref)
    assert lines[-1].startswith("diffusion (sde): 20/20 tracer-periods (100%)"), lines
