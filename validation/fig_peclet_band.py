"""Peclet sweeps on a band of shells: a protocol with islands and one without.

The paper's tracers are seeded on shell `Rbar = 0.7` (eps 0.15) and diffuse in the flowing
layer (the Fickian split-step method, `methods.Split`, one seed for every Pe); `I(n)` is
measured in the band of shell labels `Rbar +- w` (`tumbler_ode.analysis.band`, tracers
outside the band left out per period) for `Pe = 1/D` from 1e2 to 1e5 and for the exact map
on the same tracers (`Pe = inf`). Two protocols:

- `(90, 90)` deg: islands (an FTLE regular fraction of 0.51 of the shell's bulk zone at 200
  periods, `ftle.regular_fraction`);
- `(45, 65)` deg, Fig. 2(b)'s protocol: no islands on this shell (regular fraction 0.0).

Writes (`run(mode, out, figures=...)`): `peclet_band.json` (config, every row: Pe, tau,
bias, status, the fraction outside the band at the end; timings and load) and
`peclet_band.csv` under `out` (default the committed `validation/results/`), and the talk
figure `peclet_band.{png,pdf}` under `figures` (default `validation/figures/` in full mode):
`I(n)` per Pe for both protocols, the fraction of tracers outside the band (with its value
in the uniform state, `uniform_outside`), and tau and bias against Pe. Every number comes
from `band.peclet_sweep`, the function behind `tumbler-ode peclet` and the scenes
`scenes/peclet_band_*.toml`.

Quick mode (`--quick`): 6 x 6 bins of 3 x 3 tracers, 8 periods, three Pe values; files named
`*_quick.*`. Full mode: the paper's 19,600 tracers, 50 periods, Pe = 1e2, 1e3, 1e4, 3e4, 1e5
and 1e6. The dotted curves are each run's random floor (`IntensityCurve.floor`, the `I` of a
random arrangement of the tracers still in the band): as tracers leave the band the bins
hold fewer of them and the floor rises.

Usage: `python validation/fig_peclet_band.py [--quick | --full] [--out DIR] [--figures DIR]`.
"""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path

import harness as V
import matplotlib.pyplot as plt
import numpy as np

import tumbler_ode  # noqa: F401
from tumbler_ode import plotting
from tumbler_ode.analysis import band
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import Split

NAME = "fig_peclet_band"
TITLE = "Peclet sweeps on a band of shells: islands against none"

#: (label, theta_z deg, theta_x deg, FTLE regular fraction at 200 periods on Rbar = 0.7).
PROTOCOLS = [("islands (90°, 90°)", 90.0, 90.0, 0.512),
             ("no islands (45°, 65°, Fig. 2b)", 45.0, 65.0, 0.0)]
EPS, RBAR = 0.15, 0.7
FS = 11  # font size at slide size


def _config(mode: str) -> dict:
    V.check_mode(mode)
    if mode == "quick":
        return dict(N=6, M=3, periods=8, pe=[1e2, 1e3, 1e4], width=0.05, dt=0.05, seed=0)
    return dict(N=14, M=10, periods=50, pe=[1e2, 1e3, 1e4, 3e4, 1e5, 1e6],
                width=0.05, dt=0.05, seed=0)


def sweeps(cfg: dict) -> list[dict]:
    """One `band.peclet_sweep` per protocol (with the exact map at `Pe = inf`)."""
    out = []
    for label, tz, tx, regular in V.sweep(PROTOCOLS, "fig_peclet_band: protocols",
                                          unit="protocol"):
        p = Protocol.symmetric_deg(EPS, tz, tx)
        t = time.perf_counter()
        sw = band.peclet_sweep(RBAR, p, cfg["periods"], cfg["pe"],
                               method=Split(dt=cfg["dt"], seed=cfg["seed"]),
                               width=cfg["width"], N=cfg["N"], M=cfg["M"])
        wall = time.perf_counter() - t
        n_tr = cfg["N"] ** 2 * cfg["M"] ** 2
        rows = sw.rows()
        for r, c in zip(rows, sw.curves, strict=True):
            r["outside_fraction_last"] = r["outside_last"] / n_tr
            r["left_out_fraction_mean"] = float(c.left_out_fraction[1:].mean())
        out.append(dict(label=label, theta_z_deg=tz, theta_x_deg=tx, regular_fraction=regular,
                        method=sw.method.split(" D=")[0], rows=rows, wall_s=wall,
                        I=sw.I.tolist(),
                        outside=[c.outside_fraction.tolist() for c in sw.curves],
                        floor=[c.floor.tolist() for c in sw.curves]))
    return out


def uniform_outside(width: float, n: int = 400_000, seed: int = 1) -> float:
    """The fraction of the half ball's volume whose shell label lies outside `RBAR +-
    width` (Monte Carlo, `n` uniform points): the fraction outside the band in the uniform
    (well-mixed) state, which strong diffusion must reach."""
    from tumbler_ode.core import model, shells

    lab = np.asarray(shells.shell_label(model.random_points(n, seed=seed), EPS))
    return float(np.mean(np.abs(lab - RBAR) > width))


def figure(res: list[dict], cfg: dict):
    """The talk figure: I(n) per Pe (one panel per protocol), the fraction outside the band
    against n, and tau and bias against Pe (both protocols)."""
    fig, axs = plt.subplots(2, 3, figsize=(15.0, 8.6), constrained_layout=True)
    cmap = plt.get_cmap("viridis")
    n = np.arange(cfg["periods"] + 1)
    floor = 1.0 / cfg["M"] ** 2
    styles = ("o-", "s--")
    for j, r in enumerate(res):
        ax = axs[0, j]
        pes = [row["Pe"] for row in r["rows"]]
        fin = [k for k, v in enumerate(pes) if np.isfinite(v)]
        for k, (v, I) in enumerate(zip(pes, r["I"], strict=True)):
            if np.isfinite(v):
                col = cmap(0.85 * fin.index(k) / max(len(fin) - 1, 1))
                ax.semilogy(n, I, "-", lw=1.4, color=col, label=f"Pe = {v:.0e}")
                ax.semilogy(n, r["floor"][k], ":", lw=0.9, color=col)
            else:
                ax.semilogy(n, I, "k--", lw=1.6, label=r"Pe = $\infty$ (exact map)")
        ax.axhline(floor, color="0.5", lw=0.8, ls=":", label=r"$1/M^2$; dotted: random floor")
        ax.set_title(r["label"], fontsize=FS)
        ax.set_xlabel("period $n$", fontsize=FS)
        ax.set_ylabel(rf"$\mathcal{{I}}(n)$ in the band $\bar R \pm$ {cfg['width']:g}",
                      fontsize=FS)
        ax.set_xlim(0, cfg["periods"])
        ax.legend(fontsize=FS - 3, frameon=False, ncol=2, loc="lower left")
        ax = axs[0, 2]
        for k in fin[:: max(1, len(fin) // 4)]:
            ax.plot(n, r["outside"][k], styles[j][1:], color=cmap(0.85 * fin.index(k)
                                                                   / max(len(fin) - 1, 1)),
                    lw=1.3, label=f"{r['label'].split(' (')[0]}, Pe = {pes[k]:.0e}")
    ax = axs[0, 2]
    u = uniform_outside(cfg["width"])
    for a in (axs[0, 2], axs[1, 2]):
        a.axhline(u, color="k", lw=0.9, ls=":", label=f"uniform state ({u:.3f})")
    ax.set_xlabel("period $n$", fontsize=FS)
    ax.set_ylabel("fraction of tracers outside the band", fontsize=FS)
    ax.set_title("left out: diffused further than $w$ from $\\bar R$", fontsize=FS)
    ax.set_xlim(0, cfg["periods"])
    ax.set_ylim(0, 1)
    ax.legend(fontsize=FS - 4, frameon=False)
    for j, r in enumerate(res):
        fin = [row for row in r["rows"] if np.isfinite(row["Pe"])]
        det = [row for row in r["rows"] if not np.isfinite(row["Pe"])]
        for ax, key in ((axs[1, 0], "bias"), (axs[1, 1], "tau")):
            plot = ax.semilogx if key == "bias" else ax.loglog
            plot([row["Pe"] for row in fin], [row[key] for row in fin], styles[j],
                 color=f"C{j}", ms=6, lw=1.5, label=r["label"])
            bad = [row for row in fin if row["status"] != "ok"]
            if bad:
                ax.plot([row["Pe"] for row in bad], [row[key] for row in bad], "o", ms=12,
                        mfc="none", mec="C3",
                        label="fit flagged (status in the CSV)" if j == 0 else None)
            for row in det:
                ax.axhline(row[key], color=f"C{j}", ls=":", lw=1.2,
                           label=rf"{r['label'].split(' (')[0]}: Pe = $\infty$")
        ax = axs[1, 2]
        ax.semilogx([row["Pe"] for row in fin], [row["outside_fraction_last"] for row in fin],
                    styles[j], color=f"C{j}", ms=6, lw=1.5, label=r["label"])
    for ax, lab in ((axs[1, 0], "bias (plateau of $\\mathcal{I}$)"),
                    (axs[1, 1], r"$\tau$ (periods)"),
                    (axs[1, 2], f"fraction outside the band at n = {cfg['periods']}")):
        ax.set_xlabel(r"Péclet number Pe = $U\delta_0/D$ = $1/D$", fontsize=FS)
        ax.set_ylabel(lab, fontsize=FS)
        ax.legend(fontsize=FS - 3, frameon=False)
    axs[1, 2].set_ylim(0, 1)
    axs[1, 0].set_ylim(0, 1)
    fig.suptitle(f"Péclet sweep on the band $\\bar R$ = {RBAR:g} $\\pm$ {cfg['width']:g}, "
                 f"$\\epsilon$ = {EPS:g}, {cfg['N'] ** 2 * cfg['M'] ** 2} tracers, "
                 f"n = 0..{cfg['periods']}, diffusion in the layer "
                 f"(split-step Fickian, dt = {cfg['dt']:g}, seed {cfg['seed']})",
                 fontsize=FS + 1)
    return fig


def run(mode: str, out: Path, *, figures: Path | None = None) -> dict:
    """Compute the sweeps, write the numbers under `out` and the figure under `figures`."""
    cfg = _config(mode)
    res_dir, fig_dir, sfx = V.output_dirs(mode, out, figures)
    load = [os.getloadavg()]
    t0 = time.perf_counter()
    res = sweeps(cfg)
    load.append(os.getloadavg())
    wall = time.perf_counter() - t0
    rows = [dict(protocol=r["label"], **row) for r in res for row in r["rows"]]
    csv_path = res_dir / f"peclet_band{sfx}.csv"
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    json_path = V.write_json(res_dir / f"peclet_band{sfx}.json",
                             dict(config=cfg, eps=EPS, rbar=RBAR, sweeps=res, wall_s=wall,
                                  load_before_after=load))
    figs = plotting.save_figure(figure(res, cfg), fig_dir / f"peclet_band{sfx}")
    md = ["| protocol | Pe | tau | bias | status | outside the band at the end |",
          "|---|---|---|---|---|---|"]
    md += [f"| {r['protocol']} | {r['Pe']:g} | {r['tau']:.3g} | {r['bias']:.3g} | "
           f"{r['status']} | {r['outside_fraction_last']:.3f} |" for r in rows]
    return dict(name=NAME, title=TITLE, mode=mode, markdown="\n".join(md),
                figures=[str(p) for p in figs], results=[str(csv_path), str(json_path)],
                numbers=dict(config=cfg, wall_s=wall, load_before_after=load))


def main(argv=None) -> int:
    """`python validation/fig_peclet_band.py [--quick | --full] [--out DIR] [--figures DIR]`"""
    mode, out, figures = V.figure_args(__doc__, argv)
    res = run(mode, out, figures=figures)
    print(res["markdown"])
    print(f"total {res['numbers']['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
