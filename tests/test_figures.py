"""Figures for talks (issue 14): titles name the protocol and n, the mixing pattern is a
gray-fraction raster on the Lambert disk, PNG at >= 300 dpi and PDF with vector text,
Poincare markers sized to the point count, R^2 and RMSE in the I(n) legend, integer period
ticks, FTLE on the Lambert disk with a colour bar, study scatterplots with plain ticks, a
colour key and a shared tau axis, legends off the data."""

from __future__ import annotations

import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import QuadMesh  # noqa: E402
from matplotlib.image import AxesImage  # noqa: E402

from tumbler_ode import (
    plotting,  # noqa: E402
    scenes,  # noqa: E402
)
from tumbler_ode.analysis import ftle  # noqa: E402
from tumbler_ode.core import shells  # noqa: E402
from tumbler_ode.core.protocol import Protocol

DEG = np.pi / 180.0


def _has_params(text, tz="85", tx="45", rbar="0.5", eps="0.15"):
    want = (rf"$\theta_z$ = {tz}°", rf"$\theta_x$ = {tx}°", rf"$\bar R$ = {rbar}",
            rf"$\epsilon$ = {eps}", "$n$ = ")
    return all(w in text for w in want)


def _integer_ticks(ax):
    t = [v for v in ax.get_xticks() if ax.get_xlim()[0] <= v <= ax.get_xlim()[1]]
    return len(t) >= 2 and all(float(v).is_integer() for v in t)


def _outside(fig, legend, ax):
    fig.canvas.draw()
    lb, ab = legend.get_window_extent(), ax.get_window_extent()
    return lb.y1 <= ab.y0 + 1 or lb.x0 >= ab.x1 - 1 or lb.y0 >= ab.y1 - 1 or lb.x1 <= ab.x0 + 1


def test_param_title():
    t = plotting.param_title(0.5, Protocol.symmetric(0.15, 85 * DEG, 45 * DEG), 100)
    assert _has_params(t) and t.endswith("$n$ = 100")
    t = plotting.param_title(0.5, Protocol.from_degrees(0.1, 0.05, 85, 45), "0..200", prefix="s")
    assert t.startswith("s: ") and r"$\epsilon_z$ = 0.1, $\epsilon_x$ = 0.05" in t
    assert r"$\bar R$" not in plotting.param_title(None, Protocol.symmetric(0.1, 1, 1), 3,
                                                    layer=False)


def test_pattern_raster_is_the_gray_fraction_per_pixel():
    rbar, eps = 0.5, 0.15
    pts, gray = shells.seed_tracers(rbar, eps, 14, 8)
    pts, gray = np.asarray(pts), np.asarray(gray, bool)
    frac, edges, left = plotting.pattern_raster(pts, gray, rbar, eps, pixels=40)
    assert frac.shape == (40, 40) and left == 0 and len(edges) == 41
    ok = np.isfinite(frac)
    assert 0.6 < ok.mean() < np.pi / 4 + 0.05  # the disk, not the square
    assert set(np.unique(frac[ok])) <= set(np.linspace(0, 1, 1001))
    # initial condition: gray is x >= 0, i.e. X >= 0 in the view from below
    X = 0.5 * (edges[1:] + edges[:-1])
    assert np.nanmean(frac[:, X > 0.05]) > 0.99 and np.nanmean(frac[:, X < -0.05]) < 0.01
    allg, _, _ = plotting.pattern_raster(pts, np.ones_like(gray), rbar, eps, pixels=40)
    assert np.nanmin(allg) == 1.0
    # default pixels: about 10 tracers per pixel
    f2, e2, _ = plotting.pattern_raster(pts, gray, rbar, eps)
    assert len(e2) - 1 == int(np.sqrt(len(pts) / 10 * 4 / np.pi))


def test_poincare_markers_sized_to_the_point_count():
    sizes = [plotting.poincare_marker_size(n) for n in (100, 4000, 16016, 10**5, 10**7)]
    assert sizes == sorted(sizes, reverse=True) and sizes[0] == 20.0 and sizes[-1] == 0.5
    it = plotting.poincare_section(0.5, Protocol.symmetric(0.15, 85 * DEG, 45 * DEG), 30, 4)
    fig, ax = plt.subplots()
    s = plotting.plot_poincare(ax, it, 0.5, 0.15)
    n = int(np.asarray(shells.in_bulk_zone(it.reshape(-1, 3), 0.5, 0.15)).sum())
    assert s == plotting.poincare_marker_size(n)
    assert all(c.get_sizes()[0] == s for c in ax.collections)
    plt.close(fig)


@pytest.fixture(scope="module")
def panel():
    p = plotting.case_panel(0.5, Protocol.symmetric(0.15, 85 * DEG, 45 * DEG), periods=12, M=4,
                            pattern_M=6,
                            pattern_periods=5, poincare_seeds_n=4, poincare_periods=20)
    yield p
    plt.close(p.figure)


def test_case_panel_titles_ticks_legend_and_pattern(panel):
    fig = panel.figure
    assert _has_params(fig._suptitle.get_text())
    ax_pat, ax_poi, ax_int = fig.axes[:3]
    assert "$n$ = 5" in ax_pat.get_title() and "$n$ = 0..20" in ax_poi.get_title()
    assert "$n$ = 0..12" in ax_int.get_title()
    # the pattern is a raster in the gray/black colour map with a colour bar
    (im,) = [a for a in ax_pat.get_children() if isinstance(a, AxesImage)]
    assert im.get_cmap().name == plotting.PATTERN_CMAP.name and im.colorbar is not None
    assert matplotlib.colors.to_hex(plotting.PATTERN_CMAP(0.0)) == plotting.BLACK
    assert matplotlib.colors.to_hex(plotting.PATTERN_CMAP(1.0)) == plotting.GRAY
    # I(n): integer period ticks; R^2 and RMSE named in a legend off the data
    assert _integer_ticks(ax_int)
    leg = ax_int.get_legend()
    text = " ".join(t.get_text() for t in leg.get_texts())
    assert re.search(r"\$R\^2\$ = [0-9.]+, RMSE = [0-9.]+", text)
    assert _outside(fig, leg, ax_int)


def test_save_figure_png_300_dpi_and_vector_pdf(panel, tmp_path):
    from PIL import Image

    fig = plotting.case_panel(0.5, Protocol.symmetric(0.15, 85 * DEG, 45 * DEG), periods=4, M=2,
                              pattern_M=4,
                              pattern_periods=2, poincare_seeds_n=2, poincare_periods=4).figure
    png, pdf = plotting.save_figure(fig, tmp_path / "p")
    dpi = Image.open(png).info["dpi"]
    assert min(dpi) >= 299.5
    w, h = Image.open(png).size
    assert w >= 300 * 11
    data = pdf.read_bytes()
    assert data[:5] == b"%PDF-" and b"/Font" in data  # text stays text (vector)


def test_ftle_on_the_lambert_disk_with_colour_bar():
    f = ftle.ftle_field(0.5, Protocol.symmetric(0.15, 85 * DEG, 45 * DEG), 3, 12, 6)
    fig, ax = plt.subplots()
    mesh = plotting.plot_ftle(ax, f, title="t")
    assert isinstance(mesh, QuadMesh) and mesh.colorbar is not None
    xy = mesh.get_coordinates().reshape(-1, 2)
    rim = np.sqrt(2 * 0.5 * (0.5 + float(shells.y_c(0.5, 0.15))))
    assert np.hypot(xy[:, 0], xy[:, 1]).max() == pytest.approx(rim)
    # the same projection as the pattern: cell centres land where lambert_projection puts
    # the grid points
    X, Z = plotting.lambert_projection(f.points, 0.5)
    assert np.hypot(X, Z).max() < rim and ax.get_aspect() == 1.0
    plt.close(fig)


def _scene(outputs, tmp_path, monkeypatch):
    from tumbler_ode.scenes.outputs import base as scene_outputs

    titles = []
    real = scene_outputs.save_fig

    def spy(fig, tmp, stem, formats):
        titles.append((stem, [a.get_title() for a in fig.axes], fig.axes))
        return real(fig, tmp, stem, formats)

    monkeypatch.setattr(scene_outputs, "save_fig", spy)
    raw = {"tumbler": {"eps": 0.15},
           "protocol": {"theta_z_deg": 85.0, "theta_x_deg": 45.0, "periods": 4},
           "tracers": {"kind": "shell", "rbar": 0.5, "N": 4, "M": 2}, "outputs": outputs}
    scenes.run_scene(scenes.parse_scene(raw, "scene.toml"), tmp_path)
    return titles


def test_scene_titles_name_the_protocol_and_n(tmp_path, monkeypatch):
    got = _scene({"intensity": {"plot": True, "fit": True}, "pattern": {"M": 2, "periods": 2},
                  "poincare": {"seeds": 3, "periods": 5},
                  "ftle": {"periods": 3, "n_phi": 8, "n_y": 4}}, tmp_path, monkeypatch)
    stems = {s for s, _, _ in got}
    assert stems == {"intensity", "pattern", "poincare", "ftle"}
    for stem, titles, axes in got:
        assert _has_params(titles[0]), (stem, titles[0])
        if stem == "intensity":
            assert _integer_ticks(axes[0])
        if stem == "ftle":
            assert any(isinstance(c, QuadMesh) for c in axes[0].get_children())


def test_study_figures_plain_ticks_colour_key_shared_tau(tmp_path):
    import pandas as pd

    from tumbler_ode.study import plots as study_plots

    rng = np.random.default_rng(1)
    rows = []
    for e, rb in ((0.15, (0.25, 0.6, 0.95)), (0.05, (0.15, 0.55, 0.95))):
        for tz in (5, 30, 55):
            for tx in (5, 30):
                for s, r in enumerate(rb):
                    rows.append(dict(eps=e, theta_z_deg=tz, theta_x_deg=tx, shell=s, rbar=r,
                                     tau=float(rng.uniform(2, 9)), bias=float(rng.uniform(0, .3)),
                                     r2=0.99, rmse=0.01,
                                     fit_status="no_decay" if tz == 55 else "ok",
                                     I_final=0.1, left_out_mean=0.1))
    csv = tmp_path / "runs.csv"
    pd.DataFrame(rows).to_csv(csv, index=False)
    fig = study_plots.scatter_figure(csv, tmp_path / "scatter.png", window=200)
    a0, a1 = fig.axes[:2]
    assert a0.get_shared_x_axes().joined(a0, a1) and a0.get_xscale() == "log"
    fig.canvas.draw()
    labels = [t.get_text() for t in a0.get_xticklabels() if t.get_text()]
    assert labels and all(re.fullmatch(r"[0-9.]+", t) for t in labels), labels
    assert "\\times" not in " ".join(labels)
    key = [a for a in fig.axes[2:] if a.images]
    assert len(key) == 3 and "colour key" in key[0].get_title()
    assert fig.legends and not a0.get_legend() and not a1.get_legend()
    sup = fig._suptitle.get_text()
    assert r"$\theta_z$ = 5..55°" in sup and r"$\epsilon$" in sup and "$n$ = 0..200" in sup
    assert all(r"$\epsilon$ = " in a.get_title() and "$n$ = 0..200" in a.get_title()
               for a in (a0, a1))
    plt.close(fig)
    from PIL import Image

    assert min(Image.open(tmp_path / "scatter.png").info["dpi"]) >= 299.5
    fig = study_plots.statistics_figure(csv, window=200)
    ax = fig.axes
    assert ax[0].get_shared_x_axes().joined(ax[0], ax[3])
    assert fig.legends and "$n$ = 0..200" in ax[0].get_title()
    plt.close(fig)
    with pytest.raises(ValueError, match="fit_periods needs the stored"):
        study_plots.scatter_figure(csv, fit_periods=100)
