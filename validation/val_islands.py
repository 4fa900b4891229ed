"""Islands you can believe: regular fraction per horizon, one island per elliptic orbit,
the barrier status, each checked against Poincare sections (`tumbler_ode.analysis.islands`).

Cases (symmetric protocols):

1. **(10, 10) deg, Rbar 0.9, eps 0.1** (small angles): every FTLE is low at 200 periods;
   at 400 the regular fraction is about 0.91 and the chaotic set is two seas that the
   regular curves between them keep apart. Expected: status `barrier`, the regular
   fraction not converged between 200 and 400 periods, and the Poincare iterates of seeds
   in one sea never in the other.
2. **(90, 90) deg, Rbar 0.7, eps 0.1** (the worked example): two elliptic period-2 orbits.
   Expected: two separate islands (disjoint masks) whose Poincare iterates stay in their
   own island.
3. **The paper's island cases**: Fig. 4(a) (180, 180) deg, Rbar 0.62, eps 0.15 (period-1
   islands) and Fig. 6(a) (85, 85) deg, Rbar 0.4, eps 0.05 (period-2 islands). Expected:
   status `islands`, every elliptic orbit of period <= 2 with an island of at least 0.02
   of the bulk zone (the threshold of docs/PAPER.md's "islands exist"), confirmed by its
   Poincare iterates.

Usage: `python validation/val_islands.py [--quick | --full] [--out DIR]` (quick: 64 x 32
grid, horizons 100, 200, 400; full: 120 x 60, horizons 100, 200, 400, 800). It writes
`val_islands.json` (section), `regression/val_islands.json` and `islands.png` under `--out`,
and compares the regression numbers with the committed ones of the same mode
(`validation/regression/val_islands.json`: quick).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import harness as V
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode import Protocol
from tumbler_ode.analysis import islands as il
from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.core import exact, shells

NAME = "val_islands"
TITLE = "Islands you can believe: horizons, one island per orbit, barriers"

#: (label, theta_z deg, theta_x deg, Rbar, eps, expected status)
CASES = (
    ("small angles", 10.0, 10.0, 0.9, 0.1, "barrier"),
    ("worked example", 90.0, 90.0, 0.7, 0.1, "islands"),
    ("Fig. 4(a)", 180.0, 180.0, 0.62, 0.15, "islands"),
    ("Fig. 6(a)", 85.0, 85.0, 0.4, 0.05, "islands"),
)
#: Poincare periods of the seeds that check islands and seas.
POINCARE = 1000
#: Seeds per island / per sea in the Poincare checks.
SEEDS = 6
#: An island's iterates in its own mask (grown by one cell), at least; in another's, at most.
OWN_MIN, OTHER_MAX = 0.95, 0.03
#: The smallest island that counts as "islands exist" (docs/PAPER.md).
ISLAND_MIN = 0.02


def _config(mode):
    if mode == "quick":
        return dict(n_phi=64, n_y=32, horizons=(100, 200, 400), seeds=24)
    return dict(n_phi=120, n_y=60, horizons=(100, 200, 400, 800), seeds=32)


def _grow(mask):
    from scipy import ndimage

    pad = np.concatenate([mask[:, -1:], mask, mask[:, :1]], axis=1)
    return ndimage.binary_dilation(pad, np.ones((3, 3), bool))[:, 1:-1]


def _cell_index(p, rbar, eps, shape):
    """Row, column of bulk-zone points on the grid of `shape` (others dropped)."""
    n_y, n_phi = shape
    yc = float(shells.y_c(rbar, eps))
    p = p.reshape(-1, 3)
    p = p[p[:, 1] <= yc]
    j = np.clip(((np.arctan2(p[:, 0], p[:, 2]) + np.pi) / (2 * np.pi) * n_phi).astype(int),
                0, n_phi - 1)
    i = np.clip(((p[:, 1] + rbar) / (yc + rbar) * n_y).astype(int), 0, n_y - 1)
    return i, j, p


def _seeds(field, mask, n, seed):
    idx = np.flatnonzero(mask.ravel())
    if not len(idx):
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    return field.points.reshape(-1, 3)[rng.choice(idx, size=min(n, len(idx)), replace=False)]


def _poincare(seeds, protocol):
    if not len(seeds):
        return np.zeros((POINCARE + 1, 0, 3))
    return np.asarray(exact.trajectory(seeds, protocol, POINCARE))


def _in(iterates, mask, rbar, eps):
    i, j, _ = _cell_index(iterates, rbar, eps, mask.shape)
    return float(_grow(mask)[i, j].mean()) if len(i) else float("nan")


def run_case(label, tz, tx, rbar, eps, expect, cfg):
    p = Protocol.symmetric_deg(eps, tz, tx)
    t0 = time.perf_counter()
    orbits = po.periodic_orbits(rbar, p, 2, seeds=cfg["seeds"])
    t1 = time.perf_counter()
    r = il.islands(rbar, p, cfg["horizons"], orbits=orbits, n_phi=cfg["n_phi"],
                   n_y=cfg["n_y"])
    t2 = time.perf_counter()
    f = r.fields[-1]
    masks = [i.mask for i in r.islands]
    # Poincare: seeds in each island; in each large sea
    isl_pc = []
    for k, m in enumerate(masks):
        it = _poincare(_seeds(f, m, SEEDS, k + 1), p)
        others = [o for j, o in enumerate(masks) if j != k]
        other = np.logical_or.reduce(others) if others else np.zeros_like(m)
        # an island inside another orbit's (nested) is not a visit of a foreign island
        other &= ~m
        isl_pc.append(dict(own=_in(it, m, rbar, eps),
                           seeds=[_in(it[:, j], m, rbar, eps) for j in range(it.shape[1])],
                           other=_in(it, other & ~_grow(m), rbar, eps) if other.any() else 0.0,
                           iterates=it))
    sea_pc = []
    for s in range(1, len(r.seas) + 1):
        m = r.sea_labels == s
        it = _poincare(_seeds(f, m, SEEDS, 100 + s), p)
        others = (r.sea_labels > 0) & (r.sea_labels <= len(r.seas)) & ~m
        sea_pc.append(dict(other=_in(it, others & ~_grow(m), rbar, eps)
                           if others.any() else 0.0, iterates=it))
    t3 = time.perf_counter()
    return dict(label=label, tz=tz, tx=tx, rbar=rbar, eps=eps, expect=expect, report=r,
                orbits=orbits, isl_pc=isl_pc, sea_pc=sea_pc,
                time=dict(orbits=t1 - t0, islands=t2 - t1, poincare=t3 - t2))


def _checks(c):
    r, lab = c["report"], c["label"]
    name = f"{lab} ({c['tz']:g}, {c['tx']:g}) deg, Rbar {c['rbar']:g}, eps {c['eps']:g}"
    out = [V.check(f"{name}: status {r.status}", r.status == c["expect"], r.status,
                   f"status {c['expect']!r}")]
    h = r.horizons
    out.append(V.check(
        f"{name}: convergence {r.convergence} (regular fraction "
        + ", ".join(f"{v:.3f}" for v in r.regular) + f" at {h} periods)",
        r.convergence == ("converged" if abs(r.change) <= r.tol else "not_converged"),
        r.change, f"status 'converged' exactly when |f({h[-1]}) - f({h[-2]})| <= {r.tol:g}"))
    if c["expect"] == "barrier":
        out.append(V.check(f"{name}: regular fraction at 400 periods near the issue's 0.91",
                           0.85 <= r.regular[h.index(400)] <= 0.97, r.regular[h.index(400)],
                           "0.85 <= f(400) <= 0.97"))
        out.append(V.check(f"{name}: not converged between 200 and 400 periods "
                           "(every FTLE low at 200)",
                           r.regular[h.index(200)] - r.regular[h.index(400)] > r.tol,
                           r.regular[h.index(200)] - r.regular[h.index(400)],
                           f"f(200) - f(400) > {r.tol:g}"))
        worst = max([s["other"] for s in c["sea_pc"]], default=1.0)
        out.append(V.check(f"{name}: Poincare: seeds of each sea never reach another sea "
                           f"({len(c['sea_pc'])} seas, {POINCARE} periods)",
                           len(c["sea_pc"]) >= 2 and worst <= 0.01, worst,
                           ">= 2 seas; iterates in another sea <= 0.01"))
        return out
    ell = r.islands
    out.append(V.check(f"{name}: every elliptic orbit has an island >= {ISLAND_MIN:g} "
                       f"({len(ell)} orbits)", len(ell) > 0 and all(
                           i.status == "island" and i.area >= ISLAND_MIN for i in ell),
                       min([i.area for i in ell], default=0.0),
                       f"status 'island' and area >= {ISLAND_MIN:g} for each"))
    # a converged island keeps every seed; one whose area is still falling holds sticky
    # cells that leave later (that is what not_converged says), so there the median seed
    # must stay and the leaking seeds are reported
    held, leak = [], 0
    for i, x in zip(ell, c["isl_pc"], strict=True):
        s = np.asarray(x["seeds"])
        leak += int(np.sum(s < OWN_MIN))
        held.append(float(s.min() if i.convergence == "converged" else np.median(s)))
    own = min(held, default=0.0)
    other = max([x["other"] for x in c["isl_pc"]], default=1.0)
    out.append(V.check(f"{name}: Poincare: seeds in each island stay in it ({leak} of "
                       f"{sum(len(x['seeds']) for x in c['isl_pc'])} seeds leave)",
                       own >= OWN_MIN and other <= OTHER_MAX, own,
                       f"each seed's iterates in its island (grown 1 cell) >= {OWN_MIN:g} "
                       "(converged island: every seed; not converged: the median seed), "
                       f"in another's <= {OTHER_MAX:g} (worst {other:.3f})"))
    if lab == "worked example":
        sep = len(ell) == 2 and not (ell[0].mask & ell[1].mask).any()
        out.append(V.check(f"{name}: two orbits, two disjoint islands", sep,
                           int((ell[0].mask & ell[1].mask).sum()) if len(ell) == 2 else -1,
                           "2 elliptic orbits, no shared cell"))
    return out


def _regression(c):
    r, lab = c["report"], c["label"]
    reg = {f"{lab}|status": V.regression(r.status, "equal"),
           f"{lab}|convergence": V.regression(r.convergence, "equal"),
           f"{lab}|n_seas": V.regression(len(r.seas), "equal"),
           f"{lab}|n_islands": V.regression(len(r.islands), "equal")}
    for h, f in zip(r.horizons, r.regular, strict=True):
        reg[f"{lab}|regular at {h}"] = V.regression(f, "abs", 0.02)
    for k, i in enumerate(r.islands):
        reg[f"{lab}|island {k} (period {i.orbit.period}) area"] = V.regression(
            i.area, "abs", 0.02)
    return reg


# --------------------------------------------------------------------------------------
# Figure
# --------------------------------------------------------------------------------------

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def fig_islands(cases, out: Path) -> str:
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D

    with V.talk_style():
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(len(cases), 3, figsize=(20, 5.2 * len(cases)),
                                 gridspec_kw=dict(width_ratios=(1.25, 1.25, 0.8)))
        for row, c in zip(axes, cases, strict=True):
            r = c["report"]
            f = r.fields[-1]
            yc = float(shells.y_c(c["rbar"], c["eps"]))
            ext = (-180, 180, -c["rbar"], yc)
            head = (f"{c['label']}: ({c['tz']:g}°, {c['tx']:g}°), Rbar {c['rbar']:g}, "
                    f"eps {c['eps']:g}")
            ax = row[0]
            im = ax.imshow(np.log10(np.maximum(f.ftle, 1e-4)), origin="lower", extent=ext,
                           aspect="auto", cmap="Greys", vmin=-3, vmax=0)
            fig.colorbar(im, ax=ax, label=f"log10 FTLE ({r.horizons[-1]} periods)")
            handles = []
            for s in range(1, len(r.seas) + 1):
                col = ("gold", "tab:cyan", "tab:pink", "tab:olive")[(s - 1) % 4]
                ax.imshow(np.where(r.sea_labels == s, 1.0, np.nan), origin="lower",
                          extent=ext, aspect="auto", cmap=ListedColormap([col]), alpha=0.45)
                handles.append(Line2D([], [], color=col, lw=8, alpha=0.6,
                                      label=f"sea {s}: {r.seas[s - 1]:.3f}"))
            for k, i in enumerate(r.islands):
                col = COLORS[k % len(COLORS)]
                ax.contour(np.degrees(f.phi), f.y, i.mask.astype(float), [0.5], colors=col,
                           linewidths=2.2)
                q = np.asarray(i.orbit.points)
                ax.plot(np.degrees(np.arctan2(q[:, 0], q[:, 2])), np.minimum(q[:, 1], yc),
                        "*", ms=16, color=col, mec="k",
                        ls="none")
                handles.append(Line2D([], [], color=col, marker="*", ms=14, mec="k", lw=2.2,
                                      label=f"orbit {k} (period {i.orbit.period}): "
                                            f"{i.area:.3f}, {i.status}"))
            ax.set_title(f"{head}\nstatus {r.status}; regular {r.regular[-1]:.3f} "
                         f"({r.convergence}); areas in the legend")
            ax.set_xlabel("longitude phi (deg)")
            ax.set_ylabel("height y")
            ax.legend(handles=handles, loc="lower left", fontsize=10, framealpha=0.85)
            ax = row[1]
            for s in c["sea_pc"]:
                _, _, pts = _cell_index(s["iterates"], c["rbar"], c["eps"], f.ftle.shape)
                ax.plot(np.degrees(np.arctan2(pts[:, 0], pts[:, 2])), pts[:, 1], ".",
                        ms=1.0, color="0.45")
            for k, x in enumerate(c["isl_pc"]):
                _, _, pts = _cell_index(x["iterates"], c["rbar"], c["eps"], f.ftle.shape)
                ax.plot(np.degrees(np.arctan2(pts[:, 0], pts[:, 2])), pts[:, 1], ".", ms=1.2,
                        color=COLORS[k % len(COLORS)])
            ax.set_xlim(-180, 180)
            ax.set_ylim(-c["rbar"], yc)
            ax.set_title(f"Poincare section: {SEEDS} seeds per island and sea, "
                         f"{POINCARE} periods")
            ax.set_xlabel("longitude phi (deg)")
            ax.set_ylabel("height y")
            ax.legend(handles=[Line2D([], [], color="0.55", marker="o", ls="none",
                                      label="seeds in the seas")]
                      + [Line2D([], [], color=COLORS[k % len(COLORS)], marker="o", ls="none",
                                label=f"seeds in island {k}")
                         for k in range(len(c["isl_pc"]))], loc="lower left", fontsize=10,
                      framealpha=0.85)
            ax = row[2]
            ax.plot(r.horizons, r.regular, "ko-", label="regular fraction")
            for k, i in enumerate(r.islands):
                ax.plot(r.horizons, i.areas, "o--", color=COLORS[k % len(COLORS)],
                        label=f"island {k}")
            ax.set_xscale("log")
            ax.set_xticks(r.horizons, [str(h) for h in r.horizons])
            ax.set_ylim(0, 1.05)
            ax.set_xlabel("FTLE horizon (periods)")
            ax.set_ylabel("fraction of the bulk zone")
            ax.set_title(f"threshold 2 ln n / n: {r.convergence}")
            ax.legend(fontsize=10)
        fig.suptitle("Islands per elliptic orbit (winding of P^k iterates), seas joined by "
                     "transport, barrier when the seas do not exchange")
        # 110 dpi: 2200 px wide, sharp on a slide, a few MB less than the report's 300
        fig.savefig(Path(out) / "islands.png", dpi=110)
        plt.close(fig)
        return "islands.png"


# --------------------------------------------------------------------------------------
# Contract
# --------------------------------------------------------------------------------------


def run(mode, out):
    out = Path(out)
    cfg = _config(V.check_mode(mode))
    t0 = time.perf_counter()
    load = os.getloadavg()
    cases = [run_case(*c, cfg) for c in V.sweep(CASES, "val_islands: cases")]
    figures = [fig_islands(cases, out)]
    checks, reg, rows, numbers = [], {}, [], {}
    for c in cases:
        checks += _checks(c)
        reg.update(_regression(c))
        r = c["report"]
        rows.append([f"{c['label']} ({c['tz']:g}, {c['tx']:g}), Rbar {c['rbar']:g}, "
                     f"eps {c['eps']:g}", r.status, ", ".join(f"{v:.3f}" for v in r.regular),
                     r.convergence, ", ".join(f"{s:.3f}" for s in r.seas),
                     "; ".join(f"{k}: period {i.orbit.period}, {i.area:.3f} ({i.status}, "
                               f"{i.convergence}"
                               + (f", shared with {list(i.shared)}" if i.shared else "") + ")"
                               for k, i in enumerate(r.islands)) or "none"])
        numbers[c["label"]] = dict(r.to_dict(), time_s=c["time"],
                                   poincare_islands=[dict(own=x["own"], other=x["other"])
                                                     for x in c["isl_pc"]],
                                   poincare_seas=[x["other"] for x in c["sea_pc"]])
    wall = time.perf_counter() - t0
    md = [f"Grid {cfg['n_phi']} x {cfg['n_y']} (equal area), horizons {cfg['horizons']} "
          f"periods, threshold 2 ln n / n, orbits of period <= 2 "
          f"(`periodic_orbits.periodic_orbits`, {cfg['seeds']} seeds); {wall:.0f} s at load "
          f"{load[0]:.1f}.", "",
          V.md_table(["case", "status", f"regular fraction at {cfg['horizons']}",
                      "convergence", "large seas", "islands (area, status, convergence)"],
                     rows), "", f"Figure: {figures[0]}."]
    numbers["load"], numbers["wall_s"] = load, wall
    return V.section(NAME, TITLE, mode, md, figures=figures, checks=checks, regression=reg,
                     numbers=numbers)


def main(argv=None) -> int:
    """`python validation/val_islands.py [--quick | --full] [--out DIR]`."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_const", const="quick", dest="mode")
    g.add_argument("--full", action="store_const", const="full", dest="mode")
    ap.add_argument("--out", default=f"validation_out/{NAME}")
    a = ap.parse_args(argv)
    res = V.run_script(NAME, a.mode or "quick", a.out)
    Path(a.out, f"{NAME}.json").write_text(json.dumps(res, indent=1) + "\n")
    print(res["markdown"])
    bad = [c["name"] for c in res["checks"] if V.failed(c)]
    for c in res["checks"]:
        print("PASS" if c["passed"] else "FAIL", c["name"], "|", c["criterion"], "|",
              c["value"])
    ref = V.committed("regression") / f"{NAME}.json"
    if ref.exists() and json.loads(ref.read_text())["mode"] == res["mode"]:
        drift = V.compare_regression(res["regression"],
                                     json.loads(ref.read_text())["regression"])
        for line in drift:
            print("REGRESSION:", line)
        bad += drift
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
