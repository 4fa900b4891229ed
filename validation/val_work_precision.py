"""Work-precision: what accuracy costs in time, for every integrator, with and without events.

Points: random points uniform in the half ball plus every hard point of
`tumbler_ode.core.hard_places.fixed` (eps 0.15, z-rotation). Error: distance to the exact map
(max and median over the points) after one rotation (eps 0.15, theta 3 rad about z), and
after k periods of the protocol (45 deg, 65 deg) with the integrated trajectory never reset
(`tumbler_ode.analysis.compare.compare`). Cost: wall time per trajectory after a warm-up call
(minimum of repeats; compile time reported apart) and right-hand-side evaluations (nfev).

Methods: diffrax Tsit5, Dopri5, Dopri8, Kvaerno5 with event location and the same
integrated straight through the discontinuity; scipy RK45, DOP853, Radau, LSODA with
terminal events (`tumbler_ode.integrators.scipy_ivp`, a Python loop over points, so on a subsample);
the exact map as the reference point. Tolerance sweep: rtol 1e-3 ... 1e-12,
atol = rtol * 1e-2.

diffrax runs the points as one `vmap`-ed batch: a while loop over steps runs in lockstep
until the slowest point is done, so the wall time per trajectory is the batch time over the
number of points (the throughput a user gets for a batch), not a single point's time.

Usage: `python validation/val_work_precision.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import NamedTuple

import harness as V
import numpy as np

import tumbler_ode  # noqa: F401
from tumbler_ode import plotting
from tumbler_ode.analysis import compare
from tumbler_ode.core import exact, hard_places, mpref
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import Diffrax, Scipy

NAME = "val_work_precision"
TITLE = "Work-precision: accuracy against wall time and vector-field evaluations"

EPS, THETA, AXIS = 0.15, 3.0, "z"
TZ, TX = np.deg2rad(45.0), np.deg2rad(65.0)
ATOL_FACTOR = 1e-2
TARGETS = (1e-6, 1e-9, 1e-12)


def _config(mode):
    # Sizes for the shared 2-core machine (several users): the full mode keeps the issue's
    # >= 1,000 points and the whole rtol sweep, with one timed repeat after the warm-up;
    # the k-period panel uses every third tolerance.
    if mode == "quick":
        return dict(n_random=200, rtols=(1e-3, 1e-6, 1e-9, 1e-12), repeats=1, n_scipy=8,
                    n_kvaerno=20, n_noev=60, k=3, k_rtols=(1e-3, 1e-6, 1e-9, 1e-12), n_k_scipy=4,
                    events=("tsit5", "dopri5", "dopri8", "kvaerno5"),
                    no_events=("tsit5",), scipy=("RK45", "DOP853", "Radau", "LSODA"),
                    n_cost=24)
    return dict(n_random=1000, rtols=tuple(10.0 ** -np.arange(3, 13)), repeats=1, n_scipy=24,
                n_kvaerno=100, n_noev=100, k=3, k_rtols=(1e-3, 1e-6, 1e-9, 1e-12), n_k_scipy=10,
                events=("tsit5", "dopri5", "dopri8", "kvaerno5"),
                no_events=("tsit5", "dopri5", "dopri8"),
                scipy=("RK45", "DOP853", "Radau", "LSODA"), n_cost=100)


#: Hard-case categories left out of the work-precision set: there the ODE solution is not
#: unique (free surface `y = 0`, layer ends at the wall: the corner `(L, 0)` is a fixed point
#: of the layer field) or the event location is tangent (orbit centre, grazing orbits), so
#: the integrators fail or stall by design (see `val_hard_cases` and the known limits in
#: `tumbler_ode/integrate.py`); one such point would make the batch run to its segment cap.
WP_EXCLUDED = ("on y=0", "layer ends", "orbit centre", "grazing orbit")


def wp_points(n_random: int, seed: int = 3) -> np.ndarray:
    """The work-precision point set: `n_random` random points, then the hard cases of
    `hard_places.fixed` except `WP_EXCLUDED` (poles, on and a relative 1e-12 either side
    of `y = -delta`, the wall circle)."""
    hc = hard_places.fixed(EPS, AXIS)
    return np.concatenate([compare.random_points(n_random, seed)]
                          + [hc[k] for k in hc if k not in WP_EXCLUDED])


def _subsample(p, n, n_random, seed=5):
    """`n` points: a random subsample of the random part (the first `n_random` points) and
    a fifth of them spread over the hard points (the rest)."""
    if n >= len(p):
        return p
    rng = np.random.default_rng(seed)
    hard = p[n_random:]
    n_hard = min(max(n // 5, 1), len(hard))
    h = hard[np.linspace(0, len(hard) - 1, n_hard).astype(int)]
    rnd = p[rng.choice(n_random, n - n_hard, replace=False)]
    return np.concatenate([rnd, h])


def cost_at(rows, target, key="max_error"):
    """Cheapest measured wall time per trajectory (and its rtol) reaching `err <= target`;
    `(nan, nan)` if no tolerance of the sweep reaches it."""
    ok = [r for r in rows if np.isfinite(r[key]) and r[key] <= target and r["failures"] == 0]
    if not ok:
        return float("nan"), float("nan")
    best = min(ok, key=lambda r: r["wall_per_point"])
    return best["wall_per_point"], best["rtol"]


KNOWN_WP = ("event location fails or mis-counts crossings at a few hard points of the set "
            "(poles, exactly on or 1e-12 from y = -delta, wall circle): the integrator's "
            "degenerate-place limits, see the hard-case section and tumbler_ode/integrate.py; "
            "the median (typical point) is checked strictly")


#: Ceilings of the known limitations: flagged failures at rtol <= 1e-6 (all rtols of the
#: row summed) and, as a fraction of the solves, at loose tolerances (rtol > 1e-6:
#: 1e-3 ... 1e-5, where a step can be longer than a whole layer passage). Measured in the
#: full run after the never-silent integrator: 0 for every event-located solver at every
#: rtol (1,056 points; before it Dopri8 failed 204 at 1e-3), 6 for Dopri8 integrated
#: straight through the jump (rtol 1e-9...1e-11, 2 hard points each: the step control
#: fights the discontinuity at every crossing until max_steps), 2/100 for Tsit5 without
#: events at 1e-3. Ceilings about 2x those, at least 4.
WP_FAIL_CEILING = {"events": 4, "no events": 15}
LOOSE_FAIL_FRACTION = 0.05


def nfl_ceiling(loose_rows):
    return LOOSE_FAIL_FRACTION * sum(r["n_points"] for r in loose_rows)


KNOWN_NOEV = ("integrated straight through the discontinuity at y = -delta (events=False, "
              "the comparison method): the step-size control rejects steps at every "
              "crossing and at a few hard points runs into max_steps (flagged, NaN)")


KNOWN_LOOSE = ("integrator limitation at loose tolerances "
               "(tumbler_ode.integrators.diffrax_ivp): the "
               "crossing root-find on a coarse step does not converge for some points and the "
               "solve is reported as failed (not silently wrong)")


def _f(v):
    return float(v) if v is not None else float("nan")


def cost_of_accuracy(one):
    """Rows of the cost-of-accuracy table and the headline dict: per group (diffrax with
    and without events, scipy) and target, the cheapest measured configuration. The point
    sets differ (see `POINT_SETS`), so the max-error rows compare different sets."""
    methods = list(dict.fromkeys(r["method"] for r in one))
    groups = {
        "diffrax, events": [m for m in methods if m.startswith("diffrax") and "no ev" not in m],
        "diffrax, no events": [m for m in methods if "no events" in m],
        "scipy, events": [m for m in methods if m.startswith("scipy")],
    }
    rows_of = {m: [dict(r, rtol=_f(r["rtol"]), max_error=_f(r["max_error"]),
                        median_error=_f(r["median_error"]),
                        wall_per_point=_f(r["wall_per_point"])) for r in one
                   if r["method"] == m] for m in methods}
    cost_rows, headline = [], {}
    for key in ("max_error", "median_error"):
        for gname, ms in groups.items():
            for tgt in TARGETS:
                cands = []
                for mth in ms:
                    w, rt = cost_at(rows_of[mth], tgt, key)
                    if np.isfinite(w):
                        cands.append((w, mth, rt, rows_of[mth][0]["n_points"]))
                if cands:
                    w, mth, rt, n = min(cands)
                    cost_rows.append((key.replace("_", " "), gname, f"{tgt:g}", mth,
                                      f"{rt:.0e}", f"{1e6 * w:.1f}", _set_of(mth, n)))
                else:
                    w, mth, rt = float("nan"), "not reached", float("nan")
                    cost_rows.append((key.replace("_", " "), gname, f"{tgt:g}", "not reached",
                                      "-", "-", "-"))
                headline[f"{key}|{gname}|{tgt:g}"] = dict(wall_per_point=w, method=mth, rtol=rt)
    return cost_rows, headline


def _set_of(method, n):
    if method.startswith("scipy") or "kvaerno5" in method:
        return f"{n} random points"
    if "no events" in method:
        return f"{n} (random + hard)"
    return f"{n} (random + hard)"


COST_HEADER = ["error", "group", "target", "best method", "rtol", "us / trajectory",
               "point set"]


def checks_and_regression(one, kp, exact_row):
    """Checks and regression entries from the measured rows (a pure function of the
    numbers, so a saved result can be re-checked: `recheck`)."""
    checks, reg = [], {}
    for r in one:
        tag = f"one|{r['method']}|{_f(r['rtol']):.0e}"
        reg[tag + "|max_error"] = V.regression(_f(r["max_error"]), "upper", 10.0, 1e-13)
        reg[tag + "|median_error"] = V.regression(_f(r["median_error"]), "upper", 10.0, 1e-14)
        if _f(r["nfev_mean"]) > 0:
            reg[tag + "|nfev_mean"] = V.regression(_f(r["nfev_mean"]), "rel", 0.2)
        reg[tag + "|failures"] = V.regression(r["failures"], "upper", 1.0, 0)
    for r in kp:
        if np.isfinite(_f(r["median_error"])):
            reg[f"k|{r['method']}|{_f(r['rtol']):.0e}|median_error"] = V.regression(
                _f(r["median_error"]), "upper", 100.0, 1e-12)
    methods = list(dict.fromkeys(r["method"] for r in one))
    tight_med = {}
    for mth in methods:
        rr = sorted((r for r in one if r["method"] == mth), key=lambda r: -_f(r["rtol"]))
        tight_med[mth] = _f(rr[-1]["median_error"])
    for mth in methods:
        rr = sorted((r for r in one if r["method"] == mth), key=lambda r: -_f(r["rtol"]))
        tight = rr[-1]
        rt = f"{_f(tight['rtol']):.0e}"
        tight_rows = [r for r in rr if _f(r["rtol"]) <= 1e-6]
        nfail = sum(r["failures"] for r in tight_rows)
        checks.append(V.check(f"{mth}: solves that failed (rtol <= 1e-6)", nfail == 0, nfail,
                              "0", KNOWN_WP if "no events" not in mth else KNOWN_NOEV,
                              ceiling=WP_FAIL_CEILING["no events" if "no events" in mth
                                                      else "events"]))
        loose = [r for r in rr if _f(r["rtol"]) > 1e-6]
        nfl = sum(r["failures"] for r in loose)
        if loose:
            checks.append(V.check(
                f"{mth}: solves that failed (rtol > 1e-6: "
                + ", ".join(f"{r['failures']}/{r['n_points']} at {_f(r['rtol']):.0e}"
                            for r in loose) + ")", nfl == 0,
                nfl, "0", KNOWN_LOOSE, ceiling=nfl_ceiling(loose)))
        if "no events" in mth:
            base = mth.replace(" (no events)", "")
            ref = tight_med.get(base, float("nan"))
            checks.append(V.check(
                f"{mth}: accuracy lost without event location (median error at rtol {rt} "
                f"against {base} with events)", _f(tight["median_error"]) >= 10 * ref,
                _f(tight["median_error"]), f">= 10 x {ref:.1e} (the event-located solve)"))
        else:
            med_ok = _f(tight["median_error"]) <= 1e-10
            checks.append(V.check(f"{mth}: median error at rtol {rt}", med_ok,
                                  _f(tight["median_error"]),
                                  "<= 1e-10 (tolerance proportionality, typical point)"))
            # The criterion was wrong (it asked 1e-8 at the wall circle): there the map
            # depends on the orbit label to the power 1/2, so the error of a solve at
            # tolerance tol scales as sqrt(tol) (float64 rounding of the input alone gives
            # ~1e-8). The bound is the never-silent one, 30 sqrt(max(rtol, atol)).
            tol = max(_f(tight["rtol"]), _f(tight["atol"]) if "atol" in tight else 0.0)
            bound = 30.0 * np.sqrt(tol)
            checks.append(V.check(f"{mth}: max error at rtol {rt} (hard points included)",
                                  _f(tight["max_error"]) <= bound, _f(tight["max_error"]),
                                  f"<= 30 sqrt(rtol) = {bound:.1e} (the wall circle is "
                                  "square-root conditioned)"))
            mm = max((r["crossing_mismatches"] for r in rr if _f(r["rtol"]) <= 1e-6), default=0)
            checks.append(V.check(f"{mth}: crossing counts equal the exact count over (0, "
                                  "theta], up to 1e-9 in phase (rtol <= 1e-6)",
                                  mm == 0, mm, "0 mismatches"))
    checks.append(V.check(
        "exact map vs 50-digit mpmath (work-precision points)",
        _f(exact_row["max_error"]) <= 1e-8 * (1 + THETA) / EPS
        and _f(exact_row["median_error"]) <= 1e-15,
        _f(exact_row["max_error"]),
        f"max <= 1e-8 (1 + theta) / eps = {1e-8 * (1 + THETA) / EPS:.1e} (the wall circle is "
        "square-root conditioned: the hard-case bound), median <= 1e-15"))
    return checks, reg


#: Cost of events: Dopri8 with event location against scipy DOP853 with terminal events,
#: on the same random points, rtol COST_RTOLS, atol = rtol x ATOL_FACTOR. The ratio of
#: right-hand-side evaluations at equal median error (Dopri8's nfev interpolated in
#: log-log at each scipy median error) must stay <= COST_RATIO_MAX at scipy's rtol <= 1e-8.
COST_RTOLS = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)
COST_RATIO_MAX = 1.5


def _method(backend, solver, rtol, events):
    """The integrator method of one row (atol = rtol * ATOL_FACTOR)."""
    if backend == "scipy":
        return Scipy(method=solver, rtol=rtol, atol=rtol * ATOL_FACTOR)
    return Diffrax(solver=solver, rtol=rtol, atol=rtol * ATOL_FACTOR, events=events)


def events_cost(n_points: int) -> list[dict]:
    """The measured rows of the cost-of-events comparison."""
    p = compare.random_points(n_points, 11)
    rows = []
    for backend, solver in V.sweep((("diffrax", "dopri8"), ("scipy", "DOP853")),
                                   "val_work_precision: cost of events", unit="method"):
        for rt in COST_RTOLS:
            m = compare.measure(p, AXIS, EPS, THETA, method=_method(backend, solver, rt, True),
                                repeats=1)
            rows.append(dict(method=f"{backend} {solver}", rtol=rt, n_points=len(p),
                             median_error=m.median_error, nfev_mean=m.nfev_mean,
                             failures=m.failures))
    return rows


def events_cost_ratios(rows: list[dict]) -> list[dict]:
    """Per scipy row: Dopri8's nfev at scipy's median error and the ratio (NaN where the
    Dopri8 sweep does not bracket that error)."""
    d8 = sorted((r for r in rows if r["method"] == "diffrax dopri8" and r["median_error"] > 0),
                key=lambda r: -r["median_error"])
    le = np.log([r["median_error"] for r in d8])
    ln = np.log([r["nfev_mean"] for r in d8])
    out = []
    for r in rows:
        if r["method"] != "scipy DOP853" or not r["median_error"] > 0:
            continue
        x = np.log(r["median_error"])
        if len(le) >= 2 and le.min() <= x <= le.max():
            n8 = float(np.exp(np.interp(-x, -le, ln)))
        else:
            n8 = float("nan")
        out.append(dict(rtol=r["rtol"], median_error=r["median_error"],
                        scipy_nfev=r["nfev_mean"], dopri8_nfev=n8,
                        ratio=n8 / r["nfev_mean"]))
    return out


def events_cost_markdown(ratios: list[dict], n_points: int) -> str:
    """The cost-of-events paragraph and table."""
    head = (f"**Cost of events** ({n_points} random points, the same for both; rtol "
            f"{COST_RTOLS[0]:g}..{COST_RTOLS[-1]:g}, atol = rtol x {ATOL_FACTOR:g}): Dopri8 "
            "with event location (`locate='step'`: the crossing found by Newton iterations "
            "of single steps back from the step end past it; segments restart with the "
            "previous passage's mean step) against scipy DOP853 with terminal events, "
            "evaluations at equal median error (Dopri8 interpolated in log-log; n/a where "
            "its sweep does not reach scipy's error). Criterion: <= "
            f"{COST_RATIO_MAX:g} at scipy rtol <= 1e-8.")
    table = V.md_table(
        ["scipy rtol", "median error", "scipy nfev", "Dopri8 nfev", "ratio"],
        [(f"{q['rtol']:.0e}", f"{q['median_error']:.1e}", f"{q['scipy_nfev']:.0f}",
          f"{q['dopri8_nfev']:.0f}" if np.isfinite(q["dopri8_nfev"]) else "n/a",
          f"{q['ratio']:.2f}" if np.isfinite(q["ratio"]) else "n/a") for q in ratios])
    return head + "\n\n" + table


def events_cost_checks(rows: list[dict]):
    ratios = events_cost_ratios(rows)
    tight = [q for q in ratios if q["rtol"] <= 1e-8 and np.isfinite(q["ratio"])]
    worst = max((q["ratio"] for q in tight), default=float("nan"))
    checks = [V.check(
        "cost of events: Dopri8 nfev / scipy DOP853 nfev at equal median error (scipy rtol "
        "<= 1e-8, same random points)", worst <= COST_RATIO_MAX, worst,
        f"<= {COST_RATIO_MAX:g}")]
    reg = {f"cost|{q['rtol']:.0e}|ratio": V.regression(q["ratio"], "rel", 0.25)
           for q in ratios if np.isfinite(q["ratio"])}
    return checks, reg, ratios


def recheck(section: dict) -> dict:
    """Recompute the checks and regression entries of a saved result of this script."""
    nb = section["numbers"]
    checks, reg = checks_and_regression(nb["one_rotation"], nb["k_periods"], nb["exact"])
    ec_md = ""
    if "events_cost" in nb:
        ec_checks, ec_reg, ratios = events_cost_checks(nb["events_cost"])
        checks, reg = checks + ec_checks, {**reg, **ec_reg}
        ec_md = events_cost_markdown(ratios, nb["events_cost"][0]["n_points"]) + "\n\n"
    section["checks"], section["regression"] = V.jsonable((checks, reg))
    rows, head = cost_of_accuracy(nb["one_rotation"])
    nb["cost_of_accuracy"] = V.jsonable(head)
    md = section["markdown"]
    a = md.index("**Cost of accuracy**")
    a = md.index("| error |", a)
    b = md.index("Compile times", a)
    section["markdown"] = (md[:a] + V.md_table(COST_HEADER, rows) + "\n\nThe point sets "
                           "differ (scipy and Kvaerno5: random points only; the max error of "
                           "the other diffrax solvers includes the hard points, where a few "
                           "event locations fail): compare max-error rows with that in mind; "
                           "the median rows are comparable.\n\n" + ec_md + md[b:])
    return section


def _method_styles(methods):
    """Colour, line and marker of each method: events solid, no events dashed, scipy
    dotted."""
    colours = [f"C{i}" for i in range(10)] + ["#000000", "#7a5c00"]
    markers = "os^vD<>ph*XP"
    return {m: dict(color=colours[i % 12], ls="--" if "no events" in m else
                    (":" if m.startswith("scipy") else "-"), marker=markers[i % 12])
            for i, m in enumerate(methods)}


def _wp_panel(ax, rows, methods, style, xkey, ykey, title, ref=None):
    for mth in methods:
        rr = [r for r in rows if r["method"] == mth and r[xkey] > 0 and r["failures"] == 0]
        if rr:
            ax.loglog([r[xkey] for r in rr], [max(r[ykey], 1e-17) for r in rr], label=mth,
                      **style[mth])
    if ref is not None:
        ax.loglog([ref[0]], [max(ref[1], 1e-17)], "k*", ms=18, ls="none",
                  label="exact map (error vs 50-digit mpmath)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)


def _figures(one, kp, exact_row, exact_k_wall, cfg, out, counts):
    """The two work-precision figures (talk style, 300 dpi PNG); **returns** their names."""
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(r["method"] for r in one))
    style = _method_styles(methods)
    err_unit = " (units of L)"
    with V.talk_style():
        fig, axs = plt.subplots(2, 2, figsize=(17, 11.5))
        _wp_panel(axs[0, 0], one, methods, style, "wall_per_point", "max_error",
                  "max error against wall time", (exact_row["wall_per_point"],
                                                  exact_row["max_error"]))
        _wp_panel(axs[0, 1], one, methods, style, "wall_per_point", "median_error",
                  "median error against wall time", (exact_row["wall_per_point"],
                                                     exact_row["median_error"]))
        _wp_panel(axs[1, 0], one, methods, style, "nfev_mean", "max_error",
                  "max error against RHS evaluations")
        _wp_panel(axs[1, 1], one, methods, style, "nfev_mean", "median_error",
                  "median error against RHS evaluations")
        for a in axs[0]:
            a.set_xlabel("wall time per trajectory (s, after warm-up)")
        for a in axs[1]:
            a.set_xlabel("right-hand-side evaluations per trajectory (mean)")
        for a, what in ((axs[0, 0], "max"), (axs[1, 0], "max"), (axs[0, 1], "median"),
                        (axs[1, 1], "median")):
            a.set_ylabel(f"{what} error vs exact map{err_unit}")
        h, lab = axs[0, 0].get_legend_handles_labels()
        fig.legend(h, lab, loc="outside right center", title="method (rtol sweep)")
        fig.suptitle(
            rf"Work-precision, one rotation about {AXIS}: $\epsilon$ = {EPS:g}, "
            rf"$\theta$ = {THETA:g} rad; {counts['points']} points "
            f"({counts['points'] - cfg['n_random']} at hard places)\n"
            f"scipy on {counts['scipy']}, Kvaerno5 on {counts['kvaerno']}, no events on "
            f"{counts['noev']} random points; rtol {cfg['rtols'][0]:g} ... "
            f"{cfg['rtols'][-1]:g}, atol = {ATOL_FACTOR:g} rtol")
        f1 = V.save_png(fig, out, "work_precision_one_rotation.png")

        k = cfg["k"]
        fig, axs = plt.subplots(1, 2, figsize=(17, 6.8))
        _wp_panel(axs[0], kp, methods, style, "wall_per_point", "max_error",
                  f"max error after {k} periods")
        _wp_panel(axs[1], kp, methods, style, "wall_per_point", "median_error",
                  f"median error after {k} periods")
        for a, what in zip(axs, ("max", "median"), strict=True):
            a.axvline(exact_k_wall, color="k", lw=1.5, ls="-.", label="exact map (wall time)")
            a.set_xlabel(f"wall time per trajectory of {k} periods (s)")
            a.set_ylabel(f"{what} error vs exact trajectory{err_unit}")
        h, lab = axs[0].get_legend_handles_labels()
        fig.legend(h, lab, loc="outside right center", title="method (rtol sweep)")
        fig.suptitle(plotting.param_title(None, Protocol(EPS, EPS, TZ, TX), k,
                                          prefix="Work-precision over whole periods")
                     + "\nintegrated trajectory never reset (chaotic amplification included)")
        f2 = V.save_png(fig, out, "work_precision_k_periods.png")
    return f1, f2


class _PointSets(NamedTuple):
    """The points of the sweep: all of them (`all`), and the subsets of the solvers that
    cannot run on every hard place (`scipy`, `kvaerno`, `noev`: the solves without events)."""

    all: np.ndarray
    scipy: np.ndarray
    kvaerno: np.ndarray
    noev: np.ndarray


def _point_sets(cfg) -> _PointSets:
    """The sweep's points (`wp_points`) and the subsets of the slow or fragile solvers."""
    pts = wp_points(cfg["n_random"])
    # scipy on random points only: at the poles (a stagnation point on the boundary,
    # g = y + delta = 0 at t = 0) its terminal event fires at once after every restart, so
    # one point runs to reference.MAX_SEGMENTS = 100,000 solve_ivp calls (measured: two
    # pole points did not finish one rotation in 200 s).
    sub_s = pts[: cfg["n_scipy"]]
    # Kvaerno5 on random points only: on the wall circle at rtol 1e-12 its step control
    # runs into max_steps (measured: 45,000 accepted and 57,000 rejected steps for one
    # rotation, 16 of 16 points failed), which would dominate the whole batch.
    sub_k = pts[: cfg["n_kvaerno"]]
    # Without events the step control fights the jump at every crossing (Dopri8 at rtol
    # 1e-12: ~100x the steps of the event-located solve): a subsample with hard points.
    sub_n = _subsample(pts, cfg["n_noev"], cfg["n_random"], seed=6)
    return _PointSets(pts, sub_s, sub_k, sub_n)


def _exact_reference(pts) -> dict:
    """The exact map's point of the figures: its best wall time per point of one rotation
    (of 5, after a warm-up call) and its error against 50-digit mpmath on a subsample."""
    exact.rotate(pts, AXIS, EPS, THETA).block_until_ready()
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        exact.rotate(pts, AXIS, EPS, THETA).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    mp_sub = pts[:: max(1, len(pts) // 60)]
    e_mp = np.linalg.norm(np.asarray(exact.rotate(mp_sub, AXIS, EPS, THETA))
                          - mpref.rotate(mp_sub, AXIS, EPS, THETA), axis=1)
    return dict(method="exact map", wall_per_point=best / len(pts),
                max_error=float(e_mp.max()), median_error=float(np.median(e_mp)),
                n_points=len(pts), n_mp=len(mp_sub))


def _configs(cfg) -> list[tuple[str, str, bool]]:
    """The swept configurations `(backend, solver, events)`."""
    return ([("diffrax", s, True) for s in cfg["events"]]
            + [("diffrax", s, False) for s in cfg["no_events"]]
            + [("scipy", s, True) for s in cfg["scipy"]])


def _label(backend, solver, events) -> str:
    return f"{backend} {solver}" + ("" if events else " (no events)")


def _one_rotation(cfg, P: _PointSets, log) -> list[dict]:
    """One rotation by every configuration at every rtol (`compare.measure`): a row each."""
    one = []
    for backend, solver, events in V.sweep(_configs(cfg), "val_work_precision: one rotation",
                                           unit="method"):
        p = (P.scipy if backend == "scipy" else P.kvaerno if solver == "kvaerno5"
             else P.all if events else P.noev)
        t0 = time.perf_counter()
        for rt in cfg["rtols"]:
            m = compare.measure(p, AXIS, EPS, THETA, method=_method(backend, solver, rt, events),
                                repeats=cfg["repeats"])
            d = m.to_dict()
            d["method"] = _label(backend, solver, events)
            one.append(d)
        log(f"[wp] {backend} {solver} events={events}: {time.perf_counter() - t0:.1f} s")
    return one


def _k_periods_row(p, backend, solver, events, rt, k) -> dict:
    """`k` periods of the integrated trajectory against the exact one (`compare.compare`)
    for one configuration and rtol; a configuration the integrator rejects is recorded as
    failed, with its message."""
    head = dict(method=_label(backend, solver, events), backend=backend, solver=solver,
                events=events, rtol=rt, n_points=len(p))
    try:
        c = compare.compare(p, Protocol(EPS, EPS, TZ, TX), k,
                            method=_method(backend, solver, rt, events))
    except ValueError as e:
        # compare.compare keeps integrated points up to 1e-6 outside the tumbler
        # but the integrators reject them beyond 1e-9 (a loose rtol drifts out):
        # record the configuration as failed, with the message.
        return dict(head, max_error=float("nan"), median_error=float("nan"),
                    nfev_mean=float("nan"), wall_per_point=float("nan"), compile_time=0.0,
                    failures=len(p), error=str(e)[:300])
    s = c.summary()
    return dict(head, max_error=s["period_max"][-1], median_error=s["period_median"][-1],
                max_error_per_period=s["period_max"],
                median_error_per_period=s["period_median"],
                nfev_mean=s["nfev_mean"], wall_per_point=c.wall_per_trajectory,
                compile_time=c.compile_time, failures=c.failures)


def _k_periods(cfg, P: _PointSets, log) -> list[dict]:
    """`cfg["k"]` periods by every configuration (scipy: every other rtol, on fewer
    points): a row each (`_k_periods_row`)."""
    kp = []
    for backend, solver, events in V.sweep(_configs(cfg), "val_work_precision: k periods",
                                           unit="method"):
        p = (P.all[: cfg["n_k_scipy"]] if backend == "scipy"
             else P.kvaerno if solver == "kvaerno5" else P.all if events else P.noev)
        rts = cfg["k_rtols"] if backend == "diffrax" else cfg["k_rtols"][1::2]
        for rt in rts:
            kp.append(_k_periods_row(p, backend, solver, events, rt, cfg["k"]))
        log(f"[wp] k periods: {backend} {solver} events={events} done")
    return kp


def _exact_k_wall(pk, k) -> float:
    """Wall time per point of `k` periods of the exact map (after a warm-up call)."""
    exact.period_map(pk, Protocol(EPS, EPS, TZ, TX), k).block_until_ready()
    t0 = time.perf_counter()
    exact.period_map(pk, Protocol(EPS, EPS, TZ, TX), k).block_until_ready()
    return (time.perf_counter() - t0) / len(pk)


def _markdown(cfg, P: _PointSets, exact_row, one, cost_rows, ec_ratios) -> list[str]:
    """The section's text: what was measured, the cost of accuracy, the events' cost, the
    compile times and every one-rotation measurement."""
    pts = P.all
    wp_rows = [(r["method"], f"{r['rtol']:.0e}", r["n_points"], f"{r['max_error']:.1e}",
                f"{r['median_error']:.1e}",
                f"{r['nfev_mean']:.0f}" if r["nfev_mean"] > 0 else "n/a",
                f"{1e6 * r['wall_per_point']:.1f}", f"{r['compile_time']:.1f}",
                r["crossing_mismatches"], r["failures"]) for r in one]
    compile_rows = sorted({(r["method"], f"{r['compile_time']:.1f}") for r in one
                           if r["rtol"] == cfg["rtols"][0] and r["compile_time"] > 0})
    return [
        f"What: {len(pts)} points ({cfg['n_random']} random, {len(pts) - cfg['n_random']} hard "
        "cases of `hard_places.fixed` (Kvaerno5: random points only, see below) without "
        f"{', '.join(WP_EXCLUDED)}, where the ODE "
        "solution is not unique or the crossing is tangent: see the hard-case section); "
        f"scipy on {len(P.scipy)} random points, Kvaerno5 on {len(P.kvaerno)}, the solves "
        f"without events on {len(P.noev)} (slow per point). One rotation about {AXIS} "
        f"(eps {EPS}, theta {THETA} rad) and "
        f"{cfg['k']} periods of (45 deg, 65 deg). rtol "
        f"{', '.join(f'{r:.0e}' for r in cfg['rtols'])}, "
        f"atol = rtol x {ATOL_FACTOR:g}. Wall time per trajectory: after a warm-up call, "
        f"minimum of {cfg['repeats']} repeat(s); compile time apart. Exact map: "
        f"{1e6 * exact_row['wall_per_point']:.3f} us per rotation per point, max error "
        f"{exact_row['max_error']:.1e} against 50-digit mpmath ({exact_row['n_mp']} points).",
        "",
        "scipy runs on random points only: at the poles (a stagnation point on the "
        "boundary) the reference integrator's terminal event fires again right after each "
        "restart, up to 100,000 segments per rotation (two pole points did not finish one "
        "rotation in 200 s).",
        "",
        "Kvaerno5 (implicit) runs on random points only: on the wall circle (rho = L) at "
        "rtol 1e-12 its step-size control rejects about as many steps as it accepts and hits "
        "max_steps (measured: 45,000 accepted, 57,000 rejected steps, all 16 points failed).",
        "",
        "**Cost of accuracy** (cheapest configuration of the sweep whose error over the "
        "point set is below the target; wall time per trajectory of one rotation, "
        "microseconds, this machine):",
        "",
        V.md_table(COST_HEADER, cost_rows),
        "",
        "The point sets differ (scipy and Kvaerno5: random points only; the max error of "
        "the other diffrax solvers includes the hard points, where a few event locations "
        "fail): compare max-error rows with that in mind; the median rows are comparable.",
        "",
        events_cost_markdown(ec_ratios, cfg["n_cost"]),
        "",
        "Compile times (first call, seconds): "
        + ", ".join(f"{m} {t}" for m, t in compile_rows) + ".",
        "",
        "<details><summary>All one-rotation measurements</summary>",
        "",
        V.md_table(["method", "rtol", "points", "max err", "median err", "nfev", "us/traj",
                    "compile s", "crossing mismatches", "failures"], wp_rows),
        "",
        "</details>",
    ]


def run(mode: str, out: Path) -> dict:
    """This section: the exact map's reference, one rotation and `k` periods by every
    configuration, the figures, the cost of accuracy and of events, the checks."""
    cfg = _config(mode)
    t_all = time.perf_counter()
    P = _point_sets(cfg)
    log = print
    exact_row = _exact_reference(P.all)
    one = _one_rotation(cfg, P, log)
    kp = _k_periods(cfg, P, log)
    exact_k_wall = _exact_k_wall(P.all, cfg["k"])
    f1, f2 = _figures(one, kp, exact_row, exact_k_wall, cfg, out,
                      counts=dict(points=len(P.all), scipy=len(P.scipy),
                                  kvaerno=len(P.kvaerno), noev=len(P.noev)))
    cost_rows, headline = cost_of_accuracy(one)
    checks, reg = checks_and_regression(one, kp, exact_row)
    t0 = time.perf_counter()
    ec_rows = events_cost(cfg["n_cost"])
    ec_checks, ec_reg, ec_ratios = events_cost_checks(ec_rows)
    checks += ec_checks
    reg.update(ec_reg)
    log(f"[wp] cost of events: {time.perf_counter() - t0:.1f} s")
    md = _markdown(cfg, P, exact_row, one, cost_rows, ec_ratios)
    return V.section(NAME, TITLE, mode, md, figures=[f1, f2],
                     checks=checks, regression=reg,
                     numbers=dict(exact=exact_row, one_rotation=one, k_periods=kp,
                                  events_cost=ec_rows,
                                  exact_k_wall_per_point=exact_k_wall, cost_of_accuracy=headline,
                                  config={k: list(v) if isinstance(v, tuple) else v
                                          for k, v in cfg.items()},
                                  wall_s=time.perf_counter() - t_all))


def main(argv=None) -> int:
    """`python validation/val_work_precision.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
