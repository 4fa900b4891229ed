"""The non-symmetric tumbler: mixing in the volume.

Writes (`run(mode, out, figures=...)`: the numbers under `out`, default the committed
`validation/results/`; the figures under `figures`, default `out`; the command line's default
is `validation/figures/` in full mode, `--out` in quick mode):

- `volume_symmetric_limit.json`, `volume_symmetric_limit.{png,pdf}`: with
  `eps_z = eps_x` and one tracer radius per radial bin (`Mr = 1`) the volume `I(n)` against
  the shells' `I(n)` averaged by volume (`volume.symmetric_limit_check`);
- `volume_slice.csv` / `.md`, `volume_slice.{png,pdf}`: a 6 x 6 angle grid at
  `eps_z = 0.15, eps_x = 0.05` and the symmetric volumes at 0.15 and 0.05 for reference:
  tau, bias, the largest Lyapunov exponent in the volume;
- `volume_example.{png,pdf}`: `I(n)` for (45, 65) deg in the three settings and the gray
  fraction per pixel in a meridional slab `|z| < 0.04` after 10 periods (1,000,000 random
  tracers uniform in volume, gray where `x >= 0`).

Quick mode (`--quick`): 60 periods, two symmetric-limit cases, a 3 x 3 grid, 200,000 slab
tracers, files named `*_quick.*`; for trying the script, not for the committed results.
Full mode (`--full`, the default) writes the committed outputs.

Usage: `python validation/fig_volume.py [--quick | --full] [--out DIR] [--figures DIR]`.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from pathlib import Path

import harness as V
import numpy as np

import tumbler_ode  # noqa: F401
from tumbler_ode import plotting
from tumbler_ode.analysis import dynamics, mixing, volume
from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol

NAME = "fig_volume"
TITLE = "Mixing in the volume of the non-symmetric tumbler"

#: Symmetric-limit cases: (theta_z deg, theta_x deg, eps).
SYMMETRIC_CASES = [(45, 65, 0.15), (180, 180, 0.15), (30, 5, 0.15), (85, 85, 0.05)]
#: (eps_z, eps_x) of the slice: the non-symmetric tumbler and the two symmetric references.
SETTINGS = [(0.15, 0.05), (0.15, 0.15), (0.05, 0.05)]
#: The example protocol of `volume_example` (degrees).
EXAMPLE_DEG = (45, 65)
FS = 10  # font size of titles and labels (slide size)


def _config(mode: str) -> dict:
    if mode == "quick":
        return dict(periods=60, cases=SYMMETRIC_CASES[:2], grid=[30, 150, 270], K=6, N=14, M=3,
                    Mr=3, lyap_points=8, lyap_periods=200, slab_tracers=200_000,
                    slab_periods=10)
    if mode == "full":
        return dict(periods=200, cases=SYMMETRIC_CASES, grid=[30, 90, 150, 210, 270, 330], K=6,
                    N=14, M=3, Mr=3, lyap_points=8, lyap_periods=500,
                    slab_tracers=1_000_000, slab_periods=10)
    raise ValueError(f"mode must be 'quick' or 'full', got {mode!r}")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# --------------------------------------------------------------------------------------
# Symmetric limit
# --------------------------------------------------------------------------------------


def symmetric_limit(cfg, fig_dir, res_dir, sfx=""):
    plt = _plt()
    periods, K, N, M = cfg["periods"], cfg["K"], cfg["N"], cfg["M"]
    cases = cfg["cases"]
    out = []
    ncol = 2 if len(cases) > 2 else len(cases)
    nrow = int(np.ceil(len(cases) / ncol))
    fig, axs = plt.subplots(nrow, ncol, figsize=(5.4 * ncol, 3.9 * nrow + 0.9),
                            constrained_layout=True, squeeze=False, sharey=True)
    for ax, (a, b, e) in zip(axs.ravel(), cases, strict=False):
        pr = Protocol.symmetric_deg(e, a, b)
        t = time.perf_counter()
        s = volume.symmetric_limit_check(pr, periods, K=K, N=N, M=M)
        dt = time.perf_counter() - t
        out.append(dict(theta_z=a, theta_x=b, eps=e, max_abs_diff=s.max_abs_diff,
                        radii=s.radii.tolist(), tau_volume=s.fit_volume.tau,
                        bias_volume=s.fit_volume.bias, tau_shells=s.fit_shell_mean.tau,
                        bias_shells=s.fit_shell_mean.bias, seconds=dt))
        n = np.arange(periods + 1)
        for k in range(len(s.radii)):
            ax.plot(n, s.I_shells[k], lw=0.7, color="0.72",
                    label=(rf"single shells, $\bar R$ = {s.radii[0]:.2f} … {s.radii[-1]:.2f}"
                           if k == 0 else None))
        ax.plot(n, s.I_shell_mean, lw=2.2, color="C0", label="shells, mean by volume")
        ax.plot(n, s.I_volume, lw=1.3, color="C3", ls="--", label="volume measure")
        ax.set_title(plotting.param_title(None, pr, f"0..{periods}")
                     + f"\nmax$_n$ |volume − shell mean| = {s.max_abs_diff:.3f}", fontsize=FS)
        ax.set_xlabel("period $n$", fontsize=FS)
        ax.set_xlim(0, periods)
        ax.set_ylim(0, 1.05)
        plotting.integer_ticks(ax.xaxis)
        ax.tick_params(labelsize=FS - 1)
        ax.grid(alpha=0.25)
    for ax in axs[:, 0]:
        ax.set_ylabel(r"intensity of segregation $\mathcal{I}(n)$", fontsize=FS)
    for ax in axs.ravel()[len(cases):]:
        ax.set_visible(False)
    handles, labels = axs.ravel()[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=FS - 1,
               frameon=False)
    fig.suptitle(f"Symmetric limit: the volume measure ({K} equal-volume radial bins × {N} × "
                 f"{N},\n{M}×{M} tracers per bin, one radius per bin) against the {K} shells "
                 "through the bins (shell measure, same bins)", fontsize=FS + 1)
    figs = plotting.save_figure(fig, fig_dir / f"volume_symmetric_limit{sfx}")
    (res_dir / f"volume_symmetric_limit{sfx}.json").write_text(json.dumps(out, indent=1) + "\n")
    return out, figs


# --------------------------------------------------------------------------------------
# Angle grid (slice)
# --------------------------------------------------------------------------------------


def slice_runs(cfg):
    grid, periods, K, N, M, Mr = (cfg[k] for k in ("grid", "periods", "K", "N", "M", "Mr"))
    rows, timing = [], []
    tz, tx = np.meshgrid(np.deg2rad(grid), np.deg2rad(grid), indexing="ij")
    tz, tx = tz.ravel(), tx.ravel()
    for ez, ex in V.sweep(SETTINGS, "fig_volume: layer depths", unit="setting"):
        t = time.perf_counter()
        vc = volume.intensity_curve_volume_batch(Protocol(ez, ex, tz, tx), periods, K, N, M, Mr)
        dt = time.perf_counter() - t
        fit = mixing.fit_tau_bias(vc.I)
        pts, _, _ = volume.seed_volume_tracers(Protocol(ez, ex, 0.0, 0.0), K, N, M, Mr)
        rng = np.random.default_rng(0)
        lp = pts[rng.choice(len(pts), cfg["lyap_points"], replace=False)]
        t2 = time.perf_counter()
        lam = [float(dynamics.lyapunov_3d(lp, Protocol(ez, ex, a, b),
                                          cfg["lyap_periods"]).exponents[:, 0].mean())
               for a, b in V.sweep(list(zip(tz, tx, strict=True)),
                                   f"fig_volume: Lyapunov exponents, eps ({ez:g}, {ex:g})",
                                   unit="protocol")]
        dl = time.perf_counter() - t2
        for i, (a, b) in enumerate(zip(tz, tx, strict=True)):
            rows.append(dict(eps_z=ez, eps_x=ex, theta_z=int(round(np.rad2deg(a))),
                             theta_x=int(round(np.rad2deg(b))),
                             tau=float(fit.tau[i]), bias=float(fit.bias[i]),
                             status=str(fit.status[i]), r2=float(fit.r2[i]),
                             I_final=float(vc.I[i, -1]),
                             left_out_mean=float(vc.left_out[i, 1:].mean() / vc.n_tracers),
                             lambda1_volume=lam[i]))
        timing.append(dict(eps_z=ez, eps_x=ex, runs=len(tz), tracers=vc.n_tracers,
                           periods=periods, curves_s=dt, lyapunov_s=dl))
        print(f"eps_z {ez} eps_x {ex}: {len(tz)} runs x {vc.n_tracers} tracers x "
              f"{periods} periods in {dt:.1f} s; Lyapunov {dl:.1f} s", flush=True)
    return rows, timing


_SLICE_ROWS = (("bias", "viridis", "bias of the fit", "{:.2f}"),
               ("tau", "magma", r"$\tau$ (periods, log scale)", "{:.1f}"),
               ("lambda1_volume", "plasma", r"$\lambda_1$ per period (volume)", "{:.2f}"))


def slice_figure(rows, cfg):
    plt = _plt()
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.ticker import NullFormatter

    grid, n = cfg["grid"], len(cfg["grid"])
    fig, axs = plt.subplots(3, len(SETTINGS), figsize=(4.3 * len(SETTINGS) + 1.0, 12.6),
                            constrained_layout=True, squeeze=False)
    for i, (key, cmap, label, fmt) in enumerate(_SLICE_ROWS):
        allv = np.array([x[key] for x in rows], dtype=np.float64)
        if key == "tau":
            norm = LogNorm(vmin=max(float(np.nanmin(allv)), 1e-2), vmax=float(np.nanmax(allv)))
        else:
            norm = Normalize(vmin=float(np.nanmin(allv)), vmax=float(np.nanmax(allv)))
        for j, (ez, ex) in enumerate(SETTINGS):
            r = [x for x in rows if x["eps_z"] == ez and x["eps_x"] == ex]
            A = np.array([x[key] for x in r], dtype=np.float64).reshape(n, n)  # [tz, tx]
            ax = axs[i, j]
            im = ax.imshow(A.T, origin="lower", cmap=cmap, norm=norm, extent=(0, n, 0, n))
            for a in range(n):
                for b in range(n):
                    v = A[a, b]
                    light = norm(np.clip(v, norm.vmin, norm.vmax)) > 0.6
                    ax.text(a + 0.5, b + 0.5, fmt.format(v), ha="center", va="center",
                            fontsize=FS - 3 if n > 4 else FS - 1,
                            color="k" if light else "w")
            ax.set_xticks(np.arange(n) + 0.5, [f"{g}" for g in grid], fontsize=FS - 1)
            ax.set_yticks(np.arange(n) + 0.5, [f"{g}" for g in grid], fontsize=FS - 1)
            ax.set_xlabel(r"$\theta_z$ (deg)", fontsize=FS)
            ax.set_ylabel(r"$\theta_x$ (deg)", fontsize=FS)
            eps_txt = (rf"$\epsilon$ = {ez}" if ez == ex
                       else rf"$\epsilon_z$ = {ez}, $\epsilon_x$ = {ex}")
            n_txt = (f"$n$ = 0..{cfg['periods']}" if key != "lambda1_volume"
                     else f"$n$ = {cfg['lyap_periods']}")
            ax.set_title(f"{label.split(' (')[0]}: {eps_txt}, {n_txt}", fontsize=FS)
        cb = fig.colorbar(im, ax=axs[i, :].tolist(), shrink=0.85, pad=0.01)
        cb.set_label(label + "; same scale in the row", fontsize=FS - 1)
        cb.ax.tick_params(labelsize=FS - 1)
        if key == "tau":  # plain ticks at 1-2-5 steps inside the range
            ticks = [v * 10.0**k for k in range(-2, 4) for v in (1, 2, 5)
                     if norm.vmin <= v * 10.0**k <= norm.vmax]
            cb.ax.yaxis.set_minor_formatter(NullFormatter())
            cb.set_ticks(ticks, labels=[f"{v:g}" for v in ticks])
    fig.suptitle(
        rf"Volume measure on a {n} × {n} angle grid ($\theta_z$, $\theta_x$ = "
        f"{grid[0]}…{grid[-1]}°): {cfg['K']} equal-volume radial bins × {cfg['N']} × "
        f"{cfg['N']}, {cfg['Mr']}×{cfg['M']}×{cfg['M']} tracers per bin, fit over $n$ = "
        f"0..{cfg['periods']}\n"
        rf"$\lambda_1$: largest Lyapunov exponent in the volume, mean over "
        f"{cfg['lyap_points']} tracers, {cfg['lyap_periods']} periods", fontsize=FS + 1)
    return fig


def slice_markdown(rows, cfg):
    lines = [f"Volume measure: K={cfg['K']} equal-volume radial bins x {cfg['N']} x "
             f"{cfg['N']}, {cfg['Mr']}x{cfg['M']}x{cfg['M']} tracers per bin, "
             f"{cfg['periods']} periods, angle grid {cfg['grid']} deg on both axes; lambda1 = "
             f"mean over {cfg['lyap_points']} tracers of the largest exponent in the volume "
             f"({cfg['lyap_periods']} periods).", "",
             "| eps_z | eps_x | mean tau | median tau | mean bias | max bias | mean lambda1 |",
             "|---|---|---|---|---|---|---|"]
    for ez, ex in SETTINGS:
        r = [x for x in rows if x["eps_z"] == ez and x["eps_x"] == ex]
        tau = np.array([x["tau"] for x in r])
        bias = np.array([x["bias"] for x in r])
        lam = np.array([x["lambda1_volume"] for x in r])
        lines.append(f"| {ez} | {ex} | {tau.mean():.3g} | {np.median(tau):.3g} | "
                     f"{bias.mean():.3f} | {bias.max():.3f} | {lam.mean():.3f} |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# Example: I(n) and a meridional slab
# --------------------------------------------------------------------------------------


def _slab_raster(q, gray, half=0.04, pixels=None):
    """Gray fraction per pixel of the slab `|z| < half` in the `(x, y)` half disk."""
    m = np.abs(q[:, 2]) < half
    x, y, g = q[m, 0], q[m, 1], gray[m]
    if pixels is None:  # about 10 tracers per pixel over the half disk (area pi / 2)
        pixels = int(np.clip(np.sqrt(m.sum() / 10.0 / (np.pi / 2) * 4.0), 16, 400))
    xe = np.linspace(-1.0, 1.0, pixels + 1)
    ye = np.linspace(-1.0, 0.0, pixels // 2 + 1)
    tot, _, _ = np.histogram2d(y, x, bins=(ye, xe))
    gr, _, _ = np.histogram2d(y[g], x[g], bins=(ye, xe))
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(tot > 0, gr / tot, np.nan)
    return frac, xe, ye, int(m.sum())


def example_figure(cfg):
    plt = _plt()
    a, b = EXAMPLE_DEG
    periods, K, N, M, Mr = (cfg[k] for k in ("periods", "K", "N", "M", "Mr"))
    fig, axs = plt.subplots(2, 2, figsize=(13.0, 8.4), constrained_layout=True)
    axs = axs.ravel()
    ax = axs[0]
    fits = []
    for k, (ez, ex) in enumerate(SETTINGS):
        vc = volume.intensity_curve_volume(Protocol.from_degrees(ez, ex, a, b), periods, K, N,
                                           M, Mr)
        fit = mixing.fit_tau_bias(vc.I[0])
        fits.append(dict(eps_z=ez, eps_x=ex, tau=fit.tau, bias=fit.bias))
        eps_txt = (rf"$\epsilon$ = {ez}" if ez == ex
                   else rf"$\epsilon_z$ = {ez}, $\epsilon_x$ = {ex}")
        ax.plot(vc.I[0], lw=1.3, color=f"C{k}",
                label=rf"{eps_txt}: $\tau$ = {fit.tau:.3g}, bias = {fit.bias:.3f}")
    ax.axhline(1 / (Mr * M * M), color="0.5", ls=":", lw=0.9,
               label=rf"floor $1/(M_r M^2)$ = {1 / (Mr * M * M):.3f}")
    ax.set_xlabel("period $n$", fontsize=FS)
    ax.set_ylabel(r"intensity of segregation $\mathcal{I}(n)$, volume", fontsize=FS)
    ax.set_xlim(0, periods)
    ax.set_ylim(0, 1.05)
    plotting.integer_ticks(ax.xaxis)
    ax.tick_params(labelsize=FS - 1)
    ax.grid(alpha=0.25)
    ax.legend(fontsize=FS - 1, frameon=False, loc="upper right")  # the curves are down by n ~ 40
    ax.set_title(rf"$\theta_z$ = {a}°, $\theta_x$ = {b}°, $n$ = 0..{periods}" "\n"
                 f"{K}×{N}×{N} bins, {Mr}×{M}×{M} tracers per bin", fontsize=FS)
    n_sl = cfg["slab_periods"]
    p0 = model.random_points(cfg["slab_tracers"], seed=1)
    gray = p0[:, 0] >= 0.0
    slab = []
    im = None
    for ax, (ez, ex) in zip(axs[1:], SETTINGS, strict=True):
        pr = Protocol.from_degrees(ez, ex, a, b)
        q = np.asarray(exact.period_map(p0, pr, n_sl))
        frac, xe, ye, n_in = _slab_raster(q, gray)
        slab.append(dict(eps_z=ez, eps_x=ex, tracers_in_slab=n_in,
                         pixels=[len(ye) - 1, len(xe) - 1]))
        im = ax.imshow(frac, origin="lower", extent=(xe[0], xe[-1], ye[0], ye[-1]),
                       cmap=plotting.PATTERN_CMAP, vmin=0, vmax=1, interpolation="nearest")
        t = np.linspace(np.pi, 2 * np.pi, 300)
        ax.plot(np.cos(t), np.sin(t), c="0.3", lw=0.7)
        ax.plot([-1, 1], [0, 0], c="0.3", lw=0.7)
        ax.set_aspect("equal")
        ax.set_xlim(-1.03, 1.03)
        ax.set_ylim(-1.03, 0.05)
        ax.set_title(plotting.param_title(None, pr, n_sl)
                     + f"\nslab |z| < 0.04: {n_in:,} of {len(p0):,} tracers, "
                       f"{len(ye) - 1}×{len(xe) - 1} pixels", fontsize=FS - 1)
        ax.set_xlabel("$x$", fontsize=FS)
        ax.set_ylabel("$y$", fontsize=FS)
        ax.tick_params(labelsize=FS - 1)
    cb = fig.colorbar(im, ax=axs[1:].tolist(), shrink=0.7, pad=0.01, ticks=[0, 0.5, 1],
                      aspect=30)
    cb.ax.set_yticklabels(["0 black", "0.5", "1 gray"], fontsize=FS - 1)
    cb.set_label("gray fraction per pixel (white: no tracer); initially gray where $x \\geq 0$",
                 fontsize=FS - 1)
    fig.suptitle(rf"The non-symmetric tumbler ($\epsilon_z \neq \epsilon_x$) against the "
                 rf"symmetric ones: $\theta_z$ = {a}°, $\theta_x$ = {b}°", fontsize=FS + 1)
    return fig, dict(fits=fits, slab=slab)


# --------------------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------------------


def run(mode: str, out: Path, *, figures: Path | None = None) -> dict:
    """Compute and draw everything (module docstring): numbers under `out`, figures under
    `figures` (default `out`); quick mode names its files `*_quick.*`."""
    cfg = _config(mode)
    res_dir, fig_dir, sfx = V.output_dirs(mode, out, figures)
    t0 = time.perf_counter()
    load = [os.getloadavg()]
    tm = {}
    t = time.perf_counter()
    sl, figs = symmetric_limit(cfg, fig_dir, res_dir, sfx)
    tm["symmetric_limit"] = time.perf_counter() - t
    t = time.perf_counter()
    rows, timing = slice_runs(cfg)
    tm["slice"] = time.perf_counter() - t
    results = [res_dir / f"{f}{sfx}.{e}" for f, e in (("volume_symmetric_limit", "json"),
                                                       ("volume_slice", "csv"),
                                                       ("volume_slice", "md"))]
    with open(results[1], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    md = slice_markdown(rows, cfg)
    results[2].write_text(md)
    t = time.perf_counter()
    figs += plotting.save_figure(slice_figure(rows, cfg), fig_dir / f"volume_slice{sfx}")
    fig, ex = example_figure(cfg)
    figs += plotting.save_figure(fig, fig_dir / f"volume_example{sfx}")
    tm["example_and_figures"] = time.perf_counter() - t
    load.append(os.getloadavg())
    return dict(name=NAME, title=TITLE, mode=mode, markdown=md,
                figures=[str(p) for p in figs], results=[str(p) for p in results],
                numbers=dict(symmetric_limit=sl, slice_timing=timing, example=ex,
                             config=cfg, section_s=tm, load_before_after=load,
                             wall_s=time.perf_counter() - t0))


def main(argv=None) -> int:
    """`python validation/fig_volume.py [--quick | --full] [--out DIR] [--figures DIR]`"""
    mode, out, figures = V.figure_args(__doc__, argv)
    res = run(mode, out, figures=figures)
    print(res["markdown"])
    print(json.dumps(res["numbers"]["section_s"]), f"total {res['numbers']['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
