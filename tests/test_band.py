"""The band measure of diffusing tracers (`tumbler_ode.analysis.band`): its bins, its
accounting of the tracers it leaves out, its deterministic limit (the shell measure), its
input checks, and the same numbers through the API, the CLI and a scene."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from tumbler_ode import Protocol, cli, scenes
from tumbler_ode.analysis import band, mixing
from tumbler_ode.core import model, shells

EPS, N = 0.15, 6


def test_bins_are_the_bins_of_each_tracers_own_shell():
    # tracers of shell 0.6 moved radially in the bulk: in the band they take the bin of
    # their new sphere; further than w they are outside; lifted into the layer, in no bin
    pts, _ = shells.seed_tracers(0.6, EPS, N, 2)
    pts = np.asarray(pts)
    for r_new, w in ((0.63, 0.05), (0.58, 0.05), (0.6, 0.01)):
        q = pts * (r_new / 0.6)
        b = np.asarray(band.band_bin_index(q, 0.6, w, EPS, N))
        own = np.asarray(shells.bin_index(q, r_new, EPS, N))
        inside = np.asarray(shells.in_bulk_zone(q, r_new, EPS))
        np.testing.assert_array_equal(b[inside], own[inside])
        assert np.all(b[~inside] == N * N)       # the top of the new sphere is in the layer
    far = np.asarray(band.band_bin_index(pts * (0.7 / 0.6), 0.6, 0.05, EPS, N))
    assert np.all(far == N * N + 1)
    layer = np.array([[0.0, -0.01, 0.2], [0.3, -0.02, -0.1]])   # above y = -delta
    lab = np.asarray(shells.shell_label(layer, EPS))
    b = np.asarray(band.band_bin_index(layer, lab[0], 0.02, EPS, N))
    assert b[0] == N * N


def test_band_cells_have_equal_volume():
    # points uniform in the half ball: those binned in the band spread evenly over the N^2
    # cells (chi-square); with the height normalised by the seeding shell instead of each
    # point's own shell the same test gives p < 1e-10 (tried once)
    p = model.random_points(400_000, seed=5)
    b = np.asarray(band.band_bin_index(p, 0.6, 0.25, EPS, N))
    counts = np.bincount(b, minlength=N * N + 2)
    cells = counts[: N * N]
    assert cells.sum() > 50_000
    assert stats.chisquare(cells).pvalue > 1e-3
    # the band's bulk share of the ball against its volume (integral of the bulk-zone area)
    r = np.linspace(0.35, 0.85, 20001)
    area = 2 * np.pi * r * (r + np.asarray(shells.y_c(r, EPS)))
    share = np.trapezoid(area, r) / (2 * np.pi / 3)
    n = len(p)
    assert abs(cells.sum() - n * share) < 4 * np.sqrt(n * share * (1 - share))


def test_counts_add_up_and_left_out_includes_outside():
    p = model.random_points(5_000, seed=2)
    gray = np.random.default_rng(3).random(len(p)) < 0.5    # random colours: I near 1/n
    n, g, lay, out = (np.asarray(a) for a in band.band_counts(p, gray, 0.6, 0.1, EPS, N))
    assert n.sum() + lay + out == len(p)
    assert g.sum() <= gray.sum() and np.all(g <= n)
    i, left, outside = band.band_intensity(p, gray, 0.6, 0.1, EPS, N)
    assert left == lay + out and outside == out and 0 <= i < 0.2   # random: near the floor


def test_no_diffusion_is_the_shell_measure():
    p = Protocol.symmetric_deg(EPS, 30.0, 55.0)     # chaotic: rounding would show
    c = band.band_intensity_curve(0.6, p, 12, width=0.05, N=4, M=3, method="exact")
    s = mixing.intensity_curve(0.6, p, 12, N=4, M=3)
    np.testing.assert_array_equal(c.I, s.I)
    np.testing.assert_array_equal(c.left_out, s.left_out)
    assert not c.outside_band.any() and c.n_tracers == 144
    assert c.I[0] == 1.0 and c.I[-1] < 0.9


def test_every_measure_returns_the_one_curve_type():
    # the shell, band and volume measures share `mixing.IntensityCurve`: the band sets its
    # own fields, the others leave them None; a volume row is the batch's row
    from tumbler_ode.analysis import volume

    p = Protocol.symmetric_deg(EPS, 30.0, 55.0)
    c = band.band_intensity_curve(0.6, p, 3, width=0.05, N=4, M=3, method="exact")
    s = mixing.intensity_curve(0.6, p, 3, N=4, M=3)
    assert type(c) is type(s) is mixing.IntensityCurve
    assert c.width == 0.05 and c.outside_band.shape == c.floor.shape == (4,)
    assert s.width is None and s.outside_band is None and s.floor is None
    assert set(c.to_dict()) - set(s.to_dict()) == {"width", "outside_band", "floor"}
    with pytest.raises(ValueError, match="not of the band measure"):
        s.outside_fraction  # noqa: B018
    vb = volume.intensity_curve_volume_batch(
        Protocol(EPS, EPS, np.deg2rad([30.0, 60.0]), np.deg2rad([55.0, 20.0])), 2, 2, 3, 1, 1)
    v1 = vb.curve(1)
    assert type(v1) is mixing.IntensityCurve and v1.rbar is None
    np.testing.assert_array_equal(v1.I, vb.I[1])
    np.testing.assert_array_equal(v1.left_out, vb.left_out[1])
    assert float(v1.protocol.theta_x) == np.deg2rad(20.0) and v1.n_tracers == vb.n_tracers
    with pytest.raises(ValueError, match="out of range"):
        vb.curve(2)


def test_band_curve_of_given_clouds():
    pts, gray = shells.seed_tracers(0.6, EPS, 4, 3)
    pts = np.asarray(pts)
    I, left, out = band.band_curve([pts, pts * 1.2], gray, 0.6, 0.05, EPS, 4)
    assert I[0] == 1.0 and np.isnan(I[1]) and out.tolist() == [0, len(pts)]
    assert left.tolist() == [0, len(pts)]
    with pytest.raises(ValueError, match="shape"):
        band.band_curve([pts[:-1]], gray, 0.6, 0.05, EPS, 4)
    with pytest.raises(ValueError, match="empty"):
        band.band_curve([], gray, 0.6, 0.05, EPS, 4)


@pytest.mark.parametrize("w", [0.0, 1.0, -0.1, 1.5, float("nan"), float("inf"), "0.1", True])
def test_bad_band_width(w):
    with pytest.raises(ValueError, match=r"width \(band half-width in tumbler radii\)") as e:
        band.check_width(w)
    assert "\n" not in str(e.value)


def test_sweep_needs_a_diffusion_method():
    with pytest.raises(ValueError, match="has no diffusion coefficient"):
        band.peclet_sweep(0.6, Protocol.symmetric_deg(EPS, 30, 55), 2, [1e3], method="exact")
    with pytest.raises(ValueError, match="Pe"):
        band.peclet_sweep(0.6, Protocol.symmetric_deg(EPS, 30, 55), 2, [-1.0])


@pytest.mark.parametrize("args, msg", [
    (["--band-width", "1.5"], "--band-width"),
    (["--pe", "1e3,-2"], "--pe"),
    (["--pe", "x"], "--pe"),
    (["--where", "bulk"], "where"),
    (["--method", "exact"], "has no diffusion: expected one of"),
    (["--rbar", "0.1"], "--rbar"),
])
def test_cli_peclet_bad_input(args, msg, capsys, tmp_path):
    rc = cli.main(["peclet", "--periods", "3", "--csv", str(tmp_path / "a.csv"),
                   "--curves", str(tmp_path / "b.csv"), "--no-plot", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and msg in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "a.csv").exists()


# the same sweep through the API, the CLI and a scene, with the same seed: bitwise
TZ, TX, RBAR, W, PERIODS, PES, SEED = 90.0, 90.0, 0.7, 0.1, 3, [1e2, 1e4], 3


@pytest.mark.parametrize("kind", ["split", pytest.param("sde", marks=pytest.mark.slow)])
def test_same_sweep_through_api_cli_and_scene(kind, tmp_path):
    from tumbler_ode.methods import method_from_name

    p = Protocol.symmetric_deg(EPS, TZ, TX)
    m = method_from_name(kind, seed=SEED, dt=0.05)
    sw = band.peclet_sweep(RBAR, p, PERIODS, PES, method=m, width=W, N=4, M=2)
    assert sw.pe.tolist() == PES + [np.inf]
    assert sw.curves[0].outside_band[-1] > sw.curves[1].outside_band[-1]   # Pe 1e2 spreads
    assert sw.curves[-1].outside_band.sum() == 0
    rc = cli.main(["peclet", "--theta-z-deg", str(TZ), "--theta-x-deg", str(TX), "--rbar",
                   str(RBAR), "--eps", str(EPS), "--periods", str(PERIODS), "--pe",
                   ",".join(map(str, PES)), "--N", "4", "--M", "2", "--band-width", str(W),
                   "--seed", str(SEED), "--dt", "0.05", "--method", kind,
                   "--csv", str(tmp_path / "a.csv"),
                   "--curves", str(tmp_path / "b.csv"), "--no-plot", "--no-progress"])
    assert rc == 0
    cli_curves = np.loadtxt(tmp_path / "b.csv", delimiter=",", skiprows=1)[:, 1:].T
    np.testing.assert_array_equal(cli_curves, sw.I)
    raw = {"name": "same", "tumbler": {"eps": EPS},
           "protocol": {"theta_z_deg": TZ, "theta_x_deg": TX, "periods": PERIODS},
           "tracers": {"kind": "shell", "rbar": RBAR, "N": 4, "M": 2, "band_width": W},
           "method": {"kind": kind, "seed": SEED, "dt": 0.05},
           "effects": {"diffusion": 1 / PES[0]},
           "outputs": {"peclet": {"pe": PES, "plot": False},
                       "intensity": {"plot": False, "fit": False}}}
    res = scenes.run_scene(scenes.parse_scene(raw), tmp_path / "scene")
    scene_curves = np.loadtxt(res.directory / "peclet_curves.csv", delimiter=",",
                              skiprows=1)[:, 1:].T
    np.testing.assert_array_equal(scene_curves, sw.I)
    cols = np.loadtxt(res.directory / "intensity.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(cols[:, 1], sw.curves[0].I)     # D = 1/Pe[0]
    np.testing.assert_array_equal(cols[:, 3], sw.curves[0].outside_band)


@pytest.mark.parametrize("name", [pytest.param("peclet_band_islands", marks=pytest.mark.slow),
                                  "peclet_band_fig2b"])
def test_band_example_scenes_small_variant(name, tmp_path):
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    small = ["protocol.periods=2", "tracers.N=2", "tracers.M=2", "outputs.peclet.pe=[1e2]",
             "outputs.peclet.plot=false"]
    s = scenes.load_scene(root / "scenes" / f"{name}.toml", small)
    assert s.method["kind"] == "split" and s.tracers["band_width"] == 0.05
    res = scenes.run_scene(s, tmp_path)
    assert {p.name for p in res.directory.iterdir()} == {"peclet.csv", "peclet_curves.csv",
                                                          "manifest.json"}
    curves = np.loadtxt(res.directory / "peclet_curves.csv", delimiter=",", skiprows=1)
    assert curves.shape == (3, 3) and np.all(curves[0, 1:] == 1.0)
