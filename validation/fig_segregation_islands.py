"""The field's finding on segregation and islands, measured: the large-grain fraction inside
the non-mixing islands against outside, over time, with and without segregation.

Protocols (eps = 0.15): (90, 90) deg, whose islands the package's orbit tools locate, and a
control protocol (default (57, 57) deg) for which they locate none or almost none.

- **Islands** (`analysis.periodic_orbits`): on shells `Rbar` in `SHELLS`, the elliptic
  orbits of period <= 2 (`periodic_orbits`), and around each the connected regular region
  of the FTLE field (`ftle.ftle_field`, `islands.orbit_islands`: FTLE below `2 log(n)/n` after `n`
  periods). A tracer with `|q|` within half a shell spacing of a shell, below that shell's
  cap, is classified by the FTLE cell of its radial projection onto the shell; tracers in a
  cap or far from every shell are left out. The control protocol is classified with the
  (90, 90) deg island region (the same places in space), so that a difference there would
  come from geometry (e.g. radial segregation), not from islands.
- **Runs** (`effects.segregation`): tracers uniform in the half ball, a 50/50 mixture with
  the species at random, diffusion `D` in the layer (the split scheme), segregation
  Péclet numbers `Pe_s = S / (eps D)` in `PE_S` (0: no segregation, the same diffusion);
  `c_l` inside and outside the islands after every period, overall and per shell (the
  difference inside - outside averaged over the shells with tracers on both sides: a
  radial segregation pattern alone gives 0 there).

Usage: `python validation/fig_segregation_islands.py [--quick | --full] [--out DIR]`;
writes `OUT/segregation_islands.json` and `OUT/segregation_islands.png`.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import harness as V  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import tumbler_ode  # noqa: E402,F401  (float64)
from tumbler_ode import Protocol  # noqa: E402
from tumbler_ode.analysis import ftle  # noqa: E402
from tumbler_ode.analysis import islands as il  # noqa: E402
from tumbler_ode.analysis import periodic_orbits as po  # noqa: E402
from tumbler_ode.core import model, shells  # noqa: E402
from tumbler_ode.effects import segregation as sg  # noqa: E402

EPS = 0.15
SHELLS = (0.3, 0.45, 0.6, 0.75, 0.9)
FULL = dict(tracers=16384, periods=30, D=1e-3, pe_s=(0.0, 3.0, 12.0), control=(57.0, 57.0),
            ftle_periods=40, ftle_n=32, seeds=16, max_period=2, dt=0.05, cells=(6, 4))
QUICK = dict(tracers=8192, periods=4, D=1e-3, pe_s=(0.0, 12.0), control=(57.0, 57.0),
             ftle_periods=20, ftle_n=16, seeds=8, max_period=1, dt=0.05, cells=(6, 4))


def islands(pr: Protocol, a) -> list[dict]:
    """Per shell: its FTLE field, the elliptic orbits and the union of their islands."""
    out = []
    for rb in SHELLS:
        f = ftle.ftle_field(rb, pr, a.ftle_periods, a.ftle_n, a.ftle_n)
        orbs = [o for o in po.periodic_orbits(rb, pr, a.max_period, seeds=a.seeds)
                if o.kind == "elliptic"]
        mask = np.zeros(f.ftle.shape, bool)
        for _, m in il.orbit_islands(f, orbs, pr):
            mask |= m
        out.append(dict(rbar=rb, field=f, mask=mask, orbits=len(orbs),
                        area_fraction=float(mask.mean())))
    return out


def classify(q, isl) -> tuple[np.ndarray, np.ndarray]:
    """`(shell index or -1, inside an island)` per tracer."""
    q = np.asarray(q).reshape(-1, 3)
    R = np.linalg.norm(q, axis=1)
    rs = np.array([s["rbar"] for s in isl])
    half = 0.5 * (rs[1] - rs[0])
    k = np.argmin(np.abs(R[:, None] - rs[None, :]), axis=1)
    ok = np.abs(R - rs[k]) <= half
    inside = np.zeros(len(q), bool)
    for i, s in enumerate(isl):
        sel = ok & (k == i)
        p = q[sel] * (s["rbar"] / R[sel])[:, None]
        yc = float(shells.y_c(s["rbar"], EPS))
        below = p[:, 1] < yc
        f = s["field"]
        n = f.ftle.shape[1]
        dy, dphi = f.y[1] - f.y[0], f.phi[1] - f.phi[0]
        j = np.clip(np.floor((np.arctan2(p[:, 0], p[:, 2]) + np.pi) / dphi).astype(int), 0,
                    n - 1)
        ii = np.clip(np.floor((p[:, 1] - f.y[0] + 0.5 * dy) / dy).astype(int), 0,
                     f.ftle.shape[0] - 1)
        idx = np.flatnonzero(sel)
        ok[idx[~below]] = False
        inside[idx] = below & s["mask"][ii, j]
    return np.where(ok, k, -1), inside


def fractions_in_out(traj, species, isl) -> dict:
    """`c_l` inside / outside the islands per period, and the per-shell difference."""
    big = species == sg.LARGE
    c_in, c_out, d_shell, n_in, n_out = [], [], [], [], []
    for q in traj:
        k, ins = classify(q, isl)
        cl = k >= 0
        c_in.append(float(big[cl & ins].mean()) if np.any(cl & ins) else float("nan"))
        c_out.append(float(big[cl & ~ins].mean()) if np.any(cl & ~ins) else float("nan"))
        n_in.append(int(np.sum(cl & ins)))
        n_out.append(int(np.sum(cl & ~ins)))
        diffs, w = [], []
        for i in range(len(isl)):
            a, b = (k == i) & ins, (k == i) & ~ins
            if a.sum() >= 20 and b.sum() >= 20:
                diffs.append(big[a].mean() - big[b].mean())
                w.append(min(a.sum(), b.sum()))
        d_shell.append(float(np.average(diffs, weights=w)) if diffs else float("nan"))
    return dict(c_in=c_in, c_out=c_out, diff_per_shell=d_shell, n_in=n_in, n_out=n_out)


def _fig(res, a, out):
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.8), constrained_layout=True, sharey=True)
    for axi, (name, r) in zip(ax, res["protocols"].items(), strict=True):
        for pe, c in r["runs"].items():
            n = np.arange(len(c["c_in"]))
            line, = axi.plot(n, c["c_in"], "o-", ms=3, label=f"Pe_s = {pe}: inside islands")
            axi.plot(n, c["c_out"], "--", color=line.get_color(),
                     label=f"Pe_s = {pe}: outside")
        axi.axhline(0.5, color="gray", lw=0.8)
        axi.set_title(f"{name} deg, eps = {EPS:g}, Pe = 1/D = {1 / a.D:g}"
                      + (" (islands of (90, 90))" if name != "(90, 90)" else ""))
        axi.set_xlabel("period n")
        axi.grid(alpha=0.3)
        axi.legend(fontsize=8)
    ax[0].set_ylabel("large-grain fraction c_l")
    fig.suptitle(f"Large grains inside vs outside the non-mixing islands, 50/50 mixture, "
                 f"{a.tracers} tracers")
    return V.save_png(fig, out, "segregation_islands.png")


def run(mode: str, out, figures=None, **options) -> dict:
    a = V.settings(mode, FULL, QUICK, options)
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    out = Path(out)
    figures = Path(figures) if figures is not None else out
    p90 = Protocol.symmetric_deg(EPS, 90.0, 90.0)
    pc = Protocol.symmetric_deg(EPS, *a.control)
    isl = islands(p90, a)
    isl_c = islands(pc, a)
    for name, ii in (("(90, 90)", isl), (str(tuple(a.control)), isl_c)):
        print(f"{name}: elliptic orbits (period <= {a.max_period}) per shell "
              f"{[s['orbits'] for s in ii]}, island area fractions "
              f"{[round(s['area_fraction'], 3) for s in ii]}", flush=True)
    pts = model.random_points(a.tracers, 7)
    res: dict = dict(settings=dict(a.__dict__) if hasattr(a, "__dict__") else dict(a),
                     islands={"(90, 90)": [dict(rbar=s["rbar"], elliptic_orbits=s["orbits"],
                                                area_fraction=s["area_fraction"])
                                           for s in isl],
                              str(tuple(a.control)): [
                                  dict(rbar=s["rbar"], elliptic_orbits=s["orbits"],
                                       area_fraction=s["area_fraction"]) for s in isl_c]},
                     protocols={})
    for name, pr in (("(90, 90)", p90), (str(tuple(a.control)), pc)):
        runs = {}
        for pe in V.sweep(a.pe_s, f"fig_segregation_islands: {name}, Pe_s", unit="value"):
            r = sg.trajectory(pts, pr, a.periods, S=pe * EPS * a.D, D=a.D, cells=a.cells,
                              dt=a.dt, key=3)
            c = fractions_in_out(r.points, r.species, isl)
            c["index"] = [sg.segregation_index(q, r.species)[0] for q in r.points]
            runs[f"{pe:g}"] = c
            print(f"{name} Pe_s {pe:g}: c_l inside {c['c_in'][-1]:.3f} outside "
                  f"{c['c_out'][-1]:.3f}, per-shell difference {c['diff_per_shell'][-1]:+.3f}"
                  f" (n = {a.periods})", flush=True)
        res["protocols"][name] = dict(runs=runs)
    res.update(load_before=load0, load_after=os.getloadavg(),
               wall_s=time.perf_counter() - t0)
    out.mkdir(parents=True, exist_ok=True)
    figures.mkdir(parents=True, exist_ok=True)
    V.write_json(out / "segregation_islands.json", res)
    res["figure"] = _fig(res, a, figures)
    V.write_json(out / "segregation_islands.json", res)
    return res


def main(argv=None) -> int:
    """`python validation/fig_segregation_islands.py [--quick | --full] [--out DIR]`"""
    return V.settings_main(__doc__, FULL, run, argv)


if __name__ == "__main__":
    sys.exit(main())
