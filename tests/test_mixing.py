"""Intensity of segregation and intensity curves (`tumbler_ode.analysis.mixing`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tumbler_ode.analysis import mixing
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import Diffrax, Scipy

RESULTS = Path(__file__).resolve().parents[1] / "validation" / "results" / "cases.json"
DEG = np.pi / 180.0

#: The paper's four eps = 0.15 example cases (theta_z deg, theta_x deg, Rbar).
THICK = [(30, 5, 0.9), (45, 65, 0.5), (180, 180, 0.62), (355, 180, 0.88)]


def _intensity_numpy(points, gray, rbar, eps, N):
    """Independent NumPy transcription of MODEL.md's definition of I."""
    p = np.asarray(points)
    phi = np.arctan2(p[:, 0], p[:, 2])
    phi = np.where(phi >= np.pi, phi - 2 * np.pi, phi)
    yc = -eps * np.sqrt((1 - rbar**2) / (1 - eps**2))
    keep = p[:, 1] <= yc
    j = np.minimum(((phi + np.pi) / (2 * np.pi) * N).astype(int), N - 1)
    k = np.clip(((p[:, 1] + rbar) / (yc + rbar) * N).astype(int), 0, N - 1)
    c = []
    for b in range(N * N):
        m = keep & (k * N + j == b)
        if m.any():
            c.append(np.asarray(gray)[m].mean())
    c = np.array(c)
    return np.mean((c - c.mean()) ** 2) / (c.mean() * (1 - c.mean())), int((~keep).sum())


@pytest.fixture(scope="module")
def thick_cases():
    """The eps = 0.15 example cases at the paper's resolution (200 periods, 19,600 tracers)."""
    tz = np.array([c[0] for c in THICK]) * DEG
    tx = np.array([c[1] for c in THICK]) * DEG
    rb = np.array([c[2] for c in THICK])
    I, left = mixing.intensity_curve_batch(rb, Protocol(0.15, 0.15, tz, tx), periods=200, N=14,
                                           M=10)
    return np.asarray(I), np.asarray(left)


@pytest.mark.parametrize("rbar,eps", [(0.5, 0.15), (0.9, 0.15), (0.23, 0.05), (0.88, 0.05)])
def test_initial_intensity_is_one(rbar, eps):
    pts, gray = shells.seed_tracers(rbar, eps)
    assert float(mixing.intensity(pts, gray, rbar, eps, 14)) == 1.0
    n, g, left = mixing.bin_counts(pts, gray, rbar, eps, 14)
    assert float(left) == 0.0 and (np.asarray(n) == 100).all()


def test_counts_conserved_and_layer_tracers_left_out():
    rbar, eps = 0.62, 0.15
    pts, gray = shells.seed_tracers(rbar, eps, 14, 6)
    T = pts.shape[0]
    for k in (1, 3, 10):
        q = exact.period_map(pts, Protocol(eps, eps, 180 * DEG, 180 * DEG), k)
        n, g, left = (np.asarray(a) for a in mixing.bin_counts(q, gray, rbar, eps, 14))
        layer = np.asarray(model.in_layer(q, "z", eps))
        assert n.sum() + left == T
        assert left == layer.sum() and left > 0
        # every gray tracer is in a bin or in the layer: the gray count is conserved
        assert g.sum() + np.asarray(gray)[layer].sum() == np.asarray(gray).sum() == T // 2
        assert (g <= n).all()


def test_intensity_matches_definition_with_empty_bins():
    rng = np.random.default_rng(5)
    rbar, eps, N = 0.7, 0.15, 14
    yc = float(shells.y_c(rbar, eps))
    # a clumped sample that leaves many bins empty, plus some layer-cap points
    phi = rng.normal(0.3, 0.6, 3000)
    y = rng.uniform(-rbar, yc, 3000) ** 1
    pts = np.asarray(shells.shell_point(np.mod(phi + np.pi, 2 * np.pi) - np.pi, y, rbar))
    h = float(shells.h_max(rbar, eps)) * np.sqrt(rng.uniform(0, 0.99, 200))
    a = rng.uniform(-np.pi, np.pi, 200)
    cap = np.stack([h * np.sin(a), np.asarray(shells.cap_height(h, rbar, eps)), h * np.cos(a)], 1)
    pts = np.concatenate([pts, cap])
    gray = rng.uniform(size=len(pts)) < 0.5 + 0.4 * np.tanh(pts[:, 0] / 0.2)
    want, want_left = _intensity_numpy(pts, gray, rbar, eps, N)
    n, _, left = mixing.bin_counts(pts, gray, rbar, eps, N)
    assert (np.asarray(n) == 0).sum() > 10 and int(left) == want_left == 200
    np.testing.assert_allclose(float(mixing.intensity(pts, gray, rbar, eps, N)), want, rtol=1e-12)


def test_random_relabelling_near_floor():
    rbar, eps, N, M = 0.5, 0.15, 14, 10
    pts, gray = shells.seed_tracers(rbar, eps, N, M)
    rng = np.random.default_rng(0)
    vals = [float(mixing.intensity(pts, rng.permutation(np.asarray(gray)), rbar, eps, N))
            for _ in range(20)]
    # hypergeometric bin counts: E[I] = (1/M^2) (T - M^2)/(T - 1) (1 - 1/N^2) ~ 0.0099
    T = N * N * M * M
    expected = (T - M * M) / (T - 1) * (1 - 1 / N**2) / M**2
    sd_one = expected * np.sqrt(2.0 / (N * N))
    assert abs(np.mean(vals) - expected) < 4 * sd_one / np.sqrt(20)
    assert all(abs(v - expected) < 5 * sd_one for v in vals)
    assert abs(np.mean(vals) - 1 / M**2) < 0.001


def test_batch_matches_independent_trajectory():
    tz, tx, rbar, eps, N, M, p = 45 * DEG, 65 * DEG, 0.5, 0.15, 14, 5, 10
    I, left = mixing.intensity_curve_batch(
        np.array([rbar, 0.62]),
        Protocol(eps, eps, np.array([tz, 180 * DEG]), np.array([tx, 180 * DEG])),
        periods=p, N=N, M=M)
    assert I.shape == left.shape == (2, p + 1)
    for b, (a_z, a_x, r) in enumerate([(tz, tx, rbar), (180 * DEG, 180 * DEG, 0.62)]):
        pts, gray = shells.seed_tracers(r, eps, N, M)
        traj = np.asarray(exact.trajectory(pts, Protocol(eps, eps, a_z, a_x), p))
        for k in range(0, p + 1, 2):
            want, want_left = _intensity_numpy(traj[k], gray, r, eps, N)
            np.testing.assert_allclose(float(I[b, k]), want, rtol=1e-12)
            assert int(left[b, k]) == want_left
    # the checked single-run entry point (here its chunked progress-bar path) agrees
    c = mixing.intensity_curve(rbar, Protocol.symmetric(eps, tz, tx), periods=p, N=N, M=M,
                               progress=True)
    np.testing.assert_allclose(c.I, np.asarray(I[0]), rtol=1e-12)
    np.testing.assert_array_equal(c.left_out, np.asarray(left[0]))
    assert c.n_tracers == N * N * M * M and c.method == "exact"


@pytest.mark.parametrize("eps, tz, tx", [(0.05, 355.0, 205.0)])
def test_a_runs_curve_does_not_depend_on_the_runs_beside_it(monkeypatch, eps, tz, tx):
    """The one kernel advances the runs of a group together (a study task: all shells of
    one protocol); each run's I(n) must be bitwise that of the run alone, whatever the
    group (sizes 1, 3 and 10, the study's shapes N = 14, M = 10), across a chunk boundary
    (30 periods = CHUNK + 5). Chaotic protocols: one ulp anywhere would show within a few
    periods."""
    from tumbler_ode import study

    rb = np.asarray(study.paper_rbar(eps))
    prot = Protocol.symmetric_deg(eps, tz, tx)
    p = mixing.CHUNK + 5
    I10, L10 = mixing.intensity_curves_unchecked(rb, prot, p)
    assert I10.shape == L10.shape == (10, p + 1)
    for r in (0, 4, 9):
        i1, l1 = mixing.intensity_curve_unchecked(rb[r], prot, p)
        np.testing.assert_array_equal(i1, I10[r])
        np.testing.assert_array_equal(l1, L10[r])
    monkeypatch.setattr(mixing, "_runs_per_call", lambda N, M: 3)   # groups 3 + 3 + 3 + 1
    I3, L3 = mixing.intensity_curves_unchecked(rb, prot, p)
    np.testing.assert_array_equal(I3, I10)
    np.testing.assert_array_equal(L3, L10)
    # nor on the blocks the tracers are cut into: 196 blocks of 1,000 with no padding; 197
    # of 995 with 15 padding tracers (counted nowhere); one block of them all (a GPU's)
    for block in (1_000, 999, 10**7):
        monkeypatch.setattr(mixing, "CPU_BLOCK", block)
        Ib, Lb = mixing.intensity_curves_unchecked(rb, prot, p)
        np.testing.assert_array_equal(Ib, I10)
        np.testing.assert_array_equal(Lb, L10)
    # the per-run counts are those of the tracers of that run alone (not a mix-up of runs)
    pts, gray = shells.seed_tracers(rb[2], eps, 14, 10)
    traj = np.asarray(exact.trajectory(pts, prot, 3))
    for k in range(4):
        want, want_left = _intensity_numpy(traj[k], gray, rb[2], eps, 14)
        np.testing.assert_allclose(I10[2, k], want, rtol=1e-12)
        assert L10[2, k] == want_left


@pytest.mark.parametrize("n", [1, 9_800, 19_600, 16_384, 16_385, 196_000])
def test_blocks_cover_the_tracers_in_equal_cache_sized_blocks(n):
    G, B = mixing._blocks(n)
    assert G * B >= n > (G - 1) * B          # padding is less than one block
    assert B <= mixing.CPU_BLOCK and G == -(-n // mixing.CPU_BLOCK)
    assert G * B - n < G                     # equal blocks: under one tracer each


def test_scipy_path_matches_exact_for_two_periods():
    args = (45 * DEG, 65 * DEG, 0.5, 0.15)
    e = mixing.intensity_curve(args[2], Protocol.symmetric(args[3], args[0], args[1]),
                               periods=2, N=2, M=3)
    s = mixing.intensity_curve(args[2], Protocol.symmetric(args[3], args[0], args[1]),
                               periods=2, N=2, M=3, method=Scipy(method="DOP853", rtol=1e-10,
                                                                 atol=1e-12))
    np.testing.assert_allclose(s.I, e.I, rtol=1e-12)
    np.testing.assert_array_equal(s.left_out, e.left_out)


def test_diffrax_path_matches_exact_early():
    pytest.importorskip("tumbler_ode.integrators.diffrax_ivp")
    args = (45 * DEG, 65 * DEG, 0.5, 0.15)
    e = mixing.intensity_curve(args[2], Protocol.symmetric(args[3], args[0], args[1]),
                               periods=3, N=14, M=2)
    d = mixing.intensity_curve(args[2], Protocol.symmetric(args[3], args[0], args[1]),
                               periods=3, N=14, M=2, method=Diffrax(rtol=1e-10, atol=1e-12))
    # the first periods: trajectories agree pointwise, so the curves agree to rounding
    np.testing.assert_allclose(d.I, e.I, rtol=1e-9)
    np.testing.assert_array_equal(d.left_out, e.left_out)
    assert d.method == "diffrax"  # the defaults rtol 1e-10, atol 1e-12


@pytest.mark.slow
def test_exact_and_diffrax_agree_within_noise():
    pytest.importorskip("tumbler_ode.integrators.diffrax_ivp")
    args = (45 * DEG, 65 * DEG, 0.5, 0.15)
    N, M, p = 14, 5, 20
    e = mixing.intensity_curve(args[2], Protocol.symmetric(args[3], args[0], args[1]),
                               periods=p, N=N, M=M, progress=True)
    d = mixing.intensity_curve(args[2], Protocol.symmetric(args[3], args[0], args[1]),
                               periods=p, N=N, M=M, method=Diffrax(rtol=1e-10, atol=1e-12))
    # early periods: trajectories still agree pointwise, so the curves agree exactly
    np.testing.assert_allclose(d.I[:4], e.I[:4], rtol=1e-9)
    # later: chaos decorrelates tracers; the curves agree within the sampling noise of I
    # (bin concentrations from M^2 = 25 tracers: floor 1/M^2, relative scatter ~sqrt(2/N^2))
    noise = (1.0 / M**2) * np.sqrt(2.0 / N**2) + 0.1 * np.abs(e.I - e.I[-1])
    assert np.all(np.abs(d.I - e.I) < 5 * noise + 0.01)
    assert np.abs(d.left_out - e.left_out).max() <= 0.03 * e.n_tracers
    fe, fd = mixing.fit_tau_bias(e.I), mixing.fit_tau_bias(d.I)
    assert abs(fe.tau - fd.tau) < 0.2 * fe.tau and abs(fe.bias - fd.bias) < 0.02


def test_paper_behaviour(thick_cases):
    I, left = thick_cases
    fits = mixing.fit_tau_bias(I)
    assert (I[:, 0] == 1.0).all() and (left[:, 0] == 0).all()
    # Fig. 2(b): (45, 65, Rbar 0.5) mixes quickly and completely (bias almost 0)
    assert fits.status[1] == "ok" and fits.bias[1] < 0.05 and fits.tau[1] < 20
    # Fig. 4(a): (180, 180, Rbar 0.62) keeps period-one KAM islands: significant bias.
    # Its fitted bias (0.256) lies above every one of the last 21 values of I(n) (<= 0.243):
    # the fit says so (`bias_above_tail`, thresholds in mixing.fit_tau_bias)
    assert fits.status[2] in ("ok", "bias_above_tail") and fits.bias[2] > 0.1
    # Fig. 4(b): (355, 180, Rbar 0.88) mixes slowly but eventually homogenises most of it
    assert fits.bias[3] < 0.05


def test_regression_against_committed_cases(thick_cases):
    if not RESULTS.exists():
        pytest.skip("validation/results/cases.json not written yet (run validation/fig_cases.py)")
    data = json.loads(RESULTS.read_text())
    I, left = thick_cases
    fits = mixing.fit_tau_bias(I)
    rows = {(c["theta_z_deg"], c["theta_x_deg"], c["rbar"], c["eps"]): c for c in data["cases"]}
    for i, (a, b, r) in enumerate(THICK):
        ref = rows[(a, b, r, 0.15)]
        assert ref["N"] == 14 and ref["M"] == 10 and ref["periods"] == 200
        # the first periods are deterministic to rounding; later values are statistics of a
        # chaotic map (rounding differences between compilations decorrelate the tracers)
        np.testing.assert_allclose(I[i, :4], ref["I"][:4], rtol=1e-9)
        assert abs(fits.tau[i] - ref["tau"]) < 0.15 * ref["tau"]
        assert abs(fits.bias[i] - ref["bias"]) < 0.02 + 0.1 * ref["bias"]
        np.testing.assert_allclose(left[i].mean() / 19600, ref["left_out_fraction_mean"],
                                   atol=0.01)


@pytest.mark.parametrize("kw", [
    dict(rbar=0.1), dict(rbar=1.0), dict(eps=1.2), dict(theta_z=-0.1), dict(periods=-1),
    dict(periods=2.5), dict(N=0), dict(M=0), dict(method="rk4"), dict(theta_x=np.nan),
    dict(rbar=np.array([0.5, 0.6])),
])
def test_intensity_curve_rejects_bad_input(kw):
    args = dict(theta_z=0.5, theta_x=0.5, rbar=0.5, eps=0.15, periods=2, N=4, M=2)
    args.update(kw)
    with pytest.raises(ValueError):
        p = Protocol.symmetric(args.pop("eps"), args.pop("theta_z"), args.pop("theta_x"))
        mixing.intensity_curve(args.pop("rbar"), p, **args)


def test_cli_mix_prints_fit(capsys, tmp_path):
    from tumbler_ode import cli

    argv = ["mix", "--theta-z-deg", "45", "--theta-x-deg", "65", "--rbar", "0.5", "--eps",
            "0.15", "--periods", "10", "--N", "14", "--M", "5", "--no-progress"]
    assert cli.main(argv + ["--no-plot"]) == 0
    text = capsys.readouterr().out
    vals = {line.split("=")[0].strip(): line.split("=")[1].split()[0]
            for line in text.splitlines() if line.split("=")[0].strip() in
            ("tau", "bias", "R^2", "RMSE", "status")}
    c = mixing.intensity_curve(0.5, Protocol.symmetric(0.15, 45 * DEG, 65 * DEG), periods=10,
                               N=14, M=5)
    f = mixing.fit_tau_bias(c.I)
    np.testing.assert_allclose([float(vals[k]) for k in ("tau", "bias", "R^2", "RMSE")],
                               [f.tau, f.bias, f.r2, f.rmse], rtol=1e-5)
    assert vals["status"] == f.status
    # the panel: PNG and PDF are written
    stem = tmp_path / "panel_R0.5"
    assert cli.main(argv + ["--out", str(stem), "--pattern-M", "6", "--pattern-periods", "3",
                            "--poincare-periods", "20"]) == 0
    png, pdf = tmp_path / "panel_R0.5.png", tmp_path / "panel_R0.5.pdf"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and pdf.read_bytes()[:5] == b"%PDF-"
    # bad input: one line on stderr, exit code 2
    capsys.readouterr()
    assert cli.main(["mix", "--rbar", "0.1", "--eps", "0.15", "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tumbler-ode: error:") and len(err.strip().splitlines()) == 1


def test_plotting_projection_is_equal_area_and_counts_layer():
    from tumbler_ode import plotting

    rbar, eps = 0.62, 0.15
    pts, gray = shells.seed_tracers(rbar, eps, 14, 4)
    X, Z = plotting.lambert_projection(pts, rbar)
    # equal-area bins map to rings of equal area: rho^2 = 2 Rbar (Rbar + y) is linear in y
    rho2 = X**2 + Z**2
    np.testing.assert_allclose(rho2, 2 * rbar * (rbar + np.asarray(pts)[:, 1]), rtol=1e-12)
    q = np.asarray(exact.period_map(pts, Protocol(eps, eps, 180 * DEG, 180 * DEG), 3))
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    hidden = plotting.plot_pattern(ax, q, gray, rbar, eps)
    plt.close(fig)
    assert hidden == int(np.asarray(model.in_layer(q, "z", eps)).sum()) > 0
