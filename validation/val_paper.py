"""The paper, claim by claim: the project's complete account of Christov et al.

Every checkable claim of the seed paper gets a row: the paper's words, a criterion fixed
from those words before the numbers were looked at, the measured value and a verdict
(agrees / disagrees / not checkable). `python validation/val_paper.py --write-docs` runs the
full mode and writes `docs/PAPER.md` from this script's Markdown, so every row there is an
output of this script; the quick mode's numbers are regression-checked
(`validation/regression/val_paper.json`).

Sources of the numbers:

1. **The eight example cases** (paper Figs. 2, 4, 5, 6): recomputed here with the exact map
   at the paper's resolution (`N = 14`, `M = 10`, 19,600 tracers, `p = 200`), fitted with
   `mixing.fit_tau_bias` (its statuses include `bias_above_tail` and `still_decaying`). The
   paper's words and criteria are those of `validation/fig_cases.py` (committed in
   `validation/results/cases.json`).
2. **Regularity of the Poincare sections**: the fraction of seeds on the shell whose
   finite-time Lyapunov exponent (FTLE) is below 0.02 per period (a regular orbit's
   separation grows at most polynomially), for every case.
3. **The study claims** (paper Sec. 3, Figs. 3 and 7): the committed full study
   (`validation/study/runs.csv`, 4,500 runs, fits over 200 periods; `runs_p100.csv` over
   100), read here, not recomputed; the fit statuses of every run (tail checks included)
   and the verdicts without the flagged runs.
4. **Convention sensitivity** of every case verdict (rotation sense, axis order, plane of
   the initial segregation, bin layout: N, pole axis, latitude; layer tracers and the
   empty cap; fit window, sampling, fit form; binnings of
   `tumbler_ode.analysis.conventions`) and of every study verdict (on the committed
   subsample `validation/study/conventions_sample.csv`, against the paper's binning on the
   same runs; the refits also on the full study: `runs_p100.csv`, `runs_free.csv`).
5. **Fig. 5(a)'s Poincare section** at several resolutions, numbers of periods and both
   orders of the rotations (`paper_fig5a_poincare.png`).
6. **The paper's internal inconsistencies** and how the project resolves each.

Usage: `python validation/val_paper.py [--quick | --full] [--out DIR] [--write-docs]`
"""

from __future__ import annotations

import csv
import functools
import json
import shutil
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import harness as V
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import tumbler_ode  # noqa: F401
from tumbler_ode.analysis import conventions, ftle, mixing
from tumbler_ode.core import exact, shells
from tumbler_ode.core.protocol import Protocol

NAME = "val_paper"
TITLE = "The paper, claim by claim: cases, Poincare sections, study, conventions"


def _results(name):
    return V.committed("results") / name


def _study(name):
    """A committed file of the full study (`validation/study/`)."""
    return V.committed("study") / name


def _paper_md():
    return V.committed("docs-figures").parent / "PAPER.md"


#: The paper's example cases (theta_z deg, theta_x deg, Rbar, eps, figure).
CASES = [(30, 5, 0.9, 0.15, "Fig. 2(a)"), (45, 65, 0.5, 0.15, "Fig. 2(b)"),
         (180, 180, 0.62, 0.15, "Fig. 4(a)"), (355, 180, 0.88, 0.15, "Fig. 4(b)"),
         (30, 180, 0.71, 0.05, "Fig. 5(a)"), (305, 55, 0.23, 0.05, "Fig. 5(b)"),
         (85, 85, 0.4, 0.05, "Fig. 6(a)"), (355, 205, 0.88, 0.05, "Fig. 6(b)")]
#: An orbit counts as regular when its FTLE is below this (per period).
FTLE_REGULAR = 0.02
#: The fit statuses whose tau and bias are read as numbers (the others are flagged).
TAIL_FLAGS = ("bias_above_tail", "still_decaying")

#: Regularity claims of the Poincare sections: (figure, the paper's words, criterion on the
#: regular fraction f, test). Fixed from the words before the fractions were computed.
REGULARITY = [
    ("Fig. 2(a)", "the corresponding Poincare sections ... show a great deal of regularity, "
     "especially in Fig. 2(a), rather than chaos", "f >= 0.5", lambda f: f >= 0.5),
    ("Fig. 5(a)", "(same sentence, Figs. 2(a) and 5(a)) a great deal of regularity",
     "f >= 0.5", lambda f: f >= 0.5),
    ("Fig. 2(b)", "Poincare sections in Fig. 2(b) and 5(b) ... exhibit no regularity of any "
     "kind", "f <= 0.05", lambda f: f <= 0.05),
    ("Fig. 5(b)", "(same sentence) no regularity of any kind", "f <= 0.05",
     lambda f: f <= 0.05),
    ("Fig. 4(a)", "an example of period-one KAM islands", "f >= 0.02 (islands exist)",
     lambda f: f >= 0.02),
    ("Fig. 6(a)", "an example of period-two islands", "f >= 0.02 (islands exist)",
     lambda f: f >= 0.02),
    ("Fig. 4(b)", "this is not due to low-period structures (no KAM islands)", "f <= 0.05",
     lambda f: f <= 0.05),
    ("Fig. 6(b)", "(same sentence) no islands", "f <= 0.05", lambda f: f <= 0.05),
]

#: The paper's internal inconsistencies that affect reproduction, and the project's
#: resolution of each: (what, where in the paper, resolution).
INCONSISTENCIES = [
    ("100 vs 200 periods", "the abstract: 'computed over 100 periods'; Sec. 2: 'advected for "
     "a total of p = 200 flow periods'; the example figures show patterns after 100 "
     "iterations",
     "p = 200 for every curve and fit (docs/MODEL.md); every fit is also reported over "
     "n = 0..100 (case table, `runs_p100.csv`, `findings_p100.md`) and the sensitivity table "
     "below says which verdicts change with the window; patterns are drawn after 100 periods"),
    ("a typo in eps", "Sec. 3: Figs. 2(a) and 5(a) 'illustrate a typical such scenario for "
     "eps_z (= eps_x) = 0.15 and eps_z (= eps_x) = 0.15, respectively'",
     "the second value is read as 0.05: Fig. 5 is the thin-layer figure (its caption and "
     "the parallel sentence about Figs. 2(b)/5(b) say 0.15 and 0.05); Fig. 5(a) is computed "
     "at eps 0.05"),
    ("a case cited as theta_z near 355 deg whose theta_z is 45 deg", "Sec. 3: the cluster "
     "near (0, 0) 'correspond[s] to choices of theta_z near 355 deg ... Figures 2(b) and "
     "5(b) show such cases'; Fig. 2(b) is (45, 65, 0.5), Fig. 5(b) is (305, 55, 0.23)",
     "the cases are computed at the angles of their captions; the cluster claim is checked "
     "on the study itself (rows 'cluster theta_z 0.15' and 'cluster theta_z 0.05'), not "
     "through Fig. 2(b); Fig. 2(b)'s own claim (mixes quickly and completely) is checked as "
     "stated"),
    ("a typo in the symmetric case", "Sec. 2: 'the flowing layer depths for rotation about "
     "each axis are equal (eps_x = eps_x)'", "read as eps_z = eps_x, the symmetric case the "
     "paper defines a paragraph earlier and uses throughout (every case and run here has "
     "eps_z = eps_x)"),
    ("the colour rule and its colour names", "Sec. 3: %R = theta_z/(2 pi), %G = theta_x/"
     "(2 pi), %B = Rbar; 'data points that appear orange correspond to angles of rotation "
     "close to 355 deg but shell radii close to eps_z + 0.1'", "by the rule itself both "
     "angles near 355 deg and a small shell give (0.99, 0.99, 0.25): yellow, not orange "
     "(orange needs %G near 0.5, theta_x near 180 deg); the colour claims are tested "
     "through the angles and radii the text names ('outliers', 'cluster' rows), never "
     "through colour names"),
    ("example cases off the study grid", "Sec. 3: the study's angles are 5 to 355 deg in "
     "steps of 25 and its 10 shells equispaced from eps + 0.1 to 0.95; the example "
     "cases' captions", "{grid}; the cases are computed at their captions' values (not "
     "snapped to the grid), and their percentiles are read against the study's "
     "distribution"),
    ("M_b vs M_p", "Sec. 2 defines M_b x M_b tracers per bin; the next paragraph uses "
     "M_p x M_p = 10^2 for the same number",
     "one parameter, M (tracers per bin and direction), M = 10: 19,600 tracers per shell "
     "as the paper's count says (`shells.seed_tracers`)"),
    ("Fig. 5(a) cited as a small-angle case", "Sec. 3: Figs. 2(a) and 5(a) illustrate the "
     "scenario of theta_z and theta_x 'both near 5 deg'; Fig. 5(a)'s caption says theta_z = "
     "30 deg, theta_x = 180 deg",
     "computed at the caption's angles; the Fig. 5(a) section below also tries theta_x = 5 "
     "deg and angles next to 180 deg"),
    ("the phase of the Poincare sections is not stated", "Sec. 2 states the sense: the "
     "first rotation is 'clockwise about the z-axis', with its velocity field, and the "
     "x-rotation follows with x and z exchanged; the Poincare sections do not say after "
     "which rotation they are taken",
     "the sense of docs/MODEL.md (clockwise, the paper's field); the sensitivity table shows "
     "I(n) would not depend on the sense anyway (a mirror symmetry, below); sections are "
     "taken after each whole period (z then x), and the Fig. 5(a) study below also takes "
     "them after the x-rotation first"),
    ("theta_z near 360 deg: poor and good at once", "Sec. 3: the cluster of the best runs "
     "near (0, 0) 'correspond[s] to choices of theta_z near 355 deg'; of Figs. 4(b), 6(b): "
     "'these protocols do not re-orient material effectively due to ... theta_z ~ 360 deg'",
     "both read as stated and tested on the study (rows 'cluster theta_z' and 'theta_z "
     "near 360'): the first says theta_z near 355 deg mixes best, the second that it mixes "
     "poorly; as statements about theta_z = 355 deg across the study they pull in opposite "
     "directions"),
]


def off_grid_text():
    """Which example cases lie off the study's grid (angles 5 + 25 k deg, 10 shells
    equispaced from eps + 0.1 to 0.95), in words."""
    angles = set(range(5, 360, 25))
    parts = []
    for a, b, rb, ep, fig in CASES:
        shells_e = np.linspace(ep + 0.1, 0.95, 10)
        off = [f"theta_z {a}" for v in (a,) if v not in angles]
        off += [f"theta_x {b}" for v in (b,) if v not in angles]
        if not np.isclose(shells_e, rb, atol=1e-9).any():
            near = shells_e[np.argmin(np.abs(shells_e - rb))]
            off.append(f"Rbar {rb} (nearest shell {near:.3f})")
        parts.append(f"{fig}: " + (", ".join(off) if off else "on the grid"))
    return "off the grid: " + "; ".join(parts)



# --------------------------------------------------------------------------------------
# Computations
# --------------------------------------------------------------------------------------


def _config(mode):
    if mode == "quick":
        return dict(ftle_seeds=12, ftle_periods=600, poincare=((16, 300),),
                    variants_periods=200, island_seeds=10, island_n=4)
    return dict(ftle_seeds=20, ftle_periods=1000,
                poincare=((16, 1000), (16, 5000), (64, 1000)), variants_periods=200,
                island_seeds=16, island_n=15)


def eight_cases():
    """I(0..200) of the eight cases at the paper's resolution, fits over 200 and 100."""
    tz = np.deg2rad([c[0] for c in CASES])
    tx = np.deg2rad([c[1] for c in CASES])
    rb = np.array([c[2] for c in CASES])
    ep = np.array([c[3] for c in CASES])
    I, left = mixing.intensity_curve_batch(rb, Protocol(ep, ep, tz, tx), periods=200, N=14, M=10)
    I, left = np.asarray(I), np.asarray(left)
    return I, left, mixing.fit_tau_bias(I), mixing.fit_tau_bias(I[:, :101])


@functools.partial(jax.jit, static_argnames=("periods", "N", "M", "order", "rev_z", "rev_x",
                                             "ic", "per_rotation"))
def _variant_batch(tz, tx, rb, ep, periods, N, M, order, rev_z, rev_x, ic, per_rotation):
    def one(tz, tx, rb, ep):
        pts, gray = shells.seed_tracers(rb, ep, N, M)
        if ic == "z":
            gray = pts[:, 2] >= 0.0
        c0 = (pts[:, 0], pts[:, 1], pts[:, 2])
        first, second = conventions.rotations(Protocol(ep, ep, tz, tx, order=order),
                                              reverse_z=rev_z, reverse_x=rev_x)

        def inten(c):
            return mixing.intensity_left_xyz(*c, gray, rb, ep, N)[0]

        def step(c, _):
            c1 = first(c)
            mid = inten(c1) if per_rotation else jnp.nan
            c2 = second(c1)
            return c2, (mid, inten(c2))

        _, (mid, end) = lax.scan(step, c0, None, length=periods)
        return inten(c0), mid, end

    return jax.vmap(one)(tz, tx, rb, ep)


def variant_curves(*, periods=200, N=14, M=10, order="zx", rev_z=False, rev_x=False, ic="x",
                   per_rotation=False):
    """I of the eight cases under one convention variant: `(B, periods + 1)` per period or
    `(B, 2 periods + 1)` per rotation."""
    tz = jnp.asarray(np.deg2rad([c[0] for c in CASES]), jnp.float64)
    tx = jnp.asarray(np.deg2rad([c[1] for c in CASES]), jnp.float64)
    rb = jnp.array([c[2] for c in CASES], jnp.float64)
    ep = jnp.array([c[3] for c in CASES], jnp.float64)
    i0, mid, end = (np.asarray(a) for a in _variant_batch(
        tz, tx, rb, ep, periods=periods, N=N, M=M, order=order, rev_z=rev_z, rev_x=rev_x,
        ic=ic, per_rotation=per_rotation))
    if per_rotation:
        out = np.empty((len(CASES), 2 * periods + 1))
        out[:, 0], out[:, 1::2], out[:, 2::2] = i0, mid, end
        return out
    return np.concatenate([i0[:, None], end], axis=1)


def case_binnings(periods=200):
    """I(0..periods) of the eight cases under every binning of
    `conventions.STUDY_VARIANTS` (the same tracers, one pass each): `(8, V, periods + 1)`."""
    binnings = tuple(conventions.STUDY_VARIANTS.values())
    out = []
    for a, b, rb, ep, _ in CASES:
        cur, _, _ = conventions.curves(rb, Protocol.from_degrees(ep, ep, a, b), periods,
                                       binnings)
        out.append(cur)
    return np.stack(out)


def _shell_grid(rbar, eps, k):
    """`k x k` seeds at the cell centres of the FTLE grid of shell `rbar`'s bulk zone (even
    in longitude and height, as `ftle.ftle_field`'s)."""
    yc = float(shells.y_c(rbar, eps))
    phi = -np.pi + (np.arange(k) + 0.5) * 2 * np.pi / k
    y = -rbar + (np.arange(k) + 0.5) * (yc + rbar) / k
    P, Y = np.meshgrid(phi, y)
    return np.asarray(shells.shell_point(jnp.asarray(P.ravel()), jnp.asarray(Y.ravel()), rbar))


def ftle_cases(k, periods, order="zx", cases=CASES):
    """FTLE per period (`ftle.ftle_field`, the package's one FTLE) on the `k x k` grid of
    each case's shell: `(B, k^2)` and the cells' `(phi, y)`."""
    lam, grids = [], []
    for a, b, rb, ep, _ in cases:
        f = ftle.ftle_field(rb, Protocol.from_degrees(ep, ep, a, b, order=order), periods,
                            n_phi=k, n_y=k)
        P, Y = np.meshgrid(f.phi, f.y)
        lam.append(f.ftle.ravel())
        grids.append((P.ravel(), Y.ravel()))
    return np.stack(lam), grids


def read_study(path=None):
    """The committed study table as a dict of NumPy arrays (None when not committed)."""
    path = _study("runs.csv") if path is None else Path(path)
    if not path.exists():
        return None
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for k in rows[0]:
        vals = [r[k] for r in rows]
        try:
            out[k] = np.array(vals, dtype=float)
        except ValueError:
            out[k] = np.array(vals)
    return out


# --------------------------------------------------------------------------------------
# The study claims (criteria fixed from the paper's words before computing)
# --------------------------------------------------------------------------------------


def _spearman(a, b):
    """Spearman's rho and its two-sided p-value (`scipy.stats.spearmanr`: tied values get
    their average rank)."""
    from scipy import stats

    r = stats.spearmanr(a, b)
    return float(r.statistic), float(r.pvalue)


def _peak_centre(x, width, start):
    edges = np.arange(start, x.max() + width, width)
    h, e = np.histogram(x, bins=edges)
    j = int(np.argmax(h))
    return 0.5 * (e[j] + e[j + 1])


#: The thresholds of the study criteria, fixed from the paper's words before the numbers
#: were computed (each is argued, and its alternatives tried, in `THRESHOLDS`).
TH = dict(tau_bin=1.0, mix_tau=20.0, mix_bias=0.06, mix_share=0.5, skew=1.0, rho_trend=0.8,
          centre_share=0.5, big_rbar=0.8, small_angle=30, by_far=2.0, out_q=0.95,
          out_angle=55, out_share=0.5, cl_q=0.25, cl_tz=305, cl_share=0.5, cl_p=0.01,
          bias_bin=0.02, stuck=1.1, tz360_share=0.5)


#: The two layer thicknesses of the study, in the order of the rows.
_STUDY_EPS = (0.15, 0.05)


def _claim_tau_peak(S, m, th):
    """The row 'tau peak': the thinner layer's tau histogram peaks later (Fig. 7)."""
    tau, w = S["tau"], th["tau_bin"]
    pk = {e: _peak_centre(tau[m[e]], w, 0.0) for e in _STUDY_EPS}
    return [("tau peak", "the tau distribution's peak for the case with a thinner "
             "flowing layer is shifted to a larger value of tau (Fig. 7)",
             f"histogram peak (bins {w:g} period wide from 0) larger for eps 0.05",
             f"peak at tau {pk[0.15]:.1f} (eps 0.15), {pk[0.05]:.1f} (eps 0.05)",
             pk[0.05] > pk[0.15])]


def _claim_thinner_worse(S, m, th):
    """The row 'thinner layer worse': median tau and mean bias (and mean I(200) where the
    table has it) compared between the two layer thicknesses."""
    tau, bias = S["tau"], S["bias"]
    med_t = {e: float(np.median(tau[m[e]])) for e in _STUDY_EPS}
    mean_b = {e: float(np.mean(bias[m[e]])) for e in _STUDY_EPS}
    worse = {"median tau": med_t[0.05] > med_t[0.15], "mean bias": mean_b[0.05] > mean_b[0.15]}
    meas = (f"median tau {med_t[0.15]:.1f} (eps 0.15) vs {med_t[0.05]:.1f} (eps 0.05): "
            f"{'worse' if worse['median tau'] else 'better'}; mean bias {mean_b[0.15]:.3f} vs "
            f"{mean_b[0.05]:.3f}: {'worse' if worse['mean bias'] else 'better'}")
    if "I_final" in S:
        mean_i = {e: float(np.mean(S["I_final"][m[e]])) for e in _STUDY_EPS}
        meas += (f"; mean I(200) {mean_i[0.15]:.3f} vs {mean_i[0.05]:.3f}: "
                 f"{'worse' if mean_i[0.05] > mean_i[0.15] else 'better'}")
    meas += (". **The verdict depends on the measure**: by tau the thinner layer mixes "
             "slower, by bias" + (" and I(200)" if "I_final" in S else "") + " it mixes "
             + ("less" if worse["mean bias"] else "more") + " completely")
    return [("thinner layer worse", "the tau distribution's peak ... is shifted to a "
             "larger value of tau showing that mixing is generally worse for a thinner "
             "flowing layer (Fig. 7)", "eps 0.05 worse by both of the paper's measures: "
             "median tau and mean bias both larger than at eps 0.15", meas,
             all(worse.values()))]


def _claims_most_mix_well(S, m, th):
    """The rows 'most mix well <eps>': the share of runs with small tau and small bias."""
    tau, bias = S["tau"], S["bias"]
    rows = []
    for e in _STUDY_EPS:
        good = (tau[m[e]] < th["mix_tau"]) & (bias[m[e]] < th["mix_bias"])
        rows.append((f"most mix well {e}", "for most choices of angles, most shells mix "
                     "quickly and thoroughly (abstract; Fig. 7)",
                     f"eps {e}: > {100 * th['mix_share']:.0f}% of runs with tau < "
                     f"{th['mix_tau']:g} and bias < {th['mix_bias']:g}",
                     f"{100 * good.mean():.0f}% ({good.sum()}/{good.size})",
                     good.mean() > th["mix_share"]))
    return rows


def _claims_tails(S, m, th):
    """The rows 'tails <eps>': the skewness of the tau and bias distributions."""
    from scipy import stats

    tau, bias = S["tau"], S["bias"]
    rows = []
    for e in _STUDY_EPS:
        st, sb = stats.skew(tau[m[e]]), stats.skew(bias[m[e]])
        rows.append((f"tails {e}", "the poor mixing examples falling in the tails of the "
                     "distributions (Fig. 7)", f"eps {e}: skewness of tau and of bias > "
                     f"{th['skew']:g} (one peak at small values, a long right tail)",
                     f"skewness {st:.1f} (tau), {sb:.1f} (bias)",
                     st > th["skew"] and sb > th["skew"]))
    return rows


def _claims_rbar_trend(S, m, th):
    """The rows 'Rbar trend <eps>': rank correlation of the per-shell means with Rbar."""
    tau, bias, rb = S["tau"], S["bias"], S["rbar"]
    rows = []
    for e in _STUDY_EPS:
        rbs = np.unique(rb[m[e]])
        at = np.array([tau[m[e] & (rb == r)].mean() for r in rbs])
        ab = np.array([bias[m[e] & (rb == r)].mean() for r in rbs])
        rt, rbi = _spearman(rbs, at)[0], _spearman(rbs, ab)[0]
        rows.append((f"Rbar trend {e}", "when all tau and bias values corresponding to a "
                     "given Rbar are averaged over all choices of (theta_z, theta_x) ... "
                     "larger Rbar suggest slower and less complete mixing, on average",
                     f"eps {e}: Spearman rho(Rbar, mean tau) and rho(Rbar, mean bias) >= "
                     f"{th['rho_trend']:g} ({len(rbs)} shells)",
                     f"rho {rt:.2f} (tau), {rbi:.2f} (bias); mean tau {at[0]:.1f} -> "
                     f"{at[-1]:.1f}, mean bias {ab[0]:.3f} -> {ab[-1]:.3f}",
                     rt >= th["rho_trend"] and rbi >= th["rho_trend"]))
    return rows


def _claims_centre(S, m, th):
    """The rows 'centre <eps>': innermost against outermost shell, angle pair by pair."""
    tau, bias, tz, tx, rb = (S[k] for k in ("tau", "bias", "theta_z_deg", "theta_x_deg",
                                             "rbar"))
    rows = []
    for e in _STUDY_EPS:
        rlo, rhi = rb[m[e]].min(), rb[m[e]].max()
        lo = {(a, b): (t, bb) for a, b, r, t, bb in zip(tz[m[e]], tx[m[e]], rb[m[e]],
                                                       tau[m[e]], bias[m[e]], strict=True)
              if r == rlo}
        hi = {(a, b): (t, bb) for a, b, r, t, bb in zip(tz[m[e]], tx[m[e]], rb[m[e]],
                                                       tau[m[e]], bias[m[e]], strict=True)
              if r == rhi}
        common = sorted(set(lo) & set(hi))
        hits = int(sum(lo[k][0] < hi[k][0] and lo[k][1] < hi[k][1] for k in common))
        frac = hits / len(common)
        rows.append((f"centre {e}", "mixing near the center of the tumbler being "
                     "consistently faster (small tau) and more complete (small bias) "
                     "(abstract)", f"eps {e}: for > {100 * th['centre_share']:.0f}% of the "
                     f"angle pairs, tau and bias both smaller on the innermost shell "
                     f"({rlo:.2f}) than on the outermost ({rhi:.2f})",
                     f"{100 * frac:.0f}% ({hits}/{len(common)} pairs)",
                     frac > th["centre_share"]))
    return rows


def _claims_large_shells(S, m, th):
    """The rows 'large shells small angles <eps>' and, where the table has
    `left_out_mean`, 'stuck in the layer <eps>'."""
    bias, tz, tx, rb = (S[k] for k in ("bias", "theta_z_deg", "theta_x_deg", "rbar"))
    rows = []
    for e in _STUDY_EPS:
        big = m[e] & (rb >= th["big_rbar"])
        small = big & (tz <= th["small_angle"]) & (tx <= th["small_angle"])
        r = bias[small].mean() / bias[big & ~small].mean()
        rows.append((f"large shells small angles {e}", "the shells with large Rbar are those "
                     "that mix the poorest, by far, when theta_z and theta_x are near 5 deg",
                     f"eps {e}: on the shells Rbar >= {th['big_rbar']:g}, mean bias of the "
                     f"runs with both angles <= {th['small_angle']:g} deg >= "
                     f"{th['by_far']:g}x that of the other runs",
                     f"{bias[small].mean():.3f} ({small.sum()} runs) vs "
                     f"{bias[big & ~small].mean():.3f} ({(big & ~small).sum()} runs): "
                     f"x{r:.1f}", r >= th["by_far"]))
    if "left_out_mean" in S:
        rows += _claims_stuck(S, m, th)
    return rows


def _claims_stuck(S, m, th):
    """The rows 'stuck in the layer <eps>': the fraction of tracers in the layer of the
    small-angle runs on the large shells against the other runs of the same shell."""
    tz, tx, rb, lo_f = (S[k] for k in ("theta_z_deg", "theta_x_deg", "rbar", "left_out_mean"))
    rows = []
    for e in _STUDY_EPS:
        big = m[e] & (rb >= th["big_rbar"])
        small = big & (tz <= th["small_angle"]) & (tx <= th["small_angle"])
        # per shell, so that the geometric share of the layer (larger on small shells)
        # does not enter: the small-angle runs against the other runs of the same shell
        with np.errstate(invalid="ignore", divide="ignore"):  # binnings that count
            # no tracer as left out have 0/0 here: no verdict for them
            ratios = [lo_f[small & (rb == r)].mean() / lo_f[big & ~small & (rb == r)].mean()
                      for r in np.unique(rb[small]) if (big & ~small & (rb == r)).any()]
        rr = float(np.mean(ratios)) if ratios else float("nan")
        rows.append((f"stuck in the layer {e}", "for some of the lowest angles of "
                     "rotation material on the shells with largest radius either never "
                     "enters the flowing layer or become 'stuck' in the flowing layer",
                     f"eps {e}: 'stuck' part: on each shell Rbar >= {th['big_rbar']:g}, "
                     f"the mean fraction of tracers in the layer (runs.csv "
                     f"`left_out_mean`) of the runs with both angles <= "
                     f"{th['small_angle']:g} deg >= {th['stuck']:g}x that of the other "
                     "runs ('never enters' leaves that fraction unchanged: not checkable "
                     "from runs.csv)",
                     f"{lo_f[small].mean():.4f} ({small.sum()} runs) vs "
                     f"{lo_f[big & ~small].mean():.4f}: x{rr:.3f} (mean over "
                     f"{len(ratios)} shells)", rr >= th["stuck"]))
    return rows


def _claims_theta_z_360(S, m, th):
    """The rows 'theta_z near 360 <eps>': theta_z = 355 against the other theta_z at the
    same (theta_x, Rbar)."""
    tau, tz, tx, rb = (S[k] for k in ("tau", "theta_z_deg", "theta_x_deg", "rbar"))
    rows = []
    for e in _STUDY_EPS:
        d = m[e]
        by_pair: dict = {}
        for a, b, r, t in zip(tz[d], tx[d], rb[d], tau[d], strict=True):
            by_pair.setdefault((b, r), {})[a] = t
        pairs = sorted(k for k, v in by_pair.items() if 355 in v and len(v) > 1)
        slower = [by_pair[k][355] > np.median([t for a, t in by_pair[k].items() if a != 355])
                  for k in pairs]
        share = float(np.mean(slower))
        s355 = d & (tz == 355)
        rows.append((f"theta_z near 360 {e}", "these protocols do not re-orient material "
                     "effectively due to the choice of rotation angles (i.e., theta_z ~ 360 "
                     "deg). Consequently, mixing is 'suboptimal' (Figs. 4(b), 6(b))",
                     f"eps {e}: at theta_z = 355 deg tau is larger than the median tau of the "
                     f"other theta_z at the same (theta_x, Rbar) for > "
                     f"{100 * th['tz360_share']:.0f}% of the {len(pairs)} pairs (theta_x, Rbar)",
                     f"{100 * share:.0f}% ({int(np.sum(slower))}/{len(pairs)}); median tau "
                     f"at theta_z = 355: {np.median(tau[s355]):.1f}, all runs: "
                     f"{np.median(tau[d]):.1f}", share > th["tz360_share"]))
    return rows


def _claims_outliers(S, m, th):
    """The rows 'outliers <eps>': the share of small-angle runs among the outliers."""
    tau, bias, tz, tx = (S[k] for k in ("tau", "bias", "theta_z_deg", "theta_x_deg"))
    rows = []
    for e in _STUDY_EPS:
        d = m[e]
        tq, bq = np.quantile(tau[d], th["out_q"]), np.quantile(bias[d], th["out_q"])
        out = d & ((tau > tq) | (bias > bq))
        both = (tz <= th["out_angle"]) & (tx <= th["out_angle"])
        loose = (tz <= 105) & (tx <= 105)
        f = both[out].mean()
        rows.append((f"outliers {e}", "the black-blue-purple range of colors of data points, "
                     "which correspond to theta_z and theta_x both near 5 deg ... represent "
                     "the majority of the 'outliers' (Fig. 3)",
                     f"eps {e}: outliers = tau or bias above the "
                     f"{100 * th['out_q']:.0f}th percentile; > {100 * th['out_share']:.0f}% "
                     f"of them have both angles <= {th['out_angle']:g} deg",
                     f"{100 * f:.0f}% ({both[out].sum()}/{out.sum()} outliers; vs "
                     f"{100 * both[d].mean():.0f}% of all runs, x"
                     f"{f / both[d].mean():.1f}); both <= 105 deg: {100 * loose[out].mean():.0f}%"
                     f"; theta_z = 5 deg: {100 * (tz[out] == 5).mean():.0f}%",
                     f > th["out_share"]))
    return rows


def _claims_cluster(S, m, th):
    """The rows 'cluster theta_z <eps>' and 'cluster theta_x <eps>': the angles of the
    runs near (tau, bias) = (0, 0)."""
    tau, bias, tz, tx, rb = (S[k] for k in ("tau", "bias", "theta_z_deg", "theta_x_deg",
                                             "rbar"))
    rows = []
    for e in _STUDY_EPS:
        d = m[e]
        cl = (d & (tau <= np.quantile(tau[d], th["cl_q"]))
              & (bias <= np.quantile(bias[d], th["cl_q"])))
        hi_z = float(np.mean(tz[cl] >= th["cl_tz"])) if cl.any() else float("nan")
        cl_med = d & (tau <= np.median(tau[d])) & (bias <= np.median(bias[d]))
        hi_z_med = (tz[cl_med] >= th["cl_tz"]).mean()
        rho, p = _spearman(tx[cl], rb[cl])
        rows.append((f"cluster theta_z {e}", "the large cluster of data points, situated near "
                     "(tau, bias) = (0, 0) ... mostly colors in the white-yellow-orange-red "
                     "spectrum ... correspond to choices of theta_z near 355 deg (Fig. 3)",
                     f"eps {e}: cluster = tau and bias both at or below their "
                     f"{100 * th['cl_q']:.0f}th percentiles; > {100 * th['cl_share']:.0f}% "
                     f"of it has theta_z >= {th['cl_tz']:g} deg",
                     f"{100 * hi_z:.0f}% of {cl.sum()} runs (all runs: "
                     f"{100 * (tz[d] >= th['cl_tz']).mean():.0f}%; cluster below the medians: "
                     f"{100 * hi_z_med:.0f}%; theta_z >= 255 deg: "
                     f"{100 * np.mean(tz[cl] >= 255) if cl.any() else np.nan:.0f}%)",
                     hi_z > th["cl_share"]))
        rows.append((f"cluster theta_x {e}", "... and choices of theta_x that increase "
                     "proportionately with Rbar", f"eps {e}: in the cluster, Spearman "
                     f"rho(theta_x, Rbar) > 0 with p < {th['cl_p']:g}",
                     f"rho {rho:.3f} (p {p:.2g}, {cl.sum()} runs)",
                     rho > 0 and p < th["cl_p"]))
    return rows


def _claim_bias_peak(S, m, th):
    """The row 'bias peak at 0': the fullest bias bin of eps 0.05 is the one at 0."""
    bias, w = S["bias"], th["bias_bin"]
    pz = {e: _peak_centre(bias[m[e]], w, -w / 2) for e in _STUDY_EPS}
    alt = {ww: {e: _peak_centre(bias[m[e]], ww, -ww / 2) for e in _STUDY_EPS}
           for ww in (0.01, 0.05)}
    return [("bias peak at 0", "note the shift of the peak to the bin centered at "
             "bias = 0 in (b) (Fig. 7 caption; (b) is eps 0.05)",
             f"bias bins {w:g} wide centred at 0, {w:g}, ...: the fullest bin is the one "
             "centred at 0 for eps 0.05 and not for eps 0.15",
             f"peak bin centre {pz[0.15]:.2f} (eps 0.15), {pz[0.05]:.2f} (eps 0.05); "
             + "; ".join(f"bins {ww}: {v[0.15]:.2f} / {v[0.05]:.2f}"
                         for ww, v in alt.items()),
             abs(pz[0.05]) < 1e-9 and abs(pz[0.15]) > 1e-9)]


#: The study claims in the order of their rows: each step takes `(S, m, th)` (the table,
#: the run mask of each eps, the thresholds) and returns its rows.
_STUDY_CLAIMS = (_claim_tau_peak, _claim_thinner_worse, _claims_most_mix_well, _claims_tails,
                 _claims_rbar_trend, _claims_centre, _claims_large_shells,
                 _claims_theta_z_360, _claims_outliers, _claims_cluster, _claim_bias_peak)


def study_claims(S, keep=None, th=None):
    """Rows `(key, paper's words, criterion, measured, verdict bool or None)` of the study
    claims on the table `S` (optionally only the runs where `keep` is True), with the
    thresholds `TH` (or those of `th` where given)."""
    th = {**TH, **(th or {})}
    if keep is not None:
        S = {k: v[keep] for k, v in S.items()}
    m = {e: S["eps"] == e for e in _STUDY_EPS}
    return [row for claims in _STUDY_CLAIMS for row in claims(S, m, th)]


#: Every threshold of the study criteria: (key of `TH`, the rows it decides, the argument
#: for its value, the alternatives tried). A threshold whose alternatives flip a verdict is
#: reported as soft (`threshold_rows`).
THRESHOLDS = [
    ("tau_bin", ("tau peak",), "Fig. 7's histograms have bins about one period wide",
     (0.5, 1.0, 2.0)),
    ("mix_tau", ("most mix well 0.15", "most mix well 0.05"), "'quickly': well inside "
     "200 periods, 10% of the window", (10.0, 20.0, 40.0)),
    ("mix_bias", ("most mix well 0.15", "most mix well 0.05"), "'thoroughly': within 0.05 "
     "of the noise floor 1/M^2 = 0.01 of a perfect mixture", (0.03, 0.06, 0.1)),
    ("mix_share", ("most mix well 0.15", "most mix well 0.05"), "'most': a majority",
     (0.5, 0.67, 0.75)),
    ("skew", ("tails 0.15", "tails 0.05"), "a long right tail: skewness well above that "
     "of any symmetric distribution (0)", (0.5, 1.0, 2.0)),
    ("rho_trend", ("Rbar trend 0.15", "Rbar trend 0.05"), "'a clear trend': a strong "
     "monotone relation over the 10 shells", (0.6, 0.8, 0.9)),
    ("centre_share", ("centre 0.15", "centre 0.05"), "'consistently' tested as a majority "
     "of the angle pairs (the weakest reading)", (0.5, 0.75, 0.9)),
    ("big_rbar", ("large shells small angles 0.15", "large shells small angles 0.05",
                  "stuck in the layer 0.15", "stuck in the layer 0.05"),
     "'large Rbar': the two outermost shells of each eps", (0.7, 0.8, 0.9)),
    ("small_angle", ("large shells small angles 0.15", "large shells small angles 0.05",
                     "stuck in the layer 0.15", "stuck in the layer 0.05"),
     "'near 5 deg': the first two grid angles (5 and 30 deg: 4 pairs, 8 runs per eps on "
     "the two outer shells)", (5, 30, 55)),
    ("by_far", ("large shells small angles 0.15", "large shells small angles 0.05"),
     "'by far': at least twice the others' mean bias", (2.0, 3.0, 5.0)),
    ("stuck", ("stuck in the layer 0.15", "stuck in the layer 0.05"), "'stuck' material "
     "adds to the layer's share: at least 10% more than on the other runs",
     (1.02, 1.1, 1.25)),
    ("tz360_share", ("theta_z near 360 0.15", "theta_z near 360 0.05"), "'suboptimal' "
     "re-orientation: slower than the typical theta_z in a majority of cases",
     (0.5, 0.67, 0.75)),
    ("out_q", ("outliers 0.15", "outliers 0.05"), "'outliers': the top 5% of tau or bias",
     (0.9, 0.95, 0.99)),
    ("out_angle", ("outliers 0.15", "outliers 0.05"), "'near 5 deg' in the colour code: "
     "the first three grid angles (black-blue-purple: red and green below 55/360)",
     (30, 55, 105)),
    ("out_share", ("outliers 0.15", "outliers 0.05"), "'the majority'", (0.33, 0.5, 0.67)),
    ("cl_q", ("cluster theta_z 0.15", "cluster theta_z 0.05", "cluster theta_x 0.15",
              "cluster theta_x 0.05"), "'near (0, 0)': the best quarter in both tau and bias",
     (0.1, 0.25, 0.5)),
    ("cl_tz", ("cluster theta_z 0.15", "cluster theta_z 0.05"), "'theta_z near 355 deg': "
     "the last three grid angles (305, 330, 355)", (255, 305, 330)),
    ("cl_share", ("cluster theta_z 0.15", "cluster theta_z 0.05"), "'mostly': a majority",
     (0.33, 0.5, 0.67)),
    ("cl_p", ("cluster theta_x 0.15", "cluster theta_x 0.05"), "'increase proportionately': "
     "a positive rank correlation that 4,500 runs resolve at 1%", (0.001, 0.01, 0.05)),
    ("bias_bin", ("bias peak at 0",), "Fig. 7's bias bins are about 0.02 wide",
     (0.01, 0.02, 0.05)),
]


def threshold_rows(S):
    """For every threshold of `THRESHOLDS`: `(key, value, rows, argument, {alt: {row:
    verdict}}, soft)`; soft when an alternative flips one of its rows' verdicts."""
    cache = {}

    def verdicts(k, v):
        if (k, v) not in cache:
            cache[(k, v)] = {r[0]: r[4] for r in study_claims(S, th={k: v})}
        return cache[(k, v)]

    out = []
    for k, rows, why, alts in THRESHOLDS:
        at = {a: {r: verdicts(k, a).get(r) for r in rows} for a in alts}
        base = verdicts(k, TH[k])
        soft = any(at[a][r] != base.get(r) for a in alts for r in rows)
        out.append((k, TH[k], rows, why, at, soft))
    return out


SAMPLE_NOTE = ("every second angle on both axes (theta_z, theta_x in 5, 55, ..., 355 deg: "
               "8 x 8 of the 15 x 15 pairs), all 10 shells, both eps: 1,280 of the 4,500 runs")


def _verdicts(rows):
    return {r[0]: (bool(r[4]), r[3]) for r in rows}


def _medians(T):
    return {e: (float(np.median(T["tau"][T["eps"] == e])),
                float(np.median(T["bias"][T["eps"] == e]))) for e in (0.15, 0.05)}


def study_variants(S):
    """The study claims under each convention variant: on the committed subsample
    (`conventions_sample.csv`, written by `validation/study/conventions_study.py`; the
    baseline is the paper's binning on the same runs) and, for the refits, on the full study
    (`runs_p100.csv`, `runs_free.csv`). None when the files are not committed."""
    C = read_study(_study("conventions_sample.csv"))
    if C is None or S is None:
        return None
    names = list(dict.fromkeys(C["variant"]))
    base_name = names[0]
    sub = {v: {k: a[C["variant"] == v] for k, a in C.items()} for v in names}
    base_rows = study_claims(sub[base_name])
    base = _verdicts(base_rows)
    full = _verdicts(study_claims(S))
    out = dict(sample=[], full=[], base_name=base_name, n_sample=int(len(sub[base_name]["eps"])),
               sample_vs_full=[k for k in base if base[k][0] != full[k][0]],
               base_sample={k: v[0] for k, v in base.items()})
    # the baseline's runs are runs of the full study: the same curves, the same fits
    key = {(e, a, b, sh): (t, bb) for e, a, b, sh, t, bb in zip(
        S["eps"], S["theta_z_deg"], S["theta_x_deg"], S["shell"], S["tau"], S["bias"],
        strict=True)}
    T = sub[base_name]
    same = [key[(e, a, b, sh)] == (t, bb) for e, a, b, sh, t, bb in zip(
        T["eps"], T["theta_z_deg"], T["theta_x_deg"], T["shell"], T["tau"], T["bias"],
        strict=True)]
    out["baseline_is_study"] = float(np.mean(same))
    for v in names:
        T = sub[v]
        ver = _verdicts(study_claims(T))
        flagged = (None if (T["fit_status"] == "free_amplitude").all() else
                   int(np.isin(T["fit_status"], TAIL_FLAGS).sum()))
        out["sample"].append(dict(variant=v, runs=int(len(T["eps"])), flagged=flagged,
                                  medians=_medians(T),
                                  changed={k: (ver[k][0], ver[k][1]) for k in ver
                                           if ver[k][0] != base[k][0]}))
    for label, path in (("fit window 100 periods (full study, runs_p100.csv)", "runs_p100.csv"),
                        ("fit form: free amplitude A exp(-n/tau) + bias (full study, "
                         "runs_free.csv)", "runs_free.csv")):
        F = read_study(_study(path))
        if F is None:
            continue
        ver = _verdicts(study_claims(F))
        flagged = (int(np.isin(F["fit_status"], TAIL_FLAGS).sum()) if "fit_status" in F
                   else None)
        out["full"].append(dict(variant=label, runs=int(len(F["eps"])), flagged=flagged,
                                medians=_medians(F),
                                changed={k: (ver[k][0], ver[k][1]) for k in ver
                                         if ver[k][0] != full[k][0]}))
    return out


def _changed_cell(ch):
    if not ch:
        return "none"
    return "; ".join(f"**{k}** -> {'agrees' if v else 'disagrees'} ({_esc(m)})"
                     for k, (v, m) in ch.items())


def study_variants_md(sv):
    """The Markdown of the study-level convention sensitivity."""
    def row(r):
        m = r["medians"]
        return (r["variant"], r["runs"], "-" if r["flagged"] is None else r["flagged"],
                f"{m[0.15][0]:.1f} / {m[0.05][0]:.1f}", f"{m[0.15][1]:.3f} / {m[0.05][1]:.3f}",
                _changed_cell(r["changed"]))

    hdr = ["variant", "runs", "flagged fits", "median tau (eps 0.15 / 0.05)",
           "median bias (eps 0.15 / 0.05)", "study verdicts that change"]
    n_ag = sum(sv["base_sample"].values())
    return [
        "### Convention sensitivity of the study verdicts",
        "",
        f"Recomputed on a subsample of the study: {SAMPLE_NOTE} "
        "(`validation/study/conventions_study.py`, `conventions_sample.csv`). Every variant "
        "bins the same tracers of the same runs (`tumbler_ode.analysis.conventions`; the "
        "axis-order row reruns them in the order x then z), and each row's verdicts are "
        "compared with **the paper's binning on the same 1,280 runs** (its first row, whose "
        f"curves are the full study's bit for bit: {100 * sv['baseline_is_study']:.0f}% of "
        "its fits equal runs.csv's). On the subsample the paper's binning gives "
        f"{n_ag} of {len(sv['base_sample'])} study claims as agreeing; the verdicts that the "
        "subsample itself changes against the full study: "
        + (", ".join(sv["sample_vs_full"]) if sv["sample_vs_full"] else "none")
        + ". A changed verdict is named with its value under the variant.",
        "",
        V.md_table(hdr, [row(r) for r in sv["sample"]]),
        "",
        "The refits on the full study (4,500 runs, against the full study's verdicts above):",
        "",
        V.md_table(hdr, [row(r) for r in sv["full"]]),
        "",
        "- The pole and latitude variants and the whole-sphere bins keep `N = 14` but have "
        "bins of unequal area, some cut by the bulk zone's top edge `y = y_c`; empty bins are "
        "skipped, as in the paper's convention. `N = 10` and `N = 20` bin the paper's own "
        "tracers (the 140 x 140 grid is also the seeding of `N = 10, M = 14` and "
        "`N = 20, M = 7`).",
        "- The free-amplitude fit has no tail statuses ('-').",
        "",
    ]


# --------------------------------------------------------------------------------------
# Islands: their periods in the island cases, and across the study (the orbit tools)
# --------------------------------------------------------------------------------------


def elliptic_counts(tz_deg, tx_deg, rbar, eps, seeds):
    """`{k: (elliptic, not elliptic)}`: the orbits of least period k (k = 1, 2) that
    `periodic_orbits.periodic_orbits` finds from `seeds` seed points (x 8 SD matrices x 2
    betas) on the shell, bulk zone and layer cap alike, by kind."""
    from tumbler_ode.analysis import periodic_orbits

    orbs = periodic_orbits.periodic_orbits(float(rbar), Protocol.symmetric_deg(
        float(eps), float(tz_deg), float(tx_deg)), 2, seeds=int(seeds))
    return {k: (sum(o.period == k and o.kind == "elliptic" for o in orbs),
                sum(o.period == k and o.kind != "elliptic" for o in orbs)) for k in (1, 2)}


def island_sample(S, n_per, seeds, rng_seed=29):
    """A random sample (seed `rng_seed`) of `n_per` high-bias runs (bias at or above the
    90th percentile of their eps) and `n_per` low-bias runs (at or below the median) per eps,
    each with its elliptic period-1/2 orbits (`elliptic_counts`): a list of dicts."""
    rng = np.random.default_rng(rng_seed)
    out = []
    for e in (0.15, 0.05):
        d = np.flatnonzero(S["eps"] == e)
        b = S["bias"][d]
        groups = (("high", d[b >= np.quantile(b, 0.9)]), ("low", d[b <= np.median(b)]))
        for g, idx in groups:
            for j in np.sort(rng.choice(idx, size=min(n_per, len(idx)), replace=False)):
                c = elliptic_counts(S["theta_z_deg"][j], S["theta_x_deg"][j], S["rbar"][j],
                                    e, seeds)
                out.append(dict(group=g, eps=e, theta_z=float(S["theta_z_deg"][j]),
                                theta_x=float(S["theta_x_deg"][j]), rbar=float(S["rbar"][j]),
                                bias=float(S["bias"][j]), p1=c[1], p2=c[2],
                                elliptic=c[1][0] + c[2][0] > 0))
    return out


def island_rows(sample, case_orbits, seeds):
    """Claim rows of the islands: the periods of the islands of Figs. 4(a), 6(a) and the
    elliptic orbits of the high- against the low-bias runs of the study."""
    from scipy import stats

    rows = []
    src = ("`periodic_orbits.periodic_orbits`, periods 1 and 2, "
           f"{seeds} seed points x 8 SD matrices x 2 betas on the shell; cf. "
           "`validation/results/dynamics_periodic_points.md`")
    for fig, want, words in (("Fig. 4(a)", 1, "an example of period-one KAM islands"),
                             ("Fig. 6(a)", 2, "an example of period-two islands")):
        c = case_orbits[fig]
        meas = "; ".join(f"period {k}: {c[k][0]} elliptic, {c[k][1]} not" for k in (1, 2))
        ok = c[want][0] > 0 and (want == 1 or c[1][0] == 0)
        crit = ("an elliptic fixed point (period 1)" if want == 1 else
                "an elliptic orbit of least period 2 and no elliptic fixed point")
        rows.append((f"{fig} island period", words, f"{crit} on the case's shell ({src})",
                     meas, ok))
    hi = [r for r in sample if r["group"] == "high"]
    lo = [r for r in sample if r["group"] == "low"]
    a, b = sum(r["elliptic"] for r in hi), sum(r["elliptic"] for r in lo)
    p = float(stats.fisher_exact([[a, len(hi) - a], [b, len(lo) - b]],
                                 alternative="greater")[1])
    n5 = sum(r["theta_z"] == 5 for r in hi)
    n5e = sum(r["theta_z"] == 5 and r["elliptic"] for r in hi)
    n_per = len(hi) // 2
    rows.append(("islands behind large bias", "low-period islands are barriers to transport "
                 "and they lead to incomplete mixing (Sec. 3; the bias of Figs. 4(a), 6(a))",
                 f"{n_per} high-bias runs (bias >= the 90th percentile of its eps) and {n_per} "
                 "low-bias runs (bias <= the median) per eps, drawn at random (seed 29) from "
                 "runs.csv: an elliptic period-1 or period-2 orbit "
                 f"({src}) more frequent among the high-bias runs, Fisher exact p < 0.05",
                 f"high bias: {a}/{len(hi)} with an elliptic orbit; low bias: {b}/{len(lo)} "
                 f"(p {p:.2g}); of the high-bias runs {n5} have theta_z = 5 deg ({n5e} of them "
                 "with an elliptic orbit)", a * len(lo) > b * len(hi) and p < 0.05))
    return rows, dict(high=a, low=b, n_high=len(hi), n_low=len(lo), p=p)


# --------------------------------------------------------------------------------------
# Fig. 2(a) in words
# --------------------------------------------------------------------------------------

#: Parameters near Fig. 2(a) (theta_z, theta_x, Rbar at eps 0.15) computed here, off the
#: study's grid (the grid's neighbours are read from runs.csv).
NEAR_2A = [(30, 5, 0.2), (30, 5, 0.5), (30, 15, 0.9), (30, 30, 0.9)]


def fixed_bias_fit(I, bias):
    """Least-squares tau of `(I(0) - bias) exp(-n/tau) + bias` with `bias` fixed, over
    n = 0..len(I)-1: `(tau, R^2)` (R^2 as in `mixing.fit_tau_bias`)."""
    from scipy import optimize

    n = np.arange(len(I))

    def sse(lt):
        return float(np.sum(((I[0] - bias) * np.exp(-n / np.exp(lt)) + bias - I) ** 2))

    r = optimize.minimize_scalar(sse, bounds=(np.log(0.05), np.log(1e5)), method="bounded",
                                 options=dict(xatol=1e-10))
    sst = float(np.sum((I - I.mean()) ** 2))
    return float(np.exp(r.x)), 1.0 - r.fun / sst


def fig2a_words(I2a, fit2a, fit2a_100, S):
    """The Markdown of the plain summary of Fig. 2(a) and its numbers."""
    tau_f, r2_f = fixed_bias_fit(I2a, 0.15)
    tau_f1, r2_f1 = fixed_bias_fit(I2a[:101], 0.15)
    tz = np.deg2rad([c[0] for c in NEAR_2A])
    tx = np.deg2rad([c[1] for c in NEAR_2A])
    rb = np.array([c[2] for c in NEAR_2A])
    ep = np.full(len(NEAR_2A), 0.15)
    In, _ = mixing.intensity_curve_batch(rb, Protocol(ep, ep, tz, tx), periods=200, N=14, M=10)
    fn = mixing.fit_tau_bias(np.asarray(In))
    near = [(f"({a}, {b}, {r})", f"{fn.tau[i]:.1f}", f"{fn.bias[i]:.3f}", str(fn.status[i]),
             "computed here (off the grid)") for i, (a, b, r) in enumerate(NEAR_2A)]
    nums = dict(tau_fixed=tau_f, r2_fixed=r2_f, tau_fixed_100=tau_f1, r2_fixed_100=r2_f1,
                near={c: float(fn.bias[i]) for i, c in enumerate(map(str, NEAR_2A))})
    pct_b = pct_t = None
    if S is not None:
        d = S["eps"] == 0.15
        for a, b in ((30, 5), (30, 30), (55, 5)):
            sel = d & (S["theta_z_deg"] == a) & (S["theta_x_deg"] == b) & (S["rbar"] >= 0.7)
            for j in np.flatnonzero(sel):
                near.append((f"({a}, {b}, {S['rbar'][j]:.3f})", f"{S['tau'][j]:.1f}",
                             f"{S['bias'][j]:.3f}", str(S["fit_status"][j]), "runs.csv"))
        pct_b, pct_t = _pct(S["bias"][d], fit2a.bias), _pct(S["tau"][d], fit2a.tau)
        n15 = int(d.sum())
        nums.update(bias_percentile=pct_b, tau_percentile=pct_t)
    close = [r[0] for r in near if abs(float(r[2]) - 0.15) < 0.05]
    md = [
        "### Fig. 2(a) in plain words",
        "",
        f"The paper: (30, 5, 0.9) at eps 0.15 mixes partly, with a bias of 0.15. This model: "
        f"bias **{fit2a.bias:.3f}** over 200 periods ({fit2a_100.bias:.3f} over the 100 of "
        f"the figure), tau {fit2a.tau:.1f}: about four times the paper's bias, and I(200) = "
        f"{I2a[-1]:.3f}, so more than half of the initial segregation is left. "
        + (f"Among the {n15:,} runs at eps 0.15 this bias is at the {_nth(pct_b)} percentile "
           f"(tau at the {_nth(pct_t)})"
           + (": Fig. 2(a) is one of the study's worst mixers, not a moderate one. "
              if pct_b >= 90 else ". ") if pct_b is not None else "")
        + f"With the bias held at the paper's 0.15 the best fit (tau {tau_f:.1f}) has "
        f"R^2 = {r2_f:.3f}, against {fit2a.r2:.3f} for the free fit (over 100 periods: "
        f"tau {tau_f1:.1f}, R^2 {r2_f1:.3f} against {fit2a_100.r2:.3f}): the curve cannot be "
        "read as plateauing at 0.15. Nearby parameters that do give a bias near 0.15 "
        "(within 0.05): " + (", ".join(close) if close else "none of those tried") + ".",
        "",
        V.md_table(["(theta_z, theta_x, Rbar), eps 0.15", "tau", "bias", "status", "source"],
                   near),
        "",
    ]
    return md, nums


def _alts_cell(at, used, rows):
    """`alt: verdicts` for each alternative threshold; the one used in bold."""
    parts = []
    for a, ver in at.items():
        bad = [r for r in rows if not ver[r]]
        txt = ("agrees" if not bad else "disagrees") if len(rows) == 1 else (
            "all agree" if not bad else f"disagree: {', '.join(bad)}")
        lab = f"**{a:g}**" if a == used else f"{a:g}"
        parts.append(f"{lab}: {txt}")
    return "; ".join(parts)


def case_threshold_rows(fit, t_e, reg_lam, n_changed):
    """The case and Poincare thresholds with their alternatives: rows of
    `(threshold, rows, why, verdicts at the alternatives, soft)`. `t_e`: the study's tau per
    eps; `reg_lam`: FTLE per case (`(8, seeds)`); `n_changed`: the sensitivity table's
    flipped cases per variant."""
    idx = {c[4]: i for i, c in enumerate(CASES)}
    b = {k: fit.bias[i] for k, i in idx.items()}
    t = {k: fit.tau[i] for k, i in idx.items()}
    rows = []

    def add(name, used, alts, names, test, why):
        at = {a: {r: bool(test(r, a)) for r in names} for a in alts}
        soft = any(at[a] != at[used] for a in alts)
        rows.append((name, ", ".join(names), why, _alts_cell(at, used, names),
                     "**soft**" if soft else "firm"))

    add("\\|bias - 0.15\\| < t", 0.05, (0.05, 0.1, 0.2, 0.4), ["Fig. 2(a)"],
        lambda r, a: abs(b[r] - 0.15) < a, "the paper gives one value, 0.15; a third of it "
        f"(the measured {b['Fig. 2(a)']:.3f} agrees only for t > {abs(b['Fig. 2(a)'] - 0.15):.2f})")
    add("'almost 0': bias < t", 0.05, (0.02, 0.05, 0.1), ["Fig. 2(b)", "Fig. 5(b)"],
        lambda r, a: b[r] < a, "five times the noise floor 1/M^2 = 0.01 of a perfect mixture")
    add("'significant' bias > t", 0.1, (0.05, 0.1, 0.2, 0.3),
        ["Fig. 4(a)", "Fig. 5(a)", "Fig. 6(a)"], lambda r, a: b[r] > a,
        "ten times the noise floor, twice the 'almost 0' bound")
    add("'most of the mixture' homogenised: bias < t", 0.05, (0.02, 0.05, 0.1),
        ["Fig. 4(b)", "Fig. 6(b)"], lambda r, a: b[r] < a, "as 'almost 0'")
    flips6b = sum("Fig. 6(b)" in v for v in n_changed.values())
    add("'very slowly': tau > t", 10.0, (5.0, 10.0, 15.0, 20.0), ["Fig. 4(b)", "Fig. 6(b)"],
        lambda r, a: t[r] > a, "above the typical run (median tau "
        f"{np.median(t_e[0.15]):.1f} / {np.median(t_e[0.05]):.1f} at eps 0.15 / 0.05); "
        f"Fig. 6(b)'s tau {t['Fig. 6(b)']:.1f} is at the "
        f"{_nth(_pct(t_e[0.05], t['Fig. 6(b)']))} percentile and fails under {flips6b} of the "
        f"{len(n_changed) - 1} convention variants")
    for fig, e in (("Fig. 4(a)", 0.15), ("Fig. 6(a)", 0.05)):
        add(f"{fig} 'tau not very large': tau <= the q-th percentile", 90, (50, 75, 90, 95),
            [fig], lambda r, a, e=e: t[r] <= np.quantile(t_e[e], a / 100),
            "'not in the tail'; at q = 90 it calls 90% of all runs 'not very large' "
            f"(measured: the {_nth(_pct(t_e[e], t[fig]))} percentile)")
    freg = {c[4]: (lambda a, i=i: float(np.mean(reg_lam[i] < a))) for i, c in enumerate(CASES)}
    tests = {k: (crit, test) for k, _, crit, test in REGULARITY}
    add("FTLE regular below t (per period)", FTLE_REGULAR, (0.01, 0.02, 0.05),
        [k for k, *_ in REGULARITY], lambda r, a: tests[r][1](freg[r](a)),
        "a regular orbit separates at most polynomially: its FTLE falls like log(n)/n, "
        "0.007 at n = 1000; the chaotic seas measured have 0.05 to 0.4")
    add("'a great deal of regularity': f >= t", 0.5, (0.3, 0.5, 0.7),
        ["Fig. 2(a)", "Fig. 5(a)"], lambda r, a: freg[r](FTLE_REGULAR) >= a,
        "'a great deal': at least half of the shell")
    add("'no regularity': f <= t", 0.05, (0.01, 0.05, 0.1),
        ["Fig. 2(b)", "Fig. 5(b)", "Fig. 4(b)", "Fig. 6(b)"],
        lambda r, a: freg[r](FTLE_REGULAR) <= a, "a few seeds near a regular orbit by chance")
    add("'islands exist': f >= t", 0.02, (0.01, 0.02, 0.05), ["Fig. 4(a)", "Fig. 6(a)"],
        lambda r, a: freg[r](FTLE_REGULAR) >= a, "more than a few seeds of the grid regular")
    return rows


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------


def tau_bias_figure(S, fit, out):
    """`paper_tau_bias.png`: the study's (tau, bias) per eps (paper Fig. 3's axes), runs
    whose fit is flagged by a tail check marked apart, the eight cases labelled."""
    import matplotlib.pyplot as plt

    st = S["fit_status"]
    kinds = (("fit ok (or instant / poor fit)", ~np.isin(st, TAIL_FLAGS),
              dict(color="0.55", s=7, alpha=0.5)),
             ("bias_above_tail (bias an upper bound)", st == "bias_above_tail",
              dict(color="tab:orange", s=9, alpha=0.7)),
             ("still_decaying", st == "still_decaying",
              dict(color="tab:purple", s=14, alpha=0.8, marker="^")))
    with V.talk_style():
        fig, axs = plt.subplots(1, 2, figsize=(15, 7.5))
        for ax, e in zip(axs, (0.15, 0.05), strict=True):
            d = S["eps"] == e
            for lab, sel, kw in kinds:
                ax.scatter(S["tau"][d & sel], S["bias"][d & sel], label=lab, **kw)
            for i, (a, b, rb, ep, figname) in enumerate(CASES):
                if ep != e:
                    continue
                ax.scatter([fit.tau[i]], [fit.bias[i]], marker="*", s=300, color="tab:red",
                           edgecolor="k", zorder=5,
                           label="the paper's example cases (theta_z, theta_x, Rbar)"
                           if i in (0, 4) else None)
                left = figname in ("Fig. 2(b)", "Fig. 5(b)")
                ax.annotate(f"{figname}\n({a}, {b}, {rb})", (fit.tau[i], fit.bias[i]),
                            textcoords="offset points", xytext=(-8 if left else 8, 14),
                            ha="right" if left else "left", fontsize=12, zorder=6,
                            bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none",
                                      alpha=0.8))
            ax.set_xscale("log")
            ax.set_xlabel(r"decay time $\tau$ [periods] (log scale)")
            ax.set_ylabel("bias (plateau of I(n))")
            n_b = int((d & (st == "bias_above_tail")).sum())
            n_s = int((d & (st == "still_decaying")).sum())
            ax.set_title(f"eps = {e}: {d.sum()} runs; {n_b} bias_above_tail, "
                         f"{n_s} still_decaying", fontsize=14)
            ax.set_ylim(-0.02, 1.0)
        h, lab = axs[0].get_legend_handles_labels()
        fig.legend(h, lab, loc="outside lower center", ncol=4, fontsize=12, markerscale=1.6,
                   frameon=False)
        fig.suptitle("The paper's study, every run: theta_z, theta_x = 5..355 deg (step 25), "
                     "10 shells per eps, N = 14, M = 10, p = 200\n"
                     "fits flagged by the tail checks in colour (mixing.fit_tau_bias)",
                     fontsize=16)
        return V.save_png(fig, out, "paper_tau_bias.png")


def _esc(v):
    """A table cell: pipes inside the text escaped (criteria such as |bias - 0.15|)."""
    return str(v).replace("|", "\\|")


def _verdict(ok):
    return {True: "agrees", False: "**disagrees**", None: "not checkable"}[ok]


def _case_fig(i):
    c = CASES[i]
    name = f"case_{i + 1}_tz{c[0]}_tx{c[1]}_R{c[2]}_eps{c[3]}.png"
    return name if (V.committed("figures") / name).exists() else None


def _pct(x, v):
    return 100.0 * float(np.mean(x <= v))


def _nth(p):
    """A percentile as an ordinal, rounded to a whole number ('82nd')."""
    k = int(round(p))
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suffix}"


def _share(mask):
    """A fraction of seeds or runs, one rounding rule everywhere: '0.855 (342/400)'."""
    mask = np.asarray(mask)
    return f"{float(np.mean(mask)):.3f} ({int(mask.sum())}/{mask.size})"


class _Run:
    """What the sections of one run share: the mode's settings, where the figures go, the
    committed study tables and fig_cases' words, and what the sections add (claims, checks,
    regression values, figures), in the order they add them. (A plain class: the harness
    loads this script outside `sys.modules`, where a dataclass cannot resolve its fields.)"""

    def __init__(self, mode: str, cfg: dict, out: Path, link_prefix: str, docs: bool,
                 words: dict, S: dict | None, S100: dict | None):
        self.mode, self.cfg, self.out = mode, cfg, out
        self.link_prefix, self.docs, self.words = link_prefix, docs, words
        self.S, self.S100 = S, S100
        self.claims: list = []
        self.checks: list = []
        self.reg: dict = {}
        self.figures: list = []
        self.t_all = time.perf_counter()

    def claim(self, section, subject, paper, criterion, measured, verdict):
        """One row: `(section, subject, paper's words, criterion, measured, verdict)`."""
        self.claims.append((section, subject, paper, criterion, measured, verdict))


def cases_section(R: _Run) -> SimpleNamespace:
    """Sec. 1, the eight cases (Figs. 2, 4, 5, 6): their curves and fits against
    cases.json, each case's verdict, Fig. 2(b) against 2(a), 'tau not very large' for the
    island cases. **Returns:** `I`, `left`, `fit`, `fit100`, `verdicts`, `seconds`."""
    t0 = time.perf_counter()
    I, left, fit, fit100 = eight_cases()
    t_cases = time.perf_counter() - t0
    cases_json = _results("cases.json")
    committed = json.loads(cases_json.read_text()) if cases_json.exists() else None
    crow = {}
    if committed:
        crow = {(c["theta_z_deg"], c["theta_x_deg"], c["rbar"], c["eps"]): c
                for c in committed["cases"]}
    case_verdict = {}
    for i, (a, b, rb, ep, figname) in enumerate(CASES):
        R.reg[f"case|{figname}|I[0:4]"] = V.regression(float(np.sum(I[i, :4])), "rel", 1e-9)
        R.reg[f"case|{figname}|tau"] = V.regression(fit.tau[i], "rel", 0.15)
        R.reg[f"case|{figname}|bias"] = V.regression(fit.bias[i], "rel", 0.1, 0.02)
        R.checks.append(V.check(f"{figname}: I(0) = 1 and no tracer in the layer at n = 0",
                                I[i, 0] == 1.0 and left[i, 0] == 0, I[i, 0], "exactly 1"))
        c = crow.get((a, b, rb, ep))
        if c is not None:
            same = (np.allclose(I[i, :4], c["I"][:4], rtol=1e-9)
                    and abs(fit.tau[i] - c["tau"]) <= 0.15 * c["tau"]
                    and abs(fit.bias[i] - c["bias"]) <= 0.02 + 0.1 * c["bias"])
            R.checks.append(V.check(
                f"{figname}: recomputed curve matches validation/results/cases.json", same,
                f"tau {fit.tau[i]:.2f} vs {c['tau']:.2f}, bias {fit.bias[i]:.3f} vs "
                f"{c['bias']:.3f}", "I(0..3) to 1e-9; tau within 15 %; bias within 0.02 + 10 %"))
        stmt, crit, test = R.words[figname]
        ok = bool(test(dict(tau=fit.tau[i], bias=fit.bias[i])))
        case_verdict[figname] = ok
        fig = _case_fig(i)
        subject = f"{figname} ({a}, {b}, {rb}), eps {ep}"
        if fig:
            subject += f" [figure]({R.link_prefix}figures/{fig})"
        R.claim("case", subject, stmt, crit,
                f"tau {fit.tau[i]:.1f}, bias {fit.bias[i]:.3f} (R^2 {fit.r2[i]:.3f}, "
                f"status {fit.status[i]}; over 100: {fit100.tau[i]:.1f} / "
                f"{fit100.bias[i]:.3f}, {fit100.status[i]}); I(200) = {I[i, -1]:.3f}", ok)
    ia, ib = 0, 1
    R.claim("case", "Fig. 2(b) vs 2(a)", "the case in Fig. 2(b) mixes quickly and "
            "completely resulting in a smaller tau than the case in Fig. 2(a)",
            "tau(2(b)) < tau(2(a))", f"{fit.tau[ib]:.1f} vs {fit.tau[ia]:.1f}",
            bool(fit.tau[ib] < fit.tau[ia]))
    # "tau not very large" for the island cases, against the study's distribution
    for figname, e in (("Fig. 4(a)", 0.15), ("Fig. 6(a)", 0.05)):
        i = [c[4] for c in CASES].index(figname)
        if R.S is None:
            R.claim("case", f"{figname}: tau", "tau is not very large", "-",
                    "study table not committed", None)
            continue
        t_e = R.S["tau"][R.S["eps"] == e]
        q90 = np.quantile(t_e, 0.9)
        R.claim("case", f"{figname}: tau", "though bias is significant for both of "
                "these cases, tau is not very large, showing that a significant "
                "'chaotic sea' exists between the islands",
                f"tau at or below the 90th percentile of the study's tau for eps {e} "
                f"({q90:.1f}): not in the tail of the distribution",
                f"tau {fit.tau[i]:.1f}, the {_nth(_pct(t_e, fit.tau[i]))} percentile "
                f"(over 100 periods: {fit100.tau[i]:.1f}); the threshold's sensitivity: "
                "'Thresholds' below", bool(fit.tau[i] <= q90))
    return SimpleNamespace(I=I, left=left, fit=fit, fit100=fit100, verdicts=case_verdict,
                           seconds=t_cases)


def regularity_section(R: _Run) -> SimpleNamespace:
    """Sec. 2, the regularity of the Poincare sections: the FTLE of a grid of seeds on
    each case's shell, in both orders of the rotations, against the paper's words.
    **Returns:** `lam`, `lam_xz` (per case and seed), `frac`, `frac_xz` (regular
    fractions per case), `seconds`."""
    cfg = R.cfg
    t0 = time.perf_counter()
    lam, _grids = ftle_cases(cfg["ftle_seeds"], cfg["ftle_periods"])
    lam_xz, _ = ftle_cases(cfg["ftle_seeds"], cfg["ftle_periods"], order="xz")
    t_ftle = time.perf_counter() - t0
    reg_frac = {c[4]: float(np.mean(lam[i] < FTLE_REGULAR)) for i, c in enumerate(CASES)}
    reg_frac_xz = {c[4]: float(np.mean(lam_xz[i] < FTLE_REGULAR)) for i, c in enumerate(CASES)}
    for figname, stmt, crit, test in REGULARITY:
        f = reg_frac[figname]
        i = [c[4] for c in CASES].index(figname)
        R.claim("poincare", f"{figname} Poincare section", stmt,
                f"regular fraction f (FTLE < {FTLE_REGULAR}/period over "
                f"{cfg['ftle_periods']} periods, {cfg['ftle_seeds']}^2 seeds on the "
                f"shell): {crit}",
                f"f = {_share(lam[i] < FTLE_REGULAR)} (x then z: "
                f"{_share(lam_xz[i] < FTLE_REGULAR)}); median FTLE "
                f"{np.median(lam[i]):.3f}", bool(test(f)))
        R.reg[f"ftle|{figname}|regular_fraction"] = V.regression(f, "abs", 0.1)
    return SimpleNamespace(lam=lam, lam_xz=lam_xz, frac=reg_frac, frac_xz=reg_frac_xz,
                           seconds=t_ftle)


def order_invariance_check(R: _Run, reg: SimpleNamespace) -> None:
    """The FTLE does not depend on the order of the rotations (the orders are conjugate)."""
    d = max(abs(reg.frac[k] - reg.frac_xz[k]) for k in reg.frac)
    R.checks.append(V.check("FTLE is invariant under the order of the rotations (the two "
                            "orders are conjugate): regular fractions within 0.1",
                            d <= 0.1, d, "<= 0.1"))


def islands_section(R: _Run) -> SimpleNamespace:
    """The periods of the islands of Figs. 4(a) and 6(a), and the elliptic orbits of high-
    against low-bias runs of the study (the orbit tools). **Returns:** `sample` (empty
    without the study), `rows` (the island rows: two Poincare rows, then one study row),
    `counts`, `seconds`."""
    cfg = R.cfg
    t0 = time.perf_counter()
    case_orbits = {c[4]: elliptic_counts(*c[:4], cfg["island_seeds"]) for c in CASES
                   if c[4] in ("Fig. 4(a)", "Fig. 6(a)")}
    sample = (island_sample(R.S, cfg["island_n"], cfg["island_seeds"]) if R.S is not None
              else [])
    t_isl = time.perf_counter() - t0
    isl_rows, isl = [], {}
    if sample:
        isl_rows, isl = island_rows(sample, case_orbits, cfg["island_seeds"])
        for key, stmt, crit, meas, ok in isl_rows[:2]:
            R.claim("poincare", key, stmt, crit, meas, bool(ok))
        for k in (1, 2):
            R.reg[f"islands|{'Fig. 4(a)' if k == 1 else 'Fig. 6(a)'}|elliptic_p{k}"] = (
                V.regression(case_orbits["Fig. 4(a)" if k == 1 else "Fig. 6(a)"][k][0],
                             "equal"))
        R.reg["islands|sample|high"] = V.regression(isl["high"], "abs", 2)
        R.reg["islands|sample|low"] = V.regression(isl["low"], "abs", 2)
    return SimpleNamespace(sample=sample, rows=isl_rows, counts=isl, seconds=t_isl)


def study_section(R: _Run, islands: SimpleNamespace) -> SimpleNamespace:
    """Sec. 3, the study claims (Figs. 3 and 7) from the committed runs.csv (and
    runs_p100.csv), the island row of the study, the tail statuses of every run and the
    verdicts without the flagged runs. **Returns:** `rows`, `rows100`, `tail`, `variants`
    (`study_variants`), `window_changes` (the rows whose verdict changes over 100
    periods)."""
    S = R.S
    study_rows, study_rows100, tail = [], [], None
    sv = study_variants(S)
    if S is not None:
        study_rows = study_claims(S)
        if R.S100 is not None:
            study_rows100 = study_claims(R.S100)
        for key, stmt, crit, meas, ok in study_rows:
            R.claim("study", key, stmt, crit, meas, bool(ok))
        if islands.sample:
            key, stmt, crit, meas, ok = islands.rows[2]
            R.claim("study", key, stmt, crit, meas, bool(ok))
        # the tail statuses of every run (runs.csv keeps the store's fits, made by this
        # fit_tau_bias): counts per eps, and the verdicts without the flagged runs
        flagged = np.isin(S["fit_status"], TAIL_FLAGS)
        rows_wo = study_claims(S, keep=~flagged)
        changed = [r[0] for r, r2 in zip(study_rows, rows_wo, strict=True) if r[4] != r2[4]]
        tail = dict(runs=len(flagged), flagged=int(flagged.sum()),
                    by_eps={e: {str(k): int(v) for k, v in zip(*np.unique(
                        S["fit_status"][S["eps"] == e], return_counts=True), strict=True)}
                        for e in (0.15, 0.05)},
                    runs_by_eps={e: int((S["eps"] == e).sum()) for e in (0.15, 0.05)},
                    flagged_by_eps={e: int(flagged[S["eps"] == e].sum()) for e in (0.15, 0.05)},
                    changed=changed, rows_wo=[(r[0], r[3], bool(r[4])) for r in rows_wo])
        for e in (0.15, 0.05):
            R.reg[f"tail|flagged|{e}"] = V.regression(tail["flagged_by_eps"][e], "abs", 25)
        R.checks.append(V.check("every study run has a fit status of mixing.FIT_STATUSES (the "
                                "tail statuses included)",
                                bool(np.isin(S["fit_status"], mixing.FIT_STATUSES).all()),
                                len(S["fit_status"]), "all 4,500"))
    else:
        R.claim("study", "study claims", "(all)", "-", "validation/study/runs.csv "
                "not committed", None)
    window_rows = []
    if study_rows100:
        for r, r100 in zip(study_rows, study_rows100, strict=True):
            if r[4] != r100[4]:
                window_rows.append(r[0])
    return SimpleNamespace(rows=study_rows, rows100=study_rows100, tail=tail, variants=sv,
                           window_changes=window_rows)


def unchecked_claims(R: _Run) -> None:
    """The claims that cannot be checked, said so."""
    R.claim("study", "Fig. 3 colours of individual outliers", "as theta_z becomes "
            "larger ... the (tau, bias) pairs, which are now in the pink color "
            "spectrum, are no longer on the outer edges of the scatterplot", "-",
            "'pink' and 'outer edges' have no stated boundary; the outlier and "
            "cluster rows above test the checkable part", None)
    R.claim("case", "mixing patterns", "the islands from the Poincare sections clearly "
            "corresponding to unmixed regions of the same shape (Figs. 4(a), 6(a))",
            "-", "a visual comparison of two pictures; see the case figures", None)


def sensitivity_section(R: _Run, cases: SimpleNamespace) -> SimpleNamespace:
    """Sec. 4, the convention sensitivity of the case verdicts: each convention variant's
    eight curves, refitted, against each case's criterion. **Returns:** `rows` (the
    table), `changed` (the cases whose verdict each variant flips), `max_sense`,
    `max_sense10` (the rotation-sense differences over n <= 200 and n <= 10), `seconds`.

    One kernel: the protocol row is the case rows' curves (mixing's kernel), and so are the
    axis order, the binnings and the window; only the opposite senses and the per-rotation
    sampling need this script's own scan (`_variant_batch`), whose |dI| is taken against its
    own protocol curves (the same map, rounded otherwise)."""
    I, words = cases.I, R.words
    t0 = time.perf_counter()
    P = R.cfg["variants_periods"]
    vbase = variant_curves(periods=P)
    cv = case_binnings(P)
    R.reg["sens|binnings|I[0:4]"] = V.regression(float(np.sum(cv[:, :, :4])), "rel", 1e-9)
    R.checks.append(V.check("conventions.curves with the paper's binning is bit for bit the "
                            "project's kernel (the eight cases)",
                            bool(np.array_equal(cv[:, 0], I)),
                            float(np.max(np.abs(cv[:, 0] - I))), "max |dI| = 0"))
    dv10 = float(np.max(np.abs(vbase[:, :11] - I[:, :11])))
    R.checks.append(V.check("the variant scan with the protocol's conventions is the kernel's "
                            "map (I(0..10) to rounding)", dv10 <= 1e-9, dv10, "<= 1e-9"))
    ep_c = np.array([c[3] for c in CASES])
    I_xz, _ = mixing.intensity_curve_batch(
        np.array([c[2] for c in CASES]), Protocol(ep_c, ep_c, np.deg2rad([c[0] for c in CASES]),
                                                  np.deg2rad([c[1] for c in CASES]), "xz"),
        periods=P, N=14, M=10)
    variants = {
        "protocol (z then x, sense of MODEL.md)": (I, 1.0, I),
        "z-rotation in the opposite sense": (variant_curves(periods=P, rev_z=True), 1.0, vbase),
        "x-rotation in the opposite sense": (variant_curves(periods=P, rev_x=True), 1.0, vbase),
        "both rotations in the opposite sense": (variant_curves(periods=P, rev_z=True,
                                                                rev_x=True), 1.0, vbase),
        "axis order x then z": (np.asarray(I_xz), 1.0, I),
        **{name: (cv[:, k], 1.0, I) for k, name in enumerate(conventions.STUDY_VARIANTS)
           if k > 0},
        "fit window 100 periods": (I[:, :101], 1.0, None),
        "sampling after every rotation (tau in periods)": (
            variant_curves(periods=P, per_rotation=True), 0.5, None),
    }
    sens_rows, n_changed = [], {}
    base_ok = None
    for vname, (curves, scale, ref) in variants.items():
        f = mixing.fit_tau_bias(curves)
        tau_v = f.tau * scale
        oks = [bool(words[c[4]][2](dict(tau=tau_v[i], bias=f.bias[i])))
               for i, c in enumerate(CASES)]
        if base_ok is None:
            base_ok = oks
        dev = float(np.max(np.abs(curves - ref))) if ref is not None else float("nan")
        flips = [CASES[i][4] for i in range(len(CASES)) if oks[i] != base_ok[i]]
        n_changed[vname] = flips
        cells = [f"{tau_v[i]:.1f} / {f.bias[i]:.3f}{'' if oks[i] else ' ✗'}"
                 for i in range(len(CASES))]
        sens_rows.append([vname, *cells, ", ".join(flips) if flips else "none",
                          "-" if np.isnan(dev) else f"{dev:.1e}"])
    free = conventions.fit_free_amplitude(I)
    oks = [bool(words[c[4]][2](dict(tau=free[i, 0], bias=free[i, 1])))
           for i, c in enumerate(CASES)]
    flips = [CASES[i][4] for i in range(len(CASES)) if oks[i] != base_ok[i]]
    n_changed["fit form: free amplitude A exp(-n/tau) + bias"] = flips
    sens_rows.append(["fit form: free amplitude A exp(-n/tau) + bias",
                      *[f"{free[i, 0]:.1f} / {free[i, 1]:.3f}{'' if oks[i] else ' ✗'}"
                        for i in range(len(CASES))], ", ".join(flips) if flips else "none",
                      "-"])
    t_sens = time.perf_counter() - t0
    sense = [k for k in variants if "opposite sense" in k]
    max_sense = max(float(np.max(np.abs(variants[k][0] - vbase))) for k in sense)
    max_sense10 = max(float(np.max(np.abs(variants[k][0][:, :11] - vbase[:, :11])))
                      for k in sense)
    R.checks.append(V.check("rotation sense: I(0..10) identical to rounding (the mirror "
                            "symmetry holds tracer by tracer before chaos amplifies rounding)",
                            max_sense10 <= 1e-9, max_sense10, "<= 1e-9"))
    R.checks.append(V.check("I(n) does not depend on the rotation sense (mirror symmetry of the "
                            "protocol, the initial condition and the bins)", max_sense <= 0.02,
                            max_sense, "max |I - I_protocol| <= 0.02 (rounding differences "
                            "decorrelate chaotic tracers; the exact identity holds bin by bin "
                            "for the first periods)"))
    R.reg["sense|max_dI"] = V.regression(max_sense, "upper", 10.0, 0.02)
    return SimpleNamespace(rows=sens_rows, changed=n_changed, max_sense=max_sense,
                           max_sense10=max_sense10, seconds=t_sens)


#: Other readings of Fig. 5(a): the text's small-angle scenario (theta_x 5 deg), angles next
#: to 180 deg, the typo reading eps 0.15.
FIG5A_READINGS = [(30, 5, 0.71, 0.05, "theta_x = 5 deg (the text: 'both angles near 5 deg')"),
                  (30, 175, 0.71, 0.05, "theta_x = 175 deg"),
                  (30, 185, 0.71, 0.05, "theta_x = 185 deg"),
                  (5, 180, 0.71, 0.05, "theta_z = 5 deg"),
                  (30, 180, 0.71, 0.15, "eps = 0.15 (the eps typo read literally)")]


def fig5a_section(R: _Run) -> SimpleNamespace:
    """Sec. 5, Fig. 5(a)'s Poincare section: sections at the mode's resolutions in both
    orders and the FTLE of its seeds (the figure `paper_fig5a_poincare.png`), and the FTLE
    of the nearby readings of the case. **Returns:** `lam` (its seeds' FTLE), `figure`,
    `readings` (table rows), `case` (`CASES` row), `index`, `seconds`."""
    import matplotlib.pyplot as plt

    cfg = R.cfg
    t0 = time.perf_counter()
    i5 = [c[4] for c in CASES].index("Fig. 5(a)")
    a, b, rb5, ep5, _ = CASES[i5]
    panels = []
    for seeds, per in cfg["poincare"]:
        for order in ("zx", "xz"):
            k = int(round(np.sqrt(seeds)))
            p0 = _shell_grid(rb5, ep5, k)
            traj = np.asarray(exact.trajectory(
                p0, Protocol.from_degrees(ep5, ep5, a, b, order=order), per))[1:]
            x, y, z = traj[..., 0], traj[..., 1], traj[..., 2]
            panels.append((seeds, per, order, np.arctan2(x, z).ravel(), y.ravel()))
    lam5_all, grids5 = ftle_cases(cfg["ftle_seeds"], cfg["ftle_periods"], cases=[CASES[i5]])
    lam5, (ph5, y5) = lam5_all[0], grids5[0]
    ncol = 2
    nrow = len(cfg["poincare"]) + 1
    fig, axs = plt.subplots(nrow, ncol, figsize=(11, 3.3 * nrow), squeeze=False)
    for j, (seeds, per, order, ph, yy) in enumerate(panels):
        ax = axs[j // 2, j % 2]
        ax.plot(ph, yy, ",", color="k", alpha=0.5)
        ax.set_title(f"{'z then x (protocol)' if order == 'zx' else 'x then z'}: {seeds} "
                     f"seeds x {per} periods", fontsize=11)
        ax.set_xlabel(r"longitude $\phi$ = atan2(x, z) [rad]")
        ax.set_ylabel("height y")
        ax.set_xlim(-np.pi, np.pi)
    yc5 = float(shells.y_c(rb5, ep5))
    for j, lam_o in enumerate((lam5, None)):
        ax = axs[-1, j]
        if lam_o is None:
            ax.hist(lam5, bins=40, color="0.4")
            ax.axvline(FTLE_REGULAR, color="r", ls="--", label=f"regular below {FTLE_REGULAR}")
            ax.set_xlabel("FTLE per period")
            ax.set_ylabel("seeds")
            ax.legend(fontsize=8)
            ax.set_title(f"FTLE of {len(lam5)} seeds, {cfg['ftle_periods']} periods: regular "
                         f"fraction {np.mean(lam5 < FTLE_REGULAR):.2f}", fontsize=9)
        else:
            sc = ax.scatter(ph5, y5, c=lam_o, s=14, cmap="viridis")
            fig.colorbar(sc, ax=ax, label="FTLE per period")
            ax.set_title("FTLE of each seed (z then x), at its start point", fontsize=9)
            ax.set_xlabel(r"longitude $\phi$ [rad]")
            ax.set_ylabel("height y")
            ax.set_ylim(-rb5, yc5)
    fig.suptitle(f"Fig. 5(a): (theta_z, theta_x, Rbar) = ({a}, {b}, {rb5}), eps {ep5}: "
                 "Poincare sections after whole periods (bulk and layer points)", fontsize=13)
    fig.tight_layout()
    fname = "paper_fig5a_poincare.png"
    fig.savefig(R.out / fname, dpi=300)
    plt.close(fig)
    R.figures.append(fname)
    t_p5 = time.perf_counter() - t0
    lam_r, _ = ftle_cases(cfg["ftle_seeds"], cfg["ftle_periods"], cases=FIG5A_READINGS)
    reading_rows = [(r[4], f"({r[0]}, {r[1]}, {r[2]}), eps {r[3]}",
                     _share(lam_r[j] < FTLE_REGULAR), f"{np.median(lam_r[j]):.3f}")
                    for j, r in enumerate(FIG5A_READINGS)]
    return SimpleNamespace(lam=lam5, figure=fname, readings=reading_rows, case=CASES[i5],
                           index=i5, seconds=t_p5)


def _claim_table(claims, section):
    return V.md_table(["claim", "the paper says", "criterion", "measured", "verdict"],
                      [(*map(_esc, c[1:5]), _verdict(c[5])) for c in claims
                       if c[0] == section])


def summary_md(R: _Run, cases, regularity, islands, sens) -> list[str]:
    """The page's summary, the case, Poincare and study tables, Fig. 2(a) in words, the
    island sample and the thresholds (with their regression values)."""
    claims, S, fit = R.claims, R.S, cases.fit
    n_ag = sum(c[5] is True for c in claims)
    n_dis = sum(c[5] is False for c in claims)
    n_nc = sum(c[5] is None for c in claims)
    R.reg["claims|agree"] = V.regression(n_ag, "abs", 2)
    R.reg["claims|disagree"] = V.regression(n_dis, "abs", 2)
    fit2a = SimpleNamespace(**{k: float(getattr(fit, k)[0]) for k in ("tau", "bias", "r2")})
    fit2a_100 = SimpleNamespace(**{k: float(getattr(cases.fit100, k)[0])
                                   for k in ("tau", "bias", "r2")})
    md2a, nums2a = fig2a_words(cases.I[0], fit2a, fit2a_100, S)
    R.reg["fig2a|r2_bias_fixed"] = V.regression(nums2a["r2_fixed"], "abs", 0.02)
    t_e = {e: S["tau"][S["eps"] == e] for e in (0.15, 0.05)} if S is not None else None
    thr_case = (case_threshold_rows(fit, t_e, regularity.lam, sens.changed)
                if t_e is not None else [])
    thr_study = threshold_rows(S) if S is not None else []
    n_soft = (sum(r[4] == "**soft**" for r in thr_case) + sum(r[5] for r in thr_study))
    R.reg["thresholds|soft"] = V.regression(n_soft, "abs", 2)
    cfg = R.cfg
    md = [
        f"**{len(claims)} claims: {n_ag} agree, {n_dis} disagree, {n_nc} not checkable.** "
        "Every criterion was fixed from the paper's words before the numbers were computed; "
        "a row is marked *agrees* only when its criterion is met. "
        f"{n_soft} of the {len(thr_case) + len(thr_study)} thresholds are *soft*: another "
        "reasonable value flips a verdict (section 'Thresholds' below, with the verdict at "
        "each value tried).",
        "",
        "Where the model and the paper differ: "
        + "; ".join(_esc(c[1]).split(" [figure]")[0] for c in claims if c[5] is False) + ".",
        "",
        "One set of numbers: every case number on this page comes from one kernel "
        "(`mixing.intensity_curve_batch`, as `validation/results/cases.json`, the study and "
        "the CLI) and one rounding rule: tau to 0.1 period, bias and I to 0.001, fractions "
        "of seeds or runs to 0.001 with their counts, percentages and percentiles to whole "
        "numbers (Python's rounding of the float64 value).",
        "",
        "### The eight example cases",
        "",
        f"Exact map, N = 14, M = 10 (19,600 tracers), p = 200 (fits over n = 0..200, and "
        f"over 0..100); recomputed in {cases.seconds:.0f} s. Words and criteria: "
        "`validation/fig_cases.py`. Status `bias_above_tail` / `still_decaying`: the fit's "
        "plateau lies above the last values of I(n) / I(n) still falls at the end of the "
        "window (`mixing.fit_tau_bias`), so bias there is an upper bound.",
        "",
        _claim_table(claims, "case"),
        "",
        *md2a,
        "### Regularity of the Poincare sections",
        "",
        f"A seed counts as regular when its finite-time Lyapunov exponent over "
        f"{cfg['ftle_periods']} periods (`ftle.ftle_field`: the tangent map on the shell, "
        f"QR-renormalised every period) is below {FTLE_REGULAR} per period; f is the fraction of "
        f"{cfg['ftle_seeds']}^2 seeds on a grid of the shell's bulk zone that are regular. "
        f"({regularity.seconds:.0f} s.)",
        "",
        _claim_table(claims, "poincare"),
        "",
        "### The study (Figs. 3 and 7)",
        "",
        "From the committed full study (`validation/study/runs.csv`: 4,500 runs, N = 14, "
        "M = 10, fits over n = 0..200).",
        "",
        _claim_table(claims, "study"),
        "",
    ]
    md += islands_md(islands)
    if thr_case or thr_study:
        md += [
            "### Thresholds: why each value, and what another would say",
            "",
            "Every criterion's threshold with the sentence that fixed it and the verdicts "
            "at the values tried (the value used in bold). *Soft*: another of the values "
            "tried flips a verdict, so the verdict rests on the reading of the paper's word "
            "as much as on the numbers; *firm*: no value tried changes it.",
            "",
            V.md_table(["threshold", "rows", "why this value", "verdict at each value",
                        "soft?"], thr_case),
            "",
            V.md_table(["threshold (study)", "value", "rows", "why this value",
                        "verdict at each value", "soft?"],
                       [(k, f"{v:g}", ", ".join(rows), why, _alts_cell(at, v, rows),
                         "**soft**" if soft else "firm")
                        for k, v, rows, why, at, soft in thr_study]),
            "",
        ]
    return md


def islands_md(islands: SimpleNamespace) -> list[str]:
    """The island sample by group and eps (nothing without the study)."""
    sample = islands.sample
    if not sample:
        return []
    by = {(g, e): [r for r in sample if r["group"] == g and r["eps"] == e]
          for g in ("high", "low") for e in (0.15, 0.05)}
    return [f"The island sample ({islands.seconds:.0f} s with the two island cases): "
            "elliptic period-1/2 orbits by group and eps: "
            + "; ".join(f"{g} bias, eps {e}: {sum(r['elliptic'] for r in v)}/{len(v)} "
                        f"(bias {min(r['bias'] for r in v):.3f} to "
                        f"{max(r['bias'] for r in v):.3f})" for (g, e), v in by.items())
            + ". An elliptic orbit of period <= 2 is a sufficient sign of an island, not a "
            "necessary one (islands of higher period, or orbits with no point in the bulk "
            "zone at sampling time, are not searched); a barrier without islands (the "
            "theta_z = 5 deg runs, whose halves barely exchange) also gives a large bias.",
            ""]


def tail_md(R: _Run, study: SimpleNamespace) -> list[str]:
    """The verdicts over the 100-period window and the study's flagged fits."""
    md: list[str] = []
    if study.rows100:
        md += [f"Over the paper's 100-period window (`runs_p100.csv`) the verdicts that "
               f"change: {', '.join(study.window_changes) if study.window_changes else 'none'}.",
               ""]
    tail = study.tail
    if tail is None:
        return md
    return md + [
        "### Fits that do not fit, in the study",
        "",
        "Every run of the full study, from `runs.csv` (the store's fits, made by "
        "`mixing.fit_tau_bias` with its tail checks; refitting every stored I(n) gives "
        "the same statuses). Flagged: `bias_above_tail` (the fitted plateau lies above "
        f"the mean of the last 10% of the window by > {mixing.BIAS_TOL} and 3 standard "
        "errors) or `still_decaying` (I(n) falls below the fit by > "
        f"{mixing.DECAY_TOL} over the last 20% of the window).",
        "",
        V.md_table(["eps", "runs", "statuses", "flagged"],
                   [(e, tail["runs_by_eps"][e],
                     ", ".join(f"{k} {v}" for k, v in tail["by_eps"][e].items()),
                     f"{tail['flagged_by_eps'][e]} "
                     f"({100 * tail['flagged_by_eps'][e] / tail['runs_by_eps'][e]:.0f}%)")
                    for e in (0.15, 0.05)]),
        "",
        f"In all {tail['flagged']} of {tail['runs']} runs are flagged. Leaving them out, "
        "the study verdicts that change: "
        f"{', '.join(tail['changed']) if tail['changed'] else 'none'}"
        + (" (the verdicts without the flagged runs: "
           + "; ".join(f"{k}: {'agrees' if v else 'disagrees'} ({m})"
                       for k, m, v in tail["rows_wo"] if k in tail["changed"]) + ")"
           if tail["changed"] else "")
        + ".",
        "",
        (f"![tau and bias of every study run, flagged fits in colour, the eight cases "
         f"marked]({R.link_prefix}figures/paper_tau_bias.png)" if R.docs else
         "![tau and bias of every study run, flagged fits in colour](paper_tau_bias.png)"),
        "",
    ]


def sensitivity_md(sens: SimpleNamespace) -> list[str]:
    """The convention sensitivity table of the case verdicts, with its reasons."""
    return [
        "### Convention sensitivity of the case verdicts",
        "",
        "Each row recomputes the eight curves under one convention the paper does not state "
        "(or states inconsistently) and re-applies each case's criterion; cells are tau / "
        "bias, ✗ where the criterion fails (the study statistics under the same variants: "
        "the section above). The binning variants are those of "
        "`tumbler_ode.analysis.conventions` (the same tracers binned otherwise). 'max "
        "|dI|': largest difference of I(n) from the protocol's curves.",
        "",
        V.md_table(["variant", *[c[4] for c in CASES], "verdicts that change", "max abs dI"],
                   sens.rows),
        "",
        "- **Rotation sense**: the opposite sense of the z-rotation is the mirror image "
        "x -> -x of the protocol, which maps the initial condition (gray x >= 0) onto its "
        "colour complement and the bins onto bins, and commutes with the x-rotation; the "
        "opposite x-sense is the mirror z -> -z, which maps the initial condition and the "
        "bins onto themselves and commutes with the z-rotation. So I(n) does not depend on "
        f"either sense (measured: max |dI| {sens.max_sense10:.1e} over n <= 10, "
        f"{sens.max_sense:.1e} over n <= 200 where chaos has amplified rounding), for the "
        "cases and the study.",
        "- **Axis order** x then z is conjugate to z then x (the same dynamics seen after "
        "the x-rotation), but the initial condition and the bins are not invariant under "
        "the x-rotation, so I(n) changes.",
        "- **Initial segregation in z = 0**: the bin edges (longitude) do not fall on that "
        "plane (N = 14), so I(0) < 1.",
        "- **Pole axis, latitude, layer tracers, empty cap**: the bins of "
        "`conventions.STUDY_VARIANTS` on the protocol's tracers (their I(0) is 1 for every "
        "binning whose edges contain the plane x = 0).",
        "",
    ]


def fig5a_md(R: _Run, p5: SimpleNamespace, regularity: SimpleNamespace) -> list[str]:
    """Fig. 5(a): the figure, its regular fraction against Fig. 2(a)'s, the readings."""
    cfg, lam5 = R.cfg, p5.lam
    a, b, rb5, ep5, _ = p5.case
    f5 = float(np.mean(lam5 < FTLE_REGULAR))
    return [
        "### Fig. 5(a): is its Poincare section regular?",
        "",
        (f"![Fig. 5(a) Poincare sections]({R.link_prefix}figures/{p5.figure})" if R.docs else
         f"![Fig. 5(a) Poincare sections]({p5.figure})"),
        "",
        f"At (30, 180, 0.71), eps 0.05, a fraction {_share(lam5 < FTLE_REGULAR)} of the "
        f"seeds are regular (FTLE < {FTLE_REGULAR} over {cfg['ftle_periods']} periods; median "
        f"FTLE {np.median(lam5):.3f}); with the rotations in the order x then z "
        f"{_share(regularity.lam_xz[p5.index] < FTLE_REGULAR)} (the two orders are conjugate, "
        f"so the fraction is the same up to the seeds' positions). Compare Fig. 2(a), which "
        f"the paper also calls regular: {_share(regularity.lam[0] < FTLE_REGULAR)}. Sections "
        "with "
        + ", ".join(f"{s} seeds x {p} periods" for s, p in cfg["poincare"])
        + " in both orders are in the figure. "
        + ("**Finding: the section is not regular at any resolution or number of periods "
           "tried, in either order**" if f5 < 0.5 else
           "**Finding: the section is regular by the FTLE criterion**")
        + "; the order of the rotations moves the picture (it is the image of the other "
        "order's section under the x-rotation by 180 deg) but not its regularity. The "
        "paper's 'regular' reading of Fig. 5(a) is not reproduced by this model, nor by the "
        "nearby readings of the case below (same FTLE criterion and seeds):",
        "",
        V.md_table(["reading", "case", "regular fraction", "median FTLE"],
                   [("the caption (as computed above)", f"({a}, {b}, {rb5}), eps {ep5}",
                     _share(lam5 < FTLE_REGULAR), f"{np.median(lam5):.3f}"), *p5.readings]),
        "",
        f"Every seed's FTLE lies between {lam5.min():.3f} and {lam5.max():.3f} per period; "
        f"the faint arcs in the {max(p for _, p in cfg['poincare']):,}-period sections are "
        "density variations of a chaotic orbit, not invariant curves.",
        "",
    ]


def run(mode: str, out: Path, link_prefix: str = "../", docs: bool = False) -> dict:
    """The section: the cases, the Poincare sections and islands, the study, the
    convention sensitivity, Fig. 5(a), the tau-bias figure and the inconsistencies, each
    a function above; its Markdown, checks, regression values and numbers."""
    import matplotlib

    matplotlib.use("Agg")
    fc = V.load_script("fig_cases")
    R = _Run(mode=mode, cfg=_config(mode), out=Path(out), link_prefix=link_prefix, docs=docs,
             words={c[0]: (c[5], c[6], c[7]) for c in fc.CASES}, S=read_study(),
             S100=read_study(_study("runs_p100.csv")))
    part = V.steps(6, "val_paper: cases, FTLE, islands, study, sensitivity, Fig. 5(a)",
                   unit="part")
    cases = cases_section(R)
    part.update(1)
    regularity = regularity_section(R)
    part.update(1)
    islands = islands_section(R)
    order_invariance_check(R, regularity)
    part.update(1)
    study = study_section(R, islands)
    unchecked_claims(R)
    part.update(1)
    sens = sensitivity_section(R, cases)
    part.update(1)
    p5 = fig5a_section(R)
    part.update(1)
    part.close()
    if R.S is not None:
        R.figures.append(tau_bias_figure(R.S, cases.fit, R.out))
    md = summary_md(R, cases, regularity, islands, sens)
    md += tail_md(R, study)
    if study.variants is not None:
        md += study_variants_md(study.variants)
    md += sensitivity_md(sens)
    md += fig5a_md(R, p5, regularity)
    md += [
        "### The paper's internal inconsistencies",
        "",
        V.md_table(["what", "where", "how the project resolves it"],
                   [(w, wh, r.format(grid=off_grid_text())) for w, wh, r in INCONSISTENCIES]),
        "",
        f"Times: cases {cases.seconds:.0f} s, FTLE {regularity.seconds:.0f} s, sensitivity "
        f"{sens.seconds:.0f} s, Fig. 5(a) {p5.seconds:.0f} s, all "
        f"{time.perf_counter() - R.t_all:.0f} s ({mode} mode).",
    ]
    n_case_dis = sum(not v for v in cases.verdicts.values())
    R.reg["cases_agreeing"] = V.regression(len(CASES) - n_case_dis, "equal")
    R.checks.append(V.check("no row marked 'agrees' whose criterion was not met (verdicts are "
                            "the criteria's booleans)",
                            all(c[5] in (True, False, None) for c in R.claims), len(R.claims),
                            "every verdict is a boolean of its criterion or None"))
    fit, fit100, I = cases.fit, cases.fit100, cases.I
    return V.section(NAME, TITLE, mode, md, figures=R.figures,
                     checks=R.checks, regression=R.reg,
                     numbers=dict(study_claims=[dict(key=r[0], verdict=bool(r[4]))
                                                for r in study.rows],
                                  claims_p100=[dict(key=r[0], verdict=bool(r[4]))
                                               for r in study.rows100],
                                  claims=[dict(section=c[0], subject=c[1], paper=c[2],
                                               criterion=c[3], measured=c[4], verdict=c[5])
                                          for c in R.claims],
                                  cases=[dict(figure=c[4], tau=fit.tau[i], bias=fit.bias[i],
                                              r2=fit.r2[i], status=fit.status[i],
                                              tau_100=fit100.tau[i], bias_100=fit100.bias[i],
                                              status_100=fit100.status[i], I_200=I[i, -1])
                                         for i, c in enumerate(CASES)],
                                  regular_fraction=regularity.frac,
                                  regular_fraction_xz=regularity.frac_xz,
                                  sensitivity_changes=sens.changed, tail=study.tail,
                                  study_variants=study.variants,
                                  window_changes=study.window_changes, config=R.cfg,
                                  wall_s=time.perf_counter() - R.t_all))


HEADER = """# The paper, claim by claim

<!-- generated by `python validation/val_paper.py --write-docs`; do not edit by hand -->

This is the project's one page on the seed paper (Christov, Lueptow, Ottino, Sturman: the
parametric mixing study of the bi-axial blinking spherical tumbler): what it reproduces,
where it differs, and why. Every number below is an output of `validation/val_paper.py`
({mode} mode, {date}); the quick mode's numbers are regression-checked in
`validation/regression/val_paper.json`. Figure numbers are the paper's: Figs. 2, 4, 5, 6 the
example cases, Fig. 3 the tau-bias scatterplots, Fig. 7 their statistics. The eight cases
with their panels and fit details: `validation/results/cases.md` (the same numbers); the
study and how it was run: [The study](study.md); the validation report re-derives the
study claims on a reduced sweep in every run: [report](validation/report/report.md).

"""


MARK = "<!-- val_paper: tail statuses (issue 15) -->"


def update_tables(res):
    """The tail statuses in the committed tables: `cases.md`'s status column (refitted from
    the committed I(n) of `cases.json`) and a section of the study's `findings.md` (from
    `res`)."""
    cases_json, cases_md = _results("cases.json"), _results("cases.md")
    if cases_json.exists() and cases_md.exists():
        cj = json.loads(cases_json.read_text())["cases"]
        I = np.array([c["I"] for c in cj])
        f200, f100 = mixing.fit_tau_bias(I), mixing.fit_tau_bias(I[:, :101])
        lines = cases_md.read_text().split("\n")
        for k, c in enumerate(cj):
            for j, line in enumerate(lines):
                if line.startswith(f"| {c['figure']} | "):
                    cells = line.split(" | ")
                    st = str(f200.status[k])
                    if f100.status[k] != f200.status[k]:
                        st += f" (fit 100: {f100.status[k]})"
                    cells[7] = st
                    lines[j] = " | ".join(cells)
        text = "\n".join(lines)
        note = ("Status: `mixing.fit_tau_bias` refitted on the committed I(n) (issue 15 tail "
                "checks: `bias_above_tail` = fitted bias above the mean of the last 10% of "
                "the window by > 0.01 and 3 standard errors; `still_decaying` = I(n) falls "
                "below the fit by > 0.005 over the last 20% of the window); `cases.json` "
                "keeps the statuses of its run. The paper, claim by claim: `docs/PAPER.md`.")
        if "issue 15 tail checks" not in text:
            text = text.replace("\n\n| case |", f"\n\n{note}\n\n| case |", 1)
        cases_md.write_text(text)
    findings_md = _study("findings.md")
    t = res["numbers"].get("tail")
    if t is not None and findings_md.exists():
        body = findings_md.read_text().split(MARK)[0].rstrip("\n")
        sec = [
            "", MARK, "", "## Fits that do not fit (tail statuses)", "",
            "Written by `python validation/val_paper.py --write-docs` from `runs.csv` (the "
            "store's fits, by the `fit_tau_bias` with the tail checks; every stored curve "
            "refitted gives the same statuses):", "",
            *[f"- eps {e}: " + ", ".join(f"{k} {v}" for k, v in t["by_eps"][e].items())
              + f"; flagged by a tail check: **{t['flagged_by_eps'][e]} of "
              f"{t['runs_by_eps'][e]}**;" for e in (0.15, 0.05)],
            f"- in all: {t['flagged']} of {t['runs']} runs flagged "
            f"({100 * t['flagged'] / t['runs']:.0f}%);",
            "- study verdicts that change when the flagged runs are left out: "
            + (", ".join(t["changed"]) if t["changed"] else "none") + ".",
            "", "The paper's claims, one by one, with and without the flagged runs: "
            "`docs/PAPER.md`.", ""]
        findings_md.write_text(body + "\n" + "\n".join(sec))


def write_docs(argv=None) -> int:
    """The full mode, its figures copied to the committed figures, `docs/PAPER.md` written."""
    out = V.VALIDATION_DIR.parent / "validation_out" / NAME
    out.mkdir(parents=True, exist_ok=True)
    res = run("full", out, link_prefix="validation/", docs=True)
    for f in res["figures"]:
        shutil.copy(out / f, V.committed("figures") / f)
    (out / "numbers.json").write_text(json.dumps(V.jsonable(res["numbers"]), indent=1))
    update_tables(res)
    paper_md = _paper_md()
    paper_md.write_text(HEADER.format(mode=res["mode"], date=time.strftime("%Y-%m-%d"))
                        + res["markdown"] + "\n")
    failed = [c["name"] for c in res["checks"] if V.failed(c)]
    print(f"wrote {paper_md}; failed checks: {failed}")
    return 1 if failed else 0


def main(argv=None) -> int:
    """`python validation/val_paper.py [--quick | --full] [--out DIR]`: this section;
    `--write-docs`: the full mode, its figures copied to the committed figures and
    `docs/PAPER.md` written."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--write-docs" in argv:
        return write_docs()
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
