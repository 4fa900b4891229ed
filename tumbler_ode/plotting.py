"""Pictures of mixing on an invariant shell (matplotlib, Agg): mixing patterns, Poincare
sections, intensity curves with their tau-bias fit, and one combined panel per case.

Projection: the bulk zone of shell `Rbar` is drawn in the Lambert azimuthal equal-area
projection about the bottom pole `(0, -Rbar, 0)`, seen from below (looking up, `+x` to the
right, `+z` up): a point at height `y` and longitude `phi = atan2(x, z)` goes to
`(X, Z) = rho*(sin(phi), cos(phi))` with `rho = sqrt(2*Rbar*(Rbar + y))`. Areas are kept
(`rho d(rho) d(phi) = Rbar dy d(phi)`), so the equal-area bins of the intensity measure are
rings of equal area and a uniform tracer cloud looks uniform. The whole bulk zone is the
disk `rho <= sqrt(2*Rbar*(Rbar + y_c))`; tracers in the flowing layer are not drawn.

Figures for talks:

- every title names the protocol and the period count, `param_title(rbar, protocol,
  n)` ("θz = 85°, θx = 85°, R̄ = 0.4, ε = 0.05, n = 100");
- the mixing pattern is a raster of the gray fraction per pixel of the Lambert disk
  (`pattern_raster`; black 0, gray 1, white: no tracer), with a colour bar; the pixel size
  follows the tracer count (about 10 tracers per pixel, at most 400 x 400 pixels);
- Poincare markers are sized to the number of drawn points (`poincare_marker_size`);
- the I(n) legend names R^2 and RMSE, period axes have integer ticks, legends sit outside
  the data;
- the FTLE field is drawn on the same Lambert disk as the pattern (`plot_ftle`), with a
  colour bar.

Figures are written as PNG (raster, 300 dpi) and PDF (vector text and lines; the pattern
raster and dense scatter layers are embedded as images at 300 dpi).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple, cast

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from tumbler_ode.analysis import mixing  # noqa: E402
from tumbler_ode.core import exact, shells  # noqa: E402
from tumbler_ode.core.protocol import Protocol  # noqa: E402

__all__ = [
    "GRAY",
    "BLACK",
    "PATTERN_CMAP",
    "DPI",
    "param_title",
    "lambert_projection",
    "pattern_raster",
    "poincare_marker_size",
    "mixing_pattern",
    "poincare_seeds",
    "poincare_section",
    "plot_pattern",
    "plot_poincare",
    "plot_intensity",
    "plot_ftle",
    "integer_ticks",
    "CasePanel",
    "case_panel",
    "save_figure",
    "plot_branch",
    "BRANCH_KIND_STYLE",
    "BRANCH_PARAMETER_LABELS",
    "intensity_figure",
    "volume_intensity_figure",
    "peclet_figure",
    "exceptional_set_figure",
    "pattern_figure",
    "poincare_figure",
    "points_poincare_figure",
    "ftle_figure",
    "comparison_figure",
    "orbits_figure",
    "branch_figure",
    "manifolds_figure",
]

#: Colours of the two species (the paper's gray and black).
GRAY = "#a6a6a6"
BLACK = "#141414"
#: Gray fraction of a pixel: 0 black, 1 gray (pixels without a tracer are left white).
PATTERN_CMAP = LinearSegmentedColormap.from_list("tumbler_gray_fraction", [BLACK, GRAY])
#: Resolution of the PNG figures (and of the images embedded in the PDFs).
DPI = 300


def _num(v) -> str:
    return f"{float(v):.4g}"


def param_title(rbar, protocol: Protocol, n=None, *, prefix: str = "",
                layer: bool = True) -> str:
    """A title naming the run: `θz, θx` (degrees), `R̄`, `ε` (or `εz, εx` when they differ),
    the order when it is x first, and the period count `n` (an int, or a string such as
    `"0..200"`).

    **Arguments:** `rbar` (`None`: not shown, e.g. a volume measure), the `Protocol`;
    `layer=False` leaves out the layer depths (a rigid rotation has no layer); `prefix`
    goes first.
    """
    tz, tx = float(protocol.theta_z_deg), float(protocol.theta_x_deg)
    parts = [rf"$\theta_z$ = {_num(tz)}°", rf"$\theta_x$ = {_num(tx)}°"]
    if rbar is not None:
        parts.append(rf"$\bar R$ = {_num(rbar)}")
    if layer:
        ez, ex = float(cast(float, protocol.eps_z)), float(cast(float, protocol.eps_x))
        if ez == ex:
            parts.append(rf"$\epsilon$ = {_num(ez)}")
        else:
            parts.append(rf"$\epsilon_z$ = {_num(ez)}, $\epsilon_x$ = {_num(ex)}")
    if protocol.order != "zx":
        parts.append("x first")
    if n is not None:
        parts.append(f"$n$ = {n}")
    text = ", ".join(parts)
    return f"{prefix}: {text}" if prefix else text


def integer_ticks(axis) -> None:
    """Integer tick positions on `axis` (`ax.xaxis`): periods are whole numbers."""
    axis.set_major_locator(MaxNLocator(integer=True))


def lambert_projection(points, rbar):
    """Lambert azimuthal equal-area coordinates `(X, Z)` of shell points about the bottom
    pole, seen from below (see the module docstring). NumPy arrays of shape `(...)`."""
    p = np.asarray(points, dtype=np.float64)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    rho = np.sqrt(np.maximum(2.0 * rbar * (rbar + y), 0.0))
    phi = np.arctan2(x, z)
    return rho * np.sin(phi), rho * np.cos(phi)


def _rim_radius(rbar, eps):
    return float(np.sqrt(2.0 * rbar * (rbar + float(shells.y_c(rbar, eps)))))


def pattern_raster(points, gray, rbar, eps, pixels: int | None = None):
    """Gray fraction per pixel of the Lambert disk (the bulk zone seen from below).

    **Arguments:** tracer `points` `(n, 3)` and their species `gray` `(n,)`; `pixels`
    across the disk's diameter (default: about 10 bulk tracers per pixel, 16 to 400).

    **Returns:** `(fraction, edges, left_out)`: `fraction` `(pixels, pixels)` (rows `Z`,
    columns `X`; NaN where no tracer falls), the pixel edges (the same in `X` and `Z`) and
    the number of tracers not drawn (in the flowing layer).
    """
    p = np.asarray(points)
    g = np.asarray(gray, dtype=bool)
    bulk = np.asarray(shells.in_bulk_zone(p, rbar, eps))
    X, Z = lambert_projection(p[bulk], rbar)
    if pixels is None:
        pixels = int(np.clip(np.sqrt(bulk.sum() / 10.0 * 4.0 / np.pi), 16, 400))
    rim = _rim_radius(rbar, eps)
    edges = np.linspace(-rim, rim, int(pixels) + 1)
    tot, _, _ = np.histogram2d(Z, X, bins=(edges, edges))
    gr, _, _ = np.histogram2d(Z[g[bulk]], X[g[bulk]], bins=(edges, edges))
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(tot > 0, gr / tot, np.nan)
    return frac, edges, int((~bulk).sum())


def poincare_marker_size(n_points: int) -> float:
    """Marker area (pt^2) for `n_points` points on a ~4-inch disk (about 5e4 pt^2): their
    areas add up to 8e4 pt^2 (overlapping, so a chaotic sea reads as a filled region),
    between 0.5 pt^2 (1.6e5 points and more) and 20 pt^2 (4,000 points and fewer)."""
    return float(np.clip(8.0e4 / max(int(n_points), 1), 0.5, 20.0))


def _seed_colours(n: int):
    """`n` dark, distinct colours (the dark half of tab20, then Dark2; turbo beyond 18)."""
    if n > 18:
        cmap = plt.get_cmap("turbo")
        return [cmap(0.05 + 0.9 * k / max(n - 1, 1)) for k in range(n)]
    t20, d2 = plt.get_cmap("tab20"), plt.get_cmap("Dark2")
    pal = [t20(2 * k) for k in range(10)] + [d2(k) for k in range(8)]
    return pal[:n]


def mixing_pattern(rbar, protocol: Protocol, periods: int = 100, N: int = 14, M: int = 40):
    """Tracers of the paper's initial condition after `periods` periods (exact map).

    Uses `shells.seed_tracers(rbar, eps, N, M)` (a denser grid than the intensity measure
    for a sharp picture: `M = 40` gives 313,600 tracers).

    **Returns:** `(points, gray)` as NumPy arrays.
    """
    eps = shells.check_shell_protocol(rbar, protocol, periods)
    pts, gray = shells.seed_tracers(rbar, eps, N, M)
    out = exact.period_map(pts, protocol, int(periods))
    return np.asarray(out), np.asarray(gray)


def poincare_seeds(rbar, eps, n: int = 16):
    """`n` seed points spread evenly over the bulk zone (`shells.spread_points`)."""
    return shells.spread_points(rbar, eps, n)


def poincare_section(rbar, protocol: Protocol, periods: int = 1000, n_seeds: int = 16):
    """Stroboscopic iterates of `n_seeds` seeds (`poincare_seeds`) over `periods` periods.

    **Returns:** array of shape `(periods + 1, n_seeds, 3)`.
    """
    eps = shells.check_shell_protocol(rbar, protocol, periods)
    seeds = poincare_seeds(rbar, eps, n_seeds)
    return np.asarray(exact.trajectory(seeds, protocol, int(periods)))


def _disk_axes(ax, rbar, eps, title):
    rim = _rim_radius(rbar, eps)
    t = np.linspace(0, 2 * np.pi, 400)
    ax.plot(rim * np.cos(t), rim * np.sin(t), color="0.3", lw=0.6)
    ax.set_aspect("equal")
    pad = 1.03 * rim
    ax.set_xlim(-pad, pad)
    ax.set_ylim(-pad, pad)
    ax.set_xlabel(r"$X = \varrho\,\sin\varphi$")
    ax.set_ylabel(r"$Z = \varrho\,\cos\varphi$")
    ax.tick_params(labelsize=7)
    if title:
        ax.set_title(title, fontsize=9)


def plot_pattern(ax, points, gray, rbar, eps, *, title: str | None = None,
                 pixels: int | None = None, colorbar: bool = True):
    """Draw a gray/black mixing pattern of the bulk zone on `ax` (Lambert view from
    below) as a raster of the gray fraction per pixel (`pattern_raster`): black 0, gray 1,
    white where no tracer falls; with a colour bar unless `colorbar=False`.

    **Returns:** the number of tracers not drawn because they are in the flowing layer.
    """
    frac, edges, left = pattern_raster(points, gray, rbar, eps, pixels)
    im = ax.imshow(frac, origin="lower", extent=(edges[0], edges[-1], edges[0], edges[-1]),
                   cmap=PATTERN_CMAP, vmin=0.0, vmax=1.0, interpolation="nearest")
    _disk_axes(ax, rbar, eps, title)
    if colorbar:
        cb = ax.figure.colorbar(im, ax=ax, shrink=0.8, pad=0.02, ticks=[0, 0.5, 1])
        cb.ax.set_yticklabels(["0 black", "0.5", "1 gray"], fontsize=7)
        cb.set_label(f"gray fraction per pixel ({len(edges) - 1}² pixels; white: no tracer)",
                     fontsize=7)
    return left


def plot_poincare(ax, iterates, rbar, eps, *, title: str | None = None,
                  marker_size: float | None = None):
    """Draw a Poincare section (iterates of shape `(periods + 1, seeds, 3)`) on `ax`,
    coloured by seed (dark, distinct colours); iterates in the flowing layer are not drawn.
    Markers are sized to the number of drawn points (`poincare_marker_size`) unless
    `marker_size` (pt^2) is given.

    **Returns:** the marker area used (pt^2)."""
    it = np.asarray(iterates)
    colours = _seed_colours(it.shape[1])
    bulk = np.asarray(shells.in_bulk_zone(it.reshape(-1, 3), rbar, eps)).reshape(it.shape[:2])
    if marker_size is None:
        marker_size = poincare_marker_size(int(bulk.sum()))
    for s in range(it.shape[1]):
        X, Z = lambert_projection(it[bulk[:, s], s], rbar)
        ax.scatter(X, Z, s=marker_size, color=colours[s], marker="o", linewidths=0,
                   rasterized=True)
    _disk_axes(ax, rbar, eps, title)
    return float(marker_size)


def plot_intensity(ax, I, fit: mixing.TauBiasFit | None = None, *, M: int | None = None,
                   title: str | None = None):
    """Draw `I(n)` with the fitted tau-bias curve; the legend names `R^2` and `RMSE` (the
    paper's `[R^2, RMSE]`) and the fit's status when it is not "ok". Integer period ticks;
    the legend sits below the axes, off the data."""
    I = np.asarray(I, dtype=np.float64)
    n = np.arange(len(I))
    if fit is None:
        fit = mixing.fit_tau_bias(I)
    ax.plot(n, I, "o", ms=2.2, mfc="none", mew=0.6, color="k", label=r"$\mathcal{I}(n)$")
    if np.isfinite(fit.tau):
        nn = np.linspace(0, n[-1], 800)
        flag = "" if fit.status == "ok" else f", {fit.status}"
        ax.plot(nn, mixing.tau_bias_model(nn, I[0], fit.tau, fit.bias), "-", color="C3", lw=1.2,
                label=(rf"fit $\tau$ = {fit.tau:.3g}, bias = {fit.bias:.3f}" "\n"
                       rf"$R^2$ = {fit.r2:.4f}, RMSE = {fit.rmse:.4f}{flag}"))
    if M is not None:
        ax.axhline(1.0 / M**2, color="0.5", lw=0.7, ls=":", label=r"floor $1/M^2$")
    ax.set_xlim(0, n[-1])
    ax.set_ylim(0, 1.05 * max(1.0, float(np.nanmax(I))))
    ax.set_xlabel("period $n$")
    ax.set_ylabel(r"intensity of segregation $\mathcal{I}$")
    integer_ticks(ax.xaxis)
    ax.legend(fontsize=7, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.2),
              ncol=3 if M is not None else 2, handlelength=1.5, columnspacing=1.0)
    ax.tick_params(labelsize=7)
    if title:
        ax.set_title(title, fontsize=9)


def plot_ftle(ax, field, *, title: str | None = None, cmap: str = "magma",
              colorbar: bool = True, vmin: float | None = None, vmax: float | None = None):
    """Draw a `ftle.FTLEField` on the Lambert disk of the pattern (`plot_pattern`):
    each `(phi, y)` cell becomes its equal-area sector of the disk; with a colour bar
    (FTLE per period) unless `colorbar=False`.

    **Returns:** the `QuadMesh`."""
    f = field
    n_y, n_phi = np.shape(f.ftle)
    yc = float(shells.y_c(f.rbar, f.eps))
    ye = np.linspace(-f.rbar, yc, n_y + 1)
    pe = np.linspace(-np.pi, np.pi, n_phi + 1)
    rho = np.sqrt(np.maximum(2.0 * f.rbar * (f.rbar + ye), 0.0))
    X, Z = rho[:, None] * np.sin(pe)[None, :], rho[:, None] * np.cos(pe)[None, :]
    mesh = ax.pcolormesh(X, Z, np.asarray(f.ftle), cmap=cmap, shading="flat",
                         rasterized=True, vmin=vmin, vmax=vmax)
    _disk_axes(ax, f.rbar, f.eps, title)
    if colorbar:
        cb = ax.figure.colorbar(mesh, ax=ax, shrink=0.8, pad=0.02)
        cb.set_label("FTLE per period", fontsize=7)
        cb.ax.tick_params(labelsize=7)
    return mesh


class CasePanel(NamedTuple):
    """A combined case figure and the numbers behind it."""

    figure: plt.Figure
    curve: mixing.IntensityCurve
    fit: mixing.TauBiasFit
    pattern_left_out: int


def case_panel(rbar, protocol: Protocol, *, periods: int = 200,
               pattern_periods: int = 100, N: int = 14, M: int = 10, pattern_M: int = 40,
               poincare_seeds_n: int = 16, poincare_periods: int = 1000,
               curve: mixing.IntensityCurve | None = None, title: str | None = None,
               progress: bool = False) -> CasePanel:
    """One panel per case, like the paper's Figs. 2, 4, 5, 6: the mixing pattern after
    `pattern_periods` periods, a Poincare section and `I(n)` with its fit.

    **Arguments:** the shell `rbar` and a symmetric `Protocol`; `periods`,
    `N`, `M` of the intensity curve (computed unless `curve` is given); `pattern_M` tracers
    per bin and direction of the pattern; the Poincare section's seeds and periods.

    **Returns:** a `CasePanel` (call `save_figure(panel.figure, path)`).
    """
    eps = shells.check_shell_protocol(rbar, protocol)
    if curve is None:
        curve = mixing.intensity_curve(rbar, protocol, periods, N=N, M=M, progress=progress)
    fit = mixing.fit_tau_bias(curve.I)
    pts, gray = mixing_pattern(rbar, protocol, pattern_periods, N, pattern_M)
    it = poincare_section(rbar, protocol, poincare_periods, poincare_seeds_n)

    fig, axs = plt.subplots(1, 3, figsize=(12.0, 4.3), constrained_layout=True,
                            gridspec_kw=dict(width_ratios=[1.2, 1, 1.15]))
    left = plot_pattern(axs[0], pts, gray, rbar, eps,
                        title=f"mixing pattern, $n$ = {pattern_periods}")
    plot_poincare(axs[1], it, rbar, eps,
                  title=f"Poincaré section, {poincare_seeds_n} seeds, $n$ = 0..{poincare_periods}")
    n_fit = len(curve.I) - 1
    plot_intensity(axs[2], curve.I, fit, M=curve.M,
                   title=(f"$\\mathcal{{I}}(n)$, $n$ = 0..{n_fit}; $N$ = {curve.N}, $M$ = "
                          f"{curve.M}, {curve.n_tracers} tracers"))
    full = param_title(rbar, protocol,
                       f"{pattern_periods} (pattern), 0..{poincare_periods} (Poincaré), "
                       f"0..{n_fit} (fit)")
    fig.suptitle(full if title is None else f"{title}\n{full}", fontsize=10)
    return CasePanel(fig, curve, fit, left)


def save_figure(fig, path, formats=("png", "pdf"), dpi: int = DPI):
    """Save `fig` as `path` with each suffix of `formats` (PNG at `dpi`, default 300;
    vector formats with their raster layers at the same resolution, at least 300 dpi);
    closes the figure.

    **Returns:** the list of written paths.
    """
    path = Path(path)
    stem = path.with_suffix("") if path.suffix.lstrip(".") in formats else path
    stem.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for fmt in formats:
        p = stem.parent / f"{stem.name}.{fmt}"
        fig.savefig(p, dpi=dpi if fmt == "png" else max(dpi, DPI))
        out.append(p)
    plt.close(fig)
    return out


#: Marker and colour of each stability class on a continuation branch.
BRANCH_KIND_STYLE = {"elliptic": ("tab:green", "o"), "hyperbolic": ("tab:red", "s"),
                     "reflection-hyperbolic": ("tab:purple", "D"), "parabolic": ("k", "^")}
_EVENT_MARKS = {"saddle-node": "^", "period-doubling": "v", "1:3 resonance": "P",
                "1:4 resonance": "X", "border collision": "*"}


def plot_branch(ax, branch, values, period: int, event_value=lambda v: v, ms: float = 4.0):
    """Draw a continuation branch (`continuation.Branch`) as its trace against the
    parameter `values` (in the user's units), with a marker per stability class, the
    stability boundaries `trace = +-2`, and the located events (filled: a crossing; hollow:
    a jump across a border collision). `event_value` maps an event's parameter value to
    the user's units. Sets the y range and a grid; the caller labels the axes."""
    ax.plot(values, branch.trace, "-", color="tab:blue", lw=2.0, label=f"period-{period} branch")
    for kd, (c, m) in BRANCH_KIND_STYLE.items():
        sel = branch.kind == kd
        if sel.any():
            ax.plot(values[sel], branch.trace[sel], m, color=c, ms=ms, label=kd)
    ax.axhline(2.0, color="k", ls="--", lw=1.1, label="trace = ±2 (stability boundary)")
    ax.axhline(-2.0, color="k", ls="--", lw=1.1)
    seen = set()
    for e in branch.events:
        # a border collision has no trace value: mark it at the nearest branch point
        y = e.trace if not np.isnan(e.trace) else float(
            branch.trace[np.argmin(np.linalg.norm(branch.points - e.point, axis=1))])
        crossing = e.smooth or e.kind == "border collision"
        lab = e.kind + ("" if crossing else " (jump at a border collision)")
        ax.plot(event_value(e.value), y, _EVENT_MARKS.get(e.kind, "o"), ms=3 * ms, mec="k",
                color="orange" if crossing else "white", label=lab if lab not in seen else None)
        seen.add(lab)
    lo, hi = float(np.min(branch.trace)), float(np.max(branch.trace))
    ax.set_ylim(min(lo, -2.0) - 0.3, max(hi, 2.0) + 0.3)
    ax.grid(alpha=0.3)


# --------------------------------------------------------------------------------------
# The figures of the scene outputs (`tumbler_ode.scenes.outputs` computes, these draw;
# each returns the figure, which the scene saves in the formats its plan lists)
# --------------------------------------------------------------------------------------


def intensity_figure(I, fit: mixing.TauBiasFit | None = None, *, M: int | None = None,
                     title: str = ""):
    """`I(n)` on a shell (`[outputs.intensity]`): with its tau-bias fit and the floor
    `1/M^2` (`plot_intensity`), or, without a fit, the points alone."""
    fig, ax = plt.subplots(figsize=(5.6, 4.2), constrained_layout=True)
    if fit is not None:
        plot_intensity(ax, I, fit, M=M, title=title)
    else:
        ax.plot(np.arange(len(I)), I, "o", ms=2.2, mfc="none", color="k")
        ax.set_xlabel("period $n$")
        ax.set_ylabel(r"$\mathcal{I}$")
        integer_ticks(ax.xaxis)
        ax.set_title(title, fontsize=8)
    return fig


def volume_intensity_figure(I, fit: mixing.TauBiasFit | None, floor: float, *,
                            title: str = ""):
    """`I(n)` in the volume with its tau-bias fit (`plot_intensity`; fitted here when `fit`
    is `None`) and the floor `1/(M_r M^2)` of a random arrangement."""
    fig, ax = plt.subplots(figsize=(5.6, 4.2), constrained_layout=True)
    plot_intensity(ax, I, fit, title=title)
    ax.axhline(floor, color="0.5", lw=0.7, ls=":", label=r"floor $1/(M_r M^2)$")
    ax.legend(fontsize=7, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.2),
              ncol=3, handlelength=1.5, columnspacing=1.0)
    return fig


def peclet_figure(rows, curves, floor: float, *, label: str, title: str = "",
                  measure: str = "volume"):
    """The Péclet sweep: bias and tau of the tau-bias fit against Pe (fits the fitter flags
    circled; Pe = inf, the exact map, as a dashed line) and the curves `I(n)`.

    `rows`: one dict per curve (`Pe`, `bias`, `tau`, `status`); `curves`: the `I(n)` in the
    same order; `floor`: `1/(M_r M^2)` (volume) or `1/M^2` (band); `label`: the legend of
    the SDE's points; `measure`: what the intensity axis says it is measured on."""
    fig, axes = plt.subplots(1, 3, figsize=(13.0, 4.2), constrained_layout=True)
    fin = [r for r in rows if np.isfinite(r["Pe"])]
    det = [r for r in rows if not np.isfinite(r["Pe"])]
    pe = [r["Pe"] for r in fin]
    for ax, key, lab in ((axes[0], "bias", "bias"), (axes[1], "tau", r"$\tau$ (periods)")):
        ax.semilogx(pe, [r[key] for r in fin], "o-", color="C0", ms=4, label=label)
        bad = [r for r in fin if r["status"] != "ok"]
        if bad:   # fits the fitter flags (still decaying, instant, ...): open markers
            ax.plot([r["Pe"] for r in bad], [r[key] for r in bad], "o", ms=8, mfc="none",
                    mec="C3", label="fit flagged (see peclet.csv status)")
        for r in det:
            ax.axhline(r[key], color="k", ls="--", lw=1.0, label=r"Pe = $\infty$ (exact map)")
        ax.set_xlabel(r"Péclet number Pe = $U\delta_0/D$ = $1/D$")
        ax.set_ylabel(lab)
        ax.legend(fontsize=7, frameon=False)
    ax = axes[2]
    p = len(curves[0]) - 1
    n = np.arange(p + 1)
    cmap = plt.get_cmap("viridis")
    for i, (r, I) in enumerate(zip(rows, curves, strict=True)):
        if np.isfinite(r["Pe"]):   # viridis without its pale yellow end
            ax.plot(n, I, "-", lw=1.0, color=cmap(0.8 * i / max(len(fin) - 1, 1)),
                    label=f"Pe = {r['Pe']:g}")
        else:
            ax.plot(n, I, "k--", lw=1.0, label=r"Pe = $\infty$")
    ax.axhline(floor, color="0.5", lw=0.7, ls=":",
               label=r"floor $1/(M_r M^2)$" if measure == "volume" else r"floor $1/M^2$")
    ax.set_xlabel("period $n$")
    ax.set_ylabel(rf"intensity of segregation $\mathcal{{I}}$ ({measure})")
    ax.set_xlim(0, p)
    integer_ticks(ax.xaxis)
    ax.legend(fontsize=7, frameon=False, ncol=2)
    fig.suptitle(title, fontsize=10)
    return fig


def exceptional_set_figure(lines, coverage, *, title: str = ""):
    """The exceptional set of the PWI: the cutting lines `lines` (`pwi.cutting_lines`) on
    the Lambert disk of their shell, coloured by age, and the coverage `Phi(N, d)`
    (`pwi.coverage`) with its error `err`, one curve per thickness."""
    fl, c = lines, coverage
    nf, rbar = fl.periods, fl.rbar
    X, Z = lambert_projection(fl.points, rbar)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.5, 5.0), constrained_layout=True)
    sc = ax.scatter(X, Z, c=nf - 1 - fl.period, s=0.3, cmap="viridis_r", rasterized=True,
                    linewidths=0)
    fig.colorbar(sc, ax=ax, label="age of the line (periods)", shrink=0.85)
    rim = np.sqrt(2.0) * rbar
    t = np.linspace(0, 2 * np.pi, 400)
    ax.plot(rim * np.cos(t), rim * np.sin(t), "k-", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("Lambert $X$ (equal area, seen from below)")
    ax.set_ylabel("Lambert $Z$")
    ax.set_title(f"cutting lines $E_{{{nf}}}$ on the shell $R$ = {rbar:g} "
                 f"({len(fl.points)} samples)", fontsize=9)
    for j, d in enumerate(c.thickness):
        bx.errorbar(c.periods, c.phi[:, j], yerr=c.err[:, j], fmt="o-", ms=3, capsize=2,
                    label=f"d = {d:g}")
    bx.set_xscale("log")
    bx.set_xlabel("periods $N$")
    bx.set_ylabel(r"coverage $\Phi$ (area fraction within $d/2$ of $E_N$)")
    bx.set_ylim(0, 1.02)
    bx.legend(fontsize=7, frameon=False, title="line thickness", title_fontsize=7)
    bx.set_title(f"coverage of the exceptional set ({c.samples} Monte Carlo points, "
                 f"{c.method} method, ±1 error)", fontsize=9)
    fig.suptitle(title, fontsize=10)
    return fig


def pattern_figure(points, gray, rbar, eps, *, title: str = ""):
    """The mixing pattern of a scene (`plot_pattern`). **Returns:** `(figure, left out)`."""
    fig, ax = plt.subplots(figsize=(5.4, 4.6), constrained_layout=True)
    left = plot_pattern(ax, points, gray, rbar, eps, title=title)
    return fig, left


def poincare_figure(iterates, rbar, eps, *, title: str = ""):
    """The Poincaré section of seeds on a shell (`plot_poincare`)."""
    fig, ax = plt.subplots(figsize=(4.8, 4.8), constrained_layout=True)
    plot_poincare(ax, iterates, rbar, eps, title=title)
    return fig


def points_poincare_figure(iterates, *, title: str = ""):
    """The stroboscopic iterates `(periods + 1, seeds, 3)` of points off a shell: the
    projections on the `(x, z)` and `(x, y)` planes, one colour per seed."""
    it = np.asarray(iterates)
    fig, axs = plt.subplots(1, 2, figsize=(8.0, 4.0), constrained_layout=True)
    for ax, (a, b, la, lb) in zip(axs, ((0, 2, "x", "z"), (0, 1, "x", "y")), strict=True):
        for k in range(it.shape[1]):
            ax.plot(it[:, k, a], it[:, k, b], ".", ms=1.0)
        ax.set_aspect("equal")
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
    fig.suptitle(title, fontsize=9)
    return fig


def ftle_figure(field, *, title: str = ""):
    """The FTLE field of a scene on the Lambert disk (`plot_ftle`)."""
    fig, ax = plt.subplots(figsize=(5.4, 4.8), constrained_layout=True)
    plot_ftle(ax, field, title=title)
    return fig


def comparison_figure(period_max, period_median, *, title: str = ""):
    """The error of an integrator after each period `1..n` against the exact answer: the
    maximum and the median over the points (log scale; zeros drawn at 1e-17)."""
    fig, ax = plt.subplots(figsize=(5.0, 3.6), constrained_layout=True)
    n = np.arange(1, len(period_max) + 1)
    ax.semilogy(n, np.maximum(period_max, 1e-17), "o-", ms=3, label="max over points")
    ax.semilogy(n, np.maximum(period_median, 1e-17), "s-", ms=3, label="median")
    ax.set_xlabel("period $n$")
    ax.set_ylabel("|integrated - exact|")
    integer_ticks(ax.xaxis)
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def _shell_disk_frame(ax, rbar, eps):
    """The rim (layer/bulk boundary) and the free surface `y = 0` on the Lambert disk of
    the whole shell (orbits and manifolds reach into the layer cap, outside the rim)."""
    rim = float(np.sqrt(2 * rbar * (rbar + float(shells.y_c(rbar, eps)))))
    a = np.linspace(0.0, 2 * np.pi, 361)
    ax.plot(rim * np.cos(a), rim * np.sin(a), "-", color="k", lw=1.0,
            label="layer/bulk boundary (rim)")
    out = np.sqrt(2.0) * rbar
    ax.plot(out * np.cos(a), out * np.sin(a), ":", color="0.4", lw=0.8,
            label="free surface y = 0 (layer cap outside the rim)")
    ax.set_aspect("equal")
    ax.set_xlim(-out * 1.04, out * 1.04)
    ax.set_ylim(-out * 1.04, out * 1.04)
    ax.set_xlabel("Lambert $X$ (bottom pole at the centre, seen from below)")
    ax.set_ylabel("Lambert $Z$")
    return rim


def orbits_figure(orbits, rbar, eps, *, background=None, title: str = ""):
    """Periodic orbits (`periodic_orbits.PeriodicOrbit`) on the Lambert disk of the shell
    `rbar`, marked by stability class and labelled `#index k=period [point]`; `background`:
    Poincaré iterates `(periods + 1, seeds, 3)` drawn in light gray, or `None`."""
    fig, ax = plt.subplots(figsize=(7.6, 8.6), constrained_layout=True)
    if background is not None:
        it = np.asarray(background)
        X, Z = lambert_projection(it.reshape(-1, 3), rbar)
        ax.plot(X, Z, ".", color="0.75", ms=0.8, rasterized=True,
                label=f"Poincaré section ({it.shape[1]} seeds, {it.shape[0] - 1} periods)")
    _shell_disk_frame(ax, rbar, eps)
    seen = set()
    for i, o in enumerate(orbits):
        c, m = BRANCH_KIND_STYLE.get(o.kind, ("k", "o"))
        X, Z = lambert_projection(o.points, rbar)
        lab = f"{o.kind}"
        ax.plot(X, Z, m, color=c, ms=9, mec="k", mew=0.8,
                label=lab if lab not in seen else None)
        seen.add(lab)
        for j, (xx, zz) in enumerate(zip(X, Z, strict=True)):
            ax.annotate(f"#{i} k={o.period}" + (f" [{j}]" if o.period > 1 else ""),
                        (xx, zz), textcoords="offset points", xytext=(6, 5), fontsize=8)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8,
              frameon=False)
    ax.set_title(title, fontsize=10)
    return fig


#: Axis label of each continuation parameter (the user's names: degrees for the angles).
BRANCH_PARAMETER_LABELS = {"rbar": r"shell $\bar R$", "eps": r"layer depth $\epsilon$",
                           "theta_z_deg": r"$\theta_z$ (deg)",
                           "theta_x_deg": r"$\theta_x$ (deg)"}


def branch_figure(branch, values, period: int, parameter: str, event_value=lambda v: v, *,
                  title: str = ""):
    """The continuation diagram of a scene (`plot_branch`): `parameter` is the user's name
    of the continued parameter (`BRANCH_PARAMETER_LABELS`), `values` its values."""
    fig, ax = plt.subplots(figsize=(8.0, 5.2), constrained_layout=True)
    plot_branch(ax, branch, values, period, event_value, ms=3.5)
    ax.set_xlabel(BRANCH_PARAMETER_LABELS[parameter])
    ax.set_ylabel(f"trace of the Jacobian of $P^{{{period}}}$ on the shell")
    ax.legend(fontsize=8, loc="best", framealpha=0.9)
    ax.set_title(title, fontsize=10)
    return fig


def manifolds_figure(branches, orbit, homoclinic, rbar, eps, *, title: str = ""):
    """Stable and unstable manifolds on the Lambert disk of the shell `rbar`: `branches`
    maps `(kind, side)` to a `manifolds.Manifold`; `orbit` is the hyperbolic point
    (`PeriodicOrbit`); `homoclinic`: the homoclinic points `(n, 3)` (may be empty)."""
    fig, ax = plt.subplots(figsize=(7.6, 8.6), constrained_layout=True)
    _shell_disk_frame(ax, rbar, eps)
    colors = {"unstable": "tab:red", "stable": "tab:blue"}
    seen = set()
    for (kd, _sd), m in branches.items():
        X, Z = lambert_projection(np.asarray(m.points), rbar)
        ax.plot(X, Z, "-", color=colors[kd], lw=1.1,
                label=f"{kd} manifold" if kd not in seen else None)
        seen.add(kd)
    o = orbit
    X, Z = lambert_projection(o.points, rbar)
    ax.plot(X, Z, "X", color="k", ms=13, mec="w",
            label=f"period-{o.period} {o.kind} point, trace {o.trace:.3f}")
    if len(homoclinic):
        hx, hz = lambert_projection(np.asarray(homoclinic), rbar)
        ax.plot(hx, hz, "*", color="magenta", ms=15, mec="k",
                label=f"homoclinic points ({len(homoclinic)})")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8,
              frameon=False)
    ax.set_title(title, fontsize=10)
    return fig
