"""Paper comparison: the eight example cases and the study-level claims of the seed paper.

1. **Example cases** (Figs. 2, 4, 5, 6 of Christov et al.): the committed results of the
   mixing contributor (`validation/results/cases.json`, written by `validation/fig_cases.py`:
   tau, bias, R^2, RMSE at the paper's resolution, the paper's statement and a criterion
   fixed from its words), re-checked here by recomputing all eight curves with the exact
   map (`mixing.intensity_curve_batch`, N = 14, M = 10, p = 200) and fitting them
   (`mixing.fit_tau_bias`). Disagreements with the paper are stated, not hidden.
2. **Study-level claims** (paper, Sec. 3 and Fig. 7), on a reduced sweep computed here
   (the full 4,500-run study is `tumbler-ode study`; no study store is committed):
   (a) a thinner layer shifts the tau distribution to larger tau; (b) most protocols and
   shells mix quickly and thoroughly; (c) averaged over the angles, tau and bias grow with
   Rbar; (d) the outliers are mostly small-angle protocols.

Usage: `python validation/val_paper.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

import tumbler_ode  # noqa: F401
from tumbler_ode import mixing
from tumbler_ode import validate as V

NAME = "val_paper"
TITLE = "Paper comparison: the eight example cases and the study-level claims"

CASES_JSON = V.VALIDATION_DIR / "results" / "cases.json"
#: The paper's example cases (theta_z deg, theta_x deg, Rbar, eps, figure).
CASES = [(30, 5, 0.9, 0.15, "Fig. 2(a)"), (45, 65, 0.5, 0.15, "Fig. 2(b)"),
         (180, 180, 0.62, 0.15, "Fig. 4(a)"), (355, 180, 0.88, 0.15, "Fig. 4(b)"),
         (30, 180, 0.71, 0.05, "Fig. 5(a)"), (305, 55, 0.23, 0.05, "Fig. 5(b)"),
         (85, 85, 0.4, 0.05, "Fig. 6(a)"), (355, 205, 0.88, 0.05, "Fig. 6(b)")]
DEG = np.pi / 180


def _config(mode):
    if mode == "quick":
        return dict(angles=(5, 75, 145, 215, 285, 355), shells=3, M=4, periods=50, chunk=108)
    return dict(angles=(5, 75, 145, 215, 285, 355), shells=5, M=5, periods=100, chunk=120)


def eight_cases():
    """I(0..200) of the eight cases at the paper's resolution, fits over 200 and 100."""
    tz = np.array([c[0] for c in CASES]) * DEG
    tx = np.array([c[1] for c in CASES]) * DEG
    rb = np.array([c[2] for c in CASES])
    ep = np.array([c[3] for c in CASES])
    I, left = mixing.intensity_curve_batch(tz, tx, rb, ep, periods=200, N=14, M=10)
    I, left = np.asarray(I), np.asarray(left)
    return I, left, mixing.fit_tau_bias(I), mixing.fit_tau_bias(I[:, :101])


def reduced_study(cfg):
    """tau and bias over a reduced sweep: `(params (R, 4): tz_deg, tx_deg, rbar, eps; fits)`."""
    rows = []
    for eps in (0.15, 0.05):
        for rb in np.linspace(eps + 0.1, 0.95, cfg["shells"]):
            for a in cfg["angles"]:
                for b in cfg["angles"]:
                    rows.append((a, b, rb, eps))
    P = np.array(rows, dtype=float)
    chunk = cfg["chunk"]
    n = len(P)
    pad = (-n) % chunk  # equal chunks: one compilation
    Q = np.concatenate([P, np.repeat(P[-1:], pad, axis=0)])
    curves = []
    for i in range(0, len(Q), chunk):
        q = Q[i:i + chunk]
        I, _ = mixing.intensity_curve_batch(q[:, 0] * DEG, q[:, 1] * DEG, q[:, 2], q[:, 3],
                                            periods=cfg["periods"], N=14, M=cfg["M"])
        curves.append(np.asarray(I))
    I = np.concatenate(curves)[:n]
    return P, mixing.fit_tau_bias(I)


def run(mode: str, out: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = _config(mode)
    t_all = time.perf_counter()
    checks, reg = [], {}

    # ---- 1. the eight cases ----------------------------------------------------------------
    t0 = time.perf_counter()
    I, left, fit, fit100 = eight_cases()
    t_cases = time.perf_counter() - t0
    committed = json.loads(CASES_JSON.read_text()) if CASES_JSON.exists() else None
    crow = {}
    if committed:
        crow = {(c["theta_z_deg"], c["theta_x_deg"], c["rbar"], c["eps"]): c
                for c in committed["cases"]}
    rows = []
    n_agree = 0
    for i, (a, b, rb, ep, figname) in enumerate(CASES):
        c = crow.get((a, b, rb, ep))
        reg[f"case|{figname}|I[0:4]"] = V.regression(float(np.sum(I[i, :4])), "rel", 1e-9)
        reg[f"case|{figname}|tau"] = V.regression(fit.tau[i], "rel", 0.15)
        reg[f"case|{figname}|bias"] = V.regression(fit.bias[i], "rel", 0.1, 0.02)
        checks.append(V.check(f"{figname}: I(0) = 1 and no tracer in the layer at n = 0",
                              I[i, 0] == 1.0 and left[i, 0] == 0, I[i, 0], "exactly 1"))
        if c is not None:
            same = (np.allclose(I[i, :4], c["I"][:4], rtol=1e-9)
                    and abs(fit.tau[i] - c["tau"]) <= 0.15 * c["tau"]
                    and abs(fit.bias[i] - c["bias"]) <= 0.02 + 0.1 * c["bias"])
            checks.append(V.check(
                f"{figname}: recomputed curve matches validation/results/cases.json",
                same, f"tau {fit.tau[i]:.2f} vs {c['tau']:.2f}, bias {fit.bias[i]:.3f} vs "
                      f"{c['bias']:.3f}",
                "I(0..3) to 1e-9; tau within 15 %; bias within 0.02 + 10 %"))
            agrees = bool(c["agrees_with_paper"])
            n_agree += agrees
            stmt, crit = c["paper_statement"], c["criterion"]
        else:
            agrees, stmt, crit = None, "(cases.json not committed)", "-"
        rows.append((figname, f"({a}, {b}, {rb}, {ep})", stmt, crit,
                     f"{fit.tau[i]:.2f}", f"{fit.bias[i]:.3f}", f"{fit.r2[i]:.3f}",
                     f"{fit.rmse[i]:.4f}", f"{fit100.tau[i]:.2f} / {fit100.bias[i]:.3f}",
                     {True: "agrees", False: "**DISAGREES**", None: "-"}[agrees]))

    # ---- 2. the study-level claims on a reduced sweep ------------------------------------------
    t0 = time.perf_counter()
    P, sf = reduced_study(cfg)
    t_study = time.perf_counter() - t0
    tau, bias = np.asarray(sf.tau, float), np.asarray(sf.bias, float)
    okfit = np.isin(sf.status, ("ok", "instant", "poor_fit"))
    floor = 1.0 / cfg["M"] ** 2  # the noise floor of I for a random mixture
    claims = []
    # (a) thinner layer: larger tau (median over runs)
    m15, m05 = np.median(tau[P[:, 3] == 0.15]), np.median(tau[P[:, 3] == 0.05])
    claims.append(("thinner layer (eps 0.05) mixes more slowly: its tau distribution lies "
                   "at larger tau", f"median tau {m05:.2f} (eps 0.05) vs {m15:.2f} (eps 0.15)",
                   m05 > m15))
    # (b) most protocols mix quickly and thoroughly
    good = (tau < 20) & (bias < floor + 0.05)
    claims.append(("most choices of angles and most shells mix quickly and thoroughly",
                   f"{100 * good.mean():.0f} % of runs have tau < 20 and bias < noise floor "
                   f"{floor:.3f} + 0.05", good.mean() > 0.5))
    # (c) angle-averaged tau and bias grow with Rbar
    for eps in (0.15, 0.05):
        m = P[:, 3] == eps
        rbs = np.unique(P[m, 2])
        at = np.array([tau[m & (P[:, 2] == r)].mean() for r in rbs])
        ab = np.array([bias[m & (P[:, 2] == r)].mean() for r in rbs])
        ct, cb = np.corrcoef(rbs, at)[0, 1], np.corrcoef(rbs, ab)[0, 1]
        claims.append((f"eps {eps}: larger Rbar, slower and less complete mixing on average",
                       f"corr(Rbar, mean tau) {ct:.2f}, corr(Rbar, mean bias) {cb:.2f}; mean "
                       f"tau {np.round(at, 1).tolist()}, mean bias {np.round(ab, 3).tolist()}",
                       ct > 0 and cb > 0))
        reg[f"study|eps {eps}|mean_tau"] = V.regression(float(at.mean()), "rel", 0.2)
        reg[f"study|eps {eps}|mean_bias"] = V.regression(float(ab.mean()), "rel", 0.2, 0.01)
    # (d) outliers are mostly small-angle protocols
    score = tau / np.median(tau) + bias / max(np.median(bias), 1e-3)
    top = score >= np.quantile(score, 0.95)
    small = (P[:, 0] <= 75) & (P[:, 1] <= 75)
    claims.append(("the outliers are mostly protocols with both angles small",
                   f"{100 * small[top].mean():.0f} % of the top 5 % (tau/median + "
                   f"bias/median) have both angles <= 75 deg, against "
                   f"{100 * small.mean():.0f} % of all runs",
                   small[top].mean() > 2 * small.mean()))
    claim_rows = [(c, v, "agrees" if ok else "**DISAGREES**") for c, v, ok in claims]

    fig, axs = plt.subplots(1, 2, figsize=(12, 4.8))
    for ax, eps in zip(axs, (0.15, 0.05), strict=True):
        m = P[:, 3] == eps
        col = np.stack([P[m, 0] / 360, P[m, 1] / 360, P[m, 2]], 1).clip(0, 1)
        ax.scatter(bias[m], tau[m], c=col, s=12, edgecolors="none")
        ax.set_xlabel("bias")
        ax.set_ylabel("tau [periods]")
        ax.set_yscale("log")
        ax.set_title(f"reduced sweep, eps {eps}: {m.sum()} runs, M {cfg['M']}, "
                     f"p {cfg['periods']}", fontsize=9)
        ax.grid(True, alpha=0.3)
    for i, (_a, _b, _rb, ep, figname) in enumerate(CASES):
        ax = axs[0 if ep == 0.15 else 1]
        ax.plot(fit.bias[i], fit.tau[i], "k*", ms=10)
        ax.annotate(figname, (fit.bias[i], fit.tau[i]), fontsize=7)
    fig.suptitle("tau-bias (colour: R = theta_z/2pi, G = theta_x/2pi, B = Rbar); stars: the "
                 "eight example cases at the paper's resolution", fontsize=9)
    fig.tight_layout()
    fname = "paper_tau_bias.png"
    fig.savefig(out / fname, dpi=110)
    plt.close(fig)

    ncl = sum(ok for *_, ok in claims)
    checks.append(V.check("fits of the reduced sweep are usable (status ok/instant/poor_fit)",
                          okfit.mean() >= 0.9, float(okfit.mean()), ">= 90 % of runs"))
    reg["cases_agreeing"] = V.regression(n_agree, "equal")
    reg["claims_agreeing"] = V.regression(int(ncl), "equal")
    md = [
        "**Example cases** (N = 14, M = 10, p = 200, exact map; fits over n = 0..200, and "
        "over 0..100 as the paper's abstract says 100 periods). Paper statement and "
        "criterion from `validation/results/cases.json` (mixing contributor, criterion fixed "
        f"from the paper's words before computing); recomputed here in {t_cases:.0f} s.",
        "",
        V.md_table(["figure", "(theta_z, theta_x, Rbar, eps)", "paper says", "criterion",
                    "tau", "bias", "R^2", "RMSE", "tau / bias (p=100)", "verdict"], rows),
        "",
        f"**{n_agree} of {len(CASES)} cases agree** with the paper's statement by their "
        "criterion.",
        "",
        f"**Study-level claims** on a reduced sweep ({len(P)} runs: eps 0.15 and 0.05, angles "
        f"{list(cfg['angles'])} deg on both axes, {cfg['shells']} shells from eps + 0.1 to "
        f"0.95, N = 14, M = {cfg['M']} (noise floor of I ~ {floor:.3f}), p = {cfg['periods']}; "
        f"{t_study:.0f} s):",
        "",
        V.md_table(["paper's claim", "ours", "verdict"], claim_rows),
        "",
        f"**{ncl} of {len(claims)} claims agree.** The reduced sweep has fewer tracers than "
        "the paper (the bias of well-mixed runs sits at the noise floor 1/M^2) and fewer "
        "angles; the full study is `tumbler-ode study` (see `validation/bench_study.py`).",
    ]
    return dict(name=NAME, title=TITLE, mode=mode, markdown="\n".join(md), figures=[fname],
                checks=checks, regression=reg,
                numbers=dict(cases=[dict(figure=c[4], theta_z_deg=c[0], theta_x_deg=c[1],
                                         rbar=c[2], eps=c[3], tau=fit.tau[i],
                                         bias=fit.bias[i], r2=fit.r2[i], rmse=fit.rmse[i],
                                         status=fit.status[i], tau_100=fit100.tau[i],
                                         bias_100=fit100.bias[i])
                                    for i, c in enumerate(CASES)],
                             claims=[dict(claim=c, ours=v, agrees=ok) for c, v, ok in claims],
                             study_params=P, study_tau=tau, study_bias=bias,
                             study_status=np.asarray(sf.status), config=cfg,
                             wall_s=time.perf_counter() - t_all))


if __name__ == "__main__":
    sys.exit(V.script_main(NAME))
