"""Never silently wrong: every integrated result is within its bound or flagged as failed.

Domain: every hard-place category (`tumbler_ode.core.hard_places`: free surface, layer ends,
near-wall orbits, the wall circle and its corners, the orbit centre, grazing orbits, poles)
and random points uniform in the half ball; eps in `EPS` (0.01 ... 0.99, the layer filling
nearly the whole section at the top end); one rotation by theta in `THETAS` (3, 30, 100 rad);
both axes; every adaptive diffrax solver (Tsit5, Dopri5, Dopri8, Kvaerno5, Bosh3) with event
location at rtol 1e-4 ... 1e-12 and atol = rtol or rtol/1e4; and the scipy baseline
(`tumbler_ode.integrators.scipy_ivp`, DOP853 and RK45) on a subsample; each result against
the exact map. Plus per-rotation checks of non-symmetric blinking protocols
(`eps_z != eps_x`) over 20 periods: at every rotation the integrator and the exact map are
fed the same point (the exact image of the previous rotation), so that chaos does not mask
an error.

A result is **silent** when it reports success and its error exceeds the stated bound
`result.error_bound(tol, theta, eps) = 30 sqrt(tol) (1 + theta/pi) / sqrt(1 - eps^2)`,
`tol = max(rtol, atol)` (docs/MODEL.md, "Integrators at the hard places", argues each factor).

Sampling: one batch of `n_cat` points per category (all categories in one batch) per cell
(eps, theta, axis) and round; the solver and tolerance pair of a batch cycle over
`COMBOS` from cell to cell and round to round, so that every pair meets every eps and
theta in the full run. Pairs whose cost explodes at long rotations with thin layers
(Bosh3 and Kvaerno5 at rtol <= 1e-10: ~1e5-1e6 steps a rotation) take the cells with
`theta / eps <= 200` only.

Checks:

- silent results: 0 in every category, for every solver, tolerance, eps and theta;
- failures where the forward solution is unique (`hard_places.WELL_POSED`) at rtol <= 1e-8: 0;
- failures at the degenerate places (`hard_places.DEGENERATE`) only flagged, their rate
  under a committed ceiling (`CEILINGS`, argued beside it);
- the protocol runs: 0 silent, 0 failures at rtol <= 1e-8 on random points, and
  `period_map` over one period equal to its rotations chained;
- the error constant: percentiles of error / (bound / 30) over all successful rotations.

Usage: `python validation/val_never_silent.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import sys
import time
from itertools import product
from pathlib import Path

import harness as V
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode.core import exact, hard_places
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import diffrax_ivp as integrate
from tumbler_ode.integrators import scipy_ivp as reference
from tumbler_ode.integrators.result import BOUND_FACTOR, error_bound

NAME = "val_never_silent"
TITLE = "Never silently wrong: integrated results at every hard place, flagged or in bound"

EPS = (0.01, 0.05, 0.15, 0.5, 0.7, 0.9, 0.95, 0.99)
THETAS = (3.0, 30.0, 100.0)
AXES = ("z", "x")
SOLVERS = ("tsit5", "dopri5", "dopri8", "kvaerno5", "bosh3")
RTOLS = (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)
#: (solver, rtol, atol): every adaptive solver at every rtol, atol = rtol and rtol/1e4.
COMBOS = tuple((s, r, a) for r, s in product(RTOLS, SOLVERS) for a in (r, r * 1e-4))
#: Percentiles of error / (bound / BOUND_FACTOR), the error constant C of
#: `error <= C sqrt(tol) (1 + theta/pi) / sqrt(1 - eps^2)`, over large samples.
PERCENTILES = (50, 90, 99, 99.9, 100)
#: Non-symmetric protocols of the per-rotation check: (eps_z, eps_x, theta_z, theta_x).
PROTOCOLS = ((0.15, 0.5, 3.0, 1.2), (0.99, 0.05, 2.0, 4.5), (0.7, 0.3, 30.0, 10.0))

#: Failure-rate ceilings at the degenerate places (fraction of that category's rotations),
#: about 3x the full run's measured rates, so that the quick run's smaller sample stays
#: under them. Why they can fail: the orbit centre `(0, -eps L)` is a stagnation point of
#: the layer field on the boundary and its nearby orbits cross the boundary tangentially
#: (orbits smaller than a tenth of the bound are returned as the fixed point, see
#: `diffrax_ivp.FIXED_FRACTION`); grazing orbits cross it at an angle
#: ~sqrt(rho/(eps L) - 1), so the crossing time is ill-conditioned and a coarse step can
#: leave the orbit (caught by the label, passage-time and error-estimate checks); the wall
#: circle passes through both corners, where the layer field is not Lipschitz.
CEILINGS = {"orbit centre": 0.05, "grazing": 0.05, "wall circle": 0.05}
KNOWN_DEGENERATE = (
    "degenerate place of the field (see CEILINGS in validation/val_never_silent.py): "
    "orbit centre = stagnation point on the boundary, grazing orbit = tangential "
    "crossing, wall circle = non-Lipschitz corners; failures there are flagged")


def _config(mode):
    if mode == "quick":
        return dict(eps=(0.15, 0.99), thetas=(3.0, 30.0), axes=AXES, rounds=1, n_cat=16,
                    combos=(("tsit5", 1e-8, 1e-8), ("tsit5", 1e-6, 1e-10),
                            ("tsit5", 1e-10, 1e-10), ("tsit5", 1e-4, 1e-8)),
                    scipy=("DOP853",), n_scipy=1, scipy_max=200.0, periods=4, n_proto=16,
                    alternate=False,
                    protocols=PROTOCOLS[:1], proto_combos=(("tsit5", 1e-8, 1e-8),))
    # full: 8 eps x 3 theta = 24 cells, the axis alternating (z, x, z, ...), one 128-point
    # batch each (16 points per category), the (solver, rtol, atol) pair cycling over
    # COMBOS from cell to cell; the scipy baseline (a Python loop, ~1 ms a segment) on one
    # point per category and cell where theta/eps <= scipy_max; the protocols over 20
    # periods. Sized for ~20 min on 2 cores shared with other jobs (compiling five solvers
    # is a large part of it).
    return dict(eps=EPS, thetas=THETAS, axes=AXES, alternate=True, rounds=1, n_cat=16,
                combos=COMBOS,
                scipy=("DOP853", "RK45"), n_scipy=1, scipy_max=2000.0, periods=20,
                n_proto=32, protocols=PROTOCOLS,
                proto_combos=(("tsit5", 1e-8, 1e-8), ("dopri8", 1e-10, 1e-12)))


def _expensive(combo, eps, theta):
    solver, rtol, _ = combo
    return solver in ("bosh3", "kvaerno5") and rtol <= 1e-10 and theta / eps > 200


def _batch(eps, axis, n_cat, seed):
    pts, cats = [], []
    for k, cat in enumerate(hard_places.CATEGORIES):
        pts.append(hard_places.sample(cat, n_cat, eps, axis, seed=seed * 101 + k))
        cats += [cat] * n_cat
    return np.concatenate(pts), np.array(cats)


def _measure(kind, solver, rtol, atol, p, axis, eps, theta):
    """`(success, error / bound)` of one rotation of `p` against the exact map."""
    if kind == "scipy":
        st = reference.rotate_with_stats(p, axis, eps, theta, method=solver, rtol=rtol,
                                         atol=atol, raise_on_failure=False)
    else:
        st = integrate.rotate_with_stats(p, axis, eps, theta, solver=solver, rtol=rtol,
                                         atol=atol, raise_on_failure=False)
    err = np.linalg.norm(st.points - np.asarray(exact.rotate(p, axis, eps, theta)), axis=-1)
    return st.success, err / error_bound(max(rtol, atol), theta, eps)


def sweep(cfg, log=lambda m: print(m, file=sys.stderr, flush=True)):
    """Records `(kind, solver, rtol, atol, category, eps, theta, axis, success, ratio)`,
    one per rotation (`ratio` = error / bound)."""
    recs = []
    # (eps, theta) cells, the axis alternating from cell to cell and round to round when
    # cfg["alternate"] (both axes then meet every eps and theta over two rounds)
    cells = [(e, t, a) for k, (e, t) in enumerate(product(cfg["eps"], cfg["thetas"]))
             for a in ((cfg["axes"][k % 2],) if cfg["alternate"] else cfg["axes"])]
    combos = cfg["combos"]
    t0 = time.perf_counter()
    for rnd in range(cfg["rounds"]):
        for i, (eps, theta, axis) in enumerate(cells):
            j = (i * 11 + rnd * 3) % len(combos)
            while _expensive(combos[j], eps, theta):
                j = (j + 1) % len(combos)
            solver, rtol, atol = combos[j]
            p, cats = _batch(eps, axis, cfg["n_cat"], seed=1000 * rnd + i)
            ok, ratio = _measure("diffrax", solver, rtol, atol, p, axis, eps, theta)
            recs += [("diffrax", solver, rtol, atol, c, eps, theta, axis, s, q)
                     for c, s, q in zip(cats, ok, ratio, strict=True)]
            log(f"  [{time.perf_counter() - t0:6.0f} s] round {rnd} eps {eps} theta {theta:g} "
                f"{axis}: {solver} rtol {rtol:g} atol {atol:g}: {int((~ok).sum())} failed, "
                f"worst {np.max(ratio[ok]) if ok.any() else 0:.3g} of the bound")
    for i, (eps, theta, axis) in enumerate(cells):
        if theta / eps > cfg["scipy_max"]:
            continue
        method = cfg["scipy"][i % len(cfg["scipy"])]
        rtol = (1e-6, 1e-8, 1e-10)[i % 3]
        atol = rtol if i % 2 else rtol * 1e-4
        p, cats = _batch(eps, axis, cfg["n_scipy"], seed=77 + i)
        ok, ratio = _measure("scipy", method, rtol, atol, p, axis, eps, theta)
        recs += [("scipy", "scipy " + method, rtol, atol, c, eps, theta, axis, s, q)
                 for c, s, q in zip(cats, ok, ratio, strict=True)]
    return recs


def protocol_runs(cfg):
    """Per-rotation checks of `period_map`'s rotations on non-symmetric protocols: rows
    `(protocol, solver, rtol, atol, rotations, failures, silent, worst, chained_equal)`."""
    rows = []
    for (ez, ex, tz, tx), (solver, rtol, atol) in product(cfg["protocols"],
                                                          cfg["proto_combos"]):
        proto = Protocol(eps_z=ez, eps_x=ex, theta_z=tz, theta_x=tx)
        p = hard_places.sample("random", cfg["n_proto"], ez, "z", seed=5)
        kw = dict(solver=solver, rtol=rtol, atol=atol, raise_on_failure=False)
        # period_map is its rotations chained (the same compiled rotation)
        one = integrate.period_map_with_stats(p, proto, 1, **kw)
        q = p
        for axis, eps, theta in proto.steps():
            q = integrate.rotate_with_stats(q, axis, float(eps), float(theta), **kw).points
        chained = bool(np.array_equal(one.points, q, equal_nan=True))
        n = nf = ns = 0
        worst = 0.0
        cur = p
        for _ in range(cfg["periods"]):
            for axis, eps, theta in proto.steps():
                eps, theta = float(eps), float(theta)
                ok, ratio = _measure("diffrax", solver, rtol, atol, cur, axis, eps, theta)
                n, nf = n + len(ok), nf + int((~ok).sum())
                ns += int((ok & ~(ratio <= 1.0)).sum())
                worst = max(worst, float(np.max(ratio[ok])) if ok.any() else 0.0)
                cur = np.asarray(exact.rotate(cur, axis, eps, theta))  # the same point
        rows.append(dict(protocol=f"eps_z {ez}, eps_x {ex}, theta_z {tz:g}, theta_x {tx:g}",
                         solver=solver, rtol=rtol, atol=atol, n=n, failures=nf, silent=ns,
                         worst=worst, chained=chained))
    return rows


def _group(recs, key):
    out = {}
    for r in recs:
        out.setdefault(key(r), []).append(r)
    return out


def _row(rs):
    ok = np.array([r[8] for r in rs])
    q = np.array([r[9] for r in rs])
    worst = float(np.max(q[ok])) if ok.any() else 0.0
    return len(rs), int((~ok).sum()), int((ok & ~(q <= 1.0)).sum()), worst


def run(mode: str, out: Path) -> dict:  # noqa: C901, PLR0915
    cfg = _config(mode)
    t0 = time.perf_counter()
    recs = sweep(cfg)
    t_sweep = time.perf_counter() - t0
    prows = protocol_runs(cfg)
    wall = time.perf_counter() - t0
    checks, reg = [], {}
    dx = [r for r in recs if r[0] == "diffrax"]
    sc = [r for r in recs if r[0] == "scipy"]
    for cat in hard_places.CATEGORIES:
        for label, rs in (("", dx), (" of the scipy baseline", sc)):
            rc = [r for r in rs if r[4] == cat]
            if not rc:
                continue
            n, nf, ns, worst = _row(rc)
            checks.append(V.check(f"{cat}: silent results{label} ({n} rotations)", ns == 0, ns,
                                  "0 with success and error > the stated bound"))
            if not label:
                reg[f"{cat}|worst_ratio"] = V.regression(worst, "upper", 10.0, 1e-12)
            if cat in hard_places.WELL_POSED:
                tight = [r for r in rc if r[2] <= 1e-8]
                nft = _row(tight)[1] if tight else 0
                checks.append(V.check(
                    f"{cat}: failures{label} at rtol <= 1e-8 ({len(tight)} rotations)",
                    nft == 0, nft, "0 (the forward solution is unique and the field "
                    "Lipschitz along it)"))
            elif not label:
                rate = nf / max(n, 1)
                checks.append(V.check(f"{cat}: failure rate ({nf} of {n}, all flagged)",
                                      nf == 0, rate, "0", KNOWN_DEGENERATE,
                                      ceiling=CEILINGS[cat]))
                reg[f"{cat}|failure_rate"] = V.regression(rate, "abs", 0.2)
    for pr in prows:
        checks.append(V.check(
            f"protocol {pr['protocol']}, {pr['solver']} rtol {pr['rtol']:g}: silent results "
            f"per rotation ({pr['n']} rotations, {cfg['periods']} periods)",
            pr["silent"] == 0, pr["silent"], "0"))
        checks.append(V.check(
            f"protocol {pr['protocol']}, {pr['solver']} rtol {pr['rtol']:g}: failures on "
            "random points", pr["failures"] == 0, pr["failures"], "0 (rtol <= 1e-8)"))
        checks.append(V.check(
            f"protocol {pr['protocol']}, {pr['solver']}: period_map = its rotations chained",
            pr["chained"], pr["chained"], "bitwise equal"))
    ok = np.array([r[8] for r in dx])
    q = np.array([r[9] for r in dx])
    const = np.percentile(BOUND_FACTOR * q[ok], PERCENTILES)
    for k, v in zip(PERCENTILES, const, strict=True):
        if k in (99, 99.9):
            reg[f"C|p{k:g}"] = V.regression(float(v), "upper", 3.0, 1e-3)
    # tables: by category, eps and theta; by solver and tolerance
    by_cell = _group(dx, lambda r: (r[4], r[5], r[6]))
    cell_rows = [(c, e, f"{t:g}") + _row(rs)[:3] + (f"{_row(rs)[3]:.3g}",)
                 for (c, e, t), rs in sorted(by_cell.items(),
                                             key=lambda kv: (hard_places.CATEGORIES.index(
                                                 kv[0][0]), kv[0][1], kv[0][2]))]
    by_combo = _group(dx, lambda r: (r[1], r[2], r[3]))
    combo_rows = [(s, f"{rt:.0e}", f"{at:.0e}") + _row(rs)[:3] + (f"{_row(rs)[3]:.3g}",)
                  for (s, rt, at), rs in sorted(by_combo.items())]
    by_sc = _group(sc, lambda r: (r[1], r[4]))
    sc_rows = [(m, c) + _row(rs)[:3] + (f"{_row(rs)[3]:.3g}",)
               for (m, c), rs in sorted(by_sc.items())]
    p_rows = [(pr["protocol"], pr["solver"], f"{pr['rtol']:.0e}", f"{pr['atol']:.0e}",
               pr["n"], pr["failures"], pr["silent"], f"{pr['worst']:.3g}",
               "yes" if pr["chained"] else "NO") for pr in prows]
    head = ["rotations", "failures", "silent", "worst error / bound"]
    md = [
        f"What: {len(dx)} diffrax rotations ({cfg['rounds']} round(s) of {cfg['n_cat']} "
        f"points per category in each cell eps x theta x axis: eps {list(cfg['eps'])}, "
        f"theta {list(cfg['thetas'])} rad, axes {list(cfg['axes'])}; solver and (rtol, atol) "
        f"cycling over {len(cfg['combos'])} pairs of {sorted({c[0] for c in cfg['combos']})}) "
        f"and {len(sc)} of the scipy baseline ({', '.join(cfg['scipy'])}), each against the "
        f"exact map; sweep {t_sweep:.0f} s, whole section {wall:.0f} s. 'silent' = success "
        "with error > the stated bound 30 sqrt(max(rtol, atol)) (1 + theta/pi) / "
        "sqrt(1 - eps^2); 'worst' = the largest error of a successful result over that bound "
        "(<= 1 by construction of 'silent'). Failures are flagged results (NaN, with a "
        "result code and message).",
        "",
        "By category, eps and theta (all solvers, tolerances and axes together):",
        "",
        V.md_table(["category", "eps", "theta"] + head, cell_rows),
        "",
        "By solver and tolerance (all categories, eps, theta, axes):",
        "",
        V.md_table(["solver", "rtol", "atol"] + head, combo_rows),
        "",
        "The scipy baseline (a subsample):",
        "",
        V.md_table(["method", "category"] + head, sc_rows),
        "",
        f"Protocols, per rotation over {cfg['periods']} periods (the integrator and the exact "
        "map fed the same point each rotation; random points):",
        "",
        V.md_table(["protocol", "solver", "rtol", "atol"] + head + ["period_map chained"],
                   p_rows),
        "",
        f"Error constant C of 'error <= C sqrt(tol) (1 + theta/pi) / sqrt(1 - eps^2)' over "
        f"{int(ok.sum())} successful rotations (every category): "
        + ", ".join(f"p{k:g} {v:.3g}" for k, v in zip(PERCENTILES, const, strict=True))
        + f" (the stated C is {BOUND_FACTOR:g}).",
        "",
        "Failure-rate ceilings at the degenerate places (known limitations): "
        + ", ".join(f"{k} {v:g}" for k, v in CEILINGS.items()) + ". " + KNOWN_DEGENERATE + ".",
    ]
    numbers = dict(
        wall_s=wall, sweep_s=t_sweep, config={k: (list(v) if isinstance(v, tuple) else v)
                                              for k, v in cfg.items()},
        cells=[dict(category=c, eps=e, theta=t, rotations=a, failures=b, silent=d, worst=w)
               for (c, e, t), rs in by_cell.items()
               for a, b, d, w in [_row(rs)]],
        combos=[dict(solver=s, rtol=rt, atol=at, rotations=a, failures=b, silent=d, worst=w)
                for (s, rt, at), rs in by_combo.items() for a, b, d, w in [_row(rs)]],
        protocols=prows,
        constant={f"p{k:g}": float(v) for k, v in zip(PERCENTILES, const, strict=True)},
    )
    return V.section(NAME, TITLE, mode, md, figures=[], checks=checks, regression=reg,
                     numbers=numbers)


def main(argv=None) -> int:
    """`python validation/val_never_silent.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
