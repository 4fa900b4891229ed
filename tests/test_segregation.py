"""Size segregation (`tumbler_ode.effects.segregation`) on the split diffusion scheme.

Asserted: with `S = 0` the numbers are the split scheme's, bitwise with the same seed
(module function and Method); the 1-D steady state of a layer with reflecting top and
bottom is the logistic profile (and, dilute, the exponential); exchanging the species
mirrors the profile; in the tumbler each species' count is conserved, the total density
stays uniform (layer, radial bands, octants and depth bins of the layer within 3 binomial
sd) while the large species collects at the free surface; the measures on known states;
bad input refused with one line.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import random_points

from tumbler_ode import Protocol, methods
from tumbler_ode.core import model
from tumbler_ode.effects import segregation as sg
from tumbler_ode.effects import splitting

PROTO = Protocol.symmetric_deg(0.15, 45.0, 65.0)
EPS, D = 0.15, 0.01
H2 = EPS ** 2 / D          # the diffusion time of the layer's depth


def _column(P, fractions=(0.5, 0.5), key=1, **kw):
    return sg.column(2000, S=P * EPS * D, D=D, time=2 * H2, dt=2e-3 * H2,
                     fractions=fractions, depth_cells=8, bins=8, key=key, **kw)


def test_column_steady_state_is_the_logistic_profile():
    r = _column(4.0)
    assert r.peclet == pytest.approx(4.0)
    exact = sg.logistic_profile(r.edges, 0.5, 4.0)
    err = np.max(np.abs(r.profile - exact))
    # statistical error of ~1,000 correlated samples of 250 tracers per bin: ~0.01
    assert err < 0.03, err
    # the profile is far from the mixed one and from the profile of another Peclet number
    assert np.max(np.abs(exact - 0.5)) > 0.25
    assert np.max(np.abs(r.profile - sg.logistic_profile(r.edges, 0.5, 8.0))) > 0.06


def test_column_dilute_limit_is_the_exponential_profile():
    r = _column(3.0, dilute="large")
    dens = r.total / r.total.mean()
    assert np.max(np.abs(dens - sg.exponential_profile(r.edges, 3.0))) < 0.08
    s = _column(3.0, dilute="small")
    dens = s.total / s.total.mean()
    assert np.max(np.abs(dens - sg.exponential_profile(s.edges, -3.0))) < 0.08
    # a lone large tracer among small ones drifts with S gdot (the scheme's own limit)
    assert sg.logistic_profile(r.edges, 1e-9, 3.0) / 1e-9 == pytest.approx(
        sg.exponential_profile(r.edges, 3.0), rel=1e-6)


def test_exchanging_the_species_mirrors_the_profile():
    a = _column(4.0, fractions=(0.3, 0.7), key=2)
    b = _column(4.0, fractions=(0.7, 0.3), key=3)
    # species A: large in a (fraction c_l), small in b (fraction 1 - c_l), mirrored
    assert np.max(np.abs(a.profile - (1.0 - b.profile[::-1]))) < 0.03
    assert np.max(np.abs(a.profile - a.profile[::-1])) > 0.2


N_T, PERIODS, CELLS, DT = 10_000, 3, (6, 4), 0.02


@pytest.fixture(scope="module")
def runs():
    """One tumbler run with segregation (Pe_s = 5), and the same tracers and seed at S = 0
    (one compilation for both)."""
    p = random_points(N_T, seed=11)
    kw = dict(D=D, fractions=(0.4, 0.6), cells=CELLS, dt=DT, key=5)
    return (p, sg.period_map(p, PROTO, PERIODS, S=5 * EPS * D, **kw),
            sg.period_map(p, PROTO, PERIODS, S=0.0, **kw))


def test_s_zero_is_the_split_scheme_bitwise(runs):
    p, seg, s0 = runs
    a = splitting.period_map(p, PROTO, PERIODS, D=D, key=5, dt=DT)
    assert np.array_equal(a.points, s0.points)
    assert np.array_equal(a.layer_steps, s0.layer_steps)
    m = methods.Segregation(S=0.0, D=D, fractions=(0.4, 0.6), cells=CELLS, dt=DT, seed=5)
    assert np.array_equal(m.period_map(p, PROTO, PERIODS).points, a.points)
    # a drift does move them (the comparison can fail)
    assert not np.array_equal(seg.points, a.points)


def _z(count, n, share):
    return (count - n * share) / np.sqrt(n * share * (1 - share))


def _shares(q):
    """Counts in the z-layer, radial bands of equal volume, quadrants of (x, z)."""
    rad = np.linalg.norm(q, axis=1)
    out = [(np.sum(q[:, 1] > -np.asarray(model.delta(q, "z", EPS))), EPS)]
    out += [(np.sum((rad ** 3 >= k / 4) & (rad ** 3 < (k + 1) / 4)), 0.25) for k in range(4)]
    out += [(np.sum((sx * q[:, 0] > 0) & (sz * q[:, 2] > 0)), 0.25)
            for sx in (1, -1) for sz in (1, -1)]
    return out


def test_species_counts_conserved_and_total_density_uniform(runs):
    p, seg, s0 = runs
    assert seg.peclet == pytest.approx((5.0, 5.0))
    assert np.array_equal(seg.species, sg.assign_species(N_T, (0.4, 0.6), 5))
    assert np.sum(seg.species == sg.LARGE) == round(0.4 * N_T)
    assert seg.outside.sum() == 0
    # the layer, radial bands, quadrants and depth bins of the layer hold their volume shares
    z = [_z(c, N_T, f) for c, f in _shares(seg.points)]
    c, tot = sg.depth_profile(seg.points, seg.species, EPS, "x", bins=4)
    z += [_z(t, tot.sum(), 0.25) for t in tot]
    assert np.max(np.abs(z)) < 3.0, np.round(z, 2)
    # and the drift changes no count beyond the split scheme's own (same tracers and seed
    # at S = 0; the two chaotic runs are nearly independent: sd sqrt(2) binomial)
    d = [(cs - c0) / np.sqrt(2 * N_T * f * (1 - f))
         for (cs, f), (c0, _) in zip(_shares(seg.points), _shares(s0.points), strict=True)]
    assert np.max(np.abs(d)) < 3.0, np.round(d, 2)
    # the large species did segregate: more at the free surface than at the layer's bottom
    assert c[0] - c[-1] > 0.1, c
    c0, t0 = sg.depth_profile(s0.points, s0.species, EPS, "x", bins=4)
    sd = np.sqrt(0.4 * 0.6 * (1 / t0[0] + 1 / t0[-1]))
    assert abs(c0[0] - c0[-1]) < 3 * sd, (c0, sd)
    assert c[0] - c[-1] > 3 * sd


def test_measures_on_known_states():
    p = random_points(4000, seed=3)
    mixed = sg.assign_species(4000, (0.5, 0.5), key=1)
    idx, floor = sg.segregation_index(p, mixed)
    assert idx < 3 * floor
    upper = (np.linalg.norm(p, axis=1) ** 3 >= 0.5).astype(np.int8)
    idx, _ = sg.segregation_index(p, upper)
    assert idx == pytest.approx(1.0)
    edges, c, tot = sg.shell_profile(p, upper, 0.15, bins=4)
    assert tot.sum() == 4000 and len(edges) == 5
    assert c[0] < 0.2 and c[-1] > 0.8


def test_method_registry_and_species():
    m = methods.method_from_name("segregation", S=0.01, D=0.01, fractions=(0.3, 0.7))
    assert isinstance(m, methods.Segregation)
    assert m.peclet(0.15) == pytest.approx(0.01 / (0.15 * 0.01))
    sp = m.species(1000)
    assert sp.sum() == 300 and np.array_equal(sp, m.species(1000))


@pytest.mark.parametrize("kw, msg", [
    (dict(fractions=(0.0, 1.0)), "must be in (0, 1)"),
    (dict(fractions=(0.6, 0.6)), "must sum to 1"),
    (dict(fractions=(float("nan"), 0.5)), "must be in (0, 1)"),
    (dict(fractions=(0.5,)), "two volume fractions"),
    (dict(S=-0.01), "S (segregation length"),
    (dict(S=float("nan")), "S (segregation length"),
    (dict(D=float("inf")), "D (diffusion coefficient"),
    (dict(cells=(8, 1)), "at least 2"),
    (dict(cells=(40, 8)), "needs at least 8"),
    (dict(dilute="big"), "dilute must be one of"),
    (dict(S=0.05), "drift per step"),
    (dict(species=np.full(300, 2)), "species must hold 1 (large) or 0 (small)"),
])
def test_bad_input_one_line(kw, msg):
    args = dict(S=0.005, D=0.01, cells=(4, 4))
    args.update(kw)
    with pytest.raises(ValueError) as e:
        sg.period_map(random_points(300, seed=0), PROTO, 1, **args)
    assert msg in str(e.value) and "\n" not in str(e.value)


def test_too_fine_grid_says_what_it_needs():
    with pytest.raises(ValueError, match=r"use at least \d+ tracers or fewer cells"):
        sg.check_grid((16, 8), 5000, 0.15)
    assert sg.check_grid((4, 4), 5000, 0.15) >= sg.MIN_PER_CELL


@pytest.mark.slow
def test_scene_runs_the_effect_and_matches_the_api(tmp_path):
    from tumbler_ode import scenes
    from tumbler_ode.scenes.outputs import segregation_method
    from tumbler_ode.scenes.scene import grid_points

    s = scenes.load_scene(Path(__file__).parents[1] / "scenes" / "segregation_90_90.toml",
                          ["protocol.periods=1", "tracers.n=30"])
    res = scenes.run_scene(s, tmp_path)
    out = json.loads((res.directory / "segregation.json").read_text())
    assert out["peclet_s"] == pytest.approx([5.0, 5.0])
    m = segregation_method(s)
    pts = grid_points(30)
    r = m.run(pts, Protocol.symmetric_deg(0.15, 90, 90), 1)
    assert out["index"][-1] == sg.segregation_index(r.points, r.species)[0]
    assert (res.directory / "segregation.png").exists()


@pytest.mark.parametrize("over, msg", [
    (["segregation.fractions=[0.5, 0.6]"], "must sum to 1"),
    (["segregation.cells=[12, 8]"], "needs at least 8"),
    (["segregation.S=-1"], "must be >= 0"),
    (["segregation.dilute='big'"], "expected one of"),
])
def test_scene_bad_segregation_input_one_line(over, msg):
    from tumbler_ode import scenes

    with pytest.raises(scenes.SceneError) as e:
        scenes.load_scene(Path(__file__).parents[1] / "scenes" / "segregation_90_90.toml",
                          over)
    assert msg in str(e.value) and "\n" not in str(e.value)


def test_a_long_run_shows_progress_with_rate_and_time_left(monkeypatch):
    # a run estimated longer than VERBOSE_S reports done/total periods, the measured rate
    # and the time left through `progress.bar` (lines to log_fn where no bar is drawn)
    monkeypatch.setattr(splitting, "VERBOSE_S", 0.0)
    monkeypatch.setenv("TUMBLER_ODE_PROGRESS_S", "0.02")
    lines: list[str] = []
    sg.period_map(model.random_points(8192, 1), Protocol.symmetric_deg(0.15, 45.0, 65.0), 20,
                   S=0.0075, D=0.01, key=1, dt=0.05, cells=(6, 4), log_fn=lines.append)
    prog = [s for s in lines if s.startswith("segregation: ")]
    assert any(re.search(r"\d+/20 periods \(\d+%\), [\d.e+-]+ periods/s", s)
               for s in prog), lines
