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
    fig, ax = plt.subplots(1, 3, figsize=(17, 4.8), constrained_layout=True)
    e = np.linspace(0, 1, BINS + 1)
    mid = 0.5 * (e[1:] + e[:-1])
    fine = np.linspace(0, 1, 201)
    for p_ in sorted({r["P"] for r in rows}):
        ax[0].plot(0.5 * (fine[1:] + fine[:-1]), sg.logistic_profile(fine, 0.5, p_), "k-",
                   lw=1, label=f"logistic, Pe_s = {p_:g} (exact)")
    for r in rows:
        if r["kind"].startswith("cells") and r["cells"] in (2, 8):
            ax[0].plot(mid, r["profile"], "o", label=f"Pe_s = {r['P']:g}, {r['cells']} depth "
                       f"cells, {r['tracers']} tracers")
    ax[0].set_xlabel("height above the layer's bottom n / H")
    ax[0].set_ylabel("large fraction c_l")
    ax[0].legend(fontsize=9)
    for kind, key, lab in (("cells", "cells", "depth cells"), ("tracers", "tracers",
                                                               "tracers"),
                           ("cells, steep", "cells", "depth cells, Pe_s 8")):
        rr = [r for r in rows if r["kind"] == kind]
        ax[1].loglog([r[key] for r in rr], [r["err"] for r in rr], "o-",
                     label=f"max error vs {lab}")
        ax[1].loglog([r[key] for r in rr], [r["noise"] for r in rr], "x--",
                     label=f"statistical error vs {lab}")
    ax[1].set_xlabel("depth cells / tracers")
    ax[1].set_ylabel("max |c - logistic| over 10 bins")
    ax[1].legend(fontsize=9)
    for kind, lab in (("cells", "Pe_s 4"), ("cells, steep", "Pe_s 8")):
        rr = [r for r in rows if r["kind"] == kind]
        line, = ax[2].loglog([r["cells"] for r in rr], [r["rho"] for r in rr], "o-",
                             label=f"max |rho/mean - 1|, {lab}")
        ax[2].loglog([r["cells"] for r in rr], [r["rho_noise"] for r in rr], "x--",
                     color=line.get_color(), label=f"statistical, {lab}")
        ax[2].loglog([r["cells"] for r in rr], [r["rho_bound"] for r in rr], ":",
                     color=line.get_color(), label=f"(Pe_s/n_d)^2/32, {lab}")
    ax[2].set_xlabel("depth cells n_d")
    ax[2].set_ylabel("total density: max departure from uniform")
    ax[2].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(f"1-D segregation steady state, eps = {EPS:g}, D = {D:g}, "
                 "phi_l = 0.5, reflecting top and bottom")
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
