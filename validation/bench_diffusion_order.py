"""Orders of weak convergence of the Fickian diffusion methods, fitted with standard errors.

The sibling of `bench_diffusion_weak.py` (which compares the two methods at equal cost and
error on 4,900 tracers, where the split scheme's errors sit below the noise): here the
sample is large enough, and the step range wide enough, to fit orders.

Case: Fig. 2(b)'s protocol (45, 65 deg, eps 0.15), `D` in the flowing layer only
(Pe `1/D`), the paper's tracers on shell `Rbar = 0.7` (`shells.seed_tracers`, `N = 14`,
`M = 10`: 19,600 per replica), `P` periods. Statistics after `P` periods:

- `I`: the intensity of segregation on the band `Rbar +- w` (`analysis.band`,
  `band_intensity`, 14 x 14 bins), per replica of 19,600 tracers (its mean over replicas);
- `msd`: the mean square shell-label change `E (L - Rbar)^2`;
- `band`: the fraction in the band `|L - Rbar| <= w`;
- `layer`: the fraction in a flowing layer of either rotation.

**Steps.** A step is a pair `(n_z, n_x)` of steps per rotation with `n_x / n_z` close to
`theta_x / theta_z = 13/9`, so both rotations' steps `h_z = theta_z / n_z`,
`h_x = theta_x / n_x` are within 4% of each other; `h` is their mean
`(theta_z + theta_x) / (n_z + n_x)` (the option `dt` of the methods is
`max(h_z, h_x)`, which gives these counts).

**Split scheme: the fit.** Every step runs `R` independent replicas (all samples
independent); the mean `m(h)` of each statistic over the steps `h <= fit_h_max` (0.2: the
coarsest pair, `h = 0.38 = 0.8 eps pi`, has fewer than two grid times per layer passage and
lies outside the asymptotic range; it is shown, not fitted) is fitted by weighted least
squares to
`m(h) = m0 + C h^p` (`scipy.optimize.curve_fit`, the sample sd as weights, absolute):
`m0` is the Richardson-type extrapolation to `h = 0`, `p` the order (held in
`[P_MIN, P_MAX]`; at a bound it is not resolved), with their standard errors from the
covariance, and `chi2 / dof` the fit's consistency; the weak error at `h` is
`m(h) - m0`. The fits with `p` held at 1 and at 2 are given too (their `chi2`).

**The SDE** (diffrax, Heun on the drift, the Fickian form) is about 100 times as costly: it
runs one sample of `n_sde` tracers at steps down to `h_sde_min`, all steps on one Brownian
path per tracer (the tree resolved at the smallest step): its *paired* differences to the
smallest step give its order precisely (`m(h) - m(h_min) = C (h^p - h_min^p)`); its
errors against the split scheme's `m0` (independent) show the offset, with the sd of that
comparison.

**Cost**: seconds per tracer-period (wall and CPU) of the periods after the first (the
run goes period by period, bitwise one call; the first period's call compiles), in exact
periods (the closed-form map on the same tracers in the same run).

Writes `OUT/bench_diffusion_order.json`, `OUT/bench_diffusion_order.md` and
`FIG/diffusion_weak_order.{png,pdf}` (`_quick` appended in quick mode).

Usage: `python validation/bench_diffusion_order.py [--quick | --full] [--out DIR]
[--figures DIR] [--replicas 24] ...`; in code, `run(mode, out, **options)`.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import harness as V
import jax
import numpy as np

import tumbler_ode
from tumbler_ode import Protocol, exact, plotting
from tumbler_ode.analysis import band
from tumbler_ode.core import model, shells
from tumbler_ode.effects import diffusion, splitting

CASE = dict(eps=0.15, theta_z_deg=45.0, theta_x_deg=65.0, rbar=0.7, width=0.05, bins=14)
#: the step pairs (n_z, n_x)
PAIRS = ((2, 3), (4, 6), (5, 7), (7, 10), (9, 13), (14, 20), (18, 26), (36, 52), (72, 104),
         (144, 208))
FULL = dict(N=14, M=10, replicas=24, periods=2, D=1e-3, seed=11, split_pairs="0-8",
            sde_pairs="4-9", sde_M=7, solver="heun", boot=40, fit_h_max=0.2)
QUICK = dict(N=6, M=4, replicas=3, periods=2, split_pairs="0-4", sde_pairs="4-6", sde_M=2,
             boot=8)
STATS = ("I", "msd", "band", "layer")
#: the range of the fitted orders (a fit at a bound: the order is not resolved)
P_MIN, P_MAX = 0.25, 5.0
LABELS = {"I": "intensity of segregation I on the band",
          "msd": r"mean square label change $E(L-\bar R)^2$",
          "band": r"fraction in the band $|L-\bar R|\leq w$",
          "layer": "fraction in a flowing layer"}


def _pairs(spec) -> list[tuple[int, int]]:
    a, b = (int(x) for x in str(spec).split("-"))
    return list(PAIRS[a:b + 1])


def _h_and_dt(pr, pair):
    tz, tx = float(pr.theta_z), float(pr.theta_x)
    nz, nx = pair
    dt = max(tz / nz, tx / nx)
    # the methods' step counts, ceil(theta / dt), are the pair
    assert (math.ceil(tz / dt - 1e-12), math.ceil(tx / dt - 1e-12)) == pair, pair
    return (tz + tx) / (nz + nx), dt


def _per_tracer(q, pr):
    eps, rbar, w = float(pr.eps_z), CASE["rbar"], CASE["width"]
    L = np.asarray(shells.shell_label(q, eps))
    lay = np.asarray(model.in_layer(q, "z", eps)) | np.asarray(model.in_layer(q, "x", eps))
    return {"msd": (L - rbar) ** 2, "band": (np.abs(L - rbar) <= w).astype(float),
            "layer": lay.astype(float)}


def _intensity(q, gray, pr, n_rep):
    per = len(gray)
    out = []
    for r in range(n_rep):
        i, _, _ = band.band_intensity(q[r * per:(r + 1) * per], gray, CASE["rbar"],
                                      CASE["width"], float(pr.eps_z), N=CASE["bins"])
        out.append(i)
    return np.asarray(out)


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    r = fn()
    return r, time.perf_counter() - t0, time.process_time() - c0


def _exact_cost(pts, pr):
    np.asarray(exact.period_map(pts, pr, 1))
    return V.best_time(lambda: np.asarray(exact.period_map(pts, pr, 1)), 3) / len(pts)


def _fit(h, m, sd, p_fixed=None):
    """`m = m0 + C h^p` by weighted least squares. **Returns:** a dict, or None."""
    from scipy.optimize import curve_fit

    h, m, sd = map(np.asarray, (h, m, sd))
    try:
        if p_fixed is None:
            f = lambda x, m0, c, p: m0 + c * x ** p  # noqa: E731
            c0 = (m[0] - m[-1]) / (h[0] ** 2)
            par, cov = curve_fit(f, h, m, p0=(m[-1], c0, 2.0), sigma=sd,
                                 absolute_sigma=True, maxfev=20000,
                                 bounds=((-np.inf, -np.inf, P_MIN), (np.inf, np.inf, P_MAX)))
        else:
            f = lambda x, m0, c: m0 + c * x ** p_fixed  # noqa: E731
            par, cov = curve_fit(f, h, m, p0=(m[-1], 0.0), sigma=sd, absolute_sigma=True)
    except (RuntimeError, ValueError):
        return None
    res = (m - f(h, *par)) / sd
    dof = len(h) - len(par)
    se = np.sqrt(np.diag(cov))
    out = dict(m0=float(par[0]), m0_se=float(se[0]), C=float(par[1]), C_se=float(se[1]),
               chi2=float(np.sum(res ** 2)), dof=int(dof))
    out["p"], out["p_se"] = (float(par[2]), float(se[2])) if p_fixed is None else \
        (float(p_fixed), 0.0)
    return out


def _self_fit(h, d, sd, h_min):
    """The SDE's paired differences `m(h) - m(h_min) = C (h^p - h_min^p)`."""
    from scipy.optimize import curve_fit

    h, d, sd = map(np.asarray, (h, d, sd))
    ok = np.abs(d) > 2.0 * sd
    if ok.sum() < 2:
        return None
    f = lambda x, c, p: c * (x ** p - h_min ** p)  # noqa: E731
    try:
        (c, p), cov = curve_fit(f, h, d, p0=(d[0] / h[0] ** 2, 2.0), sigma=sd,
                                absolute_sigma=True, maxfev=20000,
                                bounds=((-np.inf, P_MIN), (np.inf, P_MAX)))
    except RuntimeError:
        return None
    res = (d - f(h, c, p)) / sd
    return dict(p=float(p), p_se=float(np.sqrt(cov[1, 1])), C=float(c),
                C_se=float(np.sqrt(cov[0, 0])), resolved=int(ok.sum()),
                chi2=float(np.sum(res ** 2)), dof=len(h) - 2)


def _uptime():
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5
                              ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return str(os.getloadavg())


def _figure(res, fig_dir, suffix):
    import matplotlib.pyplot as plt

    a = res["settings"]
    fig, axes = plt.subplots(2, 2, figsize=(15, 11))
    for ax, k in zip(axes.flat, STATS, strict=True):
        f = res["fits"]["split"][k]
        rows = res["split"]
        h = np.array([r["h"] for r in rows])
        if f:
            ref = "m0 (fit)" if f["resolved"] else "weighted mean"
            e = np.array([r[k]["mean"] - f["ref"] for r in rows])
            s = np.array([math.hypot(r[k]["sd"], f["ref_se"]) for r in rows])
            fit_in = h <= a["fit_h_max"]
            ax.errorbar(h[fit_in], np.abs(e[fit_in]), yerr=2 * s[fit_in], fmt="o", color="C0",
                        ms=7, capsize=3, label=f"split: |m(h) - {ref}|")
            ax.errorbar(h[~fit_in], np.abs(e[~fit_in]), yerr=2 * s[~fit_in], fmt="o",
                        mfc="none", color="C0", ms=8, capsize=3,
                        label=f"split, h > {a['fit_h_max']:g} (not fitted)")
            if f["resolved"]:
                hh = np.geomspace(h.min(), h[fit_in].max(), 50)
                ax.plot(hh, np.abs(f["C"]) * hh ** f["p"], "-", color="C0", lw=2,
                        label=f"split fit: order {f['p']:.2f} $\\pm$ {f['p_se']:.2f}, "
                              f"|C| {abs(f['C']):.2g}")
            else:
                ax.plot([], [], " ", label=f"split: order not resolved (no h dependence, "
                        f"chi2/dof {f['const']['chi2']:.1f}/{f['const']['dof']})")
            ax.plot(h, 2 * s, ":", color="C0", lw=1.2, label="2 sd (split)")
        rs = res["sde"]
        # I depends on the tracer count (its floor): the SDE's sample is compared with the
        # split's m0 only where it has the replicas' size
        if rs and f and (k != "I" or res["n_sde"] == res["n_rep"]):
            hs = np.array([r["h"] for r in rs])
            es = np.array([abs(r[k]["mean"] - f["ref"]) for r in rs])
            ss = np.array([math.hypot(r[k]["sd"], f["ref_se"]) for r in rs])
            ax.errorbar(hs, es, yerr=2 * ss, fmt="s", color="C3", ms=7, capsize=3,
                        label="SDE (Heun, Fickian): |m(h) - split's reference|")
        sf = res["fits"]["sde_self"].get(k)
        if rs:
            hs = np.array([r["h"] for r in rs[:-1]])
            ds = np.array([abs(r[k]["self"]) for r in rs[:-1]])
            dss = np.array([r[k]["self_sd"] for r in rs[:-1]])
            ax.errorbar(hs, ds, yerr=2 * dss, fmt="^", mfc="none", color="C1", ms=8,
                        capsize=3, label=f"SDE: m(h) - m(h={rs[-1]['h']:.3g}), paired")
            if sf:
                ax.plot(hs, np.abs(sf["C"] * (hs ** sf["p"] - rs[-1]["h"] ** sf["p"])), "--",
                        color="C1", lw=1.5,
                        label=f"SDE paired fit: order {sf['p']:.2f} $\\pm$ {sf['p_se']:.2f}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("mean step h (radians of rotation)", fontsize=13)
        ax.set_ylabel("|weak error|", fontsize=13)
        ax.set_title(LABELS[k], fontsize=14)
        ax.tick_params(labelsize=12)
        ax.legend(fontsize=9.5, loc="best", framealpha=0.85)
        ax.grid(alpha=0.3, which="both")
    fig.suptitle(
        f"Weak convergence of Fickian diffusion: Fig. 2(b) protocol "
        f"({CASE['theta_z_deg']:g}, {CASE['theta_x_deg']:g}) deg, eps {CASE['eps']:g}, "
        f"D = {a['D']:g} in the layer (Pe {1 / a['D']:g}), {a['periods']} periods\n"
        f"split: {res['n_split']:,} tracers per step ({a['replicas']} x {res['n_rep']:,} on "
        f"shell {CASE['rbar']:g}); SDE: {res['n_sde']:,} tracers, one Brownian path; "
        f"band +- {CASE['width']:g}; error bars 2 sd", fontsize=14)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return plotting.save_figure(fig, fig_dir / f"diffusion_weak_order{suffix}")


def _md(res) -> str:
    a = argparse.Namespace(**res["settings"])
    out = [f"# Orders of weak convergence (`bench_diffusion_order.py`)\n\n"
           f"Case: {CASE}, D = {a.D:g} in the layer, {a.periods} periods. Split: "
           f"{res['n_split']} tracers per step ({a.replicas} replicas of {res['n_rep']}), "
           f"all steps independent. SDE ({a.solver}, Fickian): {res['n_sde']} tracers, one "
           f"Brownian path per tracer at every step. `uptime` before: "
           f"`{res['uptime_before']}`; after: `{res['uptime_after']}`. Wall {res['wall_s']:.0f}"
           f" s, CPU {res['cpu_s']:.0f} s (this process; niced).\n"]
    out.append("\n## Fitted orders: `m(h) = m0 + C h^p` (split; weighted least squares)\n\n"
               "| statistic | m0 (h -> 0) | order p | C | chi2/dof | chi2/dof at p = 1 | "
               "chi2/dof at p = 2 | SDE paired order | SDE C |\n"
               "|---|---|---|---|---|---|---|---|---|\n")
    for k in STATS:
        f = res["fits"]["split"][k]
        f1, f2 = res["fits"]["split_p1"][k], res["fits"]["split_p2"][k]
        sf = res["fits"]["sde_self"][k]
        cell = (lambda g: f"{g['chi2']:.1f}/{g['dof']}" if g else "-")
        out.append(
            f"| {k} | " + (f"{f['m0']:.6g} +- {f['m0_se']:.2g} | {f['p']:.2f} +- "
                           f"{f['p_se']:.2f} | {f['C']:+.3g} +- {f['C_se']:.2g} | "
                           f"{f['chi2']:.1f}/{f['dof']}" if f else "- | - | - | -")
            + f" | {cell(f1)} | {cell(f2)} | "
            + (f"{sf['p']:.2f} +- {sf['p_se']:.2f} | {sf['C']:+.3g} +- {sf['C_se']:.2g} |"
               if sf else "not resolved (fewer than 2 steps beyond 2 sd) | - |") + "\n")
    out.append(f"\nThe split fits use the steps h <= {a.fit_h_max:g}. Resolved orders "
               "(off the bounds [" f"{P_MIN:g}, {P_MAX:g}], standard error below half the order)"
               ": " + (", ".join(f"{k} {res['fits']['split'][k]['p']:.2f} +- "
                                 f"{res['fits']['split'][k]['p_se']:.2f}" for k in STATS
                                 if (res['fits']['split'][k] or {}).get('resolved'))
                       or "none") + ". Not resolved (the errors are at the noise): "
               + "; ".join(f"{k}: no dependence on h (chi2/dof "
                           f"{f['const']['chi2']:.1f}/{f['const']['dof']} about the weighted "
                           f"mean {f['const']['m']:.5g}), largest deviation "
                           f"{f['max_abs_error']:.2g} (sd {f['max_abs_error_sd']:.2g}, "
                           f"h = {f['max_abs_error_h']:.3g})"
                           for k in STATS
                           if (f := res['fits']['split'][k]) and not f.get('resolved'))
               + ".\n")
    out.append("\n## Split: every step (errors against m0 where the order is resolved, else "
               "against the weighted mean of the fitted steps)\n\n| n_z, n_x | h | "
               + " | ".join(f"{k}: m(h) - ref (sd)" for k in STATS)
        + " | us per tracer-period (wall) | exact periods |\n|---|---|"
        + "---|" * len(STATS) + "---|---|\n")
    for r in res["split"]:
        cells = []
        for k in STATS:
            f = res["fits"]["split"][k]
            e = r[k]["mean"] - f["ref"] if f else float("nan")
            cells.append(f"{e:+.3g} ({r[k]['sd']:.2g}, {e / r[k]['sd']:+.1f} sd)")
        out.append(f"| {r['pair'][0]}, {r['pair'][1]} | {r['h']:.4f} | " + " | ".join(cells)
                   + f" | {1e6 * r['wall_per_tracer_period']:.3g} | "
                     f"{r['exact_periods']:.3g} |\n")
    eq = res.get("equal_error")
    if eq:
        out.append(f"\n## Equal error (msd)\n\nThe split scheme's msd at every fitted step, up "
                   f"to h = {eq['split_h']:.3g} ({eq['split_exact_periods']:.3g} exact periods "
                   f"per tracer-period), is within {eq['bound']:.2g} of the weighted mean of "
                   f"those steps (the largest deviation or 2 sd, whichever is larger). The SDE's "
                   f"paired fit reaches that error at h = {eq['sde_h']:.3g}, where it costs "
                   f"~{eq['sde_exact_periods']:.3g} exact periods (log-interpolated): "
                   f"{eq['ratio']:.3g} times the split scheme at no larger error.\n")
    if res["sde"]:
        out.append("\n## SDE: every step (error against the split's reference; paired "
                   "difference to its smallest step; I: the SDE's sample has other tracer counts"
                   " per bin than the split's replicas, so only its paired differences "
                   "count)\n\n| n_z, n_x | h | " + " | ".join(
                       f"{k}: m(h) - ref (sd) / paired (sd)" for k in STATS)
                   + " | us per tracer-period (wall) | exact periods |\n|---|---|"
                   + "---|" * len(STATS) + "---|---|\n")
        for r in res["sde"]:
            cells = []
            for k in STATS:
                f = res["fits"]["split"][k]
                e = r[k]["mean"] - f["ref"] if f else float("nan")
                cells.append(f"{e:+.3g} ({math.hypot(r[k]['sd'], f['ref_se'] if f else 0):.2g})"
                             f" / {r[k]['self']:+.3g} ({r[k]['self_sd']:.2g})")
            out.append(f"| {r['pair'][0]}, {r['pair'][1]} | {r['h']:.4f} | "
                       + " | ".join(cells) + f" | {1e6 * r['wall_per_tracer_period']:.3g} | "
                                             f"{r['exact_periods']:.3g} |\n")
    return "".join(out)


def _equal_error(res) -> dict | None:
    """The SDE step whose paired-fit msd error `|C| h^p` equals the split scheme's largest
    msd deviation over its fitted steps, its cost, and the ratio to the split's coarsest
    fitted step."""
    f, sf = res["fits"]["split"]["msd"], res["fits"]["sde_self"]["msd"]
    if not (f and sf and res["sde"]):
        return None
    h_max = res["settings"]["fit_h_max"]
    rows = [r for r in res["split"] if r["h"] <= h_max]
    coarse = max(rows, key=lambda r: r["h"])
    bound = max(f["max_abs_error"], 2 * f["max_abs_error_sd"])
    h_star = (bound / abs(sf["C"])) ** (1.0 / sf["p"])
    hs = np.log([r["h"] for r in res["sde"]])
    cs = np.log([r["exact_periods"] for r in res["sde"]])
    o = np.argsort(hs)
    cost = float(np.exp(np.interp(math.log(h_star), hs[o], cs[o])))
    res["equal_error"] = dict(bound=bound, split_h=coarse["h"],
                              split_exact_periods=coarse["exact_periods"], sde_h=h_star,
                              sde_exact_periods=cost, ratio=cost / coarse["exact_periods"])
    return res["equal_error"]


def run(mode: str, out: Path, figures: Path | None = None, **options) -> dict:
    """Measure, fit, write the JSON, the tables and the figure; return the numbers."""
    a = V.settings(mode, FULL, QUICK, options)
    out = Path(out)
    fig_dir = Path(figures) if figures is not None else (
        out if mode == "quick" else V.committed("figures"))
    up0 = _uptime()
    t_start, c_start = time.perf_counter(), time.process_time()
    pr = Protocol.symmetric_deg(CASE["eps"], CASE["theta_z_deg"], CASE["theta_x_deg"])
    one, gray = shells.seed_tracers(CASE["rbar"], CASE["eps"], a.N, a.M)
    one, gray = np.asarray(one), np.asarray(gray)
    n_rep = len(one)
    pts = np.tile(one, (a.replicas, 1))
    per_exact = _exact_cost(pts, pr)
    split_rows = []
    for i, pair in enumerate(_pairs(a.split_pairs)):
        h, dt = _h_and_dt(pr, pair)
        # period by period (bitwise one call): the first compiles, the others are timed
        key = a.seed + 100 * i
        r = splitting.period_map(pts, pr, 1, D=a.D, key=key, dt=dt).points
        r, wall, cpu = _timed(lambda dt=dt, key=key, r=r: splitting.period_map(
            r, pr, a.periods - 1, D=a.D, key=key, dt=dt, first_period=1).points)
        s = _per_tracer(r, pr)
        s["I"] = _intensity(r, gray, pr, a.replicas)
        row = dict(pair=pair, h=h, dt=dt,
                   wall_per_tracer_period=wall / (len(pts) * (a.periods - 1)),
                   cpu_per_tracer_period=cpu / (len(pts) * (a.periods - 1)))
        for k in STATS:
            v = s[k][np.isfinite(s[k])]
            row[k] = dict(mean=float(v.mean()), sd=float(v.std(ddof=1) / math.sqrt(len(v))))
        split_rows.append(row)
        per_exact = min(per_exact, _exact_cost(pts[:n_rep], pr))
        print(f"split {pair} h {h:.4f}: " + ", ".join(
            f"{k} {row[k]['mean']:.6g} ({row[k]['sd']:.2g})" for k in STATS)
            + f"; {wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
    # the SDE: one sample, one Brownian path per tracer at every step
    sde_pts, sde_gray = shells.seed_tracers(CASE["rbar"], CASE["eps"], a.N, a.sde_M)
    sde_pts, sde_gray = np.asarray(sde_pts), np.asarray(sde_gray)
    sde_pairs = _pairs(a.sde_pairs)
    tol = 0.5 * min(_h_and_dt(pr, p)[1] for p in sde_pairs)
    sde_rows, sde_s, sde_ends = [], [], []
    for pair in sde_pairs:
        h, dt = _h_and_dt(pr, pair)
        r = diffusion.period_map(sde_pts, pr, 1, D=a.D, key=a.seed, dt=dt, tol=tol,
                                 solver=a.solver).points
        r, wall, cpu = _timed(lambda dt=dt, r=r: diffusion.period_map(
            r, pr, a.periods - 1, D=a.D, key=a.seed, dt=dt, tol=tol, solver=a.solver,
            first_period=1).points)
        s = _per_tracer(r, pr)
        i_val, _, _ = band.band_intensity(r, sde_gray, CASE["rbar"], CASE["width"],
                                          float(pr.eps_z), N=CASE["bins"])
        sde_s.append(s)
        sde_ends.append(np.asarray(r))
        row = dict(pair=pair, h=h, dt=dt,
                   wall_per_tracer_period=wall / (len(r) * (a.periods - 1)),
                   cpu_per_tracer_period=cpu / (len(r) * (a.periods - 1)),
                   I_value=float(i_val))
        for k in ("msd", "band", "layer"):
            row[k] = dict(mean=float(s[k].mean()),
                          sd=float(s[k].std(ddof=1) / math.sqrt(len(s[k]))))
        sde_rows.append(row)
        print(f"sde {pair} h {h:.4f}: " + ", ".join(
            f"{k} {row[k]['mean']:.6g}" for k in ("msd", "band", "layer"))
            + f", I {i_val:.4g}; {wall:.1f} s wall", flush=True)
    # the SDE's I (one sample): its sd and its paired differences by a bootstrap of the
    # tracers, the same resampled tracers at every step
    rng = np.random.default_rng(0)
    boots = [rng.integers(0, len(sde_pts), len(sde_pts)) for _ in range(a.boot)]
    ib = np.array([[band.band_intensity(q[b], sde_gray[b], CASE["rbar"], CASE["width"],
                                        float(pr.eps_z), N=CASE["bins"])[0] for b in boots]
                   for q in sde_ends])
    last = len(sde_rows) - 1
    for j, row in enumerate(sde_rows):
        row["I"] = dict(mean=row["I_value"], sd=float(np.nanstd(ib[j], ddof=1)),
                        self=float(row["I_value"] - sde_rows[last]["I_value"]),
                        self_sd=float(np.nanstd(ib[j] - ib[last], ddof=1)) if j < last
                        else 0.0)
        for k in ("msd", "band", "layer"):
            dd = sde_s[j][k] - sde_s[last][k]
            row[k]["self"] = float(dd.mean())
            row[k]["self_sd"] = float(dd.std(ddof=1) / math.sqrt(len(dd))) if j < last \
                else 0.0
    for r in split_rows + sde_rows:
        r["exact_periods"] = r["wall_per_tracer_period"] / per_exact
    res = dict(name="bench_diffusion_order", case=CASE, settings=vars(a), n_rep=n_rep,
               n_split=len(pts), n_sde=len(sde_pts), sde_tol=tol, split=split_rows,
               sde=sde_rows, exact_seconds_per_tracer_period=per_exact,
               uptime_before=up0, uptime_after=_uptime(), cpu_count=os.cpu_count(),
               machine=platform.machine(), wall_s=time.perf_counter() - t_start,
               cpu_s=time.process_time() - c_start,
               versions=dict(tumbler_ode=tumbler_ode.__version__, jax=jax.__version__))
    return _write(res, out, fig_dir, "_quick" if mode == "quick" else "")


def _analyse(res: dict) -> dict:
    """The fits of `res`'s rows (split: `m0 + C h^p` over the steps `h <= fit_h_max`, and
    with `p` held at 1 and 2; the SDE's paired differences) into `res["fits"]`."""
    h_max = res["settings"].get("fit_h_max", FULL["fit_h_max"])
    res["settings"]["fit_h_max"] = h_max
    rows = [r for r in res["split"] if r["h"] <= h_max]
    sde = res["sde"]
    fits: dict = {"split": {}, "split_p1": {}, "split_p2": {}, "sde_self": {}}
    hs = [r["h"] for r in rows]
    for k in STATS:
        m = [r[k]["mean"] for r in rows]
        sd = [r[k]["sd"] for r in rows]
        fits["split"][k] = _fit(hs, m, sd)
        fits["split_p1"][k] = _fit(hs, m, sd, 1.0)
        fits["split_p2"][k] = _fit(hs, m, sd, 2.0)
        fits["sde_self"][k] = None if len(sde) < 3 else _self_fit(
            [r["h"] for r in sde[:-1]], [r[k]["self"] for r in sde[:-1]],
            [r[k]["self_sd"] for r in sde[:-1]], sde[-1]["h"])
    # resolved: the order off its bounds and known to better than half its value; else the
    # size of the errors is what is measured: the largest |m(h) - m0| over the fitted steps
    for k in STATS:
        f = fits["split"][k]
        if f:
            f["resolved"] = bool(P_MIN + 1e-6 < f["p"] < P_MAX - 1e-6
                                 and f["p_se"] < 0.5 * f["p"])
            # the constant model (no dependence on h): its chi2, and the largest deviation
            m = np.array([r[k]["mean"] for r in rows])
            w = 1.0 / np.array([r[k]["sd"] for r in rows]) ** 2
            mw = float(np.sum(w * m) / np.sum(w))
            f["const"] = dict(m=mw, m_se=float(np.sum(w) ** -0.5),
                              chi2=float(np.sum(w * (m - mw) ** 2)), dof=len(m) - 1)
            e = np.abs(m - mw)
            i = int(np.argmax(e))
            f["max_abs_error"] = float(e[i])
            f["max_abs_error_sd"] = float(rows[i][k]["sd"])
            f["max_abs_error_h"] = float(rows[i]["h"])
            # the reference the errors are read against: m0 of the fit where the order is
            # resolved, else the weighted mean (no dependence on h measured)
            f["ref"], f["ref_se"] = ((f["m0"], f["m0_se"]) if f["resolved"] else
                                     (mw, f["const"]["m_se"]))
    res["fits"] = fits
    return res


def _write(res: dict, out: Path, fig_dir: Path, sfx: str) -> dict:
    _analyse(res)
    _equal_error(res)
    out.mkdir(parents=True, exist_ok=True)
    res["figures"] = [f"diffusion_weak_order{sfx}.png", f"diffusion_weak_order{sfx}.pdf"]
    V.write_json(out / f"bench_diffusion_order{sfx}.json", res, indent=1)
    _figure(res, fig_dir, sfx)
    md = _md(res)
    (out / f"bench_diffusion_order{sfx}.md").write_text(md)
    print(md)
    return res


def main(argv=None) -> int:
    """`python validation/bench_diffusion_order.py [--quick | --full] [--out DIR]
    [--figures DIR] [--replicas 24] ...`"""
    ap = V.settings_parser(__doc__, FULL)
    V.figures_option(ap)
    ap.add_argument("--refit", type=Path, help="recompute the fits, tables and figure from "
                    "this JSON of an earlier run (no new runs; --fit-h-max applies)")
    mode, out, opts = V.script_args(ap, argv, out_kind="results")
    refit = opts.pop("refit", None)
    if refit is not None:
        res = __import__("json").loads(Path(refit).read_text())
        if "fit_h_max" in opts:
            res["settings"]["fit_h_max"] = opts["fit_h_max"]
        figs = opts.get("figures") or V.committed("figures")
        _write(res, Path(out), Path(figs), "_quick" if mode == "quick" else "")
        return 0
    run(mode, out, **opts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
