"""Weak convergence of the two Fickian diffusion methods, and what accuracy costs.

The split scheme (`methods.Split`, `effects.splitting`: exact advection, reflected Gaussian
steps) and its cross-check, the diffrax SDE in the Fickian form (`methods.SDE`,
`effects.diffusion`, Heun on the drift, the reflected step at grid times), on one case:
Fig. 2(b)'s protocol (45, 65 deg, eps 0.15), `D` in the flowing layer only, tracers seeded
on shell `Rbar` (`shells.seed_tracers`), `P` periods. Statistics of the tracers after `P`
periods (`E` over tracers and noise):

- `msd`: the mean square shell-label change `E (L - Rbar)^2` (`L = shells.shell_label`);
- `band`: the fraction left in the band `|L - Rbar| <= w` (`analysis.band`'s band);
- `layer`: the fraction in the flowing layer of either rotation (the band measure's
  left-out tracers).

**Reference**: the split scheme at the smallest step `dt_ref` with `ref_factor` times as
many tracers (independent noise). **Weak error** of a method at step `dt`: its statistic
minus the reference's, with the standard deviation of that difference from the tracer
sample (the sample variances of both estimates; the methods' estimates at different steps
are independent of the reference). **Order**: the slope of `log |error|` against `log dt`
fitted by least squares over the steps whose error exceeds 2 sd (none or one such step:
"within noise", the error bounded by 2 sd). The SDE's steps share one Brownian path per
tracer (the tree's tolerance is the smallest step), so its errors at different steps are
strongly correlated (their differences are precise) but each is measured against the
independent split reference.

**Cost**: wall seconds per tracer-period after compilation (the calls of one period each,
all but the first timed), and the same in exact periods (the closed-form map timed in the
same run on the same tracers: the ratio holds under the machine's load, recorded).
Equal error: the split step whose fitted error equals the SDE's error at `dt = 0.01` and
the cost ratio there; equal cost: the errors of the two methods at the same cost.

Writes `OUT/bench_diffusion_weak.json` (every number), `OUT/bench_diffusion_weak.md`
(the tables) and `FIG/diffusion_weak.{png,pdf}` (with `_D<D>_P<periods>` appended to the
names for other `D` or `periods` than the full settings'; `_quick` in quick mode).

Usage: `python validation/bench_diffusion_weak.py [--quick | --full] [--out DIR]
[--figures DIR] [--N 14] [--M 5] ...`; in code, `run(mode, out, **options)`.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import harness as V
import jax
import numpy as np

import tumbler_ode
from tumbler_ode import Protocol, exact, plotting
from tumbler_ode.core import model, shells
from tumbler_ode.effects import diffusion, splitting

CASE = dict(eps=0.15, theta_z_deg=45.0, theta_x_deg=65.0, rbar=0.7, width=0.05)
FULL = dict(N=14, M=5, chunks=2, periods=2, D=1e-3, seed=3,
            split_dts="0.2,0.1,0.05,0.025", sde_dts="0.04,0.02,0.01,0.005",
            dt_ref=0.0125, ref_factor=3, solver="heun")
QUICK = dict(N=6, M=3, chunks=2, periods=1, split_dts="0.1,0.05", sde_dts="0.04,0.02",
             dt_ref=0.025, ref_factor=2)
STATS = ("msd", "band", "layer")
LABELS = {"msd": r"mean square label change $E(L-\bar R)^2$",
          "band": r"fraction in the band $|L-\bar R|\leq w$",
          "layer": "fraction in a flowing layer"}


def _floats(s) -> list[float]:
    return [float(x) for x in str(s).split(",") if x.strip()]


def _samples(q, pr, rbar, width):
    """Per-tracer values whose means are the statistics (and whose variances give the sd)."""
    eps = float(pr.eps_z)
    L = np.asarray(shells.shell_label(q, eps))
    lay = np.asarray(model.in_layer(q, "z", eps)) | np.asarray(model.in_layer(q, "x", eps))
    return {"msd": (L - rbar) ** 2, "band": (np.abs(L - rbar) <= width).astype(float),
            "layer": lay.astype(float)}


def _run_method(kind, pts, pr, dt, a, tol=None, key0=0):
    """Advance `pts` (split in `a.chunks` chunks, key `key0 + chunk`) period by period;
    **returns** `(samples, seconds per tracer-period after compilation)`."""
    chunks = np.array_split(pts, a.chunks)
    walls, outs = [], []
    for j, c in enumerate(V.sweep(chunks, "bench_diffusion_weak: chunks", unit="chunk")):
        q = c
        for k in range(a.periods):
            t0 = time.perf_counter()
            if kind == "split":
                q = splitting.period_map(q, pr, 1, D=a.D, key=key0 + j, dt=dt,
                                         first_period=k).points
            else:
                q = diffusion.period_map(q, pr, 1, D=a.D, key=key0 + j, dt=dt, tol=tol,
                                         solver=a.solver, first_period=k).points
            walls.append((time.perf_counter() - t0, len(c)))
        outs.append(q)
    q = np.concatenate(outs)
    timed = walls[1:] if len(walls) > 1 else walls
    per = sum(w for w, _ in timed) / sum(n for _, n in timed)
    return _samples(q, pr, CASE["rbar"], CASE["width"]), per


def _exact_cost(pts, pr):
    c = np.array_split(pts, 2)[0]
    np.asarray(exact.period_map(c, pr, 1))
    return V.best_time(lambda: np.asarray(exact.period_map(c, pr, 1)), 3) / len(c)


def _fit(dts, err, sd):
    """Least-squares slope and constant of `log|err|` on `log dt` over the resolved steps
    (`|err| > 2 sd`); `None` when fewer than two are resolved."""
    dts, err, sd = map(np.asarray, (dts, err, sd))
    ok = np.abs(err) > 2.0 * sd
    if ok.sum() < 2:
        return None
    p, c = np.polyfit(np.log(dts[ok]), np.log(np.abs(err[ok])), 1)
    return dict(order=float(p), constant=float(np.exp(c)), resolved=int(ok.sum()))


def _self_fit(rows, stat, fine):
    """The SDE's order from its paired differences to its smallest step `fine`:
    `m(h) - m(fine) = c (h^p - fine^p)` by weighted least squares over the resolved steps
    (`|difference| > 2 sd`); `None` when fewer than two are resolved."""
    from scipy.optimize import curve_fit

    rr = [r for r in rows if r["dt"] != fine]
    h = np.array([r["dt"] for r in rr])
    d = np.array([r[stat]["self_error"] for r in rr])
    sd = np.array([r[stat]["self_sd"] for r in rr])
    ok = np.abs(d) > 2.0 * sd
    if ok.sum() < 2:
        return None
    f = lambda x, c, p: c * (x ** p - fine ** p)  # noqa: E731
    try:
        (c, p), cov = curve_fit(f, h[ok], d[ok], p0=(d[ok][-1] / h[ok][-1], 1.0),
                                sigma=sd[ok], absolute_sigma=True, maxfev=10000)
    except RuntimeError:
        return None
    return dict(order=float(p), order_sd=float(np.sqrt(cov[1, 1])), constant=float(c),
                resolved=int(ok.sum()), error_at_h=[float(abs(c) * x ** p) for x in h])


def _table(rows, stat):
    head = ("| method | dt | estimate | error vs reference | sd | error / sd | "
            "us per tracer-period | exact periods per tracer-period |\n"
            "|---|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {r['method']} | {r['dt']:g} | {r[stat]['mean']:.5g} | {r[stat]['error']:+.3g} | "
        f"{r[stat]['sd']:.2g} | {r[stat]['error'] / r[stat]['sd']:+.1f} | "
        f"{1e6 * r['seconds_per_tracer_period']:.3g} | {r['exact_periods']:.3g} |\n"
        for r in rows)
    return head + body


def _figure(res, fig_dir, suffix):
    import matplotlib.pyplot as plt

    a = res["settings"]
    rows = res["rows"]
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.4))
    colors = {"split": "C0", "sde": "C3"}
    names = {"split": "split (exact advection + reflected steps)",
             "sde": f"diffrax SDE ({a['solver']}, Fickian)"}
    for ax, stat in zip(axes[:2], ("msd", "band"), strict=True):
        for m in ("split", "sde"):
            rr = [r for r in rows if r["method"] == m]
            dt = np.array([r["dt"] for r in rr])
            e = np.array([abs(r[stat]["error"]) for r in rr])
            s = np.array([r[stat]["sd"] for r in rr])
            ax.errorbar(dt, e, yerr=2 * s, fmt="o-", color=colors[m], capsize=3,
                        label=names[m])
            fit = res["fits"][m][stat]
            if fit:
                xx = np.array([dt.min(), dt.max()])
                ax.plot(xx, fit["constant"] * xx ** fit["order"], "--", color=colors[m],
                        label=f"fit: order {fit['order']:.2f}")
            ax.plot(dt, 2 * s, ":", color=colors[m], lw=1.2, label=f"2 sd ({m})")
        rr = [r for r in rows if r["method"] == "sde" and r["dt"] != res["sde_finest_dt"]]
        dt = np.array([r["dt"] for r in rr])
        e = np.array([abs(r[stat]["self_error"]) for r in rr])
        s = np.array([r[stat]["self_sd"] for r in rr])
        ax.errorbar(dt, e, yerr=2 * s, fmt="s--", mfc="none", color="C1", capsize=3,
                    label=f"SDE against its own dt {res['sde_finest_dt']:g} (paired)")
        fit = res["sde_self_fits"][stat]
        if fit:
            fine = res["sde_finest_dt"]
            ax.plot(dt, np.abs(fit["constant"] * (dt ** fit["order"] - fine ** fit["order"])),
                    "-", color="C1", lw=0.8, label=f"SDE paired fit: order {fit['order']:.2f}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("step dt (radians of rotation)")
        ax.set_ylabel("|weak error| against the reference")
        ax.set_title(LABELS[stat], fontsize=11)
        ax.legend(fontsize=8.5)
        ax.grid(alpha=0.3, which="both")
    ax = axes[2]
    for m in ("split", "sde"):
        rr = [r for r in rows if r["method"] == m]
        cost = np.array([r["exact_periods"] for r in rr])
        e = np.array([abs(r["msd"]["error"]) for r in rr])
        s = np.array([r["msd"]["sd"] for r in rr])
        ax.errorbar(cost, e, yerr=2 * s, fmt="o-", color=colors[m], capsize=3, label=names[m])
        for r, c, ee in zip(rr, cost, e, strict=True):
            ax.annotate(f"dt {r['dt']:g}", (c, ee), textcoords="offset points", xytext=(5, 4),
                        fontsize=8, color=colors[m])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cost per tracer-period (exact periods, same run)")
    ax.set_ylabel("|weak error| of the mean square label change")
    ax.set_title("error against cost", fontsize=11)
    ax.legend(fontsize=8.5)
    ax.grid(alpha=0.3, which="both")
    fig.suptitle(
        f"Weak convergence, split vs diffrax SDE: Fig. 2(b) protocol "
        f"({CASE['theta_z_deg']:g}, {CASE['theta_x_deg']:g}) deg, eps {CASE['eps']:g}, "
        f"D = {a['D']:g} in the layer (Pe {1 / a['D']:g})\n{res['n_tracers']} tracers on "
        f"shell {CASE['rbar']:g}, {a['periods']} periods; reference: split dt "
        f"{a['dt_ref']:g}, {res['n_ref']} tracers; error bars: 2 sd of the tracer sample",
        fontsize=13)
    fig.tight_layout(rect=(0, 0, 1, 0.91))
    return plotting.save_figure(fig, fig_dir / f"diffusion_weak{suffix}")


def _equal(res):
    """Equal error (the split step whose fitted msd error equals the SDE's at dt 0.01, or
    the coarsest split step if all split errors are smaller) and equal cost."""
    rows = res["rows"]
    sde = {r["dt"]: r for r in rows if r["method"] == "sde"}
    split = sorted((r for r in rows if r["method"] == "split"), key=lambda r: r["dt"])
    target = sde.get(0.01) or sde[min(sde, key=lambda d: abs(d - 0.01))]
    e_sde = abs(target["msd"]["error"])
    # the coarsest split step whose error (or 2 sd, when within noise) is below the SDE's
    ok = [r for r in split if max(abs(r["msd"]["error"]), 2 * r["msd"]["sd"]) <= max(
        e_sde, 2 * target["msd"]["sd"])]
    best = max(ok, key=lambda r: r["dt"]) if ok else split[0]
    return dict(sde_dt=target["dt"], sde_error=e_sde, sde_sd=target["msd"]["sd"],
                sde_exact_periods=target["exact_periods"], split_dt=best["dt"],
                split_error=abs(best["msd"]["error"]), split_sd=best["msd"]["sd"],
                split_exact_periods=best["exact_periods"],
                cost_ratio_sde_over_split=target["exact_periods"] / best["exact_periods"],
                equal_cost=[dict(method=r["method"], dt=r["dt"],
                                 exact_periods=r["exact_periods"],
                                 error=abs(r["msd"]["error"]), sd=r["msd"]["sd"])
                            for r in rows])


def _markdown(res, load0) -> list[str]:
    """The section's text: the tables of every statistic, the fits, the SDE's paired
    self-convergence, equal error and equal cost."""
    a = argparse.Namespace(**res["settings"])
    rows, fits, self_fits = res["rows"], res["fits"], res["sde_self_fits"]
    fine, pts, n_ref = res["sde_finest_dt"], range(res["n_tracers"]), res["n_ref"]
    md = [f"Case: {CASE}, D = {a.D:g} in the layer, {len(pts)} tracers, {a.periods} periods; "
          f"reference split dt {a.dt_ref:g} with {n_ref} tracers. Load (1, 5, 15 min) "
          f"before {tuple(round(x, 1) for x in load0)}, after "
          f"{tuple(round(x, 1) for x in res['load_after'])}.\n"]
    for k in STATS:
        md.append(f"\n### {LABELS[k]}\n\n" + _table(rows, k))
        for m in ("split", "sde"):
            f = fits[m][k]
            md.append(f"\n{m}: " + (f"order {f['order']:.2f}, constant {f['constant']:.3g} "
                                    f"({f['resolved']} resolved steps)" if f else
                                    "errors within 2 sd at every step but one or none "
                                    "(order not resolved)") + "\n")
    md.append("\n### The SDE against itself (paired: one Brownian path per tracer at every "
              f"step; smallest step {fine:g})\n\n| statistic | dt | m(dt) - m(smallest) | "
              "sd (paired) | difference / sd |\n|---|---|---|---|---|\n")
    for k in STATS:
        for r in rows:
            if r["method"] == "sde" and r["dt"] != fine:
                md.append(f"| {k} | {r['dt']:g} | {r[k]['self_error']:+.3g} | "
                          f"{r[k]['self_sd']:.2g} | "
                          f"{r[k]['self_error'] / r[k]['self_sd']:+.1f} |\n")
    for k in STATS:
        f = self_fits[k]
        md.append(f"\nSDE {k}: " + (f"order {f['order']:.2f} +- {f['order_sd']:.2f}, constant "
                                     f"{f['constant']:.3g} ({f['resolved']} resolved steps)"
                                     if f else "fewer than two steps resolved beyond 2 sd "
                                     "(order not fitted)"))
    md.append("\n")
    e = res["equal"]
    md.append(f"\n### Equal error, equal cost (mean square label change)\n\nSDE at dt "
              f"{e['sde_dt']:g}: error {e['sde_error']:.3g} (sd {e['sde_sd']:.2g}), "
              f"{e['sde_exact_periods']:.3g} exact periods per tracer-period. Split at dt "
              f"{e['split_dt']:g}: error {e['split_error']:.3g} (sd {e['split_sd']:.2g}), "
              f"{e['split_exact_periods']:.3g} exact periods: at no larger error the SDE "
              f"costs {e['cost_ratio_sde_over_split']:.3g} times the split scheme.\n")
    return md


def run(mode: str, out: Path, figures: Path | None = None, **options) -> dict:
    """Measure, write the JSON, the tables and the figure; return the numbers."""
    a = V.settings(mode, FULL, QUICK, options)
    out = Path(out)
    fig_dir = Path(figures) if figures is not None else (
        out if mode == "quick" else V.committed("figures"))
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    pr = Protocol.symmetric_deg(CASE["eps"], CASE["theta_z_deg"], CASE["theta_x_deg"])
    pts, _ = shells.seed_tracers(CASE["rbar"], CASE["eps"], a.N, a.M)
    pts = np.asarray(pts)
    per_exact = _exact_cost(pts, pr)
    # the reference: the split scheme at dt_ref, ref_factor independent copies of the tracers
    ref_s = []
    for j in range(a.ref_factor):
        s, _ = _run_method("split", pts, pr, a.dt_ref, a, key0=1000 + 10 * j)
        ref_s.append(s)
    ref = {k: np.concatenate([s[k] for s in ref_s]) for k in STATS}
    n_ref = len(ref["msd"])
    print(f"reference (split dt {a.dt_ref:g}, {n_ref} tracers): " + ", ".join(
        f"{k} {ref[k].mean():.5g}" for k in STATS), flush=True)
    sde_dts = _floats(a.sde_dts)
    tol = min(sde_dts) / 2.0
    rows, sde_samples = [], {}
    for method, dts in (("split", _floats(a.split_dts)), ("sde", sde_dts)):
        for dt in dts:
            per_exact = min(per_exact, _exact_cost(pts, pr))
            s, per = _run_method(method, pts, pr, dt, a, tol=tol if method == "sde" else None,
                                 key0=a.seed)
            if method == "sde":
                sde_samples[dt] = s
            row = dict(method=method, dt=dt, seconds_per_tracer_period=per)
            for k in STATS:
                m, r = s[k].mean(), ref[k].mean()
                sd = math.sqrt(s[k].var(ddof=1) / len(s[k]) + ref[k].var(ddof=1) / n_ref)
                row[k] = dict(mean=float(m), error=float(m - r), sd=float(sd))
            rows.append(row)
            print(f"{method} dt {dt:g}: " + ", ".join(
                f"{k} {row[k]['mean']:.5g} ({row[k]['error'] / row[k]['sd']:+.1f} sd)"
                for k in STATS) + f"; {1e6 * per:.3g} us per tracer-period", flush=True)
    for r in rows:
        r["exact_periods"] = r["seconds_per_tracer_period"] / per_exact
    # the SDE against itself at its smallest step: the same Brownian path per tracer, so the
    # paired differences are precise (their sd is that of the per-tracer differences)
    fine = min(sde_samples)
    for r in rows:
        if r["method"] == "sde":
            for k in STATS:
                d = sde_samples[r["dt"]][k] - sde_samples[fine][k]
                r[k]["self_error"] = float(d.mean())
                r[k]["self_sd"] = float(d.std(ddof=1) / math.sqrt(len(d))) if r["dt"] != fine \
                    else 0.0
    fits = {m: {k: _fit([r["dt"] for r in rows if r["method"] == m],
                        [r[k]["error"] for r in rows if r["method"] == m],
                        [r[k]["sd"] for r in rows if r["method"] == m]) for k in STATS}
            for m in ("split", "sde")}
    self_fits = {k: _self_fit([r for r in rows if r["method"] == "sde"], k, fine)
                 for k in STATS}
    res = dict(name="bench_diffusion_weak", case=CASE, sde_self_fits=self_fits,
               sde_finest_dt=fine, settings=vars(a), n_tracers=len(pts),
               n_ref=n_ref, reference={k: dict(mean=float(ref[k].mean()),
                                               sd=float(ref[k].std(ddof=1) / math.sqrt(n_ref)))
                                       for k in STATS},
               exact_seconds_per_tracer_period=per_exact, rows=rows, fits=fits,
               load_before=load0, load_after=os.getloadavg(), cpu_count=os.cpu_count(),
               machine=platform.machine(), wall_s=time.perf_counter() - t_start,
               versions=dict(tumbler_ode=tumbler_ode.__version__, jax=jax.__version__))
    res["equal"] = _equal(res)
    sfx = "_quick" if mode == "quick" else ""
    if (a.D, a.periods) != (FULL["D"], FULL["periods"]):
        sfx += f"_D{a.D:g}_P{a.periods}"
    out.mkdir(parents=True, exist_ok=True)
    res["figures"] = [f"diffusion_weak{sfx}.png", f"diffusion_weak{sfx}.pdf"]
    V.write_json(out / f"bench_diffusion_weak{sfx}.json", res, indent=1)
    _figure(res, fig_dir, sfx)
    md = _markdown(res, load0)
    (out / f"bench_diffusion_weak{sfx}.md").write_text("".join(md))
    print("".join(md))
    return res


def main(argv=None) -> int:
    """`python validation/bench_diffusion_weak.py [--quick | --full] [--out DIR]
    [--figures DIR] [--N 14] ...`"""
    ap = V.settings_parser(__doc__, FULL)
    V.figures_option(ap)
    return V.run_main(ap, run, argv)


if __name__ == "__main__":
    sys.exit(main())
