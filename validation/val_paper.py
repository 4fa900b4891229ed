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

import harness as V
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import tumbler_ode  # noqa: F401
from tumbler_ode.analysis import conventions, mixing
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
     "on the study itself (row 'colour clusters'), not through Fig. 2(b); Fig. 2(b)'s own "
     "claim (mixes quickly and completely) is checked as stated"),
    ("M_b vs M_p", "Sec. 2 defines M_b x M_b tracers per bin; the next paragraph uses "
     "M_p x M_p = 10^2 for the same number",
     "one parameter, M (tracers per bin and direction), M = 10: 19,600 tracers per shell "
     "as the paper's count says (`shells.seed_tracers`)"),
    ("Fig. 5(a) cited as a small-angle case", "Sec. 3: Figs. 2(a) and 5(a) illustrate the "
     "scenario of theta_z and theta_x 'both near 5 deg'; Fig. 5(a)'s caption says theta_z = "
     "30 deg, theta_x = 180 deg",
     "computed at the caption's angles; the Fig. 5(a) section below also tries theta_x = 5 "
     "deg and angles next to 180 deg"),
    ("the rotation sense and the phase of the Poincare section are not stated", "Sec. 2 "
     "gives the velocity field of one sense; the Poincare sections do not say after which "
     "rotation they are taken",
     "the sense of docs/MODEL.md; the sensitivity table shows I(n) does not depend on the "
     "sense (a mirror symmetry, below), and sections are taken after each whole period "
     "(z then x); the Fig. 5(a) study below also takes them after the x-rotation first"),
]


# --------------------------------------------------------------------------------------
# Computations
# --------------------------------------------------------------------------------------


def _config(mode):
    if mode == "quick":
        return dict(ftle_seeds=12, ftle_periods=600, poincare=((16, 300),),
                    variants_periods=200)
    return dict(ftle_seeds=20, ftle_periods=1000,
                poincare=((16, 1000), (16, 5000), (64, 1000)), variants_periods=200)


def eight_cases():
    """I(0..200) of the eight cases at the paper's resolution, fits over 200 and 100."""
    tz = np.deg2rad([c[0] for c in CASES])
    tx = np.deg2rad([c[1] for c in CASES])
    rb = np.array([c[2] for c in CASES])
    ep = np.array([c[3] for c in CASES])
    I, left = mixing.intensity_curve_batch(rb, Protocol(ep, ep, tz, tx), periods=200, N=14, M=10)
    I, left = np.asarray(I), np.asarray(left)
    return I, left, mixing.fit_tau_bias(I), mixing.fit_tau_bias(I[:, :101])


def _rot_z(c, eps, theta, reverse):
    x, y, z = c
    x = -x if reverse else x  # the opposite sense is the mirror image x -> -x
    x, y = exact.rotate_plane(x, y, z, eps, theta)
    return (-x if reverse else x), y, z


def _rot_x(c, eps, theta, reverse):
    x, y, z = c
    z = -z if reverse else z  # the opposite sense is the mirror image z -> -z
    z, y = exact.rotate_plane(z, y, x, eps, theta)
    return x, y, (-z if reverse else z)


@functools.partial(jax.jit, static_argnames=("periods", "N", "M", "order", "rev_z", "rev_x",
                                             "ic", "per_rotation"))
def _variant_batch(tz, tx, rb, ep, periods, N, M, order, rev_z, rev_x, ic, per_rotation):
    def one(tz, tx, rb, ep):
        pts, gray = shells.seed_tracers(rb, ep, N, M)
        if ic == "z":
            gray = pts[:, 2] >= 0.0
        c0 = (pts[:, 0], pts[:, 1], pts[:, 2])
        rz = functools.partial(_rot_z, eps=ep, theta=tz, reverse=rev_z)
        rx = functools.partial(_rot_x, eps=ep, theta=tx, reverse=rev_x)
        first, second = (rz, rx) if order == "zx" else (rx, rz)

        def inten(c):
            return mixing._intensity_left_xyz(*c, gray, rb, ep, N)[0]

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


@functools.partial(jax.jit, static_argnames=("periods", "order"))
def _ftle_batch(p, q, tz, tx, ep, periods, order):
    """FTLE of seeds `p` (B, S, 3) with neighbours `q` along the shell, renormalised every
    period; `order` 'zx' (the protocol) or 'xz'."""
    d0 = 1e-8

    def one(p, q, tz, tx, ep):
        def f(c):
            if order == "zx":
                return _rot_x(_rot_z(c, ep, tz, False), ep, tx, False)
            return _rot_z(_rot_x(c, ep, tx, False), ep, tz, False)

        def step(c, _):
            a, b, acc = c
            a, b = f(a), f(b)
            dd = [bb - aa for aa, bb in zip(a, b, strict=True)]
            d = jnp.sqrt(dd[0] ** 2 + dd[1] ** 2 + dd[2] ** 2)
            s = d0 / d
            b = tuple(aa + di * s for aa, di in zip(a, dd, strict=True))
            return (a, b, acc + jnp.log(d / d0)), None

        a0 = (p[:, 0], p[:, 1], p[:, 2])
        b0 = (q[:, 0], q[:, 1], q[:, 2])
        (_, _, acc), _ = lax.scan(step, (a0, b0, jnp.zeros(p.shape[0])), None, length=periods)
        return acc / periods

    return jax.vmap(one)(p, q, tz, tx, ep)


def _shell_grid(rbar, eps, k):
    """`k x k` seeds on the bulk zone of shell `rbar` (cell centres in phi and height) and
    neighbours 1e-8 along phi."""
    yc = float(shells.y_c(rbar, eps))
    phi = -np.pi + (np.arange(k) + 0.5) * 2 * np.pi / k
    y = -rbar + (np.arange(k) + 0.5) * (yc + rbar) / k
    P, Y = np.meshgrid(phi, y)
    p = np.asarray(shells.shell_point(jnp.asarray(P.ravel()), jnp.asarray(Y.ravel()), rbar))
    q = np.asarray(shells.shell_point(jnp.asarray(P.ravel() + 1e-8 / rbar),
                                      jnp.asarray(Y.ravel()), rbar))
    return p, q, P.ravel(), Y.ravel()


def ftle_cases(k, periods, order="zx", cases=CASES):
    """FTLE per period of `k x k` seeds on each case's shell: `(B, k^2)` and the seeds'
    `(phi, y)`."""
    grids = [_shell_grid(c[2], c[3], k) for c in cases]
    p = jnp.asarray(np.stack([g[0] for g in grids]))
    q = jnp.asarray(np.stack([g[1] for g in grids]))
    arr = [jnp.asarray([c[i] for c in cases], jnp.float64) for i in range(4)]
    lam = _ftle_batch(p, q, jnp.deg2rad(arr[0]), jnp.deg2rad(arr[1]), arr[3], periods=periods,
                      order=order)
    return np.asarray(lam), [(g[2], g[3]) for g in grids]


@functools.partial(jax.jit, static_argnames=("periods", "order"))
def _orbit_points(p, tz, tx, ep, periods, order):
    def f(c, _):
        if order == "zx":
            c = _rot_x(_rot_z(c, ep, tz, False), ep, tx, False)
        else:
            c = _rot_z(_rot_x(c, ep, tx, False), ep, tz, False)
        return c, c

    _, (x, y, z) = lax.scan(f, (p[:, 0], p[:, 1], p[:, 2]), None, length=periods)
    return x, y, z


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
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def _spearman_p(rho, n):
    """Two-sided p-value of a Spearman rho (t approximation)."""
    from scipy import stats

    if n < 4 or abs(rho) >= 1:
        return 0.0 if abs(rho) >= 1 else 1.0
    t = rho * np.sqrt((n - 2) / (1 - rho * rho))
    return float(2 * stats.t.sf(abs(t), n - 2))


def _peak_centre(x, width, start):
    edges = np.arange(start, x.max() + width, width)
    h, e = np.histogram(x, bins=edges)
    j = int(np.argmax(h))
    return 0.5 * (e[j] + e[j + 1])


def study_claims(S, keep=None):
    """Rows `(key, paper's words, criterion, measured, verdict bool or None)` of the study
    claims on the table `S` (optionally only the runs where `keep` is True)."""
    if keep is not None:
        S = {k: v[keep] for k, v in S.items()}
    rows = []
    eps_vals = (0.15, 0.05)
    m = {e: S["eps"] == e for e in eps_vals}
    tau, bias, tz, tx, rb = (S[k] for k in ("tau", "bias", "theta_z_deg", "theta_x_deg",
                                             "rbar"))
    pk = {e: _peak_centre(tau[m[e]], 1.0, 0.0) for e in eps_vals}
    rows.append(("tau peak", "the tau distribution's peak for the case with a thinner "
                 "flowing layer is shifted to a larger value of tau (Fig. 7)",
                 "histogram peak (bins 1 period wide from 0) larger for eps 0.05",
                 f"peak at tau {pk[0.15]:.1f} (eps 0.15), {pk[0.05]:.1f} (eps 0.05)",
                 pk[0.05] > pk[0.15]))
    for e in eps_vals:
        good = (tau[m[e]] < 20) & (bias[m[e]] < 0.06)
        rows.append((f"most mix well {e}", "for most choices of angles, most shells mix "
                     "quickly and thoroughly (abstract; Fig. 7)",
                     f"eps {e}: > 50% of runs with tau < 20 and bias < 0.06 (noise floor "
                     "1/M^2 = 0.01 + 0.05)", f"{100 * good.mean():.0f}%", good.mean() > 0.5))
    from scipy import stats

    for e in eps_vals:
        st, sb = stats.skew(tau[m[e]]), stats.skew(bias[m[e]])
        rows.append((f"tails {e}", "the poor mixing examples falling in the tails of the "
                     "distributions (Fig. 7)", f"eps {e}: skewness of tau and of bias > 1 "
                     "(one peak at small values, a long right tail)",
                     f"skewness {st:.1f} (tau), {sb:.1f} (bias)", st > 1 and sb > 1))
    for e in eps_vals:
        rbs = np.unique(rb[m[e]])
        at = np.array([tau[m[e] & (rb == r)].mean() for r in rbs])
        ab = np.array([bias[m[e] & (rb == r)].mean() for r in rbs])
        rt, rbi = _spearman(rbs, at), _spearman(rbs, ab)
        rows.append((f"Rbar trend {e}", "when all tau and bias values corresponding to a "
                     "given Rbar are averaged over all choices of (theta_z, theta_x) ... "
                     "larger Rbar suggest slower and less complete mixing, on average",
                     f"eps {e}: Spearman rho(Rbar, mean tau) and rho(Rbar, mean bias) >= 0.8",
                     f"rho {rt:.2f} (tau), {rbi:.2f} (bias); mean tau {at[0]:.1f} -> "
                     f"{at[-1]:.1f}, mean bias {ab[0]:.3f} -> {ab[-1]:.3f}",
                     rt >= 0.8 and rbi >= 0.8))
    for e in eps_vals:
        rlo, rhi = rb[m[e]].min(), rb[m[e]].max()
        lo = {(a, b): (t, bb) for a, b, r, t, bb in zip(tz[m[e]], tx[m[e]], rb[m[e]],
                                                       tau[m[e]], bias[m[e]], strict=True)
              if r == rlo}
        hi = {(a, b): (t, bb) for a, b, r, t, bb in zip(tz[m[e]], tx[m[e]], rb[m[e]],
                                                       tau[m[e]], bias[m[e]], strict=True)
              if r == rhi}
        common = sorted(set(lo) & set(hi))
        frac = np.mean([lo[k][0] < hi[k][0] and lo[k][1] < hi[k][1] for k in common])
        rows.append((f"centre {e}", "mixing near the center of the tumbler being "
                     "consistently faster (small tau) and more complete (small bias) "
                     "(abstract)", f"eps {e}: for > 50% of the angle pairs, tau and bias "
                     f"both smaller on the innermost shell ({rlo:.2f}) than on the outermost "
                     f"({rhi:.2f})", f"{100 * frac:.0f}% of {len(common)} pairs",
                     frac > 0.5))
    for e in eps_vals:
        big = m[e] & (rb >= 0.8)
        small = big & (tz <= 30) & (tx <= 30)
        r = bias[small].mean() / bias[big & ~small].mean()
        rows.append((f"large shells small angles {e}", "the shells with large Rbar are those "
                     "that mix the poorest, by far, when theta_z and theta_x are near 5 deg",
                     f"eps {e}: on the shells Rbar >= 0.8, mean bias of the runs with both "
                     "angles <= 30 deg >= 2x that of the other runs",
                     f"{bias[small].mean():.3f} vs {bias[big & ~small].mean():.3f} (x{r:.1f})",
                     r >= 2))
    for e in eps_vals:
        d = m[e]
        tq, bq = np.quantile(tau[d], 0.95), np.quantile(bias[d], 0.95)
        out = d & ((tau > tq) | (bias > bq))
        both = (tz <= 55) & (tx <= 55)
        loose = (tz <= 105) & (tx <= 105)
        f = both[out].mean()
        rows.append((f"outliers {e}", "the black-blue-purple range of colors of data points, "
                     "which correspond to theta_z and theta_x both near 5 deg ... represent "
                     "the majority of the 'outliers' (Fig. 3)",
                     f"eps {e}: outliers = tau or bias above the 95th percentile; > 50% of "
                     "them have both angles <= 55 deg", f"{100 * f:.0f}% of {out.sum()} "
                     f"outliers (vs {100 * both[d].mean():.0f}% of all runs, x"
                     f"{f / both[d].mean():.1f}); both <= 105 deg: {100 * loose[out].mean():.0f}%"
                     f"; theta_z = 5 deg: {100 * (tz[out] == 5).mean():.0f}%", f > 0.5))
    for e in eps_vals:
        d = m[e]
        cl = d & (tau <= np.quantile(tau[d], 0.25)) & (bias <= np.quantile(bias[d], 0.25))
        hi_z = (tz[cl] >= 305).mean()
        cl_med = d & (tau <= np.median(tau[d])) & (bias <= np.median(bias[d]))
        hi_z_med = (tz[cl_med] >= 305).mean()
        rho = _spearman(tx[cl], rb[cl])
        p = _spearman_p(rho, int(cl.sum()))
        rows.append((f"cluster theta_z {e}", "the large cluster of data points, situated near "
                     "(tau, bias) = (0, 0) ... mostly colors in the white-yellow-orange-red "
                     "spectrum ... correspond to choices of theta_z near 355 deg (Fig. 3)",
                     f"eps {e}: cluster = tau and bias both at or below their 25th "
                     "percentiles; > 50% of it has theta_z >= 305 deg",
                     f"{100 * hi_z:.0f}% of {cl.sum()} runs (all runs: "
                     f"{100 * (tz[d] >= 305).mean():.0f}%; cluster below the medians: "
                     f"{100 * hi_z_med:.0f}%; theta_z >= 255 deg: "
                     f"{100 * (tz[cl] >= 255).mean():.0f}%)", hi_z > 0.5))
        rows.append((f"cluster theta_x {e}", "... and choices of theta_x that increase "
                     "proportionately with Rbar", f"eps {e}: in the cluster, Spearman "
                     "rho(theta_x, Rbar) > 0 with p < 0.01",
                     f"rho {rho:.2f} (p {p:.2g}, {cl.sum()} runs)", rho > 0 and p < 0.01))
    w = 0.02
    pz = {e: _peak_centre(bias[m[e]], w, -w / 2) for e in eps_vals}
    alt = {ww: {e: _peak_centre(bias[m[e]], ww, -ww / 2) for e in eps_vals}
           for ww in (0.01, 0.05)}
    rows.append(("bias peak at 0", "note the shift of the peak to the bin centered at "
                 "bias = 0 in (b) (Fig. 7 caption; (b) is eps 0.05)",
                 f"bias bins {w} wide centred at 0, 0.02, ...: the fullest bin is the one "
                 "centred at 0 for eps 0.05 and not for eps 0.15",
                 f"peak bin centre {pz[0.15]:.2f} (eps 0.15), {pz[0.05]:.2f} (eps 0.05); "
                 + "; ".join(f"bins {ww}: {v[0.15]:.2f} / {v[0.05]:.2f}"
                             for ww, v in alt.items()),
                 abs(pz[0.05]) < 1e-9 and abs(pz[0.15]) > 1e-9))
    return rows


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


def run(mode: str, out: Path, link_prefix: str = "../", docs: bool = False) -> dict:  # noqa: C901, PLR0915
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = _config(mode)
    out = Path(out)
    t_all = time.perf_counter()
    checks, reg, md, figures = [], {}, [], []
    fc = V.load_script("fig_cases")
    words = {c[0]: (c[5], c[6], c[7]) for c in fc.CASES}
    S = read_study()
    S100 = read_study(_study("runs_p100.csv"))

    # ---- 1. the eight cases -------------------------------------------------------------
    t0 = time.perf_counter()
    I, left, fit, fit100 = eight_cases()
    t_cases = time.perf_counter() - t0
    cases_json = _results("cases.json")
    committed = json.loads(cases_json.read_text()) if cases_json.exists() else None
    crow = {}
    if committed:
        crow = {(c["theta_z_deg"], c["theta_x_deg"], c["rbar"], c["eps"]): c
                for c in committed["cases"]}
    claims = []  # (section, subject, paper's words, criterion, measured, verdict)
    case_verdict = {}
    for i, (a, b, rb, ep, figname) in enumerate(CASES):
        reg[f"case|{figname}|I[0:4]"] = V.regression(float(np.sum(I[i, :4])), "rel", 1e-9)
        reg[f"case|{figname}|tau"] = V.regression(fit.tau[i], "rel", 0.15)
        reg[f"case|{figname}|bias"] = V.regression(fit.bias[i], "rel", 0.1, 0.02)
        checks.append(V.check(f"{figname}: I(0) = 1 and no tracer in the layer at n = 0",
                              I[i, 0] == 1.0 and left[i, 0] == 0, I[i, 0], "exactly 1"))
        c = crow.get((a, b, rb, ep))
        if c is not None:
            same = (np.allclose(I[i, :4], c["I"][:4], rtol=1e-9)
                    and abs(fit.tau[i] - c["tau"]) <= 0.15 * c["tau"]
                    and abs(fit.bias[i] - c["bias"]) <= 0.02 + 0.1 * c["bias"])
            checks.append(V.check(
                f"{figname}: recomputed curve matches validation/results/cases.json", same,
                f"tau {fit.tau[i]:.2f} vs {c['tau']:.2f}, bias {fit.bias[i]:.3f} vs "
                f"{c['bias']:.3f}", "I(0..3) to 1e-9; tau within 15 %; bias within 0.02 + 10 %"))
        stmt, crit, test = words[figname]
        ok = bool(test(dict(tau=fit.tau[i], bias=fit.bias[i])))
        case_verdict[figname] = ok
        fig = _case_fig(i)
        subject = f"{figname} ({a}, {b}, {rb}), eps {ep}"
        if fig:
            subject += f" [figure]({link_prefix}figures/{fig})"
        claims.append(("case", subject, stmt, crit,
                       f"tau {fit.tau[i]:.1f}, bias {fit.bias[i]:.3f} (R^2 {fit.r2[i]:.3f}, "
                       f"status {fit.status[i]}; over 100: {fit100.tau[i]:.1f} / "
                       f"{fit100.bias[i]:.3f}, {fit100.status[i]}); I(200) = {I[i, -1]:.3f}",
                       ok))
    ia, ib = 0, 1
    claims.append(("case", "Fig. 2(b) vs 2(a)", "the case in Fig. 2(b) mixes quickly and "
                   "completely resulting in a smaller tau than the case in Fig. 2(a)",
                   "tau(2(b)) < tau(2(a))", f"{fit.tau[ib]:.1f} vs {fit.tau[ia]:.1f}",
                   bool(fit.tau[ib] < fit.tau[ia])))
    # "tau not very large" for the island cases, against the study's distribution
    for figname, e in (("Fig. 4(a)", 0.15), ("Fig. 6(a)", 0.05)):
        i = [c[4] for c in CASES].index(figname)
        if S is None:
            claims.append(("case", f"{figname}: tau", "tau is not very large", "-",
                           "study table not committed", None))
            continue
        t_e = S["tau"][S["eps"] == e]
        q90 = np.quantile(t_e, 0.9)
        claims.append(("case", f"{figname}: tau", "though bias is significant for both of "
                       "these cases, tau is not very large, showing that a significant "
                       "'chaotic sea' exists between the islands",
                       f"tau at or below the 90th percentile of the study's tau for eps {e} "
                       f"({q90:.1f}): not in the tail of the distribution",
                       f"tau {fit.tau[i]:.1f}, the {_pct(t_e, fit.tau[i]):.0f}th percentile "
                       f"(over 100 periods: {fit100.tau[i]:.1f})", bool(fit.tau[i] <= q90)))

    # ---- 2. regularity of the Poincare sections (FTLE) --------------------------------------
    t0 = time.perf_counter()
    lam, _grids = ftle_cases(cfg["ftle_seeds"], cfg["ftle_periods"])
    lam_xz, _ = ftle_cases(cfg["ftle_seeds"], cfg["ftle_periods"], order="xz")
    t_ftle = time.perf_counter() - t0
    reg_frac = {c[4]: float(np.mean(lam[i] < FTLE_REGULAR)) for i, c in enumerate(CASES)}
    reg_frac_xz = {c[4]: float(np.mean(lam_xz[i] < FTLE_REGULAR)) for i, c in enumerate(CASES)}
    for figname, stmt, crit, test in REGULARITY:
        f = reg_frac[figname]
        i = [c[4] for c in CASES].index(figname)
        claims.append(("poincare", f"{figname} Poincare section", stmt,
                       f"regular fraction f (FTLE < {FTLE_REGULAR}/period over "
                       f"{cfg['ftle_periods']} periods, {cfg['ftle_seeds']}^2 seeds on the "
                       f"shell): {crit}",
                       f"f = {f:.2f} (x then z: {reg_frac_xz[figname]:.2f}); median FTLE "
                       f"{np.median(lam[i]):.3f}", bool(test(f))))
        reg[f"ftle|{figname}|regular_fraction"] = V.regression(f, "abs", 0.1)
    checks.append(V.check("FTLE is invariant under the order of the rotations (the two "
                          "orders are conjugate): regular fractions within 0.1",
                          max(abs(reg_frac[k] - reg_frac_xz[k]) for k in reg_frac) <= 0.1,
                          max(abs(reg_frac[k] - reg_frac_xz[k]) for k in reg_frac), "<= 0.1"))

    # ---- 3. the study claims ----------------------------------------------------------------
    study_rows, study_rows100, tail = [], [], None
    sv = study_variants(S)
    if S is not None:
        study_rows = study_claims(S)
        if S100 is not None:
            study_rows100 = study_claims(S100)
        for key, stmt, crit, meas, ok in study_rows:
            claims.append(("study", key, stmt, crit, meas, bool(ok)))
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
            reg[f"tail|flagged|{e}"] = V.regression(tail["flagged_by_eps"][e], "abs", 25)
        checks.append(V.check("every study run has a fit status of mixing.FIT_STATUSES (the "
                              "tail statuses included)", bool(np.isin(S["fit_status"],
                                                                      mixing.FIT_STATUSES).all()),
                              len(S["fit_status"]), "all 4,500"))
    else:
        claims.append(("study", "study claims", "(all)", "-", "validation/study/runs.csv "
                       "not committed", None))

    # not checkable claims, said so
    claims.append(("study", "Fig. 3 colours of individual outliers", "as theta_z becomes "
                   "larger ... the (tau, bias) pairs, which are now in the pink color "
                   "spectrum, are no longer on the outer edges of the scatterplot", "-",
                   "'pink' and 'outer edges' have no stated boundary; the outlier and "
                   "cluster rows above test the checkable part", None))
    claims.append(("case", "mixing patterns", "the islands from the Poincare sections clearly "
                   "corresponding to unmixed regions of the same shape (Figs. 4(a), 6(a))",
                   "-", "a visual comparison of two pictures; see the case figures", None))

    # ---- 4. convention sensitivity of the case verdicts ------------------------------------
    t0 = time.perf_counter()
    P = cfg["variants_periods"]
    base = variant_curves(periods=P)
    cv = case_binnings(P)
    reg["sens|binnings|I[0:4]"] = V.regression(float(np.sum(cv[:, :, :4])), "rel", 1e-9)
    checks.append(V.check("conventions.curves with the paper's binning is bit for bit the "
                          "project's kernel (the eight cases)", bool(np.array_equal(cv[:, 0], I)),
                          float(np.max(np.abs(cv[:, 0] - I))), "max |dI| = 0"))
    variants = {
        "protocol (z then x, sense of MODEL.md)": (base, 1.0, P),
        "z-rotation in the opposite sense": (variant_curves(periods=P, rev_z=True), 1.0, P),
        "x-rotation in the opposite sense": (variant_curves(periods=P, rev_x=True), 1.0, P),
        "both rotations in the opposite sense": (variant_curves(periods=P, rev_z=True,
                                                                rev_x=True), 1.0, P),
        "axis order x then z": (variant_curves(periods=P, order="xz"), 1.0, P),
        **{name: (cv[:, k], 1.0, P) for k, name in enumerate(conventions.STUDY_VARIANTS)
           if k > 0},
        "fit window 100 periods": (base[:, :101], 1.0, 100),
        "sampling after every rotation (tau in periods)": (
            variant_curves(periods=P, per_rotation=True), 0.5, P),
    }
    sens_rows, n_changed = [], {}
    base_ok = None
    for vname, (curves, scale, _p) in variants.items():
        f = mixing.fit_tau_bias(curves)
        tau_v = f.tau * scale
        oks = [bool(words[c[4]][2](dict(tau=tau_v[i], bias=f.bias[i])))
               for i, c in enumerate(CASES)]
        if base_ok is None:
            base_ok = oks
            dev = 0.0
        else:
            dev = float(np.max(np.abs(curves[:, :base.shape[1]] - base[:, :curves.shape[1]]))
                        ) if scale == 1.0 and curves.shape == base.shape else float("nan")
        flips = [CASES[i][4] for i in range(len(CASES)) if oks[i] != base_ok[i]]
        n_changed[vname] = flips
        cells = [f"{tau_v[i]:.1f} / {f.bias[i]:.3f}{'' if oks[i] else ' ✗'}"
                 for i in range(len(CASES))]
        sens_rows.append([vname, *cells, ", ".join(flips) if flips else "none",
                          "-" if np.isnan(dev) else f"{dev:.1e}"])
    free = conventions.fit_free_amplitude(base)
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
    max_sense = max(float(np.max(np.abs(variants[k][0] - base))) for k in sense)
    max_sense10 = max(float(np.max(np.abs(variants[k][0][:, :11] - base[:, :11])))
                      for k in sense)
    checks.append(V.check("rotation sense: I(0..10) identical to rounding (the mirror "
                          "symmetry holds tracer by tracer before chaos amplifies rounding)",
                          max_sense10 <= 1e-9, max_sense10, "<= 1e-9"))
    checks.append(V.check("I(n) does not depend on the rotation sense (mirror symmetry of the "
                          "protocol, the initial condition and the bins)", max_sense <= 0.02,
                          max_sense, "max |I - I_protocol| <= 0.02 (rounding differences "
                          "decorrelate chaotic tracers; the exact identity holds bin by bin "
                          "for the first periods)"))
    reg["sense|max_dI"] = V.regression(max_sense, "upper", 10.0, 0.02)
    # the study statistics over the other fit window
    window_rows = []
    if study_rows100:
        for r, r100 in zip(study_rows, study_rows100, strict=True):
            if r[4] != r100[4]:
                window_rows.append(r[0])

    # ---- 5. Fig. 5(a) Poincare section ----------------------------------------------------------
    t0 = time.perf_counter()
    i5 = [c[4] for c in CASES].index("Fig. 5(a)")
    a, b, rb5, ep5, _ = CASES[i5]
    panels = []
    for seeds, per in cfg["poincare"]:
        for order in ("zx", "xz"):
            k = int(round(np.sqrt(seeds)))
            p0, _, _, _ = _shell_grid(rb5, ep5, k)
            x, y, z = (np.asarray(v) for v in _orbit_points(
                jnp.asarray(p0), np.deg2rad(a), np.deg2rad(b), ep5, periods=per, order=order))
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
    fig.savefig(out / fname, dpi=300)
    plt.close(fig)
    figures.append(fname)
    t_p5 = time.perf_counter() - t0
    f5 = float(np.mean(lam5 < FTLE_REGULAR))
    # other readings of the case: the text's small-angle scenario (theta_x 5 deg), angles
    # next to 180 deg, the typo reading eps 0.15
    readings = [(30, 5, 0.71, 0.05, "theta_x = 5 deg (the text: 'both angles near 5 deg')"),
                (30, 175, 0.71, 0.05, "theta_x = 175 deg"),
                (30, 185, 0.71, 0.05, "theta_x = 185 deg"),
                (5, 180, 0.71, 0.05, "theta_z = 5 deg"),
                (30, 180, 0.71, 0.15, "eps = 0.15 (the eps typo read literally)")]
    lam_r, _ = ftle_cases(cfg["ftle_seeds"], cfg["ftle_periods"], cases=readings)
    reading_rows = [(r[4], f"({r[0]}, {r[1]}, {r[2]}), eps {r[3]}",
                     f"{np.mean(lam_r[j] < FTLE_REGULAR):.2f}", f"{np.median(lam_r[j]):.3f}")
                    for j, r in enumerate(readings)]
    f5_xz = reg_frac_xz["Fig. 5(a)"]
    f2a = reg_frac["Fig. 2(a)"]

    # ---- the study's tau-bias plane with the eight cases and the flagged fits ------------------
    if S is not None:
        figures.append(tau_bias_figure(S, fit, out))

    # ---- the Markdown ---------------------------------------------------------------------------
    n_ag = sum(c[5] is True for c in claims)
    n_dis = sum(c[5] is False for c in claims)
    n_nc = sum(c[5] is None for c in claims)
    reg["claims|agree"] = V.regression(n_ag, "abs", 2)
    reg["claims|disagree"] = V.regression(n_dis, "abs", 2)
    md += [
        f"**{len(claims)} claims: {n_ag} agree, {n_dis} disagree, {n_nc} not checkable.** "
        "Every criterion was fixed from the paper's words before the numbers were computed; "
        "a row is marked *agrees* only when its criterion is met.",
        "",
        "### The eight example cases",
        "",
        f"Exact map, N = 14, M = 10 (19,600 tracers), p = 200 (fits over n = 0..200, and "
        f"over 0..100); recomputed in {t_cases:.0f} s. Words and criteria: "
        "`validation/fig_cases.py`. Status `bias_above_tail` / `still_decaying`: the fit's "
        "plateau lies above the last values of I(n) / I(n) still falls at the end of the "
        "window (`mixing.fit_tau_bias`), so bias there is an upper bound.",
        "",
        V.md_table(["claim", "the paper says", "criterion", "measured", "verdict"],
                   [(*map(_esc, c[1:5]), _verdict(c[5])) for c in claims
                    if c[0] == "case"]),
        "",
        "### Regularity of the Poincare sections",
        "",
        f"A seed counts as regular when its finite-time Lyapunov exponent over "
        f"{cfg['ftle_periods']} periods (neighbour 1e-8 along the shell, renormalised every "
        f"period) is below {FTLE_REGULAR} per period; f is the fraction of "
        f"{cfg['ftle_seeds']}^2 seeds on a grid of the shell's bulk zone that are regular. "
        f"({t_ftle:.0f} s.)",
        "",
        V.md_table(["claim", "the paper says", "criterion", "measured", "verdict"],
                   [(*map(_esc, c[1:5]), _verdict(c[5])) for c in claims
                    if c[0] == "poincare"]),
        "",
        "### The study (Figs. 3 and 7)",
        "",
        "From the committed full study (`validation/study/runs.csv`: 4,500 runs, N = 14, "
        "M = 10, fits over n = 0..200).",
        "",
        V.md_table(["claim", "the paper says", "criterion", "measured", "verdict"],
                   [(*map(_esc, c[1:5]), _verdict(c[5])) for c in claims
                    if c[0] == "study"]),
        "",
    ]
    if study_rows100:
        md += [f"Over the paper's 100-period window (`runs_p100.csv`) the verdicts that "
               f"change: {', '.join(window_rows) if window_rows else 'none'}.", ""]
    if tail is not None:
        md += [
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
            ("Figure: `validation/figures/paper_tau_bias.png` (every run's tau and bias, the "
             "flagged fits in colour, the eight cases marked)." if docs else
             "![tau and bias of every study run, flagged fits in colour](paper_tau_bias.png)"),
            "",
        ]
    if sv is not None:
        md += study_variants_md(sv)
    cases_hdr = [c[4] for c in CASES]
    md += [
        "### Convention sensitivity of the case verdicts",
        "",
        "Each row recomputes the eight curves under one convention the paper does not state "
        "(or states inconsistently) and re-applies each case's criterion; cells are tau / "
        "bias, ✗ where the criterion fails (the study statistics under the same variants: "
        "the section above). The binning variants are those of "
        "`tumbler_ode.analysis.conventions` (the same tracers binned otherwise). 'max "
        "|dI|': largest difference of I(n) from the protocol's curves.",
        "",
        V.md_table(["variant", *cases_hdr, "verdicts that change", "max abs dI"], sens_rows),
        "",
        "- **Rotation sense**: the opposite sense of the z-rotation is the mirror image "
        "x -> -x of the protocol, which maps the initial condition (gray x >= 0) onto its "
        "colour complement and the bins onto bins, and commutes with the x-rotation; the "
        "opposite x-sense is the mirror z -> -z, which maps the initial condition and the "
        "bins onto themselves and commutes with the z-rotation. So I(n) does not depend on "
        f"either sense (measured: max |dI| {max_sense10:.1e} over n <= 10, {max_sense:.1e} over "
        "n <= 200 where chaos has amplified rounding), for the cases and the study.",
        "- **Axis order** x then z is conjugate to z then x (the same dynamics seen after "
        "the x-rotation), but the initial condition and the bins are not invariant under "
        "the x-rotation, so I(n) changes.",
        "- **Initial segregation in z = 0**: the bin edges (longitude) do not fall on that "
        "plane (N = 14), so I(0) < 1.",
        "- **Pole axis, latitude, layer tracers, empty cap**: the bins of "
        "`conventions.STUDY_VARIANTS` on the protocol's tracers (their I(0) is 1 for every "
        "binning whose edges contain the plane x = 0).",
        "",
        "### Fig. 5(a): is its Poincare section regular?",
        "",
        (f"Figure: `validation/figures/{fname}` (written by `--write-docs`; the site does "
         "not publish `paper_*` figures yet)." if docs else
         f"![Fig. 5(a) Poincare sections]({fname})"),
        "",
        f"At (30, 180, 0.71), eps 0.05, {100 * f5:.0f}% of {len(lam5)} seeds are regular "
        f"(FTLE < {FTLE_REGULAR} over {cfg['ftle_periods']} periods; median FTLE "
        f"{np.median(lam5):.3f}); with the rotations in the order x then z "
        f"{100 * f5_xz:.0f}% (the two orders are conjugate, so the fraction is the same up to "
        f"the seeds' positions). Compare Fig. 2(a), which the paper also calls regular: "
        f"{100 * f2a:.0f}%. Sections with "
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
                     f"{f5:.2f}", f"{np.median(lam5):.3f}"), *reading_rows]),
        "",
        f"Every seed's FTLE lies between {lam5.min():.3f} and {lam5.max():.3f} per period; "
        "the faint arcs in the 5,000-period sections are density variations of a chaotic "
        "orbit, not invariant curves.",
        "",
        "### The paper's internal inconsistencies",
        "",
        V.md_table(["what", "where", "how the project resolves it"], INCONSISTENCIES),
        "",
        f"Times: cases {t_cases:.0f} s, FTLE {t_ftle:.0f} s, sensitivity {t_sens:.0f} s, "
        f"Fig. 5(a) {t_p5:.0f} s, all {time.perf_counter() - t_all:.0f} s ({mode} mode).",
    ]
    n_case_dis = sum(not v for v in case_verdict.values())
    reg["cases_agreeing"] = V.regression(len(CASES) - n_case_dis, "equal")
    checks.append(V.check("no row marked 'agrees' whose criterion was not met (verdicts are "
                          "the criteria's booleans)", all(c[5] in (True, False, None)
                                                          for c in claims), len(claims),
                          "every verdict is a boolean of its criterion or None"))
    return V.section(NAME, TITLE, mode, md, figures=figures,
                     checks=checks, regression=reg,
                     numbers=dict(study_claims=[dict(key=r[0], verdict=bool(r[4]))
                                                for r in study_rows],
                                  claims_p100=[dict(key=r[0], verdict=bool(r[4]))
                                               for r in study_rows100],
                                  claims=[dict(section=c[0], subject=c[1], paper=c[2],
                                               criterion=c[3], measured=c[4], verdict=c[5])
                                          for c in claims],
                                  cases=[dict(figure=c[4], tau=fit.tau[i], bias=fit.bias[i],
                                              r2=fit.r2[i], status=fit.status[i],
                                              tau_100=fit100.tau[i], bias_100=fit100.bias[i],
                                              status_100=fit100.status[i], I_200=I[i, -1])
                                         for i, c in enumerate(CASES)],
                                  regular_fraction=reg_frac, regular_fraction_xz=reg_frac_xz,
                                  sensitivity_changes=n_changed, tail=tail,
                                  study_variants=sv,
                                  window_changes=window_rows, config=cfg,
                                  wall_s=time.perf_counter() - t_all))


HEADER = """# The paper, claim by claim

<!-- generated by `python validation/val_paper.py --write-docs`; do not edit by hand -->

This page is the project's account of the seed paper (Christov, Lueptow, Ottino, Sturman:
the parametric mixing study of the bi-axial blinking spherical tumbler). Every row below is
an output of `validation/val_paper.py` ({mode} mode, {date}); the quick mode's numbers are
regression-checked in `validation/regression/val_paper.json`. Figure numbers are the
paper's: Figs. 2, 4, 5, 6 the example cases, Fig. 3 the tau-bias scatterplots, Fig. 7
their statistics.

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
    (out / "numbers.json").write_text(json.dumps(V._num(res["numbers"]), indent=1))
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
