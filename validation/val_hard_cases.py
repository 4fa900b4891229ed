"""Hard cases stay numerically stable: the exact map and the integrator at degenerate places.

Categories (`tumbler_ode.core.hard_places.fixed`): layer ends at the wall (`delta -> 0`), poles
of each rotation, orbit centre (`r = 0`), exactly on `y = -delta`, a relative 1e-12 either
side of it, on `y = 0`, grazing orbits (`rho` just above `eps*L`), the wall circle; plus
random points; for `eps` from 0.5 down to 1e-3, both axes, angles 0.5, 3 and 50 rad, one
whole orbit period and 100 orbit periods of each point.

- **Exact path** against the 50-digit mpmath transcription of the closed form
  (`tumbler_ode.core.mpref`) on every hard point (random points: a subsample), and the orbit
  periodicity `rotate(p, k T(p)) = p`.
- **Integrated path** (diffrax Tsit5, rtol 1e-10, atol 1e-12, event location) against the
  exact map.
- **Long runs**: 10^4 periods of the exact period map (symmetric case: the shell label is
  invariant) and fewer periods of the integrated map.

Every result must be finite and inside the tumbler; the table lists the worst case of each
category; a failed check names it.

Usage: `python validation/val_hard_cases.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import harness as V
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode.analysis import compare
from tumbler_ode.core import exact, hard_places, model, mpref, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import diffrax_ivp as integrate
from tumbler_ode.integrators.result import error_bound

NAME = "val_hard_cases"
TITLE = "Hard cases: degenerate places, thin layers, many orbits, 10^4 periods"

#: Categories where the map is square-root conditioned: the orbit label `r` (orbit centre,
#: grazing orbits) or the exit angle `beta` (layer ends, wall circle) depends on the square
#: root of a quantity that vanishes there, so a rounding of 1e-16 in the input moves the
#: orbit by ~1e-8. Every other category is well conditioned.
SQRT_CONDITIONED = ("orbit centre", "grazing orbit", "layer ends", "wall circle")
#: Categories the integrator is expected to handle without failures (the forward solution
#: is unique; the field is Lipschitz along it except at isolated corner arrivals); failures
#: elsewhere (the degenerate places) are known limitations with a ceiling on their rate.
INTEGRATOR_STRICT = ("random", "poles", "layer ends", "on y=0", "on y=-delta",
                     "near boundary")
#: Categories where the integrated map is square-root conditioned (see `int_bound`):
#: orbits through a wall corner (the exit angle depends on sqrt(L^2 - r^2)), and orbits at
#: or next to the orbit centre (the layer label r = sqrt((rho^2 - eps^2 L^2)/(1 - eps^2))
#: depends on the square root of the bulk label's distance from the centre's).
SQRT_CONDITIONED_INT = ("layer ends", "on y=0", "wall circle", "grazing orbit",
                        "orbit centre")
#: Ceilings of the integrated failure rate at the degenerate places, fraction of that
#: category's rotations: about 3x the quick run's measured rates (orbit centre 0.167,
#: grazing orbit 0.083, wall circle 0; every failure at eps = 1e-3, where the layer is
#: 1e-3 thick and the corners' square-root conditioning is at its worst); the argument is
#: in validation/val_never_silent.py, CEILINGS.
INT_FAIL_CEILING = {"orbit centre": 0.5, "grazing orbit": 0.25, "wall circle": 0.1}
#: Ceiling on the shell-label drift of the integrated long runs over the hard points
#: (points that stayed finite; the drift is set by the sqrt-conditioned corners).
LONG_DRIFT_CEILING = 1e-3

#: Stated error bounds (pass criteria), theta in rad. A phase error grows with the angle
#: and becomes a position error through the speed, up to ~1/eps in the layer.
EXACT_BOUND = "1e-12 (1 + theta) / eps; 1e-8 (1 + theta) / eps where sqrt-conditioned"
#: Integrated (Tsit5, rtol 1e-10, atol 1e-12, events) vs exact, one rotation.
INT_RTOL, INT_ATOL = 1e-10, 1e-12
INT_BOUND = ("1e-9 (1 + theta) / eps; 30 sqrt(max(rtol, atol)) (1 + theta/pi) / "
             "sqrt(1 - eps^2) where a wall corner is passed")
#: Segment cap for the integrator (traced, no recompile): a point that chatters on the
#: boundary stops here instead of spending 10^4 segments (100 orbit periods need ~200).
INT_MAX_SEGMENTS = 1000

KNOWN_INT = ("integrator limitation (tumbler_ode.integrators.diffrax_ivp) at a degenerate "
             "place, flagged, "
             "never silent: the orbit centre is a stagnation point of the layer field on the "
             "boundary (a solve that reaches it stalls; the exact map: a fixed point), a "
             "grazing orbit crosses the boundary nearly tangentially (the crossing time is "
             "ill-conditioned and a missed or late exit breaks the passage-time check), the "
             "wall circle passes through both non-Lipschitz corners; the rate has a ceiling "
             "(INT_FAIL_CEILING)")


def exact_bound(theta, eps, cat):
    c = 1e-8 if cat in SQRT_CONDITIONED else 1e-12
    return c * (1.0 + np.asarray(theta)) / eps


def int_bound(theta, eps, cat=None):
    """The integrated path's bound. Where the map is square-root conditioned at the wall
    corners (`SQRT_CONDITIONED_INT`), a solve at tolerance tol is off by O(sqrt(tol)) at
    each passage through a corner, so the bound is 30 sqrt(max(rtol, atol)) per half
    orbit; elsewhere 1e-9 (1 + theta) / eps (the phase error of a solve at rtol 1e-10)."""
    theta = np.asarray(theta)
    if cat in SQRT_CONDITIONED_INT:
        # the stated bound of the integrators (tumbler_ode.integrators.result.error_bound)
        return error_bound(max(INT_RTOL, INT_ATOL), theta, eps)
    return 1e-9 * (1.0 + theta) / eps


def _config(mode):
    if mode == "quick":
        return dict(eps=(0.5, 0.15, 1e-3), thetas=(0.5, 3.0), n_random=8,
                    n_mp=2, long_periods=10_000, long_int_periods=20, int_whole=False)
    return dict(eps=(0.5, 0.15, 0.05, 0.01, 1e-3), thetas=(0.5, 3.0, 50.0), n_random=32,
                n_mp=4, long_periods=10_000, long_int_periods=50, int_whole=True)


def _inside(q, tol=1e-9):
    return np.isfinite(q).all(axis=-1) & model.in_domain(np.nan_to_num(q, nan=9.0), tol)


def _pick(p, k):
    """`k` points spread over the array (all if fewer)."""
    if len(p) <= k:
        return p
    return p[np.linspace(0, len(p) - 1, k).astype(int)]


class Worst:
    """Worst case per category: the largest error ratio (error / bound) and where."""

    def __init__(self):
        self.rows = {}

    def add(self, cat, kind, err, bound, where):
        err = np.asarray(err, dtype=float).ravel()
        bound = np.broadcast_to(np.asarray(bound, dtype=float), err.shape)
        bad = ~np.isfinite(err)
        ratio = np.where(bad, np.inf, err / bound)
        i = int(np.argmax(ratio))
        key = (cat, kind)
        old = self.rows.get(key)
        if old is None or ratio[i] > old["ratio"]:
            self.rows[key] = dict(err=float(err[i]), ratio=float(ratio[i]),
                                  where=where(i) if callable(where) else where,
                                  n=(old["n"] if old else 0) + err.size)
        else:
            old["n"] += err.size


def _integrate(p, axis, eps, theta):
    r = integrate.rotate_with_stats(p, axis, eps, float(theta), solver="tsit5", rtol=INT_RTOL,
                                    atol=INT_ATOL, events=True,
                                    max_segments=INT_MAX_SEGMENTS, raise_on_failure=False)
    return r.points, r.success, r.result


class _Tally:
    """What the short runs found: the worst case per category (`worst`), per (path,
    category) `[points checked, outside/NaN, failure lines]` (`bad`), the number of maps
    checked per path (`n_checked`) and the first integrated call's wall time (`compile_t`)."""

    def __init__(self):
        self.worst = Worst()
        self.bad: dict[tuple[str, str], list] = {}
        self.n_checked = dict(exact=0, integrated=0, mp=0)
        self.compile_t: float | None = None

    def note(self, path, cat, n, fails):
        b = self.bad.setdefault((path, cat), [0, 0, []])
        b[0] += n
        b[1] += len(fails)
        b[2] += fails[: max(0, 3 - len(b[2]))]


def _check_exact(tally, cfg, eps, axis, names, cat_of, allp, th_name, th, where):
    """The exact map of every point by `th`: finite and inside, periodic where `th` is a
    whole number of orbit periods, and equal to the 50-digit mpmath closed form on a
    subsample. **Returns:** the mapped points."""
    q = np.asarray(exact.rotate(allp, axis, eps, th))
    ok = _inside(q)
    tally.n_checked["exact"] += len(allp)
    for cat in names:
        m = np.flatnonzero(cat_of == cat)
        tally.note("exact", cat, len(m), [where(j) for j in m if not ok[j]])
        if th_name.endswith(("period", "periods")):  # back to the start
            tally.worst.add(cat, "exact: periodicity rotate(p, k T) = p",
                            np.linalg.norm(q[m] - allp[m], axis=1),
                            exact_bound(th[m], eps, cat), lambda i, m=m: where(m[i]))
        sel = _pick(m, cfg["n_mp"])
        ref = np.stack([mpref.rotate(allp[j], axis, eps, float(th[j])) for j in sel])
        tally.n_checked["mp"] += len(sel)
        tally.worst.add(cat, "exact vs 50-digit mpmath",
                        np.linalg.norm(q[sel] - ref, axis=1),
                        exact_bound(th[sel], eps, cat), lambda i, sel=sel: where(sel[i]))
    return q


def _check_integrated(tally, cfg, eps, axis, names, cat_of, allp, th, q, where):
    """The integrated rotation by `th` against the exact result `q`: one batch for a common
    angle; per point (two of each category) for per-point angles, in full mode only."""
    if np.all(th == th[0]):
        t0 = time.perf_counter()
        qi, succ, _ = _integrate(allp, axis, eps, th[0])
        if tally.compile_t is None:
            tally.compile_t = time.perf_counter() - t0
        idx = np.arange(len(allp))
    elif cfg["int_whole"]:
        idx = np.concatenate([_pick(np.flatnonzero(cat_of == c), 2) for c in names])
        qi = np.empty((len(idx), 3))
        succ = np.empty(len(idx), bool)
        for k, j in enumerate(idx):
            a, b, _ = _integrate(allp[j:j + 1], axis, eps, th[j])
            qi[k], succ[k] = a[0], b[0]
    else:
        return
    tally.n_checked["integrated"] += len(idx)
    ok = succ & _inside(qi)
    err = np.linalg.norm(qi - q[idx], axis=1)
    for cat in names:
        m = np.flatnonzero(cat_of[idx] == cat)
        tally.note("integrated", cat, len(m),
                   [where(idx[k]) + ("" if succ[k] else " (solve failed)")
                    for k in m if not ok[k]])
        # the error of the successful solves (failures are flagged, NaN, and
        # counted by the "finite and inside" check above)
        ms = m[succ[m]]
        if ms.size:
            tally.worst.add(cat, "integrated (Tsit5 1e-10) vs exact", err[ms],
                            int_bound(th[idx][ms], eps, cat),
                            lambda i, ms=ms, idx=idx: where(idx[ms[i]]))


def _short_runs(cfg) -> _Tally:
    """Every hard point (and random points) for every eps, axis and angle of `cfg`: the
    exact and the integrated path (`_check_exact`, `_check_integrated`)."""
    tally = _Tally()
    for eps in V.sweep(cfg["eps"], "val_hard_cases: layer depths", unit="depth"):
        for axis in ("z", "x"):
            cases = hard_places.fixed(eps, axis)
            cases["random"] = compare.random_points(cfg["n_random"],
                                                    seed=int(1e6 * eps) + (axis == "x"))
            names = list(cases)
            allp = np.concatenate([cases[k] for k in names])
            cat_of = np.concatenate([[k] * len(cases[k]) for k in names])
            T = np.asarray(exact.orbit(allp, axis, eps).period)
            th_list = [(f"{t:g} rad", np.full(len(allp), t)) for t in cfg["thetas"]]
            th_list += [("1 orbit period", T), ("100 orbit periods", 100 * T)]
            for th_name, th in th_list:
                def where(j, th_name=th_name, eps=eps, axis=axis, allp=allp):
                    return (f"eps={eps:g}, axis {axis}, theta={th_name}, "
                            f"p={np.round(allp[j], 15).tolist()}")

                q = _check_exact(tally, cfg, eps, axis, names, cat_of, allp, th_name, th,
                                 where)
                _check_integrated(tally, cfg, eps, axis, names, cat_of, allp, th, q, where)
    return tally


def _long_runs(cfg) -> list[tuple]:
    """10^4 periods of the exact period map and fewer of the integrated one (protocol 45 /
    65 deg, symmetric: the shell label is invariant). **Returns:** rows `(path, points,
    eps, periods, max drift, outside/NaN, wall time)`."""
    long_rows = []
    tz, tx = np.deg2rad(45.0), np.deg2rad(65.0)
    for eps in V.sweep((0.15, 0.05), "val_hard_cases: long runs", unit="depth"):
        cases = hard_places.fixed(eps, "z")
        hard = np.concatenate([cases[k] for k in cases])
        rnd = compare.random_points(16, seed=7)
        for part, p0 in (("hard points", hard), ("random points", rnd)):
            lab0 = np.asarray(shells.shell_label(p0, eps))
            t0 = time.perf_counter()
            q = np.asarray(exact.period_map(p0, Protocol(eps, eps, tz, tx), cfg["long_periods"]))
            t_long = time.perf_counter() - t0
            ok = _inside(q)
            drift = np.where(ok, np.abs(np.asarray(shells.shell_label(np.nan_to_num(q), eps))
                                        - lab0), np.inf)
            long_rows.append(("exact", part, eps, cfg["long_periods"], float(np.max(drift)),
                              int(np.sum(~ok)), t_long))
            t0 = time.perf_counter()
            r = integrate.period_map_with_stats(p0, Protocol(eps, eps, tz, tx),
                                                cfg["long_int_periods"],
                                                solver="tsit5", rtol=INT_RTOL, atol=INT_ATOL,
                                                max_segments=INT_MAX_SEGMENTS,
                                                raise_on_failure=False)
            t_int = time.perf_counter() - t0
            oki = r.success & _inside(r.points)
            lab = np.asarray(shells.shell_label(np.nan_to_num(r.points), eps))
            drift_i = np.abs(lab - lab0)[oki]
            long_rows.append(("integrated (Tsit5 1e-10)", part, eps, cfg["long_int_periods"],
                              float(np.max(drift_i)) if drift_i.size else float("nan"),
                              int(np.sum(~oki)), t_int))
    return long_rows


def _checks(tally, long_rows):
    """The checks and regression entries of the short and long runs, and the rows of the
    worst-case table. **Returns:** `(checks, regression, rows)`."""
    checks, reg, rows = [], {}, []
    for (path, cat), (n, nbad, ex) in sorted(tally.bad.items()):
        degenerate = path == "integrated" and cat not in INTEGRATOR_STRICT
        checks.append(V.check(
            f"{path}, {cat}: finite and inside the tumbler ({n} results)"
            + (f"; first failures: {'; '.join(ex)}" if ex else ""),
            nbad == 0, nbad / max(n, 1) if degenerate else nbad,
            "0 outside (|p| <= 1 + 1e-9, y <= 1e-9) or NaN (flagged failures included)",
            KNOWN_INT if degenerate else None,
            ceiling=INT_FAIL_CEILING.get(cat) if degenerate else None))
        reg[f"outside|{path}|{cat}"] = V.regression(nbad, "upper", 1.0, 0.0)
    for (cat, kind), w in sorted(tally.worst.rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        integ = kind.startswith("integrated")
        bound = INT_BOUND if integ else EXACT_BOUND
        passed = w["ratio"] <= 1.0
        # a successful integrated result over its bound is silently wrong: never known
        rows.append((kind, cat, w["n"], f"{w['err']:.2e}", f"{w['ratio']:.2g}", w["where"],
                     "PASS" if passed else "**FAIL**"))
        checks.append(V.check(f"{kind}, {cat}: worst case {w['where']}", passed, w["err"],
                              f"error <= {bound}"))
        if np.isfinite(w["err"]):
            reg[f"{kind}|{cat}|worst_error"] = V.regression(w["err"], "upper", 100.0, 1e-15)
    for src, part, eps, n, d, nbad, _ in long_rows:
        integ = src.startswith("integrated")
        lim = 1e-6 if integ else 1e-9
        known = KNOWN_INT if (integ and part == "hard points") else None
        checks.append(V.check(
            f"{src}, {part}: shell label drift over {n} periods (45, 65 deg), eps={eps:g}"
            + (f" ({nbad} flagged failures)" if nbad else ""),
            d <= lim and (nbad == 0 or known is not None), d,
            f"<= {lim:g}, all finite and inside", known, ceiling=LONG_DRIFT_CEILING))
        if np.isfinite(d):
            reg[f"long|{src}|{part}|{eps:g}|drift"] = V.regression(d, "upper", 100.0, 1e-14)
    return checks, reg, rows


def _markdown(cfg, tally, rows, long_rows) -> list[str]:
    """The section's text: what was checked, the worst-case table, the long runs."""
    n_checked = tally.n_checked
    return [
        "What: every hard point of `tumbler_ode.core.hard_places.fixed` (plus random points) for "
        f"eps in {list(cfg['eps'])}, both axes, theta in {list(cfg['thetas'])} rad, one and "
        "100 orbit periods of each point. Exact map against the 50-digit mpmath closed form "
        f"(`mpref`, {cfg['n_mp']} points per category and case) and against its own "
        "periodicity; the integrated path (diffrax Tsit5, rtol 1e-10, atol 1e-12, events, "
        f"max_segments {INT_MAX_SEGMENTS}) against the exact map"
        + ("" if cfg["int_whole"] else " (common angles only in quick mode)") + ".",
        "",
        f"Checked: {n_checked['exact']} exact maps, {n_checked['mp']} of them at 50 digits, "
        f"{n_checked['integrated']} integrated rotations. Bounds: exact {EXACT_BOUND} "
        f"(sqrt-conditioned: {', '.join(SQRT_CONDITIONED)}); integrated {INT_BOUND}. "
        "'ratio' = error / bound (pass: <= 1). Integrated failures at the degenerate "
        "categories (all but " + ", ".join(INTEGRATOR_STRICT) + ") are reported as KNOWN: "
        + KNOWN_INT + ".",
        "",
        V.md_table(["comparison", "category", "n", "worst error", "ratio", "worst case",
                    "result"], rows),
        "",
        "Long runs (protocol 45 deg / 65 deg; the shell label `Rbar` is invariant in the "
        "symmetric case; drift over the points that stayed finite and inside):",
        "",
        V.md_table(["path", "points", "eps", "periods", "max |Rbar drift|", "outside/NaN",
                    "wall time"],
                   [(s, pt, e, n, f"{d:.2e}", b, f"{t:.2f} s")
                    for s, pt, e, n, d, b, t in long_rows]),
        "",
        f"The integrated path runs {cfg['long_int_periods']} periods only (10^4 integrated "
        "periods of every point would take hours on two cores). First integrated call "
        f"(compile included): {tally.compile_t or 0:.1f} s.",
    ]


def run(mode: str, out: Path) -> dict:
    """This section: the short runs at the hard places, the long runs, their checks."""
    cfg = _config(mode)
    t_start = time.perf_counter()
    tally = _short_runs(cfg)
    long_rows = _long_runs(cfg)
    checks, reg, rows = _checks(tally, long_rows)
    md = _markdown(cfg, tally, rows, long_rows)
    return V.section(NAME, TITLE, mode, md, figures=[],
                     checks=checks, regression=reg,
                     numbers=dict(worst=[dict(kind=k[1], category=k[0], **w)
                                         for k, w in tally.worst.rows.items()],
                                  long=long_rows, n_checked=tally.n_checked,
                                  outside={f"{a}|{b}": v[:2] for (a, b), v in tally.bad.items()},
                                  wall_s=time.perf_counter() - t_start))


def main(argv=None) -> int:
    """`python validation/val_hard_cases.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
