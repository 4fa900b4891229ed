"""The non-symmetric tumbler: mixing in the volume.

Writes (prefix `volume_`):

- `validation/results/volume_symmetric_limit.json`, `validation/figures/volume_symmetric_limit.*`:
  with `eps_z = eps_x` and one tracer radius per radial bin (`Mr = 1`) the volume `I(n)`
  against the shells' `I(n)` averaged by volume (`volume.symmetric_limit_check`);
- `validation/results/volume_slice.csv` / `.md`, `validation/figures/volume_slice.*`: an angle
  grid at `eps_z = 0.15, eps_x = 0.05` (and the symmetric volumes at 0.15 and 0.05 for
  reference): tau, bias, the largest Lyapunov exponent in the volume;
- `validation/figures/volume_example.*`: `I(n)` for (45, 65) deg in the three settings and a
  meridional slab of the tracers after 50 periods.

Usage: `python validation/fig_volume.py [--quick]`.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import tumbler_ode  # noqa: E402,F401
from tumbler_ode import plotting  # noqa: E402
from tumbler_ode.analysis import (
    dynamics,  # noqa: E402
    mixing,  # noqa: E402
    volume,  # noqa: E402
)
from tumbler_ode.core import exact  # noqa: E402
from tumbler_ode.core.protocol import Protocol

ROOT = Path(__file__).resolve().parent
FIG = ROOT / "figures"
RES = ROOT / "results"
DEG = np.pi / 180


def symmetric_limit(periods, quick):
    cases = [(45, 65, 0.15), (180, 180, 0.15), (30, 5, 0.15), (85, 85, 0.05)]
    if quick:
        cases = cases[:2]
    out = []
    fig, axs = plt.subplots(1, len(cases), figsize=(3.3 * len(cases), 3.2),
                            constrained_layout=True)
    for ax, (a, b, e) in zip(np.atleast_1d(axs), cases, strict=True):
        t = time.perf_counter()
        s = volume.symmetric_limit_check(Protocol.symmetric(e, a * DEG, b * DEG), periods, K=6,
                                         N=14, M=3)
        dt = time.perf_counter() - t
        out.append(dict(theta_z=a, theta_x=b, eps=e, max_abs_diff=s.max_abs_diff,
                        radii=s.radii.tolist(), tau_volume=s.fit_volume.tau,
                        bias_volume=s.fit_volume.bias, tau_shells=s.fit_shell_mean.tau,
                        bias_shells=s.fit_shell_mean.bias, seconds=dt))
        n = np.arange(periods + 1)
        for k in range(len(s.radii)):
            ax.plot(n, s.I_shells[k], lw=0.5, color="0.75")
        ax.plot(n, s.I_shell_mean, lw=1.6, color="C0", label="shells, mean by volume")
        ax.plot(n, s.I_volume, lw=1.0, color="C3", ls="--", label="volume measure")
        ax.set_title(f"({a}, {b}) deg, eps {e}: max|diff| {s.max_abs_diff:.3f}", fontsize=8)
        ax.set_xlabel("period n")
        ax.set_ylim(0, 1.05)
    np.atleast_1d(axs)[0].set_ylabel("I(n)")
    np.atleast_1d(axs)[0].legend(fontsize=7, frameon=False)
    plotting.save_figure(fig, FIG / "volume_symmetric_limit")
    (RES / "volume_symmetric_limit.json").write_text(json.dumps(out, indent=1))
    return out


def slice_runs(grid, periods, settings, K, M, Mr):
    rows = []
    curves = {}
    tz, tx = np.meshgrid(np.array(grid) * DEG, np.array(grid) * DEG, indexing="ij")
    for ez, ex in settings:
        t = time.perf_counter()
        vc = volume.intensity_curve_volume_batch(Protocol(ez, ex, tz.ravel(), tx.ravel()),
                                                 periods, K,
                                                 14, M, Mr)
        dt = time.perf_counter() - t
        fit = mixing.fit_tau_bias(vc.I)
        pts, _, _ = volume.seed_volume_tracers(ez, ex, K, 14, M, Mr)
        rng = np.random.default_rng(0)
        lp = pts[rng.choice(len(pts), 8, replace=False)]
        t2 = time.perf_counter()
        lam = []
        for a, b in zip(tz.ravel(), tx.ravel(), strict=True):
            lam.append(float(dynamics.lyapunov_3d(lp, Protocol(ez, ex, a, b), 500).exponents[:,
                                                                                             0].mean()))
        dl = time.perf_counter() - t2
        curves[(ez, ex)] = vc
        for i, (a, b) in enumerate(zip(tz.ravel(), tx.ravel(), strict=True)):
            rows.append(dict(eps_z=ez, eps_x=ex, theta_z=round(a / DEG), theta_x=round(b / DEG),
                             tau=float(fit.tau[i]), bias=float(fit.bias[i]),
                             status=str(fit.status[i]), r2=float(fit.r2[i]),
                             I_final=float(vc.I[i, -1]),
                             left_out_mean=float(vc.left_out[i, 1:].mean() / vc.n_tracers),
                             lambda1_volume=lam[i]))
        print(f"eps_z {ez} eps_x {ex}: {len(tz.ravel())} runs x {vc.n_tracers} tracers x "
              f"{periods} periods in {dt:.1f} s; Lyapunov {dl:.1f} s", flush=True)
    return rows, curves


def slice_figure(rows, grid, settings):
    fig, axs = plt.subplots(3, len(settings), figsize=(3.6 * len(settings), 9.4),
                            constrained_layout=True)
    for j, (ez, ex) in enumerate(settings):
        r = [x for x in rows if x["eps_z"] == ez and x["eps_x"] == ex]
        n = len(grid)
        for i, (key, cmap, vmax) in enumerate((("bias", "viridis", None),
                                               ("tau", "magma", None),
                                               ("lambda1_volume", "plasma", None))):
            A = np.array([x[key] for x in r]).reshape(n, n)
            if key == "tau":
                A = np.log10(np.clip(A, 1e-2, None))
            ax = axs[i, j]
            im = ax.imshow(A.T, origin="lower", cmap=cmap, extent=(0, n, 0, n), vmax=vmax)
            ax.set_xticks(np.arange(n) + 0.5, [str(g) for g in grid], fontsize=7)
            ax.set_yticks(np.arange(n) + 0.5, [str(g) for g in grid], fontsize=7)
            ax.set_xlabel(r"$\theta_z$ (deg)", fontsize=8)
            ax.set_ylabel(r"$\theta_x$ (deg)", fontsize=8)
            label = {"bias": "bias", "tau": r"log$_{10}\tau$",
                     "lambda1_volume": r"$\lambda_1$ (volume)"}[key]
            ax.set_title(rf"{label}: $\epsilon_z$={ez}, $\epsilon_x$={ex}", fontsize=8)
            fig.colorbar(im, ax=ax, shrink=0.8)
    return fig


def example_figure(curves, grid, settings, K, M, Mr, periods):
    a, b = 45, 65
    fig, axs = plt.subplots(1, 1 + len(settings), figsize=(3.6 * (1 + len(settings)), 3.4),
                            constrained_layout=True)
    for ez, ex in settings:
        vc = volume.intensity_curve_volume(Protocol(ez, ex, a * DEG, b * DEG), periods, K, 14,
                                           M, Mr)
        fit = mixing.fit_tau_bias(vc.I[0])
        axs[0].plot(vc.I[0], lw=1.0,
                    label=rf"$\epsilon_z$={ez}, $\epsilon_x$={ex}: $\tau$={fit.tau:.3g}, "
                          f"bias={fit.bias:.3f}")
    axs[0].axhline(1 / (Mr * M * M), color="0.5", ls=":", lw=0.7, label="floor 1/(Mr M^2)")
    axs[0].set_xlabel("period n")
    axs[0].set_ylabel("I(n) in the volume")
    axs[0].legend(fontsize=6, frameon=False)
    axs[0].set_title(f"({a}, {b}) deg", fontsize=9)
    for ax, (ez, ex) in zip(axs[1:], settings, strict=True):
        pts, gray, _ = volume.seed_volume_tracers(ez, ex, K, 14, 2 * M, 2 * Mr)
        q = np.asarray(exact.period_map(pts, Protocol(ez, ex, a * DEG, b * DEG), 50))
        m = np.abs(q[:, 2]) < 0.04
        ax.scatter(q[m & ~gray, 0], q[m & ~gray, 1], s=0.5, c=plotting.BLACK, linewidths=0,
                   rasterized=True)
        ax.scatter(q[m & gray, 0], q[m & gray, 1], s=0.5, c=plotting.GRAY, linewidths=0,
                   rasterized=True)
        t = np.linspace(np.pi, 2 * np.pi, 200)
        ax.plot(np.cos(t), np.sin(t), c="0.3", lw=0.6)
        ax.set_aspect("equal")
        ax.set_title(rf"slab |z|<0.04 after 50 periods, $\epsilon_z$={ez}, $\epsilon_x$={ex}",
                     fontsize=7)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    return fig


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    FIG.mkdir(parents=True, exist_ok=True)
    RES.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    periods = 60 if args.quick else 200
    sl = symmetric_limit(periods, args.quick)
    print(json.dumps(sl, indent=1), flush=True)
    grid = [30, 150, 270] if args.quick else [30, 90, 150, 210, 270, 330]
    settings = [(0.15, 0.05), (0.15, 0.15), (0.05, 0.05)]
    K, M, Mr = 6, 3, 3
    rows, curves = slice_runs(grid, periods, settings, K, M, Mr)
    with open(RES / "volume_slice.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    lines = [f"Volume measure: K={K} equal-volume radial bins x 14 x 14, {Mr}x{M}x{M} tracers "
             f"per bin, {periods} periods; lambda1 = mean over 8 tracers of the largest "
             "exponent in the volume (500 periods).", "",
             "| eps_z | eps_x | mean tau | median tau | mean bias | max bias | mean lambda1 |",
             "|---|---|---|---|---|---|---|"]
    for ez, ex in settings:
        r = [x for x in rows if x["eps_z"] == ez and x["eps_x"] == ex]
        tau = np.array([x["tau"] for x in r])
        bias = np.array([x["bias"] for x in r])
        lam = np.array([x["lambda1_volume"] for x in r])
        lines.append(f"| {ez} | {ex} | {tau.mean():.3g} | {np.median(tau):.3g} | "
                     f"{bias.mean():.3f} | {bias.max():.3f} | {lam.mean():.3f} |")
    (RES / "volume_slice.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plotting.save_figure(slice_figure(rows, grid, settings), FIG / "volume_slice")
    plotting.save_figure(example_figure(curves, grid, settings, K, M, Mr, periods),
                         FIG / "volume_example")
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
