"""Pictures of mixing on an invariant shell (matplotlib, Agg): mixing patterns, Poincare
sections, intensity curves with their tau-bias fit, and one combined panel per case.

Projection: the bulk zone of shell `Rbar` is drawn in the Lambert azimuthal equal-area
projection about the bottom pole `(0, -Rbar, 0)`, seen from below (looking up, `+x` to the
right, `+z` up): a point at height `y` and longitude `phi = atan2(x, z)` goes to
`(X, Z) = rho*(sin(phi), cos(phi))` with `rho = sqrt(2*Rbar*(Rbar + y))`. Areas are kept
(`rho d(rho) d(phi) = Rbar dy d(phi)`), so the equal-area bins of the intensity measure are
rings of equal area and a uniform tracer cloud looks uniform. The whole bulk zone is the
disk `rho <= sqrt(2*Rbar*(Rbar + y_c))`; tracers in the flowing layer are not drawn.

Figures are written as PNG (raster, 150 dpi) and PDF (vector; dense scatter layers are
rasterized inside it at 300 dpi to keep the file small).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import exact, mixing, model, shells  # noqa: E402

__all__ = [
    "GRAY",
    "BLACK",
    "lambert_projection",
    "mixing_pattern",
    "poincare_seeds",
    "poincare_section",
    "plot_pattern",
    "plot_poincare",
    "plot_intensity",
    "CasePanel",
    "case_panel",
    "save_figure",
]

#: Colours of the two species (the paper's gray and black).
GRAY = "#a6a6a6"
BLACK = "#141414"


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


def mixing_pattern(theta_z, theta_x, rbar, eps, periods: int = 100, N: int = 14, M: int = 40):
    """Tracers of the paper's initial condition after `periods` periods (exact map).

    Uses `shells.seed_tracers(rbar, eps, N, M)` (a denser grid than the intensity measure
    for a sharp picture: `M = 40` gives 313,600 tracers).

    **Returns:** `(points, gray)` as NumPy arrays.
    """
    model.check_theta(theta_z, "theta_z")
    model.check_theta(theta_x, "theta_x")
    pts, gray = shells.seed_tracers(rbar, eps, N, M)
    out = exact.period_map(pts, eps, eps, theta_z, theta_x, int(periods))
    return np.asarray(out), np.asarray(gray)


def poincare_seeds(rbar, eps, n: int = 16):
    """`n` seed points spread evenly over the bulk zone (`shells.spread_points`)."""
    return shells.spread_points(rbar, eps, n)


def poincare_section(theta_z, theta_x, rbar, eps, n_seeds: int = 16, periods: int = 1000):
    """Stroboscopic iterates of `n_seeds` seeds (`poincare_seeds`) over `periods` periods.

    **Returns:** array of shape `(periods + 1, n_seeds, 3)`.
    """
    seeds = poincare_seeds(rbar, eps, n_seeds)
    return np.asarray(exact.trajectory(seeds, eps, eps, theta_z, theta_x, int(periods)))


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
                 marker_size: float | None = None):
    """Draw a gray/black mixing pattern of the bulk zone on `ax` (Lambert view from below).

    **Returns:** the number of tracers not drawn because they are in the flowing layer.
    """
    p = np.asarray(points)
    g = np.asarray(gray, dtype=bool)
    bulk = np.asarray(shells.in_bulk_zone(p, rbar, eps))
    X, Z = lambert_projection(p, rbar)
    if marker_size is None:
        marker_size = float(np.clip(3.0e4 / max(bulk.sum(), 1), 0.02, 4.0))
    for mask, colour in ((bulk & ~g, BLACK), (bulk & g, GRAY)):
        ax.scatter(X[mask], Z[mask], s=marker_size, c=colour, marker=".", linewidths=0,
                   rasterized=True)
    _disk_axes(ax, rbar, eps, title)
    from matplotlib.patches import Patch

    handles = [Patch(color=GRAY, label="gray ($x \\geq 0$ at $n = 0$)"),
               Patch(color=BLACK, label="black"),
               Patch(facecolor="white", edgecolor="0.5", lw=0.5, label="no tracer")]
    ax.legend(handles=handles, fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.2),
              ncol=3, frameon=False, handlelength=1.0, columnspacing=1.0)
    return int((~bulk).sum())


def plot_poincare(ax, iterates, rbar, eps, *, title: str | None = None,
                  marker_size: float = 1.0):
    """Draw a Poincare section (iterates of shape `(periods + 1, seeds, 3)`) on `ax`,
    coloured by seed; iterates in the flowing layer are not drawn."""
    it = np.asarray(iterates)
    cmap = plt.get_cmap("tab20" if it.shape[1] <= 20 else "turbo")
    for s in range(it.shape[1]):
        q = it[:, s]
        bulk = np.asarray(shells.in_bulk_zone(q, rbar, eps))
        X, Z = lambert_projection(q[bulk], rbar)
        colour = cmap(s % 20) if it.shape[1] <= 20 else cmap(s / max(it.shape[1] - 1, 1))
        ax.scatter(X, Z, s=marker_size, color=colour, marker=".", linewidths=0, rasterized=True)
    _disk_axes(ax, rbar, eps, title)


def plot_intensity(ax, I, fit: mixing.TauBiasFit | None = None, *, M: int | None = None,
                   title: str | None = None):
    """Draw `I(n)` with the fitted tau-bias curve; the legend carries `[R^2, RMSE]` as in
    the paper (and the fit's status when it is not "ok")."""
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
                       rf"[{fit.r2:.4f}, {fit.rmse:.4f}]{flag}"))
    if M is not None:
        ax.axhline(1.0 / M**2, color="0.5", lw=0.7, ls=":", label=r"floor $1/M^2$")
    ax.set_xlim(0, n[-1])
    ax.set_ylim(0, 1.05 * max(1.0, float(np.nanmax(I))))
    ax.set_xlabel("period $n$")
    ax.set_ylabel(r"intensity of segregation $\mathcal{I}$")
    ax.legend(fontsize=7, frameon=True, framealpha=0.85, edgecolor="none", loc="best")
    ax.tick_params(labelsize=7)
    if title:
        ax.set_title(title, fontsize=9)


class CasePanel(NamedTuple):
    """A combined case figure and the numbers behind it."""

    figure: plt.Figure
    curve: mixing.IntensityCurve
    fit: mixing.TauBiasFit
    pattern_left_out: int


def case_panel(theta_z, theta_x, rbar, eps, *, periods: int = 200,
               pattern_periods: int = 100, N: int = 14, M: int = 10, pattern_M: int = 40,
               poincare_seeds_n: int = 16, poincare_periods: int = 1000,
               curve: mixing.IntensityCurve | None = None, title: str | None = None,
               progress: bool = False) -> CasePanel:
    """One panel per case, like the paper's Figs. 2, 4, 5, 6: the mixing pattern after
    `pattern_periods` periods, a Poincare section and `I(n)` with its fit.

    **Arguments:** the protocol (`theta_z`, `theta_x` in radians, `rbar`, `eps`); `periods`,
    `N`, `M` of the intensity curve (computed unless `curve` is given); `pattern_M` tracers
    per bin and direction of the pattern; the Poincare section's seeds and periods.

    **Returns:** a `CasePanel` (call `save_figure(panel.figure, path)`).
    """
    if curve is None:
        curve = mixing.intensity_curve(theta_z, theta_x, rbar, eps, periods=periods, N=N, M=M,
                                       progress=progress)
    fit = mixing.fit_tau_bias(curve.I)
    pts, gray = mixing_pattern(theta_z, theta_x, rbar, eps, pattern_periods, N, pattern_M)
    it = poincare_section(theta_z, theta_x, rbar, eps, poincare_seeds_n, poincare_periods)

    fig, axs = plt.subplots(1, 3, figsize=(11.0, 3.7), constrained_layout=True,
                            gridspec_kw=dict(width_ratios=[1, 1, 1.25]))
    left = plot_pattern(axs[0], pts, gray, rbar, eps,
                        title=f"pattern after {pattern_periods} periods")
    plot_poincare(axs[1], it, rbar, eps,
                  title=f"Poincaré section ({poincare_seeds_n} seeds, {poincare_periods} periods)")
    plot_intensity(axs[2], curve.I, fit, M=curve.M,
                   title=f"$N$ = {curve.N}, $M$ = {curve.M}, {curve.n_tracers} tracers")
    if title is None:
        title = (rf"$\theta_z$ = {np.degrees(theta_z):.4g}°, $\theta_x$ = "
                 rf"{np.degrees(theta_x):.4g}°, $\bar R$ = {rbar:g}, "
                 rf"$\epsilon_z = \epsilon_x$ = {eps:g}")
    fig.suptitle(title, fontsize=10)
    return CasePanel(fig, curve, fit, left)


def save_figure(fig, path, formats=("png", "pdf"), dpi: int = 150):
    """Save `fig` as `path` with each suffix of `formats` (PNG at `dpi`, vector formats with
    rasterized scatter layers at 300 dpi); closes the figure.

    **Returns:** the list of written paths.
    """
    path = Path(path)
    stem = path.with_suffix("") if path.suffix.lstrip(".") in formats else path
    stem.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for fmt in formats:
        p = stem.parent / f"{stem.name}.{fmt}"
        fig.savefig(p, dpi=dpi if fmt == "png" else 300)
        out.append(p)
    plt.close(fig)
    return out
