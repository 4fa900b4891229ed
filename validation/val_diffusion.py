"""Collisional diffusion (`tumbler_ode.effects.diffusion`): D -> 0, strong order, relaxation
to the uniform distribution, and a Péclet sweep for one paper case.

Checks:

- **D -> 0.** The paper's Fig. 2(b) protocol (theta_z = 45 deg, theta_x = 65 deg,
  eps = 0.15), volume measure (`tumbler_ode.analysis.volume`): I(n) with diffusion in the
  layer at D = 1e-6 (Pe = 1e6) and at D = 0 against the exact map's I(n) on the same
  tracers. Criterion: max over n of |I_D(n) - I_exact(n)| <= 3 combined bootstrap standard
  errors of the tracer count (the trajectories themselves separate, the map being chaotic:
  only the statistics can agree).
- **Strong order** on a smooth sub-problem: the bulk field (solid-body rotation about z)
  with Brownian motion everywhere (additive noise, D = 0.01), no region change and no
  reflection (start points within 0.3 of the centre, time 1), each solver against itself at
  the finest step on the same Brownian path (one `VirtualBrownianTree` per path, tolerance
  below the finest step). Measured: the least-squares slope of log E|X_h(1) - X_ref(1)|
  against log h; criterion: at least the stated order for additive noise minus 0.25
  (`diffusion.STRONG_ORDER`: Euler–Maruyama 1, Heun 1, SEA 1, ShARK and SRA1 1.5). ShARK
  and SRA1 measure 2 here: with a linear drift their h^1.5 term vanishes (they use the
  space-time Lévy area, which carries the integral of W over the step exactly), and what
  is left is the O(h^2) of the drift; Euler–Maruyama measures 1 (its Milstein correction
  vanishes for additive noise; 0.5 is its order for multiplicative noise).
- **Pure diffusion** (no rotation), D = 0.2 everywhere, every tracer started at one point:
  after the time t (D lambda_1 t >= 6.9, lambda_1 = 4.33 the first Neumann eigenvalue of
  the unit ball) the chi-square test on equal-volume bins of the half ball (radial bins of
  equal r^3, height bins of equal y/r, longitude bins of equal phi) gives p > 0.001, and
  no tracer is outside the half ball after any step (counted in the loop).
- **Péclet sweep**, the same paper case, diffusion in the layer, Pe = 1/D from 1e2 to 1e6
  and infinity (the exact map): tau and bias of the tau-bias fit against Pe (figure).

Pe = U delta_0 / D with the layer depth at the centre delta_0 = eps and the free-surface
speed there U = 1/eps (in units of omega R): Pe = 1/D with D in units of omega R^2.

Usage: `python validation/val_diffusion.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import harness as V  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

import tumbler_ode  # noqa: E402,F401  (float64)
from tumbler_ode import Protocol, exact, plotting  # noqa: E402
from tumbler_ode.analysis import mixing, volume  # noqa: E402
from tumbler_ode.effects import diffusion  # noqa: E402

NAME = "val_diffusion"
TITLE = "Collisional diffusion: D -> 0, strong order, relaxation to uniform, Péclet sweep"

CASE = dict(eps=0.15, theta_z_deg=45.0, theta_x_deg=65.0, label="Fig. 2(b)")
LAMBDA1 = 2.0815759778 ** 2          # first non-constant Neumann eigenvalue of the unit ball
ORDER_TOL = 0.25
P_MIN = 1e-3


def _config(mode):
    if mode == "quick":
        return dict(K=3, N=8, M=2, Mr=1, periods=6, dt=0.02, D_sweep=(1e-2, 1e-4),
                    D_small=(1e-6, 0.0), bootstrap=10,
                    order_solvers=("euler", "heun"), order_paths=100,
                    order_levels=(2, 3, 4, 5), order_ref=8,
                    relax_n=3000, relax_D=0.2, relax_t=8.0, relax_dt=0.02, relax_bins=(4, 4, 8))
    return dict(K=4, N=10, M=2, Mr=2, periods=40, dt=0.01,
                D_sweep=(1e-2, 3e-3, 1e-3, 3e-4, 1e-4), D_small=(1e-6, 0.0), bootstrap=40,
                order_solvers=("euler", "heun", "sea", "shark", "sra1"), order_paths=1000,
                order_levels=(2, 3, 4, 5, 6, 7), order_ref=11,
                relax_n=20000, relax_D=0.2, relax_t=10.0, relax_dt=0.005,
                relax_bins=(6, 6, 12),
                full_order=dict(n=400, dts=(0.04, 0.02, 0.01, 0.005), ref=0.00125,
                                solvers=("euler", "heun")))


# --------------------------------------------------------------------------------------
# D -> 0 and the Péclet sweep (one compilation: D is a traced value)
# --------------------------------------------------------------------------------------


def curves(cfg):
    pr = Protocol.symmetric_deg(CASE["eps"], CASE["theta_z_deg"], CASE["theta_x_deg"])
    pts, gray, _ = volume.seed_volume_tracers(pr, cfg["K"], cfg["N"], cfg["M"], cfg["Mr"])
    kw = dict(K=cfg["K"], N=cfg["N"], bootstrap=cfg["bootstrap"])
    traj = np.asarray(exact.trajectory(pts, pr, cfg["periods"]))
    I_ex, left_ex, se_ex = volume.intensity_from_trajectory(traj, gray, pr, **kw)
    out = {"exact": dict(D=0.0, Pe=np.inf, I=I_ex, se=se_ex, left=left_ex,
                         fit=mixing.fit_tau_bias(I_ex), outside=0, reflections=0)}
    for D in V.sweep(tuple(cfg["D_sweep"]) + tuple(cfg["D_small"]), "val_diffusion: D",
                     unit="value"):
        t0 = time.perf_counter()
        # the Itô form, a named option of the SDE: this section's committed numbers are its
        # (the Fickian forms are checked by tests/test_diffusion_fickian.py)
        r = diffusion.trajectory(pts, pr, cfg["periods"], D=D, where="layer", key=17,
                                 dt=cfg["dt"], form="ito")
        wall = time.perf_counter() - t0
        I, left, se = volume.intensity_from_trajectory(r.points, gray, pr, **kw)
        out[D] = dict(D=D, Pe=diffusion.peclet(D), I=I, se=se, left=left,
                      fit=mixing.fit_tau_bias(I), outside=int(r.outside.sum()),
                      reflections=int(r.reflections.sum()), wall_s=wall,
                      crossings=float(r.crossings.mean()))
    return pr, len(pts), out


# --------------------------------------------------------------------------------------
# Strong order on the smooth sub-problem (bulk field, additive noise, no walls)
# --------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("solver_name",))
def _bulk_solve(p0, keys, n, D, tol, solver_name):
    """The bulk field about z plus sqrt(2 D) dW, `n` (traced) steps on [0, 1]."""
    cls, levy = diffusion.SOLVERS[solver_name]
    solver = cls()

    def one(p, key):
        tree = diffusion._brownian_tree(1.0, tol, key, levy)
        terms = diffusion._terms("z", 0.15, D, D, True, tree)
        h = 1.0 / n

        def body(k, q):
            t0 = k * h
            return diffusion._solver_step(solver, terms, t0, t0 + h, q, jnp.zeros((), bool))

        return jax.lax.fori_loop(0, n, body, p)

    return jax.vmap(one)(p0, keys)


def strong_order(cfg):
    rng = np.random.default_rng(3)
    m = cfg["order_paths"]
    p0 = rng.normal(size=(m, 3))
    p0 *= 0.3 * rng.uniform(0, 1, (m, 1)) ** (1 / 3) / np.linalg.norm(p0, axis=1, keepdims=True)
    p0[:, 1] = -np.abs(p0[:, 1]) - 0.3          # centred at (0, -0.3, 0): far from the walls
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(5), i))(jnp.arange(m))
    tol = 2.0 ** -cfg["order_ref"]
    D = 0.01
    res = {}
    for s in V.sweep(cfg["order_solvers"], "val_diffusion: order", unit="solver"):
        ref = np.asarray(_bulk_solve(jnp.asarray(p0), keys, 2 ** cfg["order_ref"], D, tol, s))
        hs, errs = [], []
        for lev in cfg["order_levels"]:
            x = np.asarray(_bulk_solve(jnp.asarray(p0), keys, 2 ** lev, D, tol, s))
            hs.append(2.0 ** -lev)
            errs.append(float(np.mean(np.linalg.norm(x - ref, axis=1))))
        slope = float(np.polyfit(np.log(hs), np.log(errs), 1)[0])
        res[s] = dict(h=hs, err=errs, order=slope, stated=diffusion.STRONG_ORDER[s],
                      max_radius=float(np.linalg.norm(ref, axis=1).max()))
    return res


def full_model_order(cfg):
    """Strong error of the whole model (flow, diffusion in the layer D = 1e-3, located
    crossings, reflection), one period of Fig. 2(b)'s protocol, against the same solver at a
    fine step on the same Brownian paths (tree tolerance 0.9 x the finest step). Reported,
    not checked: the field jumps at the layer boundary and the reflection is not smooth, so
    no order is promised there."""
    fo = cfg.get("full_order")
    if not fo:
        return {}
    pr = Protocol.symmetric_deg(CASE["eps"], CASE["theta_z_deg"], CASE["theta_x_deg"])
    from tumbler_ode.core import model

    p = model.random_points(fo["n"], 21)
    out = {}
    for s in fo["solvers"]:
        run = lambda dt, s=s: diffusion.period_map(p, pr, 1, D=1e-3, key=4, solver=s,  # noqa: E731
                                                   dt=dt, tol=0.9 * fo["ref"], form="ito").points
        ref = run(fo["ref"])
        err = [float(np.mean(np.linalg.norm(run(dt) - ref, axis=1))) for dt in fo["dts"]]
        out[s] = dict(dt=list(fo["dts"]), err=err,
                      order=float(np.polyfit(np.log(fo["dts"]), np.log(err), 1)[0]))
    return out


# --------------------------------------------------------------------------------------
# Pure diffusion relaxes to uniform in the half ball
# --------------------------------------------------------------------------------------


def equal_volume_bins(p, kr, ky, kphi):
    """Bin of each point of the half ball in `kr x ky x kphi` bins of equal volume: r^3,
    y/r and phi = atan2(x, z) cut into equal intervals (the volume element is
    r^2 dr d(y/r) dphi)."""
    r = np.linalg.norm(p, axis=1)
    i = np.clip((r ** 3 * kr).astype(int), 0, kr - 1)
    c = np.where(r > 0, -p[:, 1] / np.where(r > 0, r, 1.0), 0.5)       # in [0, 1]
    j = np.clip((c * ky).astype(int), 0, ky - 1)
    phi = np.arctan2(p[:, 0], p[:, 2])
    k = np.clip(((phi + np.pi) / (2 * np.pi) * kphi).astype(int), 0, kphi - 1)
    return (i * ky + j) * kphi + k


def relaxation(cfg):
    n = cfg["relax_n"]
    p0 = np.tile([[0.3, -0.5, 0.2]], (n, 1))
    r = diffusion.diffuse(p0, cfg["relax_t"], D=cfg["relax_D"], key=11, dt=cfg["relax_dt"])
    kr, ky, kphi = cfg["relax_bins"]
    nb = kr * ky * kphi
    counts = np.bincount(equal_volume_bins(r.points, kr, ky, kphi), minlength=nb)
    chi2 = float(np.sum((counts - n / nb) ** 2 / (n / nb)))
    p = float(stats.chi2.sf(chi2, nb - 1))
    inside = bool(np.all(np.linalg.norm(r.points, axis=1) <= 1.0) and np.all(r.points[:, 1] <= 0))
    # the three marginals (radial, height, longitude): more power against a bias that
    # depends on one coordinate only (e.g. the wall reflection's, radial)
    c3 = counts.reshape(kr, ky, kphi)
    marg = {}
    for name, ax in (("radial", (1, 2)), ("height", (0, 2)), ("longitude", (0, 1))):
        m = c3.sum(axis=ax)
        e = n / len(m)
        marg[name] = float(stats.chi2.sf(np.sum((m - e) ** 2 / e), len(m) - 1))
    return dict(chi2=chi2, dof=nb - 1, p=p, p_marginal=marg, outside=int(r.outside.sum()),
                reflections=int(r.reflections.sum()), inside=inside, steps=r.steps,
                D_lambda_t=cfg["relax_D"] * LAMBDA1 * cfg["relax_t"], counts=counts,
                points=r.points, bins=(kr, ky, kphi))


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------


def _title(pr, extra=""):
    return (f"{CASE['label']}: θz = {CASE['theta_z_deg']:g}°, θx = {CASE['theta_x_deg']:g}°, "
            f"ε = {CASE['eps']:g}" + extra)


def _fig_peclet(pr, ntr, cur, cfg, out):
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    ex = cur["exact"]
    n = np.arange(len(ex["I"]))
    sweep = [c for k, c in cur.items() if k != "exact" and c["D"] > 0]
    sweep.sort(key=lambda c: c["Pe"])
    cmap = plt.get_cmap("viridis")
    for i, c in enumerate(sweep):
        axes[0].plot(n, c["I"], "-", color=cmap(i / max(len(sweep) - 1, 1)),
                     label=f"Pe = {c['Pe']:.0e}")
    axes[0].plot(n, ex["I"], "k--", lw=2, label="Pe = ∞ (exact map)")
    axes[0].set_yscale("log")
    axes[0].set_xlabel("period n")
    axes[0].set_ylabel("intensity of segregation I(n) (volume)")
    axes[0].set_title("I(n) with diffusion in the layer", fontsize=11)
    plotting.integer_ticks(axes[0].xaxis)
    axes[0].legend(fontsize=8)
    pe = [c["Pe"] for c in sweep]
    for ax, key, lab in ((axes[1], "bias", "bias"), (axes[2], "tau", "τ (periods)")):
        ax.semilogx(pe, [float(getattr(c["fit"], key)) for c in sweep], "o-", color="C0",
                    label="with diffusion (fit)")
        ax.axhline(float(getattr(ex["fit"], key)), color="k", ls="--",
                   label="Pe = ∞ (exact map)")
        ax.set_xlabel("Péclet number Pe = U δ0 / D = 1/D")
        ax.set_ylabel(lab)
        ax.set_title(f"{lab} of the fit I ~ (1 - bias) exp(-n/τ) + bias", fontsize=11)
        ax.legend(fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(_title(pr, f"; {ntr} volume tracers, n = 0..{cfg['periods']}, "
                            f"dt = {cfg['dt']:g}, Heun"), fontsize=11)
    fig.tight_layout()
    return plotting.save_figure(fig, out / "diffusion_peclet.png", formats=("png",))


def _fig_d0(pr, cur, cfg, out):
    fig, ax = plt.subplots(figsize=(8, 4.8))
    ex = cur["exact"]
    n = np.arange(len(ex["I"]))
    ax.fill_between(n, ex["I"] - 3 * ex["se"], ex["I"] + 3 * ex["se"], color="0.8",
                    label="exact map ± 3 SE (bootstrap over tracers)")
    ax.plot(n, ex["I"], "k-", label="exact map (Pe = ∞)")
    for D, st in zip(cfg["D_small"], ("C3o-", "C0s--"), strict=True):
        c = cur[D]
        ax.errorbar(n, c["I"], yerr=3 * c["se"], fmt=st, ms=4, capsize=2,
                    label=f"SDE, D = {D:g} (± 3 SE)")
    ax.set_xlabel("period n")
    ax.set_ylabel("I(n) (volume measure)")
    ax.set_yscale("log")
    plotting.integer_ticks(ax.xaxis)
    ax.legend(fontsize=9)
    ax.set_title(_title(pr, "\nD → 0 recovers the deterministic I(n)"), fontsize=11)
    fig.tight_layout()
    return plotting.save_figure(fig, out / "diffusion_d0.png", formats=("png",))


def _fig_order(order, out):
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    for i, (s, r) in enumerate(order.items()):
        h = np.asarray(r["h"])
        ax.loglog(h, r["err"], "o-", color=f"C{i}",
                  label=f"{s}: measured {r['order']:.2f} (stated {r['stated']:g})")
        ax.loglog(h, r["err"][-1] * (h / h[-1]) ** r["stated"], ":", color=f"C{i}")
    ax.set_xlabel("step h")
    ax.set_ylabel("strong error E|X_h(1) − X_ref(1)|")
    ax.set_title("Strong convergence on one Brownian path per tracer\nbulk field + additive "
                 "noise, D = 0.01, t = 1 (dotted: stated order)", fontsize=11)
    ax.legend(fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return plotting.save_figure(fig, out / "diffusion_order.png", formats=("png",))


def _fig_relax(rel, cfg, out):
    kr, ky, kphi = rel["bins"]
    c = rel["counts"].reshape(kr, ky, kphi)
    n = c.sum()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.4))
    for ax, axis_sum, lab, k in ((axes[0], (1, 2), "radial bin (equal r³)", kr),
                                 (axes[1], (0, 2), "height bin (equal y/r)", ky),
                                 (axes[2], (0, 1), "longitude bin (equal φ)", kphi)):
        m = c.sum(axis=axis_sum)
        e = n / k
        ax.bar(np.arange(k), m / e, color="C0", label="tracers / expected")
        ax.errorbar(np.arange(k), np.ones(k), yerr=np.sqrt(e) / e, fmt="k_", ms=12,
                    label="uniform ± 1σ (Poisson)")
        ax.set_ylim(0.8, 1.2)
        ax.set_xticks(np.arange(k))
        ax.set_xlabel(lab)
        ax.set_ylabel("count / uniform expectation")
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(f"Pure diffusion relaxes to uniform in the half ball: {len(rel['points'])} "
                 f"tracers from one point, D = {cfg['relax_D']:g}, t = {cfg['relax_t']:g} "
                 f"(D λ1 t = {rel['D_lambda_t']:.1f}), dt = {cfg['relax_dt']:g}; χ² = "
                 f"{rel['chi2']:.1f} on {rel['dof']} dof, p = {rel['p']:.3f}; 0 tracers "
                 "outside", fontsize=10)
    fig.tight_layout()
    return plotting.save_figure(fig, out / "diffusion_relaxation.png", formats=("png",))


# --------------------------------------------------------------------------------------


def run(mode: str, out) -> dict:
    t0 = time.perf_counter()
    cfg = _config(mode)
    out = Path(out)
    pr, ntr, cur = curves(cfg)
    order = strong_order(cfg)
    full_order = full_model_order(cfg)
    rel = relaxation(cfg)
    figs = (_fig_peclet(pr, ntr, cur, cfg, out) + _fig_d0(pr, cur, cfg, out)
            + _fig_order(order, out) + _fig_relax(rel, cfg, out))
    checks, reg = [], {}
    ex = cur["exact"]
    gaps = {}
    for D in cfg["D_small"]:
        c = cur[D]
        z = np.abs(c["I"] - ex["I"]) / np.sqrt(c["se"] ** 2 + ex["se"] ** 2)
        z = z[1:]                                       # I(0) = 1 exactly for both
        gaps[D] = dict(max_abs=float(np.max(np.abs(c["I"] - ex["I"]))), max_z=float(z.max()))
        checks.append(V.check(f"D -> 0: D = {D:g} (Pe = {c['Pe']:.3g}) vs the exact map, "
                              f"max_n |Delta I| / combined SE ({ntr} tracers)",
                              z.max() <= 3.0, float(z.max()), "<= 3 bootstrap SE"))
        reg[f"d0_gap|D{D:g}"] = V.regression(gaps[D]["max_abs"], "upper", 3.0, 0.02)
    for D in tuple(cfg["D_sweep"]) + tuple(cfg["D_small"]):
        c = cur[D]
        checks.append(V.check(f"D = {D:g}: tracers outside the half ball after a step",
                              c["outside"] == 0, c["outside"], "0"))
        reg[f"peclet|D{D:g}|bias"] = V.regression(float(c["fit"].bias), "abs", 0.05)
        reg[f"peclet|D{D:g}|tau"] = V.regression(float(c["fit"].tau), "rel", 0.3, 0.5)
    for s, r in order.items():
        checks.append(V.check(f"strong order of {s} (bulk field, additive noise, same path)",
                              r["order"] >= r["stated"] - ORDER_TOL, r["order"],
                              f">= the stated {r['stated']:g} - {ORDER_TOL:g}"))
        reg[f"order|{s}"] = V.regression(r["order"], "abs", 0.15)
    checks.append(V.check(f"pure diffusion: chi-square on {rel['dof'] + 1} equal-volume bins",
                          rel["p"] > P_MIN, rel["p"], f"p > {P_MIN:g}"))
    for name, pm in rel["p_marginal"].items():
        checks.append(V.check(f"pure diffusion: chi-square of the {name} marginal", pm > P_MIN,
                              pm, f"p > {P_MIN:g}"))
    checks.append(V.check("pure diffusion: tracers outside the half ball after any step "
                          f"({rel['reflections']} reflections)", rel["outside"] == 0
                          and rel["inside"], rel["outside"], "0"))
    reg["relax|chi2"] = V.regression(rel["chi2"], "rel", 0.5, 10.0)
    rows = []
    for k, c in cur.items():
        f = c["fit"]
        rows.append(("exact map" if k == "exact" else f"{c['D']:g}",
                     "inf" if not np.isfinite(c["Pe"]) else f"{c['Pe']:.3g}",
                     f"{float(f.tau):.3g}", f"{float(f.bias):.3g}", str(f.status),
                     f"{float(np.nanmax(c['se'])):.2g}", c["outside"],
                     f"{c.get('crossings', float('nan')):.3g}"))
    md = [
        f"Case {CASE['label']} (theta_z = {CASE['theta_z_deg']:g} deg, theta_x = "
        f"{CASE['theta_x_deg']:g} deg, eps = {CASE['eps']:g}); volume measure K = {cfg['K']}, "
        f"N = {cfg['N']}, M = {cfg['M']}, Mr = {cfg['Mr']} ({ntr} tracers); periods 0.."
        f"{cfg['periods']}; diffusion in the layer; Heun, dt = {cfg['dt']:g}; "
        f"Pe = U delta_0 / D = 1/D (U = 1/eps, delta_0 = eps). SE: bootstrap over the "
        f"tracers ({cfg['bootstrap']} resamplings), largest over n.",
        "",
        V.md_table(["D", "Pe", "tau", "bias", "fit status", "max SE of I", "outside",
                    "located crossings / tracer"], rows),
        "",
        "D -> 0: " + "; ".join(f"D = {D:g}: max |Delta I| = {g['max_abs']:.3g}, "
                               f"max |Delta I|/SE = {g['max_z']:.2f}" for D, g in gaps.items()),
        "",
        "Strong order (bulk field, additive noise, same Brownian path, reference = the same "
        f"solver at h = 2^-{cfg['order_ref']}, {cfg['order_paths']} paths):",
        "",
        V.md_table(["solver", "measured order", "stated (additive noise)", "errors"],
                   [(s, f"{r['order']:.3f}", r["stated"],
                     ", ".join(f"{e:.2e}" for e in r["err"])) for s, r in order.items()]),
        "",
    ]
    if full_order:
        md += ["Whole model (flow, D = 1e-3 in the layer, located crossings, reflection; one "
               "period; the same solver at dt = "
               f"{cfg['full_order']['ref']:g} on the same paths as reference; reported, not "
               "checked):", "",
               V.md_table(["solver", "dt", "mean error", "fitted order"],
                          [(s, ", ".join(f"{d:g}" for d in r["dt"]),
                            ", ".join(f"{e:.2e}" for e in r["err"]), f"{r['order']:.2f}")
                           for s, r in full_order.items()]), ""]
    md += [
        f"Pure diffusion: D = {cfg['relax_D']:g}, t = {cfg['relax_t']:g} (D lambda_1 t = "
        f"{rel['D_lambda_t']:.2f}), {cfg['relax_n']} tracers from one point, dt = "
        f"{cfg['relax_dt']:g}: chi-square {rel['chi2']:.1f} on {rel['dof']} dof, p = "
        f"{rel['p']:.4f} (marginals: "
        + ", ".join(f"{k} p = {v:.3f}" for k, v in rel["p_marginal"].items())
        + f"); {rel['reflections']} reflections, {rel['outside']} tracers outside after a "
        "step.",
    ]
    numbers = dict(curves={str(k): dict(D=c["D"], Pe=str(c["Pe"]), I=c["I"], se=c["se"],
                                        tau=float(c["fit"].tau), bias=float(c["fit"].bias),
                                        status=str(c["fit"].status), outside=c["outside"])
                           for k, c in cur.items()},
                   d0=gaps, order=order, full_model_order=full_order,
                   relaxation={k: v for k, v in rel.items() if k not in ("points", "counts")},
                   wall_s=time.perf_counter() - t0)
    return V.section(NAME, TITLE, mode, md,
                     figures=[Path(f).name for f in figs], checks=checks, regression=reg,
                     numbers=numbers)


def main(argv=None) -> int:
    """`python validation/val_diffusion.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
