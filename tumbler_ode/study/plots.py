"""Figures, per-run table and findings of a parametric study store (`tumbler_ode.study.run`).

- `study_table`: one row per finished run (angles, shell, tau, bias, R^2, RMSE, fit status,
  left-out fraction), as a `pandas.DataFrame` (written as CSV by `study_report`);
- `scatter_figure`: tau-bias scatterplots per `eps` with the paper's colour code
  (R, G, B) = (`theta_z/2pi`, `theta_x/2pi`, `Rbar`) (paper Fig. 3);
- `statistics_figure`: histograms of tau and bias, and their averages over the angle
  pairs against `Rbar` (paper Fig. 7);
- `findings`: the study's summary against the paper's claims, as a Markdown table;
- `study_report`: all of the above from a store into a directory.

A store that is not complete is summarised from its finished runs, and every output says
so ("PARTIAL: k of n runs").

The two figures also draw from a per-run table alone (a `pandas.DataFrame` from
`study_table`, or the path of a `runs.csv` it wrote; give the fit window as `window=`), so
the committed figures can be redrawn without the store. Figures for talks: titles name
the grid (theta_z, theta_x, Rbar, eps) and the fit window n; plain tick labels (no
"3x10^0"); one tau axis shared by all panels; the scatter has a colour key of
(theta_z/2pi, theta_x/2pi, Rbar); legends sit outside the data; PNG at 300 dpi.

pandas (the `study` extra) is imported where a table is made; `matplotlib.pyplot` where a
figure is drawn, so that `study_report` chooses the Agg backend before pyplot's first import.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from tumbler_ode import guard
from tumbler_ode.analysis.mixing import FIT_STATUSES, fit_statuses, fit_tau_bias
from tumbler_ode.core import model
from tumbler_ode.study import store as _store

__all__ = [
    "study_table",
    "scatter_figure",
    "statistics_figure",
    "findings",
    "study_report",
]

#: Runs with tau or bias above this quantile (per eps) count as outliers in `findings`.
OUTLIER_QUANTILE = 0.95
#: "Small angles" in `findings`: both angles at most this many degrees.
SMALL_ANGLE_DEG = 55.0
#: Fewest runs per eps for the outlier claim (5% outliers of 40 runs: 2).
MIN_RUNS_OUTLIERS = 40


#: Resolution of the PNG figures.
DPI = 300


def _open(ds_or_store):
    if isinstance(ds_or_store, str | Path):
        return _store.open_dataset(ds_or_store)
    return _store.renamed(ds_or_store)


def _is_table(src) -> bool:
    if isinstance(src, str | Path):
        return str(src).endswith(".csv")
    return hasattr(src, "columns") and "theta_z_deg" in getattr(src, "columns", ())


def _figure_source(src, fit_periods, window):
    """`(table, eps values, window, partial label)` of a store, Dataset, table or CSV."""
    if _is_table(src):
        # optional: pandas is the study extra
        import pandas as pd

        df = pd.read_csv(src) if isinstance(src, str | Path) else src
        if fit_periods is not None:
            raise ValueError("fit_periods needs the stored I(n): pass the store, not a table")
        eps_vals = sorted({float(e) for e in df["eps"]}, reverse=True)
        return df, eps_vals, ("?" if window is None else int(window)), ""
    ds = _open(src)
    df = study_table(ds, fit_periods)
    P = ds.sizes["period"] - 1
    return (df, [float(e) for e in ds["eps"].values], P if fit_periods is None else fit_periods,
            _partial_label(ds))


def _range(vals, unit="", count: str = "") -> str:
    """`5..355° (step 25°)`, or with `count` `0.25..0.95 (10 shells)`."""
    v = np.unique(np.round(np.asarray(vals, float), 9))
    if len(v) == 1:
        return f"{v[0]:.4g}{unit}"
    step = np.diff(v)
    if count:
        tail = f" ({len(v)} {count})"
    else:
        tail = f" (step {step[0]:.4g}{unit})" if np.allclose(step, step[0]) else ""
    return f"{v[0]:.4g}..{v[-1]:.4g}{unit}{tail}"


def _grid_title(df, window, eps=None) -> str:
    """`θz = 5..355° (step 25°), θx = .., R̄ = .., ε = .., n = 0..200` of a table."""
    d = df if eps is None else df[df["eps"] == eps]
    return (rf"$\theta_z$ = {_range(d['theta_z_deg'], '°')}, "
            rf"$\theta_x$ = {_range(d['theta_x_deg'], '°')}, "
            rf"$\bar R$ = {_range(d['rbar'], count='shells')}, "
            rf"$\epsilon$ = {_range(d['eps'])}, fit over $n$ = 0..{window}")


def _plain_log_ticks(axis) -> None:
    """Log axis with tick labels 1, 2, 5, 10, 20, ... written plainly (no 3x10^0)."""
    # lazy: matplotlib is heavy to import and only figures need it
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def _colour_key(fig, spec, rbar_values):
    """Colour key of (R, G, B) = (theta_z/2pi, theta_x/2pi, Rbar): one square per Rbar."""
    gs = spec.subgridspec(len(rbar_values), 1, hspace=0.5)
    u = np.linspace(0.0, 1.0, 64)
    axes = []
    for k, rb in enumerate(rbar_values):
        ax = fig.add_subplot(gs[k])
        img = np.stack(np.broadcast_arrays(u[None, :], u[:, None], np.full((1, 1), rb)),
                       axis=-1)
        ax.imshow(np.clip(img, 0, 1), origin="lower", extent=(0, 360, 0, 360))
        ax.set_xticks([0, 360])
        ax.set_yticks([0, 180, 360])
        ax.tick_params(labelsize=6)
        head = ("colour key\n" r"$(\theta_z/2\pi, \theta_x/2\pi, \bar R)$" "\n"
                if k == 0 else "")
        ax.set_title(head + rf"$\bar R$ = {rb:.2g}", fontsize=7)
        if k == len(rbar_values) - 1:
            ax.set_xlabel(r"$\theta_z$ (°)", fontsize=7)
        ax.set_ylabel(r"$\theta_x$ (°)", fontsize=7)
        axes.append(ax)
    return axes


def check_fit_periods(ds, fit_periods, name: str = "fit_periods") -> int:
    """A refit window `n = 0..fit_periods`: a whole number in `2..p` (the fit needs three
    samples; the store holds `I(0..p)`)."""
    P = ds.sizes["period"] - 1
    return model.check_int(fit_periods, name, 2, P)


def _refit(ds, fit_periods):
    """`(tau, bias, r2, rmse, status code, status flags)` arrays refitted over
    `n = 0..fit_periods` (flags: `mixing.TauBiasFit.flags`, 0 for runs not done)."""
    P = ds.sizes["period"] - 1
    fit_periods = check_fit_periods(ds, fit_periods)
    I = ds["I"].values
    flat = I.reshape(-1, P + 1)[:, : fit_periods + 1]
    good = np.isfinite(flat).all(axis=1)
    shp = I.shape[:-1]
    out = [np.full(flat.shape[0], np.nan) for _ in range(4)]
    code = np.full(flat.shape[0], -1, np.int8)
    flags = np.zeros(flat.shape[0], np.int64)
    if good.any():
        f = fit_tau_bias(flat[good])
        for a, v in zip(out, (f.tau, f.bias, f.r2, f.rmse), strict=True):
            a[good] = v
        code[good] = [FIT_STATUSES.index(str(st)) for st in f.status]
        flags[good] = f.flags
    return tuple(a.reshape(shp) for a in out) + (code.reshape(shp), flags.reshape(shp))


def study_table(ds_or_store, fit_periods: int | None = None, *, all_statuses: bool = False):
    """Per-run table of the finished runs of a study (a `pandas.DataFrame`).

    Columns: `eps, theta_z_deg, theta_x_deg, shell, rbar, tau, bias, r2, rmse, fit_status`
    (name of the primary status), `I_final` (`I(p)`), `left_out_mean` (mean fraction of
    tracers in the flowing layer over `n = 1..p`). `fit_periods`: refit `tau, bias` over
    `n = 0..fit_periods` from the stored `I(n)` (e.g. 100, the paper's window) instead of
    the stored fits. With a refit, or with `all_statuses=True`, a column `fit_statuses`
    holds every status that applies (`mixing.TauBiasFit.statuses`, most severe first,
    joined by `|`); the store keeps only the primary one, so `all_statuses` refits the
    stored window (a few seconds per 10,000 runs).
    """
    # optional: pandas is the study extra
    import pandas as pd

    ds = _open(ds_or_store).load()
    params = json.loads(ds.attrs["study_params"])
    n_tracers = params["N"] ** 2 * params["M"] ** 2
    done = ds["done"].values
    flags_a = None
    if fit_periods is None:
        fits = tuple(ds[k].values for k in ("tau", "bias", "r2", "rmse", "fit_status"))
        if all_statuses:
            flags_a = _refit(ds, ds.sizes["period"] - 1)[5]
    else:
        *fits, flags_a = _refit(ds, fit_periods)
    tau_a, bias_a, r2_a, rmse_a, code_a = fits
    rows = []
    for ie, iz, ix in np.argwhere(done):
        for s in range(ds.sizes["shell"]):
            code = int(code_a[ie, iz, ix, s])
            left = ds["left_out"].values[ie, iz, ix, s, 1:]
            rows.append({
                "eps": float(ds["eps"].values[ie]),
                "theta_z_deg": float(ds["theta_z_deg"].values[iz]),
                "theta_x_deg": float(ds["theta_x_deg"].values[ix]),
                "shell": s,
                "rbar": float(ds["rbar"].values[ie, s]),
                "tau": float(tau_a[ie, iz, ix, s]),
                "bias": float(bias_a[ie, iz, ix, s]),
                "r2": float(r2_a[ie, iz, ix, s]),
                "rmse": float(rmse_a[ie, iz, ix, s]),
                "fit_status": FIT_STATUSES[code] if code >= 0 else "missing",
                "I_final": float(ds["I"].values[ie, iz, ix, s, -1]),
                "left_out_mean": float(left.mean() / n_tracers) if left.size else 0.0,
            })
            if flags_a is not None:
                rows[-1]["fit_statuses"] = "|".join(fit_statuses(flags_a[ie, iz, ix, s]))
    cols = ["eps", "theta_z_deg", "theta_x_deg", "shell", "rbar", "tau", "bias", "r2", "rmse",
            "fit_status", "I_final", "left_out_mean"]
    if flags_a is not None:
        cols.append("fit_statuses")
    return pd.DataFrame(rows, columns=cols)


def _wanted(ds) -> np.ndarray:
    """The study's tasks `(eps, theta_z_deg, theta_x_deg)`: the grid, or the listed cells."""
    return _store.wanted_mask(json.loads(ds.attrs["study_params"]))


def _partial_label(ds):
    """`"PARTIAL: k of n runs"` of a store not complete (a list study: `"list of m
    protocols"` first); `""` for a complete grid study."""
    wanted = _wanted(ds)
    done = ds["done"].values & wanted
    k, n = int(done.sum()) * ds.sizes["shell"], int(wanted.sum()) * ds.sizes["shell"]
    parts = [] if wanted.all() else [f"list of {int(wanted.sum())} protocols"]
    return "; ".join(parts + ([] if k == n else [f"PARTIAL: {k} of {n} runs"]))


def _colours(df):
    rgb = np.stack([df["theta_z_deg"] / 360.0, df["theta_x_deg"] / 360.0, df["rbar"]], axis=1)
    return np.clip(rgb, 0.0, 1.0)


def scatter_figure(ds_or_store, path=None, fit_periods: int | None = None, *,
                   window: int | None = None):
    """tau-bias scatterplots, one panel per `eps`, colour (R, G, B) = (`theta_z/2pi`,
    `theta_x/2pi`, `Rbar`) as in the paper, with a colour key; fits flagged `no_decay` are
    drawn as crosses (their tau is a lower bound). `tau` on a log axis (it spans several
    decades) with plain tick labels, shared by the panels (and so is `bias`).

    `ds_or_store`: a store path, a Dataset, or a per-run table (`study_table`'s DataFrame
    or a `runs.csv` path; `window`: its fit window, for the titles).

    **Returns:** the matplotlib `Figure` (saved to `path` when given, PNG at 300 dpi).
    """
    # lazy: matplotlib is heavy to import and only figures need it
    import matplotlib.pyplot as plt

    df, eps_vals, window, part = _figure_source(ds_or_store, fit_periods, window)
    ne = len(eps_vals)
    fig = plt.figure(figsize=(4.6 * ne + 1.6, 4.9), constrained_layout=True)
    gs = fig.add_gridspec(1, ne + 1, width_ratios=[1.0] * ne + [0.36])
    axes: list = []
    nd_handle = None
    for k, e in enumerate(eps_vals):
        ax = fig.add_subplot(gs[0, k], sharex=axes[0] if axes else None,
                             sharey=axes[0] if axes else None)
        axes.append(ax)
        d = df[(df["eps"] == e) & np.isfinite(df["tau"])]
        nd = d["fit_status"] == "no_decay"
        ax.set_facecolor("0.93")
        ax.scatter(d.loc[~nd, "tau"], d.loc[~nd, "bias"], c=_colours(d[~nd]), s=9,
                   edgecolors="none")
        if nd.any():
            nd_handle = ax.scatter(d.loc[nd, "tau"], d.loc[nd, "bias"], c=_colours(d[nd]),
                                   s=16, marker="x", linewidths=0.8)
        ax.set_xscale("log")
        ax.set_xlabel(r"$\tau$ (periods)")
        if k == 0:
            ax.set_ylabel(r"$bias$")
        else:
            ax.tick_params(labelleft=False)
        ax.set_title(rf"$\epsilon$ = {e:g}: {len(d)} runs, $\bar R$ = "
                     f"{_range(d['rbar'], count='shells')}, $n$ = 0..{window}", fontsize=9)
    _plain_log_ticks(axes[0].xaxis)
    shells_r = np.unique(np.round(df["rbar"].to_numpy(float), 6))
    key_r = shells_r[[0, len(shells_r) // 2, -1]] if len(shells_r) >= 3 else shells_r
    _colour_key(fig, gs[0, ne], key_r)
    if nd_handle is not None:
        fig.legend([nd_handle], [r"no_decay ($\tau$ is a lower bound)"], loc="outside lower left",
                   fontsize=8, frameon=False)
    fig.suptitle(r"$\tau$-$bias$ scatterplots, colour $(\theta_z/2\pi, \theta_x/2\pi, \bar R)$"
                 + (f"  [{part}]" if part else "") + "\n" + _grid_title(df, window),
                 fontsize=10)
    if path is not None:
        fig.savefig(path, dpi=DPI)
    return fig


def _rbar_averages(df, e):
    d = df[(df["eps"] == e) & np.isfinite(df["tau"])]
    g = d.groupby("shell")
    return (g["rbar"].first().values, g["tau"].mean().values, g["bias"].mean().values,
            g["tau"].median().values, g["bias"].median().values)


def statistics_figure(ds_or_store, path=None, tau_hist_max: float | None = None,
                      fit_periods: int | None = None, *, window: int | None = None):
    """Statistics of the scatterplots (paper Fig. 7): per `eps` a row with the histogram of
    tau, the histogram of bias, and the averages of tau (black, solid) and bias (gray,
    dashed) over the angle pairs against `Rbar` (medians thin dotted). The tau and bias
    axes are shared down the columns; the legend sits below the figure.

    `tau_hist_max`: upper end of the tau histogram (default: the 98th percentile over all
    runs; larger values are counted in the last bin and the count is noted).
    `ds_or_store`: as in `scatter_figure` (a table or `runs.csv` with `window`).

    **Returns:** the matplotlib `Figure` (saved to `path` when given, PNG at 300 dpi).
    """
    # lazy: matplotlib is heavy to import and only figures need it
    import matplotlib.pyplot as plt

    df, eps_vals, window, part = _figure_source(ds_or_store, fit_periods, window)
    ok = df[np.isfinite(df["tau"])]
    if tau_hist_max is None:
        tau_hist_max = float(np.quantile(ok["tau"], 0.98)) if len(ok) else 1.0
    tedges = np.linspace(0.0, max(tau_hist_max, 1.0), 41)
    bedges = np.linspace(0.0, max(float(ok["bias"].max()) if len(ok) else 1.0, 0.05), 41)
    fig, axes = plt.subplots(len(eps_vals), 3, figsize=(13, 3.4 * len(eps_vals) + 0.8),
                             squeeze=False, constrained_layout=True, sharex="col")
    handles = None
    for i, (row, e) in enumerate(zip(axes, eps_vals, strict=True)):
        d = ok[ok["eps"] == e]
        last = i == len(eps_vals) - 1
        over = int((d["tau"] > tedges[-1]).sum())
        row[0].hist(np.minimum(d["tau"], tedges[-1]), bins=tedges, color="0.3")
        row[0].set_ylabel("runs")
        row[0].set_title(rf"$\epsilon$ = {e:g}, $n$ = 0..{window}: $\tau$ ({over} runs > "
                         f"{tedges[-1]:.0f} in the last bin)", fontsize=9)
        row[1].hist(d["bias"], bins=bedges, color="0.5")
        row[1].set_title(rf"$\epsilon$ = {e:g}, $n$ = 0..{window}: $bias$", fontsize=9)
        rb, tm, bm, tmed, bmed = _rbar_averages(df, e)
        ax = row[2]
        ax.plot(rb, tm, "k-", marker="o", ms=3, label=r"mean $\tau$")
        ax.plot(rb, tmed, "k:", lw=1, label=r"median $\tau$")
        ax.set_ylabel(r"$\langle\tau\rangle$ (periods)")
        ax2 = ax.twinx()
        ax2.plot(rb, bm, "--", color="0.55", marker="s", ms=3, label=r"mean $bias$")
        ax2.plot(rb, bmed, ":", color="0.55", lw=1, label=r"median $bias$")
        ax2.set_ylabel(r"$\langle bias\rangle$")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        handles = (h1 + h2, l1 + l2)
        ax.set_title(rf"$\epsilon$ = {e:g}, $n$ = 0..{window}: averages over "
                     r"$(\theta_z, \theta_x)$", fontsize=9)
        if last:
            row[0].set_xlabel(r"$\tau$ (periods)")
            row[1].set_xlabel(r"$bias$")
            ax.set_xlabel(r"$\bar R$")
    if handles is not None:
        fig.legend(*handles, loc="outside lower right", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(_grid_title(df, window) + (f"  [{part}]" if part else ""), fontsize=10)
    if path is not None:
        fig.savefig(path, dpi=DPI)
    return fig


def _spearman(a, b):
    if len(a) < 3:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def findings(ds_or_store, fit_periods: int | None = None) -> str:
    """The study's summary against the paper's claims (Markdown).

    Claims checked (paper, Sec. 3): (1) the tau distribution's peak moves to larger tau for
    the thinner layer; (2) tau and bias averaged over the angle pairs grow with `Rbar`;
    (3) the outliers sit at small angles. Outliers: runs with tau or bias above the
    `OUTLIER_QUANTILE` of their `eps`; "small angles": both angles `<= SMALL_ANGLE_DEG`.

    A claim that the study's grid cannot test is "n/a" with the reason, never "no": (1)
    needs two eps, (2) three shells, (3) angle pairs both at and away from small angles and
    `MIN_RUNS_OUTLIERS` runs per eps.
    """
    ds = _open(ds_or_store)
    df = study_table(ds, fit_periods)
    ok = df[np.isfinite(df["tau"])]
    eps_vals = sorted({float(e) for e in ds["eps"].values}, reverse=True)  # thick first
    part = _partial_label(ds)
    lines = ["| claim (paper) | measured | agrees |", "|---|---|---|"]

    def mode(t, edges):
        h, _ = np.histogram(t, bins=edges)
        i = int(np.argmax(h))
        return 0.5 * (edges[i] + edges[i + 1])

    def na(claim, why):
        lines.append(f"| {claim} | {why} | n/a |")

    if len(eps_vals) < 2:
        na("tau peak at larger tau for the thinner layer",
           f"not applicable: the grid has one eps ({eps_vals[0]:g})")
    elif not len(ok):
        na("tau peak at larger tau for the thinner layer", "no finished run with a finite tau")
    else:
        hi = float(np.quantile(ok["tau"], 0.95))
        edges = np.linspace(0.0, max(hi, 1.0), 41)
        thick, thin = eps_vals[0], eps_vals[-1]
        mt, mn = mode(ok[ok.eps == thick]["tau"], edges), mode(ok[ok.eps == thin]["tau"], edges)
        medt = float(ok[ok.eps == thick]["tau"].median())
        medn = float(ok[ok.eps == thin]["tau"].median())
        lines.append(
            f"| tau peak at larger tau for the thinner layer | histogram peak (bin "
            f"{edges[1]:.2g} wide) eps={thick:g}: {mt:.3g}, eps={thin:g}: {mn:.3g}; median "
            f"{medt:.3g} vs {medn:.3g} | {'yes' if (mn > mt and medn > medt) else 'no'} |")
    for e in eps_vals:
        rb, tm, bm, tmed, bmed = _rbar_averages(df, e)
        claim = f"eps={e:g}: averaged tau and bias grow with Rbar"
        if ds.sizes["shell"] < 3:
            na(claim, f"not applicable: the grid has {ds.sizes['shell']} shell(s), a trend "
               "needs >= 3")
            continue
        if len(rb) < 3:
            na(claim, f"{len(rb)} shell(s) with finished runs, a trend needs >= 3")
            continue
        rt, rbias = _spearman(rb, tm), _spearman(rb, bm)
        agree = "yes" if (rt > 0.5 and rbias > 0.5) else "no"
        lines.append(
            f"| eps={e:g}: averaged tau and bias grow with Rbar | mean tau {tm[0]:.3g} -> "
            f"{tm[-1]:.3g}, mean bias {bm[0]:.3g} -> {bm[-1]:.3g} (Rbar {rb[0]:.2f} -> "
            f"{rb[-1]:.2f}); Spearman rho {rt:.2f} (tau), {rbias:.2f} (bias); median tau "
            f"{tmed[0]:.3g} -> {tmed[-1]:.3g} | {agree} |")
    tz_grid = np.asarray(ds["theta_z_deg"].values, float)
    tx_grid = np.asarray(ds["theta_x_deg"].values, float)
    small_grid = (tz_grid[:, None] <= SMALL_ANGLE_DEG) & (tx_grid[None, :] <= SMALL_ANGLE_DEG)
    small_grid = small_grid[_wanted(ds).any(axis=0)]  # the angle pairs of the study
    for e in eps_vals:
        d = ok[ok.eps == e]
        claim = f"eps={e:g}: outliers sit at small angles"
        if small_grid.all() or not small_grid.any():
            na(claim, "not applicable: " + ("every" if small_grid.all() else "no") + " angle "
               f"pair of the grid has both angles <= {SMALL_ANGLE_DEG:g} deg")
            continue
        if len(d) < MIN_RUNS_OUTLIERS:
            na(claim, f"not applicable: {len(d)} finished runs, the "
               f"{100 * OUTLIER_QUANTILE:.0f}th-percentile outliers need >= "
               f"{MIN_RUNS_OUTLIERS}")
            continue
        qt, qb = d["tau"].quantile(OUTLIER_QUANTILE), d["bias"].quantile(OUTLIER_QUANTILE)
        out = d[(d["tau"] > qt) | (d["bias"] > qb)]
        small = (d["theta_z_deg"] <= SMALL_ANGLE_DEG) & (d["theta_x_deg"] <= SMALL_ANGLE_DEG)
        small_out = (out["theta_z_deg"] <= SMALL_ANGLE_DEG) & \
            (out["theta_x_deg"] <= SMALL_ANGLE_DEG)
        base, frac = float(small.mean()), float(small_out.mean()) if len(out) else 0.0
        tz_min = float(ds["theta_z_deg"].min())
        tz5 = float((out["theta_z_deg"] == tz_min).mean()) if len(out) else 0.0
        lines.append(
            f"| eps={e:g}: outliers sit at small angles | {len(out)} outliers (tau > "
            f"{qt:.3g} or bias > {qb:.3g}); {100 * frac:.0f}% have both angles <= "
            f"{SMALL_ANGLE_DEG:g} deg (vs {100 * base:.0f}% of all runs"
            f"{f', x{frac / base:.1f}' if base > 0 else ''}); "
            f"{100 * tz5:.0f}% have theta_z = {tz_min:g} deg | "
            f"{'yes' if frac > 0.5 else 'no'} (criterion: a majority of the outliers) |")
    stat = df["fit_status"].value_counts()
    n = len(df)
    P = ds.sizes["period"] - 1
    window = P if fit_periods is None else fit_periods
    head = [f"# Parametric study: findings{' (' + part + ')' if part else ''}", "",
            f"Generated by `tumbler_ode.study.plots.findings` from the study store "
            f"({n} runs, I(n) for n = 0..{P}; tau-bias fits over n = 0..{window}"
            f"{'' if fit_periods is None else ', refitted from the stored I(n)'}; "
            "parameters: see the store's attributes). Outliers: tau or bias above the "
            f"{100 * OUTLIER_QUANTILE:.0f}th percentile of their eps.", ""]
    tail = ["", "Fit statuses: " + ", ".join(f"{k} {v}" for k, v in stat.items()) + ".",
            f"Median R^2 {float(ok['r2'].median()):.3f}; median RMSE "
            f"{float(ok['rmse'].median()):.3g}." if len(ok) else ""]
    return "\n".join(head + lines + tail) + "\n"


def study_report(store, out, fit_periods: int | None = None,
                 option: str = "fit_periods") -> list[str]:
    """Write `runs.csv`, `scatter.png`, `statistics.png` and `findings.md` of a study store
    into the directory `out` (created). With `fit_periods`, the fits are redone over
    `n = 0..fit_periods` and the names get a suffix `_p{fit_periods}` (checked before `out`
    is created: a bad window leaves nothing; `option` names it in the message).
    **Returns:** the paths written."""
    # lazy: matplotlib is heavy to import and only figures need it
    import matplotlib

    matplotlib.use("Agg")
    # lazy: matplotlib is heavy to import and only figures need it
    import matplotlib.pyplot as plt

    ds = _open(store).load()
    if fit_periods is not None:
        fit_periods = check_fit_periods(ds, fit_periods, option)
    out = guard.check_output(out, "dir", "--out")
    out.mkdir(parents=True, exist_ok=True)
    sfx = "" if fit_periods is None else f"_p{fit_periods}"
    paths = []
    p = out / f"runs{sfx}.csv"
    study_table(ds, fit_periods).to_csv(p, index=False, float_format="%.10g")
    paths.append(p)
    for name, f in (("scatter", scatter_figure), ("statistics", statistics_figure)):
        fig = f(ds, out / f"{name}{sfx}.png", fit_periods=fit_periods)
        plt.close(fig)
        paths.append(out / f"{name}{sfx}.png")
    p = out / f"findings{sfx}.md"
    p.write_text(findings(ds, fit_periods))
    paths.append(p)
    return [str(p) for p in paths]
