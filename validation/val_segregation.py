"""Size segregation (`tumbler_ode.effects.segregation`): the 1-D steady state against the
logistic profile, its convergence in the cells, the tracer count and the step; the mirror
under exchange of the species; the dilute limit.

Checks:

- **Logistic profile.** A layer of uniform depth `H = eps = 0.15` (the centre column of the
  flowing layer, shear rate `1/eps^2`) with reflecting top and bottom, no variation along
  the flow (`segregation.column`: the tumbler scheme's drift-diffusion step, cell rule and
  fold, pure in `y`), a mixed start, run for `2 H^2/D` (about 28 e-folding times of the
  slowest mode at `P = 4`), the profile counted on 10 equal height bins over the second
  half. Against the bin averages of the logistic `c(n) = 1/(1 + exp(-P (n/H - n_0)))`,
  `P = S gdot H / D` the segregation Péclet number, `n_0` from the mean fraction. The
  statistical error is measured by a second seed (`|p_1 - p_2| / sqrt(2)`, largest over
  the bins). Criterion at every resolution with at least 4 depth cells: max error <=
  3 x the statistical error + 0.01 (the step's bias at `D dt/H^2 = 1e-3`, measured in the
  `dt` rows).
- **Mirror.** Fractions (0.3, 0.7) against (0.7, 0.3): the profile of species A mirrors,
  `c_A(n) = 1 - c_l'(H - n)`; criterion: within 3 statistical errors (+0.01).
- **Dilute limit.** The density of dilute large tracers against `exp(P n/H)`, normalised.

Usage: `python validation/val_segregation.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import harness as V  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import tumbler_ode  # noqa: E402,F401  (float64)
from tumbler_ode.effects import segregation as sg  # noqa: E402

NAME = "val_segregation"
TITLE = "Size segregation: the logistic steady state, its convergence, mirror, dilute limit"
EPS, D, P, BINS = 0.15, 0.01, 4.0, 10
H2 = EPS ** 2 / D

FULL = dict(cells=(2, 4, 8, 16), tracers=(1000, 4000, 16000), dts=(4e-3, 1e-3, 2.5e-4),
            base_cells=8, base_tracers=4000, base_dt=1e-3, steep=8.0, steep_cells=32)
QUICK = dict(cells=(2, 8), tracers=(1000, 4000), dts=(4e-3, 1e-3), base_cells=8,
             base_tracers=4000, base_dt=1e-3, steep=8.0, steep_cells=16)


def _profile(n, cells, dt, key, fractions=(0.5, 0.5), dilute=None, P_=P):
    # the slowest mode decays at (pi^2 + P^2/4) D/H^2: 2 H^2/D at P = 4, 0.5 H^2/D above
    t = 2 * H2 if P_ <= P else 0.5 * H2
    return sg.column(n, S=P_ * EPS * D, D=D, time=t, dt=dt * H2, fractions=fractions,
                     depth_cells=cells, bins=BINS, key=key, dilute=dilute)


def case(n, cells, dt, P_=P):
    """Max error of the profile against the logistic, and its statistical error."""
    a, b = _profile(n, cells, dt, 1, P_=P_), _profile(n, cells, dt, 2, P_=P_)
    ex = sg.logistic_profile(a.edges, 0.5, P_)
    err = float(np.max(np.abs(0.5 * (a.profile + b.profile) - ex)))
    # the mean of two independent runs: its sd is |a - b| / 2
    noise = float(np.max(np.abs(a.profile - b.profile)) / 2.0)
    # the total density (both species) against uniform: what the cells' resolution controls
    ra, rb = a.total / a.total.mean(), b.total / b.total.mean()
    rho = float(np.max(np.abs(0.5 * (ra + rb) - 1.0)))
    rho_noise = float(np.max(np.abs(ra - rb)) / 2.0)
    return dict(tracers=n, cells=cells, dt=dt, per_cell=n / cells, err=err, noise=noise, P=P_,
                rho=rho, rho_noise=rho_noise, rho_bound=(P_ / cells) ** 2 / 32,
                profile=(0.5 * (a.profile + b.profile)).tolist(), exact=ex.tolist())


def _fig(rows, out):
    """Six panels: the profiles against the logistic, the profile error against depth
    cells, tracers and time step (each beside its statistical error, in the same colour),
    and the total density against the cells' sawtooth estimate."""
    with plt.rc_context({"font.size": 13}):  # slide size, without changing other figures
        return _draw(rows, out)


def _draw(rows, out):
    fig, axs = plt.subplots(2, 3, figsize=(17, 9.5), constrained_layout=True)
    ax = axs.ravel()
    e = np.linspace(0, 1, BINS + 1)
    mid = 0.5 * (e[1:] + e[:-1])
    fine = np.linspace(0, 1, 201)
    colours = {4.0: "C0", 8.0: "C3"}
    for p_ in sorted({r["P"] for r in rows}):
        ax[0].plot(0.5 * (fine[1:] + fine[:-1]), sg.logistic_profile(fine, 0.5, p_), "-",
                   color=colours.get(p_, "k"), lw=1.5, label=f"logistic, Pe_s = {p_:g}")
    for r, m in ((r, m) for r in rows if r["kind"] == "cells" for m in ("o",)
                 if r["cells"] in (2, 8)):
        ax[0].plot(mid, r["profile"], m if r["cells"] == 8 else "s", mfc="none"
                   if r["cells"] == 2 else None, color=colours.get(r["P"], "k"), ms=8,
                   label=f"Pe_s = {r['P']:g}, {r['cells']} depth cells")
    for r in rows:
        if r["kind"] == "cells, steep" and r["cells"] == max(
                q["cells"] for q in rows if q["kind"] == "cells, steep"):
            ax[0].plot(mid, r["profile"], "o", color=colours.get(r["P"], "k"), ms=8,
                       label=f"Pe_s = {r['P']:g}, {r['cells']} depth cells")
    ax[0].set(xlabel="height above the layer's bottom n / H", ylabel="large fraction c_l",
              title="(a) steady profile, 4000 tracers")
    ax[0].legend(fontsize=10, loc="upper left")

    def err_panel(a, kind_rows, key, xlabel, title, guide=None):
        for lab, rr, col in kind_rows:
            xs = [r[key] for r in rr]
            a.loglog(xs, [r["err"] for r in rr], "o-", color=col, label=f"error, {lab}")
            a.loglog(xs, [r["noise"] for r in rr], "x--", color=col,
                     label=f"statistical error, {lab}")
        if guide is not None:
            xs, ys, glab = guide
            a.loglog(xs, ys, ":", color="0.4", label=glab)
        a.set(xlabel=xlabel, ylabel="max |c - logistic| over 10 bins", title=title)
        a.legend(fontsize=10)

    cells4 = [r for r in rows if r["kind"] == "cells"]
    cells8 = [r for r in rows if r["kind"] == "cells, steep"]
    err_panel(ax[1], [("Pe_s 4", cells4, "C0"), ("Pe_s 8", cells8, "C3")], "cells",
              "depth cells n_d", "(b) against depth cells (4000 tracers)")
    tr = [r for r in rows if r["kind"] == "tracers"]
    if tr:
        n0, e0 = tr[0]["tracers"], tr[0]["noise"]
        xs = [r["tracers"] for r in tr]
        err_panel(ax[2], [("Pe_s 4", tr, "C0")], "tracers", "tracers",
                  f"(c) against tracers ({tr[0]['cells']} depth cells)",
                  guide=(xs, [e0 * (n0 / x) ** 0.5 for x in xs], "N^(-1/2)"))
    dts = [r for r in rows if r["kind"] == "dt"]
    if dts:
        err_panel(ax[3], [("Pe_s 4", dts, "C0")], "dt", "time step D dt / H^2",
                  f"(d) against the time step ({dts[0]['cells']} cells, "
                  f"{dts[0]['tracers']} tracers)")
    for lab, rr, col in (("Pe_s 4", cells4, "C0"), ("Pe_s 8", cells8, "C3")):
        xs = [r["cells"] for r in rr]
        ax[4].loglog(xs, [r["rho"] for r in rr], "o-", color=col,
                     label=f"max |rho/mean - 1|, {lab}")
        ax[4].loglog(xs, [r["rho_noise"] for r in rr], "x--", color=col,
                     label=f"statistical, {lab}")
        ax[4].loglog(xs, [r["rho_bound"] for r in rr], ":", color=col,
                     label=f"(Pe_s/n_d)^2/32, {lab}")
    ax[4].set(xlabel="depth cells n_d", ylabel="max departure from uniform",
              title="(e) total density (both species)")
    ax[4].legend(fontsize=10)
    from matplotlib.ticker import NullFormatter

    for a, key in zip(ax[1:5], ("cells", "tracers", "dt", "cells"), strict=True):
        xs = sorted({r[key] for r in rows})
        a.set_xticks(xs, [f"{x:g}" for x in xs])  # the values run, without minor labels
        a.xaxis.set_minor_formatter(NullFormatter())
    for a in ax[:5]:
        a.grid(alpha=0.3, which="both")
    ax[5].axis("off")
    ax[5].text(0.02, 0.95, "\n".join([
        "1-D flowing layer, depth H = eps",
        f"eps = {EPS:g}, D = {D:g}, phi_l = 0.5",
        "Pe_s = S gdot H / D",
        "reflecting top and bottom",
        "mixed start, profile over the",
        "second half of 2 H^2 / D",
        "two seeds: mean compared,",
        "half their difference = statistical error"]), va="top", fontsize=13)
    fig.suptitle(f"Size segregation, 1-D steady state: eps = {EPS:g}, D = {D:g}, "
                 "phi_l = 0.5, Pe_s = 4 and 8", fontsize=16)
    return [V.save_png(fig, out, "segregation_profile.png")]


def run(mode: str, out) -> dict:
    t0 = time.perf_counter()
    cfg = FULL if mode == "full" else QUICK
    out = Path(out)
    rows = []
    for c in cfg["cells"]:
        rows.append({**case(cfg["base_tracers"], c, cfg["base_dt"]), "kind": "cells"})
    for n in cfg["tracers"]:
        rows.append({**case(n, cfg["base_cells"], cfg["base_dt"]), "kind": "tracers"})
    for dt in cfg["dts"]:
        rows.append({**case(cfg["base_tracers"], cfg["base_cells"], dt), "kind": "dt"})
    # a steep profile (width H/8): the cells' resolution matters (the step is shortened
    # so that the drift per step stays the same fraction of the profile's width)
    for c in cfg["cells"] + (cfg["steep_cells"],):
        rows.append({**case(cfg["base_tracers"], c, cfg["base_dt"] * (P / cfg["steep"]) ** 2,
                            cfg["steep"]), "kind": "cells, steep"})
    checks, reg = [], {}
    for r in rows:
        if r["cells"] >= 4 * r["P"] / P:
            checks.append(V.check(f"logistic profile: Pe_s = {r['P']:g}, {r['tracers']} "
                                  f"tracers, {r['cells']} depth cells, D dt/H^2 = "
                                  f"{r['dt']:g}",
                                  r["err"] <= 3 * r["noise"] + 0.01, r["err"],
                                  f"<= 3 x statistical error ({r['noise']:.3g}) + 0.01"))
        if r["cells"] >= 2 * r["P"]:
            checks.append(V.check(f"total density uniform: Pe_s = {r['P']:g}, {r['cells']} "
                                  f"depth cells, {r['tracers']} tracers", r["rho"] <= 3 *
                                  r["rho_noise"] + r["rho_bound"], r["rho"],
                                  f"<= 3 x statistical ({r['rho_noise']:.3g}) + "
                                  "(Pe_s/n_d)^2/32"))
        reg[f"profile|{r['P']:g}|{r['tracers']}|{r['cells']}|{r['dt']:g}"] = V.regression(
            r["err"], "upper", 3.0, 0.02)
    a = _profile(cfg["base_tracers"], 8, cfg["base_dt"], 3, fractions=(0.3, 0.7))
    b = _profile(cfg["base_tracers"], 8, cfg["base_dt"], 4, fractions=(0.7, 0.3))
    mirror = float(np.max(np.abs(a.profile - (1.0 - b.profile[::-1]))))
    noise = max(r["noise"] for r in rows if r["tracers"] == cfg["base_tracers"])
    checks.append(V.check("exchanging the species mirrors the profile (0.3/0.7 vs 0.7/0.3)",
                          mirror <= 3 * noise + 0.01, mirror, "<= 3 x statistical + 0.01"))
    d = _profile(cfg["base_tracers"], 8, cfg["base_dt"], 5, dilute="large")
    dil = float(np.max(np.abs(d.total / d.total.mean() - sg.exponential_profile(d.edges, P))))
    checks.append(V.check("dilute limit: density against exp(P n / H)", dil <= 0.08, dil,
                          "<= 0.08 (relative)"))
    reg["mirror"] = V.regression(mirror, "upper", 3.0, 0.02)
    figs = _fig(rows, out)
    md = [f"1-D layer of depth H = eps = {EPS:g}, D = {D:g}, Pe_s = S gdot H / D = {P:g}, "
          "phi_l = 0.5, mixed start, time 2 H^2/D, profile on 10 height bins over the second "
          "half; two seeds (their mean is compared, their difference gives the statistical "
          "error). Columns: tracers, depth cells of the concentration, tracers per cell, "
          "step D dt / H^2, max error against the logistic, statistical error.", "",
          V.md_table(["varied", "Pe_s", "tracers", "depth cells", "per cell", "D dt/H^2",
                      "max |c - logistic|", "statistical", "max |rho/mean - 1|",
                      "statistical", "(Pe_s/n_d)^2/32"],
                     [(r["kind"], f"{r['P']:g}", r["tracers"], r["cells"],
                       f"{r['per_cell']:.0f}",
                       f"{r['dt']:g}", f"{r['err']:.4f}", f"{r['noise']:.4f}",
                       f"{r['rho']:.4f}", f"{r['rho_noise']:.4f}", f"{r['rho_bound']:.4f}")
                      for r in rows]), "",
          "The profile c = rho_l / rho is the logistic whatever the cells: in a cell the drift "
          "uses the cell's mean fraction, so rho_l and rho_s are exponentials of rates "
          "(w/D)(1 - c_cell) and -(w/D) c_cell, whose ratio is a logistic of rate w/D exactly. "
          "What the cells control is the total density rho, uniform in the continuum; its "
          "departure is the sawtooth estimated in docs/MODEL.md.", "",
          f"Mirror: max |c_A - (1 - c_l'(H - n))| = {mirror:.4f}; dilute limit: max relative "
          f"density error {dil:.4f}."]
    return V.section(NAME, TITLE, mode, md, figures=[Path(f).name for f in figs],
                     checks=checks, regression=reg,
                     numbers=dict(rows=rows, mirror=mirror, dilute=dil,
                                  wall_s=time.perf_counter() - t0))


def main(argv=None) -> int:
    """`python validation/val_segregation.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
