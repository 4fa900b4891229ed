"""The zero-thickness-layer limit: the cut-and-shuffle PWI against the exact map, its isometry,
and the coverage of its exceptional set.

Checks:

- **eps -> 0 limit.** Random points uniform in the half ball, protocols (45, 45), (57, 57)
  and (45, 65) degrees, 1 and 3 periods, the exact map at eps = 1e-1, 1e-2, 1e-3, 1e-4
  against `pwi.period_map`. The error is O(eps) except on a set of measure O(eps) (points
  that end in the layer, or that one map sends across a cut and the other not), where it is
  O(1). So: the measure of the set with error > sqrt(eps), divided by eps, stays bounded
  (<= 5 per period, every eps; measured 1.2 to 3 per period); p99/eps is bounded over the
  sequence (<= 200: at eps = 1e-2 the O(1) set holds ~2% of the points per period, above
  the 1% that p99 ignores) and has
  converged (<= 10, eps = 1e-3 and 1e-4 within a factor 2.5) once that set is below 1%.
- **Isometry.** Pairs of points on a shell with the same itinerary (the same piece in
  every rotation) keep their distance to 1e-13 after 5 periods; `|p|` is conserved to
  1e-15 relative and `y <= 0`.
- **Exceptional set.** Coverage `Phi` of the cutting lines `E_N` against the line
  thickness `d` and the iteration count `N` (Monte Carlo, standard error given), the
  line density `Phi/d`, and the exceptional set on the Lambert disk for (45, 45) and
  (57, 57) degrees (figure).
- **Coverage against the peer code.** The four cases of issue 31: Phi of T. F. Lynn's
  program (the CUDA code of Park et al., Phys. Rev. E 95, 042208 (2017), ported to the CPU
  with its kernel as written; values as reported in the issue, their error taken as the
  binomial one of the 785,456 nodes of its 1000 x 1000 Lambert grid) against
  `pwi.coverage` (orbit method): within 3 combined errors for the three generic protocols;
  (90, 90), where the lines lie on the free surface, against the area of its lines and
  free-surface band (`3 s - 6 s^2 / pi`, `s = (d/2) sqrt(1 - d^2/16)`; `tests/test_pwi.py`
  derives it), and on the peer's grid against the peer's value, 0.0072: the lines `x = 0`
  and `z = 0` lie on that grid's axes, and its quadrature over-counts them
  (`--peer-convention`, `validation/results/pwi_peer_convention.md`).
- **The two estimators.** The orbit method against the line method at line spacings
  `d/4 ... d/32`: the line method's bracket shrinks as `h^2`, and its midpoint agrees with
  the orbit method within the combined errors.
- **Phi against N and d** for the four cases (figure `pwi_peer_cases.png`), with two
  estimates of the dimension of the exceptional set over the measured scales: from the
  slope of `log Phi` against `log d` (Minkowski: `Phi ~ d^(2 - D)`) and by box counting
  of the line samples on the equal-area Lambert disk.

Usage: `python validation/val_pwi.py [--quick | --full] [--out DIR]`; the reports
`--convergence` and `--peer-convention` (`main`).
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
from tumbler_ode import Protocol, exact, plotting  # noqa: E402
from tumbler_ode.core import model  # noqa: E402
from tumbler_ode.integrators import pwi  # noqa: E402

NAME = "val_pwi"
TITLE = "Zero-thickness limit: cut-and-shuffle PWI vs the exact map, isometry, exceptional set"

EPS = (1e-1, 1e-2, 1e-3, 1e-4)
LIMIT_PROTOCOLS = ((45.0, 45.0), (57.0, 57.0), (45.0, 65.0))
SET_PROTOCOLS = ((45.0, 45.0), (57.0, 57.0))
#: Bounds of the eps -> 0 checks (argument in the module docstring).
BAD_PER_PERIOD = 5.0
P99_BOUND = 200.0
P99_CONVERGED = 10.0


#: Issue 31's table: (theta_z, theta_x) deg, N, d, Phi of the peer code (see the docstring).
PEER = (((30.0, 30.0), 500, 0.01, 0.7031), ((60.0, 45.0), 100, 0.01, 0.6222),
        ((15.0, 75.0), 200, 0.004, 0.4597), ((90.0, 90.0), 200, 0.004, 0.0072))
#: The peer's grid: the cell centres of a 1000 x 1000 grid on the Lambert disk, 785,456
#: nodes inside (`pwi.lambert_grid(PEER_GRID)`; `--peer-convention` reproduces the table
#: on it). Its binomial error is the scale of the peer's error.
PEER_GRID = 1000
PEER_POINTS = 785456
PEER_PERIODS = (1, 2, 5, 10, 20, 50, 100, 200, 500)
PEER_THICKNESS = (0.001, 0.002, 0.004, 0.01, 0.02, 0.04)
#: The thicknesses of the Minkowski fit, and the box sizes of the box counting (the scales
#: where the measured E_N is neither saturated nor resolved into single lines; a finite
#: E_N is a union of lines, D = 1, below the spacing of its lines).
MINKOWSKI_FIT_D = 0.004
BOX_EPS = (0.1, 0.05, 0.025, 0.0125, 0.00625)


def _config(mode):
    if mode == "quick":
        return dict(n_limit=40000, n_iso=400, periods_set=(1, 2, 5, 10, 20),
                    thickness=(0.005, 0.01, 0.02, 0.04), samples=10000, fig_periods=12,
                    peer_samples=100000, cross=(20000, 10), box_periods=50)
    return dict(n_limit=400000, n_iso=2000, periods_set=(1, 2, 5, 10, 20, 50, 100),
                thickness=(0.0025, 0.005, 0.01, 0.02, 0.04), samples=40000, fig_periods=40,
                peer_samples=1000000, cross=(200000, 20), box_periods=200)


def phi_9090(d, periods):
    """Phi of (90, 90) degrees: its lines and free-surface band (`tests/test_pwi.py`)."""
    s = 0.5 * d * np.sqrt(1.0 - d * d / 16.0)
    return 2 * s - 2 * s * s / np.pi if periods == 1 else 3 * s - 6 * s * s / np.pi


def peer_cases(cfg):
    """Phi against N and d for the peer's cases (orbit method), and the dimensions."""
    out = {}
    for th, n, d, ref in PEER:
        pr = Protocol.symmetric_deg(0.1, *th)
        ns = sorted(set(PEER_PERIODS) | {n})
        ds = sorted(set(PEER_THICKNESS) | {d})
        c = pwi.coverage(pr, ns, ds, samples=cfg["peer_samples"], seed=1)
        i, k = ns.index(n), ds.index(d)
        peer_err = float(np.sqrt(ref * (1 - ref) / PEER_POINTS))
        # Minkowski: Phi ~ d^(2 - D) at the case's N, fit over the thin lines (d <=
        # MINKOWSKI_FIT_D), away from the saturation Phi -> 1 of the thick ones
        fit = np.asarray(ds) <= MINKOWSKI_FIT_D
        lp, ld = np.log(c.phi[i][fit]), np.log(np.asarray(ds)[fit])
        slope = float(np.polyfit(ld, lp, 1)[0])
        out[th] = dict(cov=c, n=n, d=d, i=i, k=k, peer=ref, peer_err=peer_err,
                       phi=float(c.phi[i, k]), err=float(c.err[i, k]),
                       minkowski_D=2.0 - slope, box=box_dimension(pr, cfg["box_periods"]))
        if th == (90.0, 90.0):       # the peer's value is its grid's (--peer-convention)
            g = pwi.coverage(pr, n, d, points=pwi.lambert_grid(PEER_GRID))
            out[th]["peer_grid_phi"] = float(g.phi[0, 0])
    return out


def box_dimension(pr, periods, eps=BOX_EPS):
    """Box counting of `E_periods` on the equal-area Lambert disk: the number of boxes of
    side `e` holding line samples (spaced `min(eps)/8`, so a box a line crosses holds one),
    and the slope `D` of `log count` against `log(1/e)`."""
    lines = pwi.cutting_lines(pr, periods, spacing=min(eps) / 8)
    X, Z = plotting.lambert_projection(lines.points, 1.0)
    counts = []
    for e in V.sweep(eps, "val_pwi: depths", unit="depth"):
        ij = np.stack((np.floor(X / e), np.floor(Z / e)), axis=1).astype(np.int64)
        counts.append(int(len(np.unique(ij, axis=0))))
    D = float(np.polyfit(np.log(1.0 / np.asarray(eps)), np.log(counts), 1)[0])
    return dict(eps=list(eps), counts=counts, D=D, periods=periods)


def estimators(cfg):
    """Orbit method against the line method at spacings d/4 ... d/32 ((57, 57), d = 0.01)."""
    samples, n = cfg["cross"]
    pr = Protocol.symmetric_deg(0.1, 57.0, 57.0)
    d = 0.01
    o = pwi.coverage(pr, n, d, samples=samples, seed=21)
    rows = []
    for f in (4, 8, 16, 32):
        c = pwi.coverage(pr, n, d, samples=samples, seed=22, spacing=d / f)
        rows.append(dict(h=d / f, phi=float(c.phi[0, 0]), disc=float(c.disc[0, 0]),
                         se=float(c.se[0, 0]), lo=float(c.phi[0, 0] - c.disc[0, 0])))
    return dict(n=n, d=d, samples=samples, orbit=float(o.phi[0, 0]),
                orbit_se=float(o.se[0, 0]), lines=rows)


def eps_limit(cfg):
    p = model.random_points(cfg["n_limit"], 11)
    rows = []
    for tz, tx in V.sweep(LIMIT_PROTOCOLS, "val_pwi: limit protocols", unit="protocol"):
        for periods in (1, 3):
            for eps in EPS:
                pr = Protocol.symmetric_deg(eps, tz, tx)
                e = np.linalg.norm(np.asarray(exact.period_map(p, pr, periods))
                                   - pwi.period_map(p, pr, periods), axis=1)
                rows.append(dict(theta_deg=(tz, tx), periods=periods, eps=eps,
                                 p50=float(np.percentile(e, 50) / eps),
                                 p90=float(np.percentile(e, 90) / eps),
                                 p99=float(np.percentile(e, 99) / eps),
                                 bad=float(np.mean(e > np.sqrt(eps)) / eps)))
    return rows


def isometry(cfg):
    out = []
    rng = np.random.default_rng(5)
    for tz, tx in LIMIT_PROTOCOLS:
        pr = Protocol.symmetric_deg(0.1, tz, tx)
        for R in (0.3, 0.7, 1.0):
            p = pwi.uniform_on_shell(cfg["n_iso"], R, int(rng.integers(1 << 30)))
            q = pwi.period_map(p, pr, 5)
            it = pwi.itinerary(p, pr, 5)
            same = np.all(it[:, None, :] == it[None, :, :], axis=-1)
            i, j = np.nonzero(np.triu(same, 1))
            d0 = np.linalg.norm(p[i] - p[j], axis=1)
            d1 = np.linalg.norm(q[i] - q[j], axis=1)
            out.append(dict(theta_deg=(tz, tx), R=R, pairs=int(len(i)),
                            dist_err=float(np.max(np.abs(d1 - d0))) if len(i) else 0.0,
                            radius_err=float(np.max(np.abs(np.linalg.norm(q, axis=1) - R)) / R),
                            y_max=float(q[:, 1].max())))
    return out


def exceptional_set(cfg):
    res = {}
    for tz, tx in SET_PROTOCOLS:
        pr = Protocol.symmetric_deg(0.1, tz, tx)
        c = pwi.coverage(pr, cfg["periods_set"], cfg["thickness"], samples=cfg["samples"])
        res[(tz, tx)] = c
    return res


def _fig_limit(rows, out):
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=False)
    styles = {(45.0, 45.0): "o-", (57.0, 57.0): "s--", (45.0, 65.0): "^:"}
    for ax, periods in zip(axes, (1, 3), strict=True):
        for th, st in styles.items():
            rr = [r for r in rows if r["theta_deg"] == th and r["periods"] == periods]
            e = [r["eps"] for r in rr]
            for key, col in (("p50", "C0"), ("p90", "C1"), ("p99", "C3"), ("bad", "C2")):
                lab = {"p50": "p50 error / ε", "p90": "p90 error / ε", "p99": "p99 error / ε",
                       "bad": "fraction(error > √ε) / ε"}[key]
                ax.loglog(e, [max(r[key], 1.1e-2) for r in rr], st, color=col,
                          label=f"{lab}, θ = {th[0]:g}°, {th[1]:g}°")
        ax.axhline(P99_BOUND, color="k", lw=0.8, ls="-.")
        ax.set_ylim(1e-2, 5e2)
        ax.set_xlabel("layer depth ε")
        ax.set_ylabel("error / ε")
        ax.set_title(f"exact map at ε vs PWI (ε → 0), n = {periods} period"
                     + ("s" if periods > 1 else ""), fontsize=11)
        ax.invert_xaxis()
        ax.grid(True, which="both", alpha=0.3)
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle("Zero-thickness limit: error of the PWI against the exact map, divided by ε\n"
                 f"(random points in the half ball; bound {P99_BOUND:g} dash-dotted; values "
                 "below 0.01 drawn at 0.011)",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0.2, 1, 0.95))
    return plotting.save_figure(fig, out / "pwi_eps_limit.png", formats=("png",))


def _fig_coverage(cov, out):
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for (th, c), mk in zip(cov.items(), ("o", "s"), strict=True):
        for k, d in enumerate(c.thickness):
            axes[0].errorbar(c.periods, c.phi[:, k], yerr=2 * c.se[:, k], fmt=mk + "-",
                             color=f"C{k}", ms=4, capsize=2,
                             label=f"θ = {th[0]:g}°, {th[1]:g}°, d = {d:g}")
        axes[1].loglog(c.thickness, c.phi[-1], mk + "-", label=f"θ = {th[0]:g}°, {th[1]:g}°, "
                       f"N = {c.periods[-1]}")
        axes[1].loglog(c.thickness, c.phi[0], mk + ":", color="gray",
                       label=f"θ = {th[0]:g}°, {th[1]:g}°, N = {c.periods[0]}")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("iterations N (periods)")
    axes[0].set_ylabel("coverage Φ (area fraction within d/2 of E_N)")
    axes[0].set_title("coverage against the iteration count (±2 SE)", fontsize=11)
    axes[0].legend(fontsize=7, ncol=2)
    from matplotlib.ticker import NullFormatter

    axes[1].xaxis.set_minor_formatter(NullFormatter())  # (minor labels overlapped)
    d_all = next(iter(cov.values())).thickness
    axes[1].set_xticks(d_all, [f"{d:g}" for d in d_all])  # the thicknesses measured
    axes[1].set_xlabel("line thickness d")
    axes[1].set_ylabel("coverage Φ")
    axes[1].set_title("coverage against the line thickness", fontsize=11)
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("Exceptional set of the cut-and-shuffle PWI on the hemisphere R = 1", fontsize=12)
    fig.tight_layout()
    return plotting.save_figure(fig, out / "pwi_coverage.png", formats=("png",))


def _fig_set(cfg, out):
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.2))
    n = cfg["fig_periods"]
    for ax, th in zip(axes, SET_PROTOCOLS, strict=True):
        pr = Protocol.symmetric_deg(0.1, *th)
        lines = pwi.cutting_lines(pr, n, spacing=1.5e-3)
        X, Z = plotting.lambert_projection(lines.points, 1.0)
        age = n - 1 - lines.period
        order = np.argsort(-age)
        sc = ax.scatter(X[order], Z[order], c=age[order], s=0.4, cmap="viridis",
                        rasterized=True, linewidths=0)
        t = np.linspace(0, 2 * np.pi, 400)
        ax.plot(np.sqrt(2) * np.cos(t), np.sqrt(2) * np.sin(t), "k", lw=0.8)
        ax.set_aspect("equal")
        ax.set_xlabel("Lambert X (x direction)")
        ax.set_ylabel("Lambert Z (z direction)")
        ax.set_title(f"cutting lines E_N: θz = {th[0]:g}°, θx = {th[1]:g}°, R = 1, "
                     f"N = {n} periods", fontsize=10)
        cb = fig.colorbar(sc, ax=ax, shrink=0.75)
        cb.set_label("age of the line (periods)")
    fig.suptitle("Exceptional set of the zero-thickness limit (PWI) on the Lambert disk, seen "
                 "from below, shell R = 1", fontsize=11)
    fig.tight_layout()
    return plotting.save_figure(fig, out / "pwi_exceptional_set.png", formats=("png",))


def _fig_peer(peer, cfg, out):
    fig, axes = plt.subplots(1, 3, figsize=(18, 6.0))
    for j, (th, r) in enumerate(peer.items()):
        c, col = r["cov"], f"C{j}"
        lab = f"θz, θx = {th[0]:g}°, {th[1]:g}°"
        axes[0].errorbar(c.periods, c.phi[:, r["k"]], yerr=2 * c.err[:, r["k"]], fmt="o-",
                         color=col, ms=4, capsize=2, label=f"{lab}, d = {r['d']:g}")
        axes[0].errorbar([r["n"]], [r["peer"]], yerr=[2 * r["peer_err"]], fmt="*", ms=13,
                         color=col, mec="k", capsize=3,
                         label=f"peer code, {lab}, N = {r['n']}")
        axes[1].errorbar(c.thickness, c.phi[r["i"]], yerr=2 * c.err[r["i"]], fmt="o-",
                         color=col, ms=4, capsize=2,
                         label=f"{lab}, N = {r['n']}: D = {r['minkowski_D']:.2f}")
        b = r["box"]
        axes[2].loglog(1.0 / np.asarray(b["eps"]), b["counts"], "s-", color=col, ms=5,
                       label=f"{lab}, N = {b['periods']}: D = {b['D']:.2f}")
    dd = np.asarray(PEER_THICKNESS)
    axes[1].loglog(dd, dd * 1.5, "k:", lw=1, label="slope 1 (lines: D = 1)")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("iterations N (periods)", fontsize=12)
    axes[0].set_ylabel("coverage Φ (area within d/2 of E_N)", fontsize=12)
    axes[0].set_title("Φ against N (±2 errors); stars: the peer code", fontsize=12)
    axes[0].legend(fontsize=9, loc="upper left")
    axes[1].set_xscale("log")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("line thickness d", fontsize=12)
    axes[1].set_ylabel("coverage Φ", fontsize=12)
    axes[1].set_title(f"Φ against d at the case's N; Φ ~ d^(2 − D), fit d ≤ "
                      f"{MINKOWSKI_FIT_D:g}", fontsize=12)
    axes[1].legend(fontsize=9, loc="lower right")
    axes[2].set_xlabel("1 / box size ε (Lambert disk, equal area)", fontsize=12)
    axes[2].set_ylabel("boxes holding E_N", fontsize=12)
    axes[2].set_title(f"box counting of E_N; count ~ ε^(−D), ε = {min(BOX_EPS):g}-"
                      f"{max(BOX_EPS):g}", fontsize=12)
    axes[2].legend(fontsize=9, loc="upper left")
    from matplotlib.ticker import NullFormatter

    axes[2].xaxis.set_minor_formatter(NullFormatter())
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.tick_params(labelsize=10)
    fig.suptitle("Cut-and-shuffle limit (PWI), hemispherical shell R = 1: coverage of the "
                 f"exceptional set, orbit method, {cfg['peer_samples']:,} points per case",
                 fontsize=13)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return plotting.save_figure(fig, out / "pwi_peer_cases.png", formats=("png",))


def _limit_checks(rows):
    """The eps -> 0 limit: the measure of the badly approximated set and the p99 error,
    per number of periods. **Returns:** `(checks, regression)`."""
    checks, reg = [], {}
    for periods in (1, 3):
        rr = [r for r in rows if r["periods"] == periods]
        bad = max(r["bad"] for r in rr)
        checks.append(V.check(
            f"eps -> 0, {periods} period(s): measure of the set with error > sqrt(eps), / eps "
            "(every eps, every protocol)", bad <= BAD_PER_PERIOD * periods, bad,
            f"<= {BAD_PER_PERIOD:g} x periods (O(eps) measure)"))
        p99max = max(r["p99"] for r in rr)
        checks.append(V.check(f"eps -> 0, {periods} period(s): max over eps 1e-1..1e-4 of "
                              "p99 error / eps", p99max <= P99_BOUND, p99max,
                              f"<= {P99_BOUND:g} (bounded)"))
        small = [r for r in rr if r["eps"] <= 1e-3]
        p99s = max(r["p99"] for r in small)
        ratio = max(max(a["p99"], b["p99"]) / min(a["p99"], b["p99"])
                    for a in small for b in small if a["theta_deg"] == b["theta_deg"])
        checks.append(V.check(f"eps -> 0, {periods} period(s): p99 error / eps at eps <= 1e-3",
                              p99s <= P99_CONVERGED and ratio <= 2.5, p99s,
                              f"<= {P99_CONVERGED:g}, eps 1e-3 and 1e-4 within a factor 2.5 "
                              f"(measured {ratio:.3g})"))
        for r in small:
            reg[f"p99_over_eps|{r['theta_deg'][0]:g},{r['theta_deg'][1]:g}|n{periods}|"
                f"{r['eps']:.0e}"] = V.regression(r["p99"], "rel", 0.2)
    return checks, reg


def _isometry_checks(iso) -> list:
    """Same-itinerary pairs keep their distance; every point stays on its shell."""
    de = max(r["dist_err"] for r in iso)
    re_ = max(r["radius_err"] for r in iso)
    ym = max(r["y_max"] for r in iso)
    npairs = sum(r["pairs"] for r in iso)
    return [V.check(f"isometry: same-itinerary pairs keep their distance after 5 periods "
                    f"({npairs} pairs)", de <= 1e-13 and npairs > 0, de, "<= 1e-13"),
            V.check("stays on its shell (|p| relative change) and y <= 0", re_ <= 1e-15
                    and ym <= 0.0, re_, "<= 1e-15 and y <= 0")]


def _coverage_checks(cov):
    """The coverage grows with N and d. **Returns:** `(checks, regression)`."""
    checks, reg = [], {}
    for th, c in cov.items():
        mono = bool(np.all(np.diff(c.phi, axis=0) >= -3 * c.se[1:])
                    and np.all(np.diff(c.phi, axis=1) >= 0))
        checks.append(V.check(f"coverage Phi ({th[0]:g}, {th[1]:g}) grows with N and d",
                              mono, float(c.phi[-1, -1]), "monotone within 3 SE"))
        for i, n in enumerate(c.periods):
            for k, d in enumerate(c.thickness):
                reg[f"phi|{th[0]:g},{th[1]:g}|N{n}|d{d:g}"] = V.regression(
                    float(c.phi[i, k]), "abs", float(4 * c.se[i, k] + 1e-3))
    return checks, reg


def _peer_checks(peer):
    """The coverage of the peer code's cases: (90, 90) against the area of its lines (and
    on the peer's grid against the peer's value), the others against the peer code.
    **Returns:** `(checks, regression, table rows)`."""
    checks, reg, peer_rows = [], {}, []
    for th, r in peer.items():
        comb = float(np.hypot(r["err"], r["peer_err"]))
        z = (r["phi"] - r["peer"]) / comb
        name = f"coverage ({th[0]:g}, {th[1]:g}), N = {r['n']}, d = {r['d']:g}"
        if th == (90.0, 90.0):
            want = phi_9090(r["d"], r["n"])
            checks.append(V.check(f"{name}: the area of its lines and free-surface band",
                                  abs(r["phi"] - want) <= 4 * r["err"], r["phi"],
                                  f"within 4 errors of {want:.5f}"))
            pg = r["peer_grid_phi"]
            checks.append(V.check(f"{name} on the peer's {PEER_GRID} x {PEER_GRID} grid: "
                                  "the peer's value (its grid's quadrature error)",
                                  abs(pg - r["peer"]) <= 5e-5, pg,
                                  f"{r['peer']:g} to its last digit"))
            note = (f"criterion: the area of its lines and band ({want:.4f}); on the "
                    f"peer's grid {pg:.5f}")
        else:
            checks.append(V.check(f"{name} against the peer code", abs(z) <= 3.0, z,
                                  "|difference| <= 3 combined errors"))
            note = "criterion: within 3"
        peer_rows.append((f"{th[0]:g}, {th[1]:g}", r["n"], f"{r['d']:g}",
                          f"{r['peer']:.4f} ± {r['peer_err']:.4f}",
                          f"{r['phi']:.4f} ± {r['err']:.4f}", f"{z:+.1f}", note,
                          f"{r['minkowski_D']:.2f}", f"{r['box']['D']:.2f}"))
        reg[f"peer_phi|{th[0]:g},{th[1]:g}|N{r['n']}|d{r['d']:g}"] = V.regression(
            r["phi"], "abs", float(4 * r["err"] + 1e-3))
    return checks, reg, peer_rows


def _estimator_checks(est) -> list:
    """The orbit method against the finest line method, and the line method's bracket
    shrinking as h^2."""
    fine = next(x for x in est["lines"] if abs(x["h"] - est["d"] / 16) < 1e-15)
    zc = (fine["phi"] - est["orbit"]) / float(np.hypot(est["orbit_se"], fine["se"]
                                                      + fine["disc"]))
    discs = [x["disc"] for x in est["lines"]]
    shrink = float(discs[0] / discs[2])
    return [V.check(f"orbit method against the line method (h = d/16), (57, 57), "
                    f"N = {est['n']}, d = {est['d']:g}", abs(zc) <= 3.0, zc,
                    "|difference| <= 3 combined errors"),
            V.check("line method: the bracket shrinks as h^2 (h = d/4 -> d/16)",
                    8.0 <= shrink <= 32.0, shrink, "factor 8 to 32 (16 for h^2)")]


def _markdown(cfg, rows, iso, cov, peer_rows, est) -> list[str]:
    """The section's text: the eps -> 0 table, the isometry, the coverage, the peer cases
    and the two estimators."""
    lim_rows = [(f"{r['theta_deg'][0]:g}, {r['theta_deg'][1]:g}", r["periods"],
                 f"{r['eps']:.0e}", r["p50"], r["p90"], r["p99"], r["bad"]) for r in rows]
    cov_rows = []
    for th, c in cov.items():
        for i, n in enumerate(c.periods):
            cov_rows.append((f"{th[0]:g}, {th[1]:g}", int(n))
                            + tuple(f"{c.phi[i, k]:.4f} ± {c.se[i, k]:.4f}"
                                    for k in range(len(c.thickness)))
                            + (f"{c.phi[i, 0] / c.thickness[0]:.3g}",))
    return [
        f"eps -> 0: {cfg['n_limit']} random points in the half ball; error = |exact(eps) - PWI|; "
        "'bad' = fraction with error > sqrt(eps), divided by eps.",
        "",
        V.md_table(["theta (deg)", "periods", "eps", "p50/eps", "p90/eps", "p99/eps",
                    "bad/eps"], lim_rows),
        "",
        "Isometry (5 periods, shells R = 0.3, 0.7, 1):",
        "",
        V.md_table(["theta (deg)", "R", "same-itinerary pairs", "max |d1 - d0|",
                    "max | |p| - R | / R", "max y"],
                   [(f"{r['theta_deg'][0]:g}, {r['theta_deg'][1]:g}", r["R"], r["pairs"],
                     f"{r['dist_err']:.2g}", f"{r['radius_err']:.2g}", r["y_max"])
                    for r in iso]),
        "",
        f"Coverage Phi of the exceptional set (shell R = 1, {cfg['samples']} Monte Carlo "
        "points, ± one standard error) and the line density Phi/d at the thinnest d "
        "(length of E_N per unit area, counted once where lines overlap):",
        "",
        V.md_table(["theta (deg)", "N"] + [f"Phi(d = {d:g})" for d in cfg["thickness"]]
                   + [f"Phi/d (d = {cfg['thickness'][0]:g})"], cov_rows),
        "",
        f"Coverage against the peer code (issue 31's table; peer error: binomial on "
        f"{PEER_POINTS:,} points) with `pwi.coverage`, orbit method, {cfg['peer_samples']:,} "
        "points (± its error), and estimates of the dimension of E_N over the measured "
        f"scales: Minkowski from the slope of log Phi against log d over d = "
        f"{min(PEER_THICKNESS):g}-{MINKOWSKI_FIT_D:g} at the case's N, box counting on the "
        f"Lambert disk over boxes {min(BOX_EPS):g}-{max(BOX_EPS):g} at N = "
        f"{cfg['box_periods']} (`pwi_peer_cases.png`):",
        "",
        V.md_table(["theta (deg)", "N", "d", "peer", "pwi.coverage", "diff / comb. error",
                    "status", "D (Minkowski)", "D (box)"], peer_rows),
        "",
        f"The two estimators, (57, 57), N = {est['n']}, d = {est['d']:g}, "
        f"{est['samples']:,} points each: orbit method {est['orbit']:.4f} ± "
        f"{est['orbit_se']:.4f}; line method (bracket midpoint ± half-width, SE):",
        "",
        V.md_table(["spacing h", "Phi", "bracket half-width", "SE", "lower end (old estimate)"],
                   [(f"d/{est['d'] / x['h']:.0f}", f"{x['phi']:.4f}", f"{x['disc']:.5f}",
                     f"{x['se']:.4f}", f"{x['lo']:.4f}") for x in est["lines"]]),
    ]


def run(mode: str, out) -> dict:
    """This section: the eps -> 0 limit, the isometry, the coverage of the exceptional set,
    the peer cases and the two estimators; their figures and checks."""
    t0 = time.perf_counter()
    cfg = _config(mode)
    out = Path(out)
    rows = eps_limit(cfg)
    iso = isometry(cfg)
    cov = exceptional_set(cfg)
    peer = peer_cases(cfg)
    est = estimators(cfg)
    figs = (_fig_limit(rows, out) + _fig_coverage(cov, out) + _fig_set(cfg, out)
            + _fig_peer(peer, cfg, out))
    checks, reg = _limit_checks(rows)
    checks += _isometry_checks(iso)
    cov_checks, cov_reg = _coverage_checks(cov)
    peer_checks, peer_reg, peer_rows = _peer_checks(peer)
    checks += cov_checks + peer_checks + _estimator_checks(est)
    reg.update(cov_reg)
    reg.update(peer_reg)
    md = _markdown(cfg, rows, iso, cov, peer_rows, est)
    numbers = dict(limit=rows, isometry=iso,
                   coverage={f"{k[0]:g},{k[1]:g}": dict(periods=c.periods, thickness=c.thickness,
                                                       phi=c.phi, se=c.se)
                             for k, c in cov.items()},
                   peer={f"{k[0]:g},{k[1]:g}": {a: b for a, b in r.items() if a != "cov"}
                         for k, r in peer.items()},
                   estimators=est, wall_s=time.perf_counter() - t0)
    return V.section(NAME, TITLE, mode, md,
                     figures=[Path(f).name for f in figs], checks=checks, regression=reg,
                     numbers=numbers)


# --------------------------------------------------------------------------------------
# Convergence of Phi in the line spacing, the grid resolution and N (issue 31, item 3)
# --------------------------------------------------------------------------------------

#: Line spacings h = d / f of the spacing study, and its cases ((theta_z, theta_x), N, d).
CONV_SPACING = (2, 4, 8, 16, 32)
CONV_SPACING_CASES = (((57.0, 57.0), 10, 0.01), ((30.0, 30.0), 20, 0.01))
#: Lambert grids n x n of the resolution study (the peer's is n = 400).
CONV_GRID = (50, 100, 200, 400)
#: Iteration counts of the study in N, and the smallest N of the tail fit.
CONV_PERIODS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000)
CONV_TAIL_FROM = 20
#: A tail fit with a weighted residual above this many per degree of freedom is poor:
#: its Phi_inf is then only a lower bound (max Phi).
CONV_POOR_CHI2 = 4.0


def _slope(x, y):
    """Least-squares slope of log y against log x over the positive y."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    m = y > 0
    return float(np.polyfit(np.log(x[m]), np.log(y[m]), 1)[0]) if m.sum() >= 2 else \
        float("nan")


def _tail_fit(ps, phi, se, n) -> dict:
    """Phi(N) over the tail `N >= CONV_TAIL_FROM`: `converged` when the last two values
    agree within 3 SE; the limit fitted by `Phi_inf - A N^(-b)` and by
    `Phi_inf - A exp(-N / tau)` with `max Phi <= Phi_inf <= 1` (a coverage), the better
    one (smaller weighted residual) kept; the gap `Phi_inf - Phi(N)` at the case's `N`."""
    from scipy.optimize import curve_fit

    tail = ps >= CONV_TAIL_FROM
    x, y, w = ps[tail], phi[tail], np.maximum(se[tail], 1e-6)
    conv = bool(abs(y[-1] - y[-2]) <= 3 * np.hypot(w[-1], w[-2]))
    top = float(y.max())
    models = {"power": (lambda t, a, b, c: a - b * t ** (-c), (top, 1.0, 0.5),
                        ([top, 0.0, 0.01], [1.0, np.inf, 5.0])),
              "exp": (lambda t, a, b, c: a - b * np.exp(-t / c), (top, top, x[-1] / 4),
                      ([top, 0.0, 1.0], [1.0, np.inf, 1e6]))}
    best: dict = dict(converged=conv, ok=False, phi_last=float(y[-1]))
    if np.ptp(y) <= 3 * w.max():
        return dict(best, ok=True, model="flat", phi_inf=float(y[-1]),
                    phi_inf_err=float(w[-1]), gap_at_N=0.0, gap_at_max=0.0)
    for name, (fn, p0, bounds) in models.items():
        p0 = tuple(np.clip(p0, bounds[0], bounds[1]))
        try:
            popt, pcov = curve_fit(fn, x, y, p0=p0, sigma=w, bounds=bounds, maxfev=20000)
        except (RuntimeError, ValueError):
            continue
        chi2 = float(np.sum(((fn(x, *popt) - y) / w) ** 2))
        if best["ok"] and chi2 >= best["chi2"]:
            continue
        perr = np.sqrt(np.abs(np.diag(pcov)))
        dof = max(int(len(x) - 3), 1)
        best = dict(best, ok=True, model=name, chi2=chi2, dof=dof,
                    poor=bool(chi2 / dof > CONV_POOR_CHI2),
                    phi_inf=float(popt[0]), phi_inf_err=float(perr[0]),
                    rate=float(popt[2]), rate_err=float(perr[2]),
                    gap_at_N=float(popt[0] - fn(float(n), *popt)),
                    gap_at_max=float(popt[0] - y[-1]))
    return best


def convergence(samples: int = 100000, spacing_samples: int = 20000,
                grid=CONV_GRID) -> dict:
    """How far `pwi.coverage` is from its limits (issue 31, item 3).

    - **Line spacing.** The line method at spacings `h = d/2 ... d/32` on the same points:
      `missed(h) = phi(d/32) - lo(h)` (the covered points the line samples miss, against
      the finest spacing: free of Monte Carlo noise, the points are the same) and the
      bracket half-width `disc(h)`; their log-log slopes in `h` are fitted (the bound
      argues 2). The orbit method on the same points beside it (it measures the distance
      of the forward orbit to the cuts, the line method that of the point to the forward
      images of the cuts: equal areas, different sets, so their difference is Monte
      Carlo noise of the order of `se`).
    - **Grid resolution.** The orbit method on the peer's `n x n` Lambert grid
      (`pwi.lambert_grid`) for the four cases of issue 31: `|Phi(n) - Phi(n_max)|` and its
      slope in `n`, beside the binomial error of `n^2 pi/4` random points.
    - **N.** `Phi(N)` on `samples` random points, the tail `N >= CONV_TAIL_FROM` fitted
      (`_tail_fit`): `Phi_inf`, the rate and the gap `Phi_inf - Phi(N)` at each case's N.
    """
    out: dict = dict(spacing=[], grid=[], periods=[])
    for th, n, d in CONV_SPACING_CASES:
        pr = Protocol.symmetric_deg(0.1, *th)
        o = pwi.coverage(pr, n, d, samples=spacing_samples, seed=31)
        cs = [pwi.coverage(pr, n, d, samples=spacing_samples, seed=31, spacing=d / f)
              for f in CONV_SPACING]
        ref = float(cs[-1].phi[0, 0])
        rows = []
        for f, c in zip(CONV_SPACING, cs, strict=True):
            lo = float(c.phi[0, 0] - c.disc[0, 0])
            rows.append(dict(h=d / f, phi=float(c.phi[0, 0]), disc=float(c.disc[0, 0]),
                             missed=ref - lo, se=float(c.se[0, 0])))
        hs = [r["h"] for r in rows[:-1]]
        out["spacing"].append(dict(
            theta_deg=th, N=n, d=d, samples=spacing_samples, orbit=float(o.phi[0, 0]),
            orbit_minus_lines=float(o.phi[0, 0]) - ref, se=float(o.se[0, 0]), rows=rows,
            rate_missed=_slope(hs, [r["missed"] for r in rows[:-1]]),
            rate_disc=_slope(hs, [r["disc"] for r in rows[:-1]])))
    for th, n, d, ref in PEER:
        pr = Protocol.symmetric_deg(0.1, *th)
        rows = []
        for g in grid:
            q = pwi.lambert_grid(g)
            c = pwi.coverage(pr, n, d, points=q)
            rows.append(dict(n=g, points=len(q), phi=float(c.phi[0, 0]),
                             se=float(c.se[0, 0])))
        top = rows[-1]["phi"]
        for r in rows:
            r["diff_to_finest"] = abs(r["phi"] - top)
        ns = [r["n"] for r in rows[:-1]]
        out["grid"].append(dict(theta_deg=th, N=n, d=d, peer=ref, rows=rows,
                                rate=_slope(ns, [r["diff_to_finest"] for r in rows[:-1]])))
        ps = sorted(set(CONV_PERIODS) | {n})
        c = pwi.coverage(pr, ps, d, samples=samples, seed=32)
        out["periods"].append(dict(theta_deg=th, N=n, d=d, samples=samples, periods=ps,
                                   phi=c.phi[:, 0].tolist(), se=c.se[:, 0].tolist(),
                                   fit=_tail_fit(np.asarray(ps, float), c.phi[:, 0],
                                                 c.se[:, 0], n)))
    return out


def convergence_md(res: dict) -> str:
    """The Markdown report of `convergence`."""
    md = ["# Convergence of the coverage Phi (`pwi.coverage`)", "",
          "Made by `python validation/val_pwi.py --convergence` (issue 31, item 3; "
          f"{res.get('wall_s', 0):.0f} s at load {res.get('load', [0])[0]:.1f}).", "",
          "## Line spacing h (line method, same points at every h)", "",
          "`missed` = phi(d/32) - lower end of the bracket at h: the covered area the line "
          "samples miss (the same points at every h: no Monte Carlo part). `disc` = the "
          "bracket's half-width (what `coverage` adds to its error). Rates: log-log slopes "
          "over h = d/2 ... d/16 (the bound argues 2).", ""]
    for c in res["spacing"]:
        md.append(f"{c['theta_deg']} deg, N = {c['N']}, d = {c['d']}, {c['samples']} points: "
                  f"missed ~ h^{c['rate_missed']:.2f}, disc ~ h^{c['rate_disc']:.2f}; "
                  f"orbit method on the same points {c['orbit']:.5f} (orbit - lines = "
                  f"{c['orbit_minus_lines']:+.4f}, se {c['se']:.4f}).")
        md.append("")
        md.append(V.md_table(["h / d", "phi (midpoint)", "disc", "missed"],
                             [[f"1/{round(c['d'] / r['h'])}", f"{r['phi']:.5f}",
                               f"{r['disc']:.2e}", f"{r['missed']:.2e}"]
                              for r in c["rows"]]))
        md.append("")
    md += ["## Grid resolution (the peer's Lambert grid n x n, orbit method)", "",
           "`diff` = |Phi(n) - Phi(finest n)|; `se` = the binomial error of as many random "
           "points, for scale. Rate: log-log slope of diff over the coarser grids.", ""]
    for c in res["grid"]:
        md.append(f"{c['theta_deg']} deg, N = {c['N']}, d = {c['d']} (peer: {c['peer']}): "
                  f"diff ~ n^{c['rate']:.2f}")
        md.append("")
        md.append(V.md_table(["n", "points", "Phi", "diff", "se"],
                             [[r["n"], r["points"], f"{r['phi']:.5f}",
                               f"{r['diff_to_finest']:.1e}", f"{r['se']:.1e}"]
                              for r in c["rows"]]))
        md.append("")
    md += ["## N (iteration count)", "",
           f"Tail N >= {CONV_TAIL_FROM} fitted as Phi_inf - A N^(-b) and as Phi_inf - A "
           "exp(-N/tau), max Phi <= Phi_inf <= 1, weighted by the SE; the better fit is "
           "listed. `converged`: the last two N agree within 3 SE. A fit with chi2/dof > "
           f"{CONV_POOR_CHI2:g} is poor (Phi_inf then only a lower bound). `gap at the "
           "case's N` = Phi_inf - Phi(N) from the fit.", ""]
    rows = []
    for c in res["periods"]:
        f = c["fit"]
        if not f["ok"]:
            fit = "no fit"
        elif f["model"] == "flat":
            fit = "flat"
        else:
            sym = "b" if f["model"] == "power" else "tau"
            fit = (f"{f['model']}: {sym} = {f['rate']:.3g} +- {f['rate_err']:.2g} "
                   f"(chi2 {f['chi2']:.1f} / {f['dof']}"
                   + ("; poor: Phi_inf only a lower bound" if f["poor"] else "") + ")")
        rows.append([f"{c['theta_deg']}", c["N"], c["d"],
                     ", ".join(f"{v:.4f}" for v in c["phi"]), f["converged"],
                     f"{f['phi_inf']:.4f} +- {f['phi_inf_err']:.4f}" if f["ok"] else "-",
                     fit, f"{f['gap_at_N']:.4f}" if f["ok"] else "-"])
    ps = res["periods"][0]["periods"] if res["periods"] else []
    md.append(V.md_table(["case", "N", "d", f"Phi at N = {ps} (+ the case's N)",
                          "converged", "Phi_inf", "fit", "gap at the case's N"], rows))
    md.append("")
    return "\n".join(md)


# --------------------------------------------------------------------------------------
# The peer code's counting convention (issue 31: its (90, 90) value)
# --------------------------------------------------------------------------------------

#: The peer's program: T. F. Lynn, `coverage.cu` (github.com/lynntf/bst-fractal), output
#: 8 ("just coverage"). Read for its convention, not copied: it seeds the cell centres of
#: an n x n grid on the Lambert disk, iterates each node with the inverse map (in its own
#: axes), counts a node once when |y| < the threshold just after any rotation, and divides
#: by the nodes inside the disk. Our map in the issue's conventions is that map conjugated
#: by the mirror x -> -x (issue 31), and the grid and |y| are symmetric under it.
PEER_SOURCE = "github.com/lynntf/bst-fractal, coverage.cu (output 8)"
#: Grids and rotations of the (90, 90) study.
PEER_GRIDS_9090 = (400, 401, 800, 1000, 1024, 2000)
PEER_TURNS_DEG = (10.0, 37.0)


def peer_band(protocol, periods: int, d: float, points, half_width: float | None = None,
              inverse: bool = True):
    """The peer's rule with our map: a point is covered when, just after some rotation of
    its first `periods` periods, it lies within `half_width` (default `d/2`) of the
    free-surface plane, `|y| < half_width` (the band below the whole free-surface circle,
    both ends of every diameter). Like the peer, the points are iterated with the inverse
    map (`inverse`): the rotations in reverse order, each by `pi - (theta mod pi)` (the
    phase shift `s -> s - theta mod pi`). The map preserves area, so the forward map gives
    the same `Phi` up to where the grid samples it. **Returns:** boolean array, one per
    point."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    h = 0.5 * d if half_width is None else float(half_width)
    steps = [(axis, float(theta)) for axis, _e, theta in protocol.steps()]
    if inverse:
        steps = [(axis, np.pi - float(np.mod(theta, np.pi))) for axis, theta in steps[::-1]]

    @jax.jit
    def run(q):
        def period(_, c):
            x, y, z, hit = c
            for axis, th in steps:
                if axis == "z":
                    x, y, _ = pwi.rotate_plane(x, y, th)
                else:
                    z, y, _ = pwi.rotate_plane(z, y, th)
                hit = hit | (jnp.abs(y) < h)
            return x, y, z, hit

        c0 = (q[:, 0], -jnp.abs(q[:, 1]), q[:, 2], jnp.zeros(q.shape[0], bool))
        return lax.fori_loop(0, periods, period, c0)[3]

    return np.asarray(run(jnp.asarray(points, jnp.float64)))


def _turned(q, deg):
    """The points `q` turned by `deg` degrees about the vertical (y) axis."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.stack((c * q[:, 0] + s * q[:, 2], q[:, 1], -s * q[:, 0] + c * q[:, 2]), -1)


def peer_convention(samples: int = 1000000) -> dict:
    """The peer's table reproduced under its convention, and what its (90, 90) value is."""
    grid = pwi.lambert_grid(PEER_GRID)
    cases = []
    for th, n, d, ref in PEER:
        pr = Protocol.symmetric_deg(0.1, *th)
        band = peer_band(pr, n, d, grid)
        forward = peer_band(pr, n, d, grid, inverse=False)
        orbit_grid = pwi.coverage(pr, n, d, points=grid)
        rnd = pwi.coverage(pr, n, d, samples=samples, seed=1)
        row = dict(theta_deg=list(th), N=n, d=d, peer=ref, grid_points=len(grid),
                   peer_rule_on_grid=float(band.mean()),
                   peer_rule_forward_on_grid=float(forward.mean()),
                   orbit_on_grid=float(orbit_grid.phi[0, 0]),
                   orbit_random=float(rnd.phi[0, 0]), orbit_random_err=float(rnd.err[0, 0]),
                   binomial_se_grid=float(np.sqrt(ref * (1 - ref) / len(grid))))
        if th == (90.0, 90.0):
            row["analytic"] = float(phi_9090(d, n))
        cases.append(row)
    th, n, d, ref = PEER[-1]
    pr = Protocol.symmetric_deg(0.1, *th)
    grids = []
    for g in PEER_GRIDS_9090:
        q = pwi.lambert_grid(g)
        grids.append(dict(n=g, points=len(q), peer_rule=float(peer_band(pr, n, d, q).mean()),
                          orbit=float(pwi.coverage(pr, n, d, points=q).phi[0, 0])))
    turns = [dict(deg=a, peer_rule=float(peer_band(pr, n, d, _turned(grid, a)).mean()),
                  orbit=float(pwi.coverage(pr, n, d, points=_turned(grid, a)).phi[0, 0]))
             for a in PEER_TURNS_DEG]
    full = float(peer_band(pr, n, d, grid, half_width=d).mean())
    # the columns of the grid next to the lines x = 0 and z = 0: Lambert coordinates
    # X = +-1/n, +-3/n (unit disk), |x| = f |X| with f = sqrt(2 - rho^2) in [1, sqrt 2]
    col = [dict(X=k / PEER_GRID, x_min=k / PEER_GRID, x_max=np.sqrt(2.0) * k / PEER_GRID)
           for k in (1, 3)]
    return dict(source=PEER_SOURCE, grid=PEER_GRID, cases=cases, grids_9090=grids,
                turned_grid_9090=turns, full_width_band_9090=full, columns=col,
                samples=samples)


def peer_convention_md(res: dict) -> str:
    """The Markdown report of `peer_convention`."""
    g = res["grid"]
    md = ["# The peer code's coverage convention (issue 31)", "",
          f"Made by `python validation/val_pwi.py --peer-convention` "
          f"({res.get('wall_s', 0):.0f} s at load {res.get('load', [0])[0]:.1f}). Source "
          f"of the convention: {res['source']}.", "",
          f"The peer seeds the cell centres of a {g} x {g} grid on the equal-area Lambert "
          "disk (`pwi.lambert_grid`), iterates every node, counts it once when `|y| < d/2` "
          "just after any rotation (the band below the whole free-surface circle), and "
          "divides by the nodes inside the disk. `peer rule` is that rule with our map "
          "(iterated backwards, as the peer does; `forward map`: iterated forwards); "
          "`orbit` is `pwi.coverage` (orbit method, chord distance to each cutting line) "
          f"on the same grid; `random` is `pwi.coverage` on {res['samples']:,} random "
          "points (± its error).", "",
          V.md_table(["(theta_z, theta_x)", "N", "d", "peer", f"peer rule, {g}^2 grid",
                      "same, forward map", f"orbit, {g}^2 grid", "orbit, random",
                      "analytic"],
                     [[f"({c['theta_deg'][0]:g}, {c['theta_deg'][1]:g})", c["N"], c["d"],
                       f"{c['peer']:.4f}", f"{c['peer_rule_on_grid']:.5f}",
                       f"{c['peer_rule_forward_on_grid']:.5f}", f"{c['orbit_on_grid']:.5f}",
                       f"{c['orbit_random']:.5f} ± {c['orbit_random_err']:.5f}",
                       f"{c['analytic']:.5f}" if "analytic" in c else "-"]
                      for c in res["cases"]]), "",
          "## (90, 90): the value depends on the grid, not on the rule", "",
          "The lines of (90, 90) are `x = 0` and `z = 0`, the grid's own mirror axes, plus "
          "the free-surface band. The band `|x| < d/2` holds a node column at Lambert "
          "`X` when `f |X| < d/2`, `f = sqrt(2 - rho^2)` from 1 (rim) to sqrt 2 (pole):",
          "", V.md_table(["grid n", "nodes", "peer rule", "orbit"],
                         [[r["n"], f"{r['points']:,}", f"{r['peer_rule']:.5f}",
                           f"{r['orbit']:.5f}"] for r in res["grids_9090"]]), "",
          f"The {g}^2 grid turned about the vertical axis (lines no longer on its axes):", "",
          V.md_table(["turn (deg)", "peer rule", "orbit"],
                     [[f"{r['deg']:g}", f"{r['peer_rule']:.5f}", f"{r['orbit']:.5f}"]
                      for r in res["turned_grid_9090"]]), "",
          f"With `|y| < d` (the thickness taken as the half-width) the {g}^2 grid gives "
          f"{res['full_width_band_9090']:.5f}, not the peer's value: the peer's threshold "
          "is `d/2`.", ""]
    c1, c3 = res["columns"]
    area = res["cases"][-1]["analytic"]
    lo = min(r["peer_rule"] for r in res["grids_9090"]) / area
    hi = max(r["peer_rule"] for r in res["grids_9090"]) / area
    md += [f"On the {g}^2 grid the columns next to each line sit at `X = ±{c1['X']:g}` "
           f"(`|x|` from {c1['x_min']:.4f} to {c1['x_max']:.4f}, always inside `|x| < "
           f"d/2 = 0.002`) and `X = ±{c3['X']:g}` (`|x|` from {c3['x_min']:.4f}: never "
           "inside). So the grid counts two whole columns per line, a width `4/n` in `X`, "
           "where the band is `d/f` wide: it over-counts where `f > 1`, i.e. everywhere but "
           f"the rim. Other grids place their nearest columns elsewhere and give {lo:.2f} "
           f"to {hi:.2f} times the area. Turned, or with random points, every rule "
           "gives the area of the lines and band, `3 s - 6 s^2/pi` (the `analytic` "
           "column). The peer's 0.0072 is this grid's quadrature error at a protocol whose "
           "lines lie on the grid's axes, not a different definition of `Phi`.", ""]
    return "\n".join(md)


def main(argv=None) -> int:
    """`python validation/val_pwi.py [--quick | --full] [--out DIR]`: this section;
    `python validation/val_pwi.py --convergence [--out DIR]`: the convergence report
    (`pwi_convergence.json` and `.md`; default folder `validation/results`);
    `python validation/val_pwi.py --peer-convention [--out DIR]`: the peer code's
    convention and its (90, 90) value (`pwi_peer_convention.json` and `.md`)."""
    import os

    args = list(sys.argv[1:] if argv is None else argv)
    modes = {"--convergence": (convergence, convergence_md, "pwi_convergence"),
             "--peer-convention": (peer_convention, peer_convention_md,
                                   "pwi_peer_convention")}
    mode = next((m for m in modes if m in args), None)
    if mode is None:
        return V.script_main(NAME, argv)
    args.remove(mode)
    fn, to_md, stem = modes[mode]
    out = Path(args[args.index("--out") + 1]) if "--out" in args else V.committed("results")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    load = os.getloadavg()
    res = fn()
    res["wall_s"], res["load"] = time.perf_counter() - t0, load
    V.write_json(out / f"{stem}.json", res)
    (out / f"{stem}.md").write_text(to_md(res))
    print(to_md(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
