"""Chaos versus statistics: trajectories diverge, mixing statistics do not.

The paper's tracers on the shell Rbar = 0.5 of the protocol (45 deg, 65 deg), eps 0.15
(Fig. 2b: chaotic, fast mixing), advanced by the exact map and by the diffrax integrator
(Tsit5 with events, never reset). Per period: the pointwise distance between the two
(median and max over tracers), whose exponential growth gives an implied Lyapunov exponent
(compared with `tumbler_ode.analysis.dynamics.lyapunov`), next to the intensity of segregation of
both, `|Delta I(n)|`, and the difference of the fitted tau and bias.

Usage: `python validation/val_chaos.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import harness as V
import numpy as np

import tumbler_ode  # noqa: F401
from tumbler_ode import plotting
from tumbler_ode.analysis import dynamics, mixing
from tumbler_ode.core import exact, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import diffrax_ivp as integrate

NAME = "val_chaos"
TITLE = "Chaos versus statistics: pointwise divergence against I(n), tau, bias"

TZ, TX, RBAR, EPS, N = np.deg2rad(45.0), np.deg2rad(65.0), 0.5, 0.15, 14
#: Pass criteria (the tolerances of tests/test_mixing.py for exact vs integrated paths).
TAU_REL, BIAS_ABS, BIAS_REL = 0.15, 0.02, 0.1


def di_max(M, n_bins=N):
    """Bound on `|Delta I(n)|`: 5 standard deviations of the difference of `I` between two
    independent random mixtures (`m = M^2` tracers per bin, `B = N^2` bins: each bin adds
    `(c - p)^2 / (p (1 - p))` with variance ~ `2 / m^2`, so std(I) ~ sqrt(2 / B) / m and the
    difference has std ~ `2 / (M^2 N)`)."""
    return 10.0 / (M * M * n_bins)


def _config(mode):
    # lambda_1 ~ 0.33 per period: from a one-period error of 1e-7 (rtol 1e-6) the median
    # distance reaches 1e-2 after ~35 periods, from 1e-11 (rtol 1e-10) after ~60.
    if mode == "quick":
        return dict(M=3, periods=40, rtols=(1e-6,), lyap_points=8, lyap_periods=200)
    return dict(M=3, periods=75, rtols=(1e-6, 1e-10), lyap_points=16, lyap_periods=500)


def implied_lyapunov(err, lo=1e-11, hi=1e-3):
    """Slope of log(err) against the period over the range `lo < err < hi` (the exponential
    growth phase), and the range of periods used; NaN if fewer than 3 periods qualify."""
    n = np.arange(1, len(err) + 1)
    m = np.isfinite(err) & (err > lo) & (err < hi)
    if m.sum() < 3:
        return float("nan"), (None, None)
    slope = np.polyfit(n[m], np.log(err[m]), 1)[0]
    return float(slope), (int(n[m][0]), int(n[m][-1]))


def _figure(runs, I_ex, fit_ex, lyap_ref, n_tracers, cfg, out) -> str:
    """Pointwise divergence and I(n) of the exact and integrated tracers (talk style, 300
    dpi PNG)."""
    import matplotlib.pyplot as plt

    P = cfg["periods"]
    n = np.arange(1, P + 1)
    I_ex = np.asarray(I_ex, float)
    with V.talk_style():
        fig, axs = plt.subplots(1, 2, figsize=(17, 8))
        ax = axs[0]
        for i, r in enumerate(runs):
            med, mx = np.asarray(r["median_error"], float), np.asarray(r["max_error"], float)
            ax.semilogy(n, med, "-", color=f"C{i}", lw=2.5,
                        label=f"median, Tsit5 rtol {r['rtol']:.0e}")
            ax.semilogy(n, mx, ":", color=f"C{i}", lw=2, label=f"max, Tsit5 rtol {r['rtol']:.0e}")
            if np.isfinite(r["lyapunov"]) and r["fit_range"][0]:
                a, b = r["fit_range"]
                k = (n >= a) & (n <= b)
                c = np.polyfit(n[k], np.log(med[k]), 1)
                ax.semilogy(n[k], np.exp(np.polyval(c, n[k])), "k--", lw=1.5,
                            label=rf"fit $e^{{\lambda n}}$, $\lambda$ = {r['lyapunov']:.2f}")
        ax.set_xlabel("period n")
        ax.set_ylabel("distance |integrated - exact| per tracer (units of L)")
        ax.set_title(f"pointwise divergence (tangent map: $\\lambda_1$ = {lyap_ref:.2f} "
                     "per period)")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
        ax = axs[1]
        nn = np.arange(P + 1)
        ax.plot(nn, I_ex, "k-", lw=2.5,
                label=rf"exact map: $\tau$ = {fit_ex.tau:.2f}, bias {fit_ex.bias:.3f}")
        for i, r in enumerate(runs):
            I_r = np.asarray(r["I"], float)
            ax.plot(nn, I_r, "--", color=f"C{i}", lw=2,
                    label=rf"Tsit5 rtol {r['rtol']:.0e}: $\tau$ = {r['tau']:.2f}, "
                          f"bias {r['bias']:.3f}")
            ax.plot(nn, np.abs(I_r - I_ex), ":", color=f"C{i}", lw=2,
                    label=rf"|$\Delta$I(n)|, rtol {r['rtol']:.0e}")
        ax.set_yscale("log")
        ax.set_xlabel("period n")
        ax.set_ylabel("intensity of segregation I(n), and |$\\Delta$I(n)|")
        ax.set_title(f"I(n) of {n_tracers} tracers (N = {N}, M = {cfg['M']})")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
        for ax in axs:
            plotting.integer_ticks(ax.xaxis)
            ax.grid(True, alpha=0.3)
        fig.suptitle(plotting.param_title(RBAR, Protocol.symmetric(EPS, TZ, TX), P,
                                          prefix="Chaos versus statistics")
                     + "\nintegrated trajectory never reset")
        return V.save_png(fig, out, "chaos_vs_statistics.png")


def run(mode: str, out: Path) -> dict:
    cfg = _config(mode)
    t_all = time.perf_counter()
    pts0, gray = shells.seed_tracers(RBAR, EPS, N, cfg["M"])
    pts0, gray = np.asarray(pts0), np.asarray(gray)
    P = cfg["periods"]
    traj = np.asarray(exact.trajectory(pts0, Protocol(EPS, EPS, TZ, TX), P))
    I_ex = np.array([float(mixing.intensity(traj[n], gray, RBAR, EPS, N)) for n in range(P + 1)])
    fit_ex = mixing.fit_tau_bias(I_ex)
    runs, checks, reg = [], [], {}
    for rt in cfg["rtols"]:
        p = pts0.copy()
        med, mx, I_int, wall, fails = [], [], [float(I_ex[0])], 0.0, 0
        for n in V.sweep(range(1, P + 1), f"val_chaos: rtol {rt:g}", unit="period"):
            t0 = time.perf_counter()
            for axis, th in (("z", TZ), ("x", TX)):
                r = integrate.rotate_with_stats(p, axis, EPS, th, solver="tsit5", rtol=rt,
                                                atol=rt * 1e-2, raise_on_failure=False)
                fails += int(np.sum(~r.success))
                p = np.where(r.success[:, None], r.points, p)  # a failed point keeps its place
            wall += time.perf_counter() - t0
            e = np.linalg.norm(p - traj[n], axis=1)
            med.append(float(np.median(e)))
            mx.append(float(np.max(e)))
            I_int.append(float(mixing.intensity(p, gray, RBAR, EPS, N)))
        med, mx, I_int = np.array(med), np.array(mx), np.array(I_int)
        lam, rng = implied_lyapunov(med)
        fit = mixing.fit_tau_bias(I_int)
        dI = np.abs(I_int - I_ex)
        diverged = np.flatnonzero(med > 1e-2)
        n_div = int(diverged[0] + 1) if diverged.size else None
        runs.append(dict(rtol=rt, median_error=med, max_error=mx, I=I_int, lyapunov=lam,
                         fit_range=rng, tau=fit.tau, bias=fit.bias, status=fit.status,
                         max_dI=float(dI.max()), n_diverged=n_div, failures=fails,
                         wall_per_tracer_period=wall / (P * len(pts0))))
        tag = f"rtol {rt:.0e}"
        checks += [
            V.check(f"{tag}: tau of integrated vs exact ({fit.tau:.2f} vs {fit_ex.tau:.2f})",
                    abs(fit.tau - fit_ex.tau) <= TAU_REL * fit_ex.tau,
                    abs(fit.tau - fit_ex.tau), f"<= {TAU_REL} x tau_exact"),
            V.check(f"{tag}: bias of integrated vs exact ({fit.bias:.4f} vs {fit_ex.bias:.4f})",
                    abs(fit.bias - fit_ex.bias) <= BIAS_ABS + BIAS_REL * fit_ex.bias,
                    abs(fit.bias - fit_ex.bias), f"<= {BIAS_ABS} + {BIAS_REL} x bias_exact"),
            V.check(f"{tag}: max_n |I_int(n) - I_exact(n)|", dI.max() <= di_max(cfg["M"]),
                    dI.max(), f"<= 10 / (M^2 N) = {di_max(cfg['M']):.3f} (5 sigma of two "
                              "independent random mixtures)"),
            V.check(f"{tag}: trajectories diverge (median distance > 1e-2 within {P} periods)",
                    n_div is not None, n_div, "some period n (chaos)"),
            V.check(f"{tag}: no failed solves", fails == 0, fails, "0"),
        ]
        reg[f"{tag}|median_error_first"] = V.regression(med[0], "upper", 10.0, 1e-13)
        reg[f"{tag}|lyapunov"] = V.regression(lam, "abs", 0.5)
        reg[f"{tag}|tau"] = V.regression(fit.tau, "rel", 0.15)
        reg[f"{tag}|bias"] = V.regression(fit.bias, "abs", 0.02)

    # Lyapunov exponent from the tangent dynamics (dynamics contributor's module)
    lyap_ref = float("nan")
    try:
        sel = pts0[np.linspace(0, len(pts0) - 1, cfg["lyap_points"]).astype(int)]
        ly = dynamics.lyapunov(sel, Protocol.symmetric(EPS, TZ, TX), periods=cfg["lyap_periods"])
        lyap_ref = float(np.median(np.asarray(ly.exponents)[..., 0]))
    except Exception as e:  # report, do not hide
        print(f"[chaos] dynamics.lyapunov failed: {e!r}")
    for r in runs:
        if np.isfinite(lyap_ref) and np.isfinite(r["lyapunov"]):
            checks.append(V.check(
                f"rtol {r['rtol']:.0e}: implied exponent {r['lyapunov']:.2f} vs tangent-map "
                f"lambda_1 {lyap_ref:.2f} (median over tracers)",
                0.5 * lyap_ref <= r["lyapunov"] <= 2.0 * lyap_ref, r["lyapunov"],
                "within a factor 2 of lambda_1 (finite-time growth of a median error)"))
    reg["fit_exact|tau"] = V.regression(fit_ex.tau, "rel", 0.15)
    reg["fit_exact|bias"] = V.regression(fit_ex.bias, "abs", 0.02)

    fname = _figure(runs, I_ex, fit_ex, lyap_ref, len(pts0), cfg, out)

    rows = [(f"Tsit5 rtol {r['rtol']:.0e}", f"{r['median_error'][0]:.1e}",
             r["n_diverged"] if r["n_diverged"] else f"> {P}", f"{r['lyapunov']:.2f}",
             f"{r['tau']:.2f} ({fit_ex.tau:.2f})", f"{r['bias']:.4f} ({fit_ex.bias:.4f})",
             f"{r['max_dI']:.3f}", f"{1e6 * r['wall_per_tracer_period']:.0f}") for r in runs]
    md = [
        f"What: {len(pts0)} tracers (N={N}, M={cfg['M']}) on Rbar {RBAR}, protocol (45 deg, "
        f"65 deg), eps {EPS}, {P} periods; the integrated trajectory is never reset. "
        f"Implied Lyapunov exponent: slope of log(median distance) over the periods where "
        f"it lies in (1e-11, 1e-3). Tangent-map lambda_1 (`dynamics.lyapunov`, "
        f"{cfg['lyap_periods']} periods, median over {cfg['lyap_points']} tracers): "
        f"{lyap_ref:.3f} per period.",
        "",
        V.md_table(["integrator", "median distance after 1 period", "period of divergence "
                    "(median > 1e-2)", "implied lambda / period", "tau (exact)",
                    "bias (exact)", "max |Delta I(n)|", "us per tracer-period"], rows),
        "",
        "Reading: the pointwise error grows like exp(lambda n) until the trajectories are "
        "unrelated (distance ~ the shell size), yet I(n), tau and bias of the integrated "
        "tracers stay within the statistical noise of the exact ones: mixing statistics "
        "remain reliable long after individual trajectories have diverged.",
    ]
    return V.section(NAME, TITLE, mode, md, figures=[fname],
                     checks=checks, regression=reg,
                     numbers=dict(exact=dict(I=I_ex, tau=fit_ex.tau, bias=fit_ex.bias,
                                             status=fit_ex.status),
                                  runs=runs, lyapunov_tangent=lyap_ref, config=cfg,
                                  wall_s=time.perf_counter() - t_all))


def main(argv=None) -> int:
    """`python validation/val_chaos.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
